"""PyBulletSim: one pybullet connection with its own client id, fixed-timestep stepping, a camera.

Every call passes ``physicsClientId`` so several simulations can live in one process (an evaluation env
next to a training env). The connection is DIRECT (headless) unless ``gui=True``; the GUI is only used by
keyboard collection. ``render()`` always uses the TinyRenderer (CPU, no display needed), so
``render_mode="rgb_array"`` works on a headless machine.

World state is reset with ``saveState``/``restoreState`` (much faster than ``resetSimulation`` +
reloading the Panda): restoring an in-memory snapshot puts back positions, velocities and the
solver's contact cache, but the order of the robot's surviving contact manifolds still follows the
earlier episodes, so a fresh world and a used one can step apart in the 7th digit.
``world_bytes``/``load_world_bytes`` carry the whole live world, manifolds included, across
processes (a checkpoint) as pybullet's ``saveBullet`` file, so a resumed run steps on as the
uninterrupted one.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet_data

from serlfd_cli.envs.bullet import pb


class PyBulletSim:
    """A pybullet physics server: bodies, stepping and an offscreen camera."""

    def __init__(
        self,
        *,
        gui: bool = False,
        timestep: float = 1.0 / 240.0,
        substeps: int = 20,
        solver_iterations: int = 50,
        render_width: int = 128,
        render_height: int = 128,
    ) -> None:
        self.gui = bool(gui)
        self.timestep = float(timestep)
        self.substeps = int(substeps)
        self.render_width = int(render_width)
        self.render_height = int(render_height)
        if self.gui:
            self.cid = pb.connect(pb.GUI)
        else:
            self.cid = pb.connect(pb.DIRECT)
        if self.cid < 0:
            raise RuntimeError("could not connect to a pybullet physics server")
        if self.gui:
            # no drawing while the world is built (every command would wait for a frame): the
            # builder calls set_rendering(True) when it is done
            for flag in (pb.COV_ENABLE_GUI, pb.COV_ENABLE_SHADOWS, pb.COV_ENABLE_RENDERING):
                pb.configureDebugVisualizer(flag, 0, physicsClientId=self.cid)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.timestep,
            numSolverIterations=int(solver_iterations),
            deterministicOverlappingPairs=1,
            physicsClientId=self.cid,
        )
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=self.cid)
        self._view = None
        self._proj = None
        self.set_camera()

    # --- stepping -------------------------------------------------------------------------
    def step(self, n: int | None = None) -> None:
        """Advance the physics ``n`` fixed time steps (default: ``self.substeps``)."""
        cid = self.cid
        for _ in range(self.substeps if n is None else int(n)):
            pb.stepSimulation(physicsClientId=cid)

    @property
    def control_dt(self) -> float:
        """Seconds of simulated time per env step."""
        return self.timestep * self.substeps

    # --- world state ----------------------------------------------------------------------
    def save_state(self) -> int:
        return pb.saveState(physicsClientId=self.cid)

    def restore_state(self, state_id: int, dynamic_bodies: Sequence[int] = ()) -> None:
        """Put the world back to a ``save_state`` snapshot, exactly.

        ``restoreState`` does not drop contact manifolds created after the snapshot: a body that is
        reset to within the contact breaking threshold of where it last touched something keeps the
        old contact points and their warm-start impulses, so the next episode would depend on the
        last one. So first every dynamic body is moved far apart from everything and one collision
        pass runs (dropping all their pairs and manifolds), then the snapshot is restored.
        """
        cid = self.cid
        for i, body in enumerate(dynamic_bodies):
            pb.resetBasePositionAndOrientation(
                body, [50.0 + 2.0 * i, 50.0, 50.0], [0.0, 0.0, 0.0, 1.0], physicsClientId=cid
            )
        if dynamic_bodies:
            pb.performCollisionDetection(physicsClientId=cid)
        pb.restoreState(stateId=state_id, physicsClientId=cid)

    def world_bytes(self) -> bytes:
        """The live world as the bytes of a ``saveBullet`` file. Unlike ``saveState`` (in memory,
        this connection only) it outlives the process, and it holds the contact manifolds, whose
        order the solver follows: a fresh world given these bytes steps on as this one would."""
        with tempfile.TemporaryDirectory(prefix="serlfd-world-") as tmp:
            path = Path(tmp) / "world.bullet"
            pb.saveBullet(str(path), physicsClientId=self.cid)
            return path.read_bytes()

    def load_world_bytes(self, data: bytes) -> None:
        """Put back a world ``world_bytes`` gave, into a world built the same way (same bodies)."""
        with tempfile.TemporaryDirectory(prefix="serlfd-world-") as tmp:
            path = Path(tmp) / "world.bullet"
            path.write_bytes(data)
            try:
                pb.restoreState(fileName=str(path), physicsClientId=self.cid)
            except pb.error:
                raise ValueError(
                    f"pybullet could not restore the world from its {len(data):,} bytes"
                ) from None

    # --- bodies ---------------------------------------------------------------------------
    def load_urdf(
        self, name: str, position: Sequence[float], *, fixed: bool = False, **kwargs
    ) -> int:
        return pb.loadURDF(
            name,
            basePosition=list(position),
            useFixedBase=fixed,
            physicsClientId=self.cid,
            **kwargs,
        )

    def create_box(
        self,
        half_extents: Sequence[float],
        position: Sequence[float],
        rgba: Sequence[float],
        *,
        mass: float = 0.0,
        collision: bool = True,
        lateral_friction: float | None = None,
    ) -> int:
        """A box; ``mass=0`` makes it static, ``collision=False`` a visual-only marker."""
        col = (
            pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=self.cid
            )
            if collision
            else -1
        )
        vis = pb.createVisualShape(
            pb.GEOM_BOX,
            halfExtents=list(half_extents),
            rgbaColor=list(rgba),
            physicsClientId=self.cid,
        )
        return self._body(col, vis, mass, position, lateral_friction)

    def _body(
        self,
        col: int,
        vis: int,
        mass: float,
        position: Sequence[float],
        lateral_friction: float | None,
    ) -> int:
        """One rigid body from a collision and a visual shape (the create_* methods share it)."""
        body = pb.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=list(position),
            physicsClientId=self.cid,
        )
        if lateral_friction is not None:
            self.set_friction(body, lateral_friction)
        return body

    def create_cylinder(
        self,
        radius: float,
        height: float,
        position: Sequence[float],
        rgba: Sequence[float],
        *,
        mass: float = 0.0,
        lateral_friction: float | None = None,
    ) -> int:
        col = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=self.cid
        )
        vis = pb.createVisualShape(
            pb.GEOM_CYLINDER,
            radius=radius,
            length=height,
            rgbaColor=list(rgba),
            physicsClientId=self.cid,
        )
        return self._body(col, vis, mass, position, lateral_friction)

    def create_ring(
        self,
        inner_radius: float,
        outer_radius: float,
        height: float,
        position: Sequence[float],
        rgba: Sequence[float],
        *,
        segments: int = 10,
        mass: float = 0.1,
        lateral_friction: float | None = None,
    ) -> int:
        """A ring: ``segments`` boxes around a circle (the visual shape).

        Its collision shape is one convex 16-sided prism of the outer radius: an object that is only
        pushed from outside (the hole is narrower than the closed fingers, so nothing enters it)
        behaves the same, and one convex shape on the table is far cheaper than a compound of boxes
        (measured: a 10-box compound took half of all physics time; a pybullet cylinder shape
        sank and tipped on the table and slid further).
        """
        n = int(segments)
        mid = 0.5 * (inner_radius + outer_radius)
        half_w = 0.5 * (outer_radius - inner_radius)
        # each segment's tangential half-length covers its arc, slightly overlapping its neighbours
        half_l = mid * np.tan(np.pi / n) + 0.5 * half_w
        angles = [2.0 * np.pi * k / n for k in range(n)]
        half = [[half_w, half_l, 0.5 * height]] * n
        pos = [[mid * np.cos(a), mid * np.sin(a), 0.0] for a in angles]
        orn = [pb.getQuaternionFromEuler([0.0, 0.0, a]) for a in angles]
        ring_sides = 16
        verts = [
            [
                outer_radius * np.cos(2 * np.pi * k / ring_sides),
                outer_radius * np.sin(2 * np.pi * k / ring_sides),
                z,
            ]
            for k in range(ring_sides)
            for z in (-0.5 * height, 0.5 * height)
        ]
        col = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts, physicsClientId=self.cid)
        vis = pb.createVisualShapeArray(
            [pb.GEOM_BOX] * n,
            halfExtents=half,
            visualFramePositions=pos,
            visualFrameOrientations=orn,
            rgbaColors=[list(rgba)] * n,
            physicsClientId=self.cid,
        )
        return self._body(col, vis, mass, position, lateral_friction)

    def set_friction(self, body: int, lateral: float, link: int = -1) -> None:
        pb.changeDynamics(body, link, lateralFriction=float(lateral), physicsClientId=self.cid)

    def set_color(self, body: int, rgba: Sequence[float], link: int = -1) -> None:
        pb.changeVisualShape(body, link, rgbaColor=list(rgba), physicsClientId=self.cid)

    def set_pose(
        self,
        body: int,
        position: Sequence[float],
        orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        """Teleport a body (zero velocity)."""
        pb.resetBasePositionAndOrientation(
            body, list(position), list(orientation), physicsClientId=self.cid
        )
        pb.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.cid)

    def pose(self, body: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(position xyz, quaternion xyzw) of a body's base."""
        return pb.getBasePositionAndOrientation(body, physicsClientId=self.cid)

    def contacts(self, body_a: int, body_b: int) -> tuple:
        return pb.getContactPoints(bodyA=body_a, bodyB=body_b, physicsClientId=self.cid)

    # --- camera ---------------------------------------------------------------------------
    def set_camera(
        self,
        target: Sequence[float] = (0.0, 0.0, 0.0),
        distance: float = 1.0,
        yaw: float = 90.0,
        pitch: float = -50.0,
        fov: float = 50.0,
    ) -> None:
        """Place the offscreen camera (degrees, pybullet's yaw/pitch convention)."""
        self._fov = float(fov)
        self._view = self._view_matrix(target, distance, yaw, pitch)
        self._proj = self._projection(fov, self.render_width / self.render_height)

    def _view_matrix(self, target: Sequence[float], distance: float, yaw: float, pitch: float):
        return pb.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(target),
            distance=distance,
            yaw=yaw,
            pitch=pitch,
            roll=0.0,
            upAxisIndex=2,
            physicsClientId=self.cid,
        )

    def _projection(self, fov: float, aspect: float):
        return pb.computeProjectionMatrixFOV(fov, aspect, 0.05, 4.0, physicsClientId=self.cid)

    def set_rendering(self, on: bool) -> None:
        """Switch the GUI window's drawing on or off (no effect headless)."""
        if self.gui:
            pb.configureDebugVisualizer(
                pb.COV_ENABLE_RENDERING, int(bool(on)), physicsClientId=self.cid
            )

    def set_gui_camera(
        self,
        target: Sequence[float] = (0.0, 0.0, 0.0),
        distance: float = 1.0,
        yaw: float = -90.0,
        pitch: float = -45.0,
    ) -> None:
        """Place the GUI window's camera (no effect headless)."""
        if self.gui:
            pb.resetDebugVisualizerCamera(
                cameraDistance=distance,
                cameraYaw=yaw,
                cameraPitch=pitch,
                cameraTargetPosition=list(target),
                physicsClientId=self.cid,
            )

    def render(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """An HxWx3 uint8 frame from the TinyRenderer (works headless)."""
        w = self.render_width if width is None else int(width)
        h = self.render_height if height is None else int(height)
        proj = self._proj
        if w / h != self.render_width / self.render_height:
            proj = self._projection(self._fov, w / h)
        return self._camera_image(w, h, self._view, proj)

    def render_view(
        self,
        target: Sequence[float],
        distance: float,
        yaw: float,
        pitch: float,
        width: int = 320,
        height: int = 240,
        fov: float = 50.0,
    ) -> np.ndarray:
        """An HxWx3 uint8 frame from a camera placed for this one call (the camera of
        ``set_camera``, which the env's observations use, is left as it is)."""
        view = self._view_matrix(target, distance, yaw, pitch)
        proj = self._projection(fov, int(width) / int(height))
        return self._camera_image(int(width), int(height), view, proj)

    def _camera_image(self, w: int, h: int, view, proj) -> np.ndarray:
        _, _, rgba, _, _ = pb.getCameraImage(
            w,
            h,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            shadow=0,
            lightDirection=[0.4, 0.3, 1.0],
            physicsClientId=self.cid,
        )
        frame = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
        return np.ascontiguousarray(frame[:, :, :3])

    # --- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        if self.cid is not None and self.cid >= 0:
            try:
                pb.disconnect(physicsClientId=self.cid)
            except pb.error:
                pass
        self.cid = -1

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        try:
            if getattr(self, "cid", -1) >= 0 and pb is not None:
                pb.disconnect(physicsClientId=self.cid)
        except Exception:
            pass
