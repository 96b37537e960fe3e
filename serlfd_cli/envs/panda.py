"""PandaRobot: the Franka Panda of ``pybullet_data`` as a Cartesian pusher.

The paper used a Fetch (7-DoF arm, base fixed); no Fetch model ships with pybullet, the Franka Panda
(``franka_panda/panda.urdf``, also 7-DoF) does, so we use it with a fixed base (README; the paper's Sec. 4.1).

Action: ``[dx, dy, dz, dyaw]`` in [-1, 1], world frame, scaled by ``ee_step`` (metres) and ``yaw_step``
(radians) per env step. The target is the *measured* end-effector pose plus the scaled action (as in
panda-gym), clipped to a workspace box that keeps the closed fingertips above the table, so the
observation (which holds the measured pose) is Markov: no hidden integrated target. The target is
turned into joint angles by ``calculateInverseKinematics`` *with* the joint lower/upper limits, ranges
and rest poses (null-space IK): without them the Panda's solution leaves its joint limits and the arm
drives into the table. The joints follow in position control at their URDF force limits with
pybullet's default gain (0.1; higher gains oscillated at these substeps): about 80 % of a step's
motion happens within the step, the rest carries into the next. The fingers stay closed; the
gripper always points straight down, turned by ``yaw`` about the vertical (``home_yaw`` at reset).

Meshes: recorded frames come from the TinyRenderer, whose cost is the triangles it draws. By default
(``meshes="light"``, headless) the arm's links 1-6 are drawn with the decimated meshes of
``assets/panda_light/`` (a tenth of the faces, materials kept; ``scripts/light_panda_meshes.py``):
a frame costs about a third and looks the same (README, screenshots). Only the visual meshes
differ; the URDF, its collision meshes and so the physics are the same. ``meshes="full"`` draws
``pybullet_data``'s own.

Orientation readout: the end effector's Euler angles are reported *relative to the pointing-down
reference* ``Rx(pi)``, so the neutral pose reads (0, 0, yaw) instead of a roll that flips between
+pi and -pi.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet_data

from serlfd_cli.envs.bullet import pb
from serlfd_cli.envs.sim import PyBulletSim
from serlfd_cli.envs.user_cache import cache_folder, read_own, write_atomic

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
FINGER_LINKS = (9, 10)
EE_LINK = 11  # panda_grasptarget: between the fingertips' pads
# a comfortable elbow-up pose, used as the IK rest pose (null space) and as the IK seed
REST_POSE = (0.0, 0.3, 0.0, -2.0, 0.0, 2.3, np.pi / 4, 0.0, 0.0)
DOWN_QUAT = (1.0, 0.0, 0.0, 0.0)  # Rx(pi): gripper z axis pointing at the table
_DOWN_INV = (-1.0, 0.0, 0.0, 0.0)


LIGHT_MESHES = Path(__file__).resolve().parent / "assets" / "panda_light"
LIGHT_LINKS = tuple(f"link{i}" for i in range(1, 7))
PANDA_MESHES = ("light", "full")


def panda_urdf(meshes: str = "light") -> str:
    """The URDF to load: ``pybullet_data``'s own (``"full"``), or (``"light"``) a copy that draws
    links 1-6 with the decimated meshes and names every other file by its absolute path, written
    once under its content's digest to this user's private cache
    (:mod:`serlfd_cli.envs.user_cache`) with an atomic rename, and read back before each use: a
    file that is not exactly that text is written again."""
    if meshes not in PANDA_MESHES:
        raise ValueError(f"meshes must be one of {PANDA_MESHES}, got {meshes!r}")
    if meshes == "full":
        return "franka_panda/panda.urdf"
    source = Path(pybullet_data.getDataPath()) / "franka_panda"
    text = (source / "panda.urdf").read_text()
    for link in LIGHT_LINKS:
        text = text.replace(
            f"package://meshes/visual/{link}.obj", str(LIGHT_MESHES / f"{link}.obj")
        )
    text = text.replace("package://meshes/", f"{source}/meshes/")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = cache_folder()
    path = folder / f"panda-light-{digest}.urdf"
    if read_own(path) != text.encode():
        write_atomic(path, text.encode())
    return str(path)


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """World orientation of the pointing-down gripper turned by ``yaw`` about the world z axis."""
    return pb.getQuaternionFromEuler([np.pi, 0.0, float(yaw)])


class PandaRobot:
    """A fixed-base Panda driven by Cartesian end-effector deltas through joint-limited IK."""

    def __init__(
        self,
        sim: PyBulletSim,
        *,
        base_position: Sequence[float] = (-0.6, 0.0, 0.0),
        ee_step: float = 0.05,
        yaw_step: float = 0.2,
        workspace_low: Sequence[float] = (-0.35, -0.35, 0.0),
        workspace_high: Sequence[float] = (0.3, 0.35, 0.3),
        yaw_limit: float = 1.5,
        home_position: Sequence[float] = (-0.15, 0.0, 0.15),
        home_yaw: float = 0.0,
        fingertip_clearance: float = 0.004,
        meshes: str = "light",
    ) -> None:
        self.sim = sim
        cid = sim.cid
        self.body = sim.load_urdf(panda_urdf(meshes), base_position, fixed=True)
        self.ee_step = float(ee_step)
        self.yaw_step = float(yaw_step)
        self.yaw_limit = float(yaw_limit)
        infos = [
            pb.getJointInfo(self.body, j, physicsClientId=cid) for j in ARM_JOINTS + FINGER_JOINTS
        ]
        self.lower = [float(i[8]) for i in infos]
        self.upper = [float(i[9]) for i in infos]
        self.ranges = [u - lo for lo, u in zip(self.lower, self.upper, strict=True)]
        self.max_forces = [float(i[10]) for i in infos[: len(ARM_JOINTS)]]
        self.rest = list(REST_POSE)
        for link in range(-1, pb.getNumJoints(self.body, physicsClientId=cid)):
            pb.changeDynamics(
                self.body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid
            )
        for link in FINGER_LINKS:
            pb.changeDynamics(self.body, link, lateralFriction=0.5, physicsClientId=cid)
        # the height of the grasp target above the lowest fingertip point, measured once
        self._set_joints(self.rest)
        ee = np.array(self._link_pos(EE_LINK))
        tips = min(pb.getAABB(self.body, link, physicsClientId=cid)[0][2] for link in FINGER_LINKS)
        self.fingertip_offset = float(ee[2] - tips)
        self.finger_half_extents = self._measure_finger_extents(ee)
        low = np.array(workspace_low, dtype=np.float64)
        low[2] = max(low[2], self.fingertip_offset + float(fingertip_clearance))
        self.workspace_low = low
        self.workspace_high = np.array(workspace_high, dtype=np.float64)
        self.home_position = np.clip(
            np.array(home_position, float), self.workspace_low, self.workspace_high
        )
        self.home_yaw = float(home_yaw)
        self.home_joints = self._solve_home(self.home_position, self.home_yaw)
        self.reset()

    # --- kinematics helpers ---------------------------------------------------------------
    def _set_joints(self, q: Sequence[float]) -> None:
        cid = self.sim.cid
        for j, v in zip(ARM_JOINTS + FINGER_JOINTS, q, strict=True):
            pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=cid)

    def _link_pos(self, link: int) -> tuple[float, float, float]:
        return pb.getLinkState(
            self.body, link, computeForwardKinematics=True, physicsClientId=self.sim.cid
        )[4]

    def _ik(self, position: Sequence[float], yaw: float, iterations: int = 20) -> list[float]:
        return list(
            pb.calculateInverseKinematics(
                self.body,
                EE_LINK,
                list(position),
                _yaw_quat(yaw),
                lowerLimits=self.lower,
                upperLimits=self.upper,
                jointRanges=self.ranges,
                restPoses=self.rest,
                maxNumIterations=iterations,
                residualThreshold=1e-5,
                physicsClientId=self.sim.cid,
            )
        )

    def _measure_finger_extents(self, ee: np.ndarray) -> tuple[float, float]:
        """Half extents (x, y) of the closed fingers around the grasp target at yaw 0, where they
        push: the widest point 0.5 to 3.5 cm above the fingertips (the fingers taper towards the
        tip, so an AABB of the whole finger overstates the contact face). Found by sliding a thin
        probe box towards the fingers and bisecting on ``getClosestPoints``."""
        cid = self.sim.cid
        probe_half = 0.0005
        col = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[0.08, probe_half, 0.001], physicsClientId=cid
        )
        probe = pb.createMultiBody(0.0, col, -1, [0.0, 0.0, -5.0], physicsClientId=cid)
        tip = ee[2] - self.fingertip_offset
        extents = []
        for axis in (0, 1):
            orn = pb.getQuaternionFromEuler([0.0, 0.0, np.pi / 2 if axis == 0 else 0.0])
            widest = 0.0
            for dz in (0.005, 0.015, 0.025, 0.035):
                lo, hi = 0.0, 0.06
                for _ in range(14):
                    mid = 0.5 * (lo + hi)
                    pos = [float(ee[0]), float(ee[1]), float(tip + dz)]
                    pos[axis] += mid
                    pb.resetBasePositionAndOrientation(probe, pos, orn, physicsClientId=cid)
                    touching = pb.getClosestPoints(self.body, probe, 0.0, physicsClientId=cid)
                    lo, hi = (mid, hi) if touching else (lo, mid)
                widest = max(widest, hi - probe_half)
            extents.append(widest)
        pb.removeBody(probe, physicsClientId=cid)
        return float(extents[0]), float(extents[1])

    def _solve_home(self, position: np.ndarray, yaw: float) -> list[float]:
        """Joint angles that put the grasp target at ``position`` (iterated IK from the rest pose)."""
        self._set_joints(self.rest)
        q = list(self.rest)
        for _ in range(50):
            q = self._ik(position, yaw, iterations=100)
            q[7] = q[8] = 0.0
            self._set_joints(q)
            if np.linalg.norm(np.array(self._link_pos(EE_LINK)) - position) < 1e-5:
                break
        return q

    # --- episode --------------------------------------------------------------------------
    def reset(self) -> None:
        """Teleport to the home pose (exact, zero velocity) and hold it."""
        self._set_joints(self.home_joints)
        self._command(self.home_joints[: len(ARM_JOINTS)])

    def _command(self, arm_q: Sequence[float]) -> None:
        cid = self.sim.cid
        pb.setJointMotorControlArray(
            self.body,
            ARM_JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=list(arm_q),
            forces=self.max_forces,
            physicsClientId=cid,
        )
        pb.setJointMotorControlArray(
            self.body,
            FINGER_JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=[0.0, 0.0],
            forces=[20.0, 20.0],
            physicsClientId=cid,
        )

    def target_from_action(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        """The clipped Cartesian target (position, yaw) an action asks for from the measured pose."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        pos, yaw = self.ee_position_yaw()
        target = np.clip(pos + a[:3] * self.ee_step, self.workspace_low, self.workspace_high)
        target_yaw = float(
            np.clip(
                yaw + a[3] * self.yaw_step,
                self.home_yaw - self.yaw_limit,
                self.home_yaw + self.yaw_limit,
            )
        )
        return target, target_yaw

    def set_action(self, action: np.ndarray) -> None:
        """Turn an action into joint position targets (the physics substeps then move the arm)."""
        target, target_yaw = self.target_from_action(action)
        q = self._ik(target, target_yaw)
        self._command(q[: len(ARM_JOINTS)])

    # --- readout --------------------------------------------------------------------------
    def ee_pose(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(position, world quaternion) of the grasp target."""
        s = pb.getLinkState(
            self.body, EE_LINK, computeForwardKinematics=True, physicsClientId=self.sim.cid
        )
        return s[4], s[5]

    def ee_position_yaw(self) -> tuple[np.ndarray, float]:
        pos, quat = self.ee_pose()
        return np.array(pos, dtype=np.float64), float(self._relative_euler(quat)[2])

    def ee_position_euler(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        pos, quat = self.ee_pose()
        return pos, self._relative_euler(quat)

    def _relative_euler(self, quat: Sequence[float]) -> tuple[float, float, float]:
        _, rel = pb.multiplyTransforms((0, 0, 0), quat, (0, 0, 0), _DOWN_INV)
        return pb.getEulerFromQuaternion(rel)

    def finger_footprint(self, yaw: float | None = None) -> tuple[float, float]:
        """Half extents (x, y) of the closed fingers' footprint in the world at ``yaw``."""
        if yaw is None:
            yaw = self.ee_position_yaw()[1]
        c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
        fx, fy = self.finger_half_extents
        return c * fx + s * fy, s * fx + c * fy

    def joint_positions(self) -> np.ndarray:
        states = pb.getJointStates(
            self.body, ARM_JOINTS + FINGER_JOINTS, physicsClientId=self.sim.cid
        )
        return np.array([s[0] for s in states])
