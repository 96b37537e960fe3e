"""The three robot tasks: objects, regions, colour layout, reward, success and failure, raw state.

World (metres, world frame): the table top is the plane z = 0, the table spans x in [-0.70, 0.40] and
y in [-0.40, 0.40], its centre line is y = 0. The Panda stands on the table at (-0.6, 0, 0) facing +x,
so *left as seen from the robot is +y* (``predicates.on_left``). A floor plane at z = -0.4 catches
whatever falls. L1 and L2 are two fixed 0.1 m x 0.1 m squares (visual only, no collision, 1 mm thin);
the colours blue and yellow are painted onto them: layout ``"blue_on_L1"`` or ``"yellow_on_L1"``.

Robot-Push-Simple / Robot-Push
    A red block (5 x 5 x 4 cm, 0.1 kg) and a green ring (radii 1.8 / 4 cm, 3 cm high, 0.1 kg; its
    hole is narrower than the fingers, it collides as its outer 16-sided prism) start in two lanes
    in front of L1 (0.10, +0.10) and L2 (0.10, -0.10): the ring at (-0.06, +0.10), the block at
    (-0.06, -0.10), each jittered uniformly +-1.5 cm in x and y, the block's yaw +-0.2 rad. Task: block -> yellow, ring -> blue. Push-Simple always uses
    blue_on_L1 (a straight push for both); Push draws the layout at random each reset (in
    yellow_on_L1 the objects have to cross lanes).
    Reward per step: ``100 * (d_prev - d_now)`` for each object, d its (x, y) distance to its target
    region's centre. The term is *signed*: moving an object away costs exactly what moving it closer
    paid, so the shaping sums to 100 * (d_0 - d_T) over an episode and cannot be farmed by pushing an
    object back and forth (an unsigned or clipped "only closer" version pays for oscillating). Plus
    +25 the first time each object enters its target region, plus +50 when both are in: success,
    terminated.

Robot-Remove-and-Push
    One object per episode, drawn at random: a red block (the predicates' "cube", 4.4 x 4.4 x 3 cm)
    or an orange cylinder (radius 2.2 cm, 3 cm high), each with a black cover (lid, 1.5 cm thick)
    resting on top. The lid is inset 6 mm from the object's sides, so pushing the object's side does
    not touch it. L1 is at (-0.05, +0.12), L2 at (-0.05, -0.12); the object starts between them
    at x = -0.05 +- 0.01, |y| in [0.004, 0.026], on a side of the centre line drawn at random (or
    ``options={"side": "left" | "right"}``). Task: block -> blue, cylinder -> yellow; if the object starts on the left half (y > 0) its
    cover must be removed before success counts. Reward: +50 on success only (sparse).

    Cover mechanics (we have no gripper action, the action is [dx, dy, dz, dyaw]): the gripper
    *takes* a cover when a finger or the hand touches it, or when the fingertips come within
    ``COVER_REACH`` (1.5 cm) above the cover's top face over its footprint (a short-range "grasp"
    that makes the keyboard gesture "move over the lid, press down" reliable). A taken cover is
    teleported into the gripper (between the fingers), held there by a fixed constraint, and stops
    colliding with anything. ``is_get_X`` is then true for the rest of the episode. ``is_X_not_opened``
    is true while the cover still rests on its object (``predicates.cover_rests_on``): a cover that is
    taken, or knocked off, is opened.

    Absent object: both object bodies always exist (so body ids and the solver's ordering never
    change); the absent one and its cover are parked under the table out of view with their
    collisions switched off, and their slots in the raw state hold the fixed sentinel pose ``ABSENT_POSE`` = position (0, 0, -1), Euler (0, 0, 0).
    All predicates of the absent object are false.

Friction: table 1.0, objects 0.6, fingers 0.5 (bullet multiplies the pair: 0.6 object-table).
Per-step limits (``TaskConfig``): Push-Simple / Push 6 cm and 0.25 rad, 20 substeps of 1/240 s;
Remove-and-Push 10 cm and 0.3 rad, 24 substeps, gripper turned -90 deg so the fingers' flat side
faces +-y, the way that task pushes. A keyboard demonstrator then needs about 18 / 18 / 5 steps.

Failure (all tasks): an object falls off the table (its centre leaves the table's rectangle or drops
below z = -0.02): terminated, ``failure="off_table"``; 50 steps pass: truncated, ``failure="timeout"``.

Raw state (float32, FetchPush style; position xyz then Euler xyz per entry; the end effector's Euler
angles are relative to the pointing-down gripper, see ``panda.py``):
    Push-Simple / Push (42): ee, block, ring, blue region, yellow region, L1, L2.
    Remove-and-Push (54): ee, cube, cube cover, cylinder, cylinder cover, blue region, yellow region,
    L1, L2.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from serlfd_cli.envs import predicates as P
from serlfd_cli.envs.bullet import pb
from serlfd_cli.envs.panda import EE_LINK, PandaRobot
from serlfd_cli.envs.predicates import LAYOUTS, ROBOT_MAX_EPISODE_STEPS
from serlfd_cli.envs.sim import PyBulletSim

BLUE = (0.10, 0.35, 0.95, 1.0)
YELLOW = (0.98, 0.85, 0.05, 1.0)
RED = (0.85, 0.12, 0.10, 1.0)
GREEN = (0.10, 0.70, 0.20, 1.0)
ORANGE = (0.95, 0.45, 0.05, 1.0)
BLACK = (0.05, 0.05, 0.05, 1.0)
TABLE_RGBA = (0.78, 0.78, 0.76, 1.0)

TABLE_X = (-0.70, 0.40)
TABLE_Y = (-0.40, 0.40)
TABLE_THICKNESS = 0.40
FLOOR_Z = -TABLE_THICKNESS
OFF_TABLE_Z = -0.02
REGION_HALF = P.REGION_HALF_SIZE
REGION_Z = 0.0006  # the region squares' centre height (1 mm thin, on the table top)
# bullet multiplies the two bodies' coefficients: 0.6 on the table, 0.3 on a finger
OBJECT_FRICTION = 0.6
TABLE_FRICTION = 1.0
COVER_REACH = 0.015
ABSENT_POSE = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0], dtype=np.float64)
PARKING = {"block": (0.0, 1.2), "cylinder": (0.3, 1.2)}  # on the floor, out of the camera's view

_IDENTITY = (0.0, 0.0, 0.0, 1.0)
# collision group and mask of the movable bodies (a taken cover and an absent object get (0, 0))
COLLIDE = (1, 0xFFFF)


def _pose6(pos, quat) -> list[float]:
    return [*pos, *pb.getEulerFromQuaternion(quat)]


@dataclass
class TaskConfig:
    """The per-domain knobs the env passes on to the robot and the simulator."""

    ee_step: float
    yaw_step: float
    substeps: int
    home: tuple[float, float, float]
    home_yaw: float = 0.0
    workspace_low: tuple[float, float, float] = (-0.35, -0.35, 0.0)
    workspace_high: tuple[float, float, float] = (0.25, 0.35, 0.30)
    # offscreen camera: from beyond the far edge, looking back at the robot over the work area
    camera_target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_distance: float = 0.75
    camera_pitch: float = -60.0


class RobotTask:
    """Base: the table, the two regions, the colour layout and the bookkeeping every task shares."""

    name: str = ""
    predicate_names: tuple[str, ...] = ()
    random_layout: bool = True
    max_episode_steps: int = ROBOT_MAX_EPISODE_STEPS
    raw_dim: int = 0
    config = TaskConfig(
        ee_step=0.06,
        yaw_step=0.25,
        substeps=20,
        home=(-0.16, 0.0, 0.07),
        camera_target=(0.0, 0.0, 0.0),
    )
    L1 = np.array([0.10, 0.10, REGION_Z])
    L2 = np.array([0.10, -0.10, REGION_Z])
    TABLE_X = TABLE_X  # the table's extent in x (build, off_table); an option may move its far edge
    TABLE_FRICTION = TABLE_FRICTION
    REWARD_MODE = "signed"  # the push tasks' reward: "signed" (ours) or "authors" (evaluate)
    REWARD_MODES = ("signed", "authors")

    def __init__(self) -> None:
        self.sim: PyBulletSim | None = None
        self.robot: PandaRobot | None = None
        self.colour_layout = "blue_on_L1"
        self.steps = 0

    def configure(self, **options) -> None:
        """Options for this instance, before ``build`` (``RobotEnv(task_options=...)``; the
        authors' settings of ``fidelity.py``): a ``TaskConfig`` field replaces that field of
        ``config``, an UPPER_CASE constant of the task (geometry, physics, reward) is set on the
        instance. Anything else is an error. No options: every default stays."""
        config_fields = {f.name for f in fields(TaskConfig)}
        unknown = [
            k for k in options if k not in config_fields and not (k.isupper() and hasattr(self, k))
        ]
        if unknown:
            raise ValueError(f"unknown task option(s) {unknown} for task {self.name!r}")
        if options.get("REWARD_MODE", self.REWARD_MODE) not in self.REWARD_MODES:
            raise ValueError(f"REWARD_MODE must be one of {self.REWARD_MODES}")
        config = {k: v for k, v in options.items() if k in config_fields}
        if config:
            self.config = replace(self.config, **config)
        for k, v in options.items():
            if k not in config_fields:
                setattr(self, k, v)

    # --- building -------------------------------------------------------------------------
    def build(self, sim: PyBulletSim, robot: PandaRobot) -> None:
        self.sim, self.robot = sim, robot
        table_x = self.TABLE_X
        cx, cy = 0.5 * sum(table_x), 0.5 * sum(TABLE_Y)
        hx, hy = 0.5 * (table_x[1] - table_x[0]), 0.5 * (TABLE_Y[1] - TABLE_Y[0])
        self.table = sim.create_box(
            [hx, hy, 0.5 * TABLE_THICKNESS], [cx, cy, -0.5 * TABLE_THICKNESS], TABLE_RGBA
        )
        sim.set_friction(self.table, self.TABLE_FRICTION)
        self.floor = sim.load_urdf("plane.urdf", [0.0, 0.0, FLOOR_Z], fixed=True)
        self.region_l1 = sim.create_box(
            [REGION_HALF, REGION_HALF, 0.0005], self.L1, BLUE, collision=False
        )
        self.region_l2 = sim.create_box(
            [REGION_HALF, REGION_HALF, 0.0005], self.L2, YELLOW, collision=False
        )
        self._region_pose = {
            "L1": np.array([*self.L1, 0.0, 0.0, 0.0]),
            "L2": np.array([*self.L2, 0.0, 0.0, 0.0]),
        }
        self.build_objects(sim)

    def build_objects(self, sim: PyBulletSim) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    # --- layout ---------------------------------------------------------------------------
    def set_layout(self, layout: str) -> None:
        self.colour_layout = layout
        blue_on_l1 = layout == "blue_on_L1"
        self.sim.set_color(self.region_l1, BLUE if blue_on_l1 else YELLOW)
        self.sim.set_color(self.region_l2, YELLOW if blue_on_l1 else BLUE)
        self.blue_centre = self.L1 if blue_on_l1 else self.L2
        self.yellow_centre = self.L2 if blue_on_l1 else self.L1

    def choose_layout(self, rng: np.random.Generator, options: dict) -> str:
        layout = options.get("colour_layout")
        if layout is None:
            layout = LAYOUTS[int(rng.integers(2))] if self.random_layout else "blue_on_L1"
        if layout not in LAYOUTS:
            raise ValueError(f"colour_layout must be one of {LAYOUTS}, not {layout!r}")
        return layout

    def region_state(self) -> list[float]:
        blue_on_l1 = self.colour_layout == "blue_on_L1"
        l1, l2 = self._region_pose["L1"], self._region_pose["L2"]
        blue, yellow = (l1, l2) if blue_on_l1 else (l2, l1)
        return [*blue, *yellow, *l1, *l2]

    # --- episode hooks ----------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, options: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def dynamic_bodies(self) -> list[int]:
        """Every movable body but the robot (moved apart before a snapshot is restored)."""
        return []

    def before_restore(self) -> None:
        """Undo what ``restoreState`` does not restore (constraints, collision filters)."""

    def substep_hook(self) -> None:
        """Called a few times during an env step's physics (covers check their contacts there)."""

    def after_step(self) -> None:
        """Called once after an env step's physics, before observing."""

    def observe(self) -> None:  # pragma: no cover - abstract
        """Read the poses of this step (cached for raw_state / predicates / evaluate)."""
        raise NotImplementedError

    def raw_state(self, ee: list[float]) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def predicates(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def evaluate(self) -> tuple[float, bool, str | None]:  # pragma: no cover - abstract
        """(reward of the last step, success, failure) from the cached poses."""
        raise NotImplementedError

    def off_table(self, pos) -> bool:
        x, y, z = pos
        x0, x1 = self.TABLE_X
        return not (x0 <= x <= x1 and TABLE_Y[0] <= y <= TABLE_Y[1]) or z < OFF_TABLE_Z


class PushSimpleTask(RobotTask):
    """Block -> yellow, ring -> blue; colours fixed (blue on L1)."""

    name = "push-simple"
    predicate_names = P.PUSH_SIMPLE_PREDICATES
    random_layout = False
    raw_dim = 42
    BLOCK_HALF = (0.025, 0.025, 0.02)
    RING_INNER, RING_OUTER, RING_HALF_H = 0.018, 0.04, 0.015  # the fingers cannot enter the hole
    START_JITTER = 0.015
    BLOCK_START = (-0.06, -0.10)
    RING_START = (-0.06, 0.10)
    BLOCK_YAW_JITTER = 0.2
    OBJECT_MASS = 0.1
    OBJECT_FRICTION = OBJECT_FRICTION

    def build_objects(self, sim: PyBulletSim) -> None:
        self.block = sim.create_box(
            self.BLOCK_HALF,
            [*self.BLOCK_START, self.BLOCK_HALF[2]],
            RED,
            mass=self.OBJECT_MASS,
            lateral_friction=self.OBJECT_FRICTION,
        )
        self.ring = sim.create_ring(
            self.RING_INNER,
            self.RING_OUTER,
            2 * self.RING_HALF_H,
            [*self.RING_START, self.RING_HALF_H],
            GREEN,
            mass=self.OBJECT_MASS,
            lateral_friction=self.OBJECT_FRICTION,
        )

    def dynamic_bodies(self) -> list[int]:
        return [self.block, self.ring]

    def reset(self, rng: np.random.Generator, options: dict) -> None:
        self.set_layout(self.choose_layout(rng, options))
        j = self.START_JITTER
        bxy = np.array(self.BLOCK_START) + rng.uniform(-j, j, 2)
        rxy = np.array(self.RING_START) + rng.uniform(-j, j, 2)
        byaw = rng.uniform(-self.BLOCK_YAW_JITTER, self.BLOCK_YAW_JITTER)
        self.sim.set_pose(
            self.block, [*bxy, self.BLOCK_HALF[2]], pb.getQuaternionFromEuler([0, 0, byaw])
        )
        self.sim.set_pose(self.ring, [*rxy, self.RING_HALF_H], _IDENTITY)
        self.steps = 0
        self.observe()
        self.block0, self.ring0 = self.block_pose[0], self.ring_pose[0]
        self.entered = {"block": False, "ring": False}
        self.prev_dist = self._distances()
        self.best_dist, self.best_in = sum(self.prev_dist), 0  # REWARD_MODE "authors"

    def observe(self) -> None:
        self.block_pose = self.sim.pose(self.block)
        self.ring_pose = self.sim.pose(self.ring)

    def targets(self) -> dict[str, np.ndarray]:
        """Each object's target region centre under the current layout."""
        return {"block": self.yellow_centre, "ring": self.blue_centre}

    def _distances(self) -> tuple[float, float]:
        t = self.targets()
        b, r = self.block_pose[0], self.ring_pose[0]
        return (
            float(np.hypot(b[0] - t["block"][0], b[1] - t["block"][1])),
            float(np.hypot(r[0] - t["ring"][0], r[1] - t["ring"][1])),
        )

    def raw_state(self, ee: list[float]) -> np.ndarray:
        return np.array(
            ee + _pose6(*self.block_pose) + _pose6(*self.ring_pose) + self.region_state(),
            dtype=np.float32,
        )

    def _location_centres(self) -> tuple:
        return None, None

    def predicates(self) -> np.ndarray:
        l1, l2 = self._location_centres()
        return P.push_predicates(
            self.block_pose[0],
            self.block0,
            self.ring_pose[0],
            self.ring0,
            self.blue_centre,
            self.yellow_centre,
            l1,
            l2,
        )

    def evaluate(self) -> tuple[float, bool, str | None]:
        if self.REWARD_MODE == "authors":
            return self._evaluate_authors()
        dist = self._distances()
        reward = 100.0 * ((self.prev_dist[0] - dist[0]) + (self.prev_dist[1] - dist[1]))
        self.prev_dist = dist
        t = self.targets()
        block_in = P.in_region(self.block_pose[0], self.block0, t["block"])
        ring_in = P.in_region(self.ring_pose[0], self.ring0, t["ring"])
        for name, inside in (("block", block_in), ("ring", ring_in)):
            if inside and not self.entered[name]:
                self.entered[name] = True
                reward += 25.0
        success = block_in and ring_in
        if success:
            reward += 50.0
        failure = None
        if self.off_table(self.block_pose[0]) or self.off_table(self.ring_pose[0]):
            failure = "off_table"
            success = False
        return reward, success, failure

    def _evaluate_authors(self) -> tuple[float, bool, str | None]:
        """The authors' reward (YantianZha/SERLfD, pushing_env_fetch.py:582-603): 50 on the
        success step and nothing else; else 25 on a step where more objects are in their targets
        than ever before this episode; else 100 x how far the two objects' summed distance to
        their targets fell below its smallest value so far (never negative). Success and failure
        are ours."""
        dist = self._distances()
        self.prev_dist = dist
        t = self.targets()
        block_in = P.in_region(self.block_pose[0], self.block0, t["block"])
        ring_in = P.in_region(self.ring_pose[0], self.ring0, t["ring"])
        success = block_in and ring_in
        n_in, total = int(block_in) + int(ring_in), dist[0] + dist[1]
        reward = 0.0
        if success:
            reward = 50.0
        elif n_in > self.best_in:
            self.best_in, reward = n_in, 25.0
        elif total < self.best_dist:
            reward, self.best_dist = 100.0 * (self.best_dist - total), total
        failure = None
        if self.off_table(self.block_pose[0]) or self.off_table(self.ring_pose[0]):
            failure = "off_table"
            success = False
        return reward, success, failure

    def object_positions(self) -> dict[str, np.ndarray]:
        return {"block": np.array(self.block_pose[0]), "ring": np.array(self.ring_pose[0])}


class PushTask(PushSimpleTask):
    """Push-Simple with the colour layout drawn at random each reset and 4 location predicates."""

    name = "push"
    predicate_names = P.PUSH_PREDICATES
    random_layout = True

    def _location_centres(self) -> tuple:
        return self.L1, self.L2


@dataclass
class _Covered:
    kind: str  # "block" | "cylinder"
    body: int
    cover: int
    half_height: float
    half_width: float
    cover_half: float  # half width (box) or radius (cylinder) of the cover
    cover_half_thickness: float


class RemoveAndPushTask(RobotTask):
    """One covered object (block or cylinder); block -> blue, cylinder -> yellow; a left start needs
    its cover removed first. Sparse reward."""

    name = "remove-and-push"
    predicate_names = P.REMOVE_AND_PUSH_PREDICATES
    random_layout = True
    raw_dim = 54
    config = TaskConfig(
        ee_step=0.1,
        yaw_step=0.3,
        substeps=24,
        home=(-0.05, 0.0, 0.152),
        home_yaw=-np.pi / 2,  # the fingers' flat side faces +-y, the direction this task pushes in
        camera_target=(-0.08, 0.0, 0.0),
        camera_distance=0.65,
        camera_pitch=-65.0,
    )
    L1 = np.array([-0.05, 0.12, REGION_Z])
    L2 = np.array([-0.05, -0.12, REGION_Z])
    HALF_H = 0.015
    BLOCK_HALF_W = 0.022
    CYL_RADIUS = 0.022
    COVER_INSET = 0.006
    COVER_HALF_T = 0.0075
    START_X = -0.05
    START_JITTER_X = 0.01
    START_Y = (0.004, 0.026)  # |y| range; the side is drawn at random

    def build_objects(self, sim: PyBulletSim) -> None:
        ch = self.BLOCK_HALF_W - self.COVER_INSET
        cr = self.CYL_RADIUS - self.COVER_INSET
        bx, by = PARKING["block"]
        cx, cy = PARKING["cylinder"]
        block = sim.create_box(
            [self.BLOCK_HALF_W, self.BLOCK_HALF_W, self.HALF_H],
            [bx, by, FLOOR_Z + self.HALF_H],
            RED,
            mass=0.1,
            lateral_friction=OBJECT_FRICTION,
        )
        block_cover = sim.create_box(
            [ch, ch, self.COVER_HALF_T],
            [bx, by, FLOOR_Z + 2 * self.HALF_H + self.COVER_HALF_T],
            BLACK,
            mass=0.02,
            lateral_friction=OBJECT_FRICTION,
        )
        cyl = sim.create_cylinder(
            self.CYL_RADIUS,
            2 * self.HALF_H,
            [cx, cy, FLOOR_Z + self.HALF_H],
            ORANGE,
            mass=0.1,
            lateral_friction=OBJECT_FRICTION,
        )
        cyl_cover = sim.create_cylinder(
            cr,
            2 * self.COVER_HALF_T,
            [cx, cy, FLOOR_Z + 2 * self.HALF_H + self.COVER_HALF_T],
            BLACK,
            mass=0.02,
            lateral_friction=OBJECT_FRICTION,
        )
        self.objects = {
            "block": _Covered(
                "block", block, block_cover, self.HALF_H, self.BLOCK_HALF_W, ch, self.COVER_HALF_T
            ),
            "cylinder": _Covered(
                "cylinder", cyl, cyl_cover, self.HALF_H, self.CYL_RADIUS, cr, self.COVER_HALF_T
            ),
        }
        for obj in self.objects.values():
            for body in (obj.body, obj.cover):
                pb.setCollisionFilterGroupMask(body, -1, *COLLIDE, physicsClientId=sim.cid)
        self.constraint = None

    def dynamic_bodies(self) -> list[int]:
        return [b for obj in self.objects.values() for b in (obj.body, obj.cover)]

    def before_restore(self) -> None:
        if self.constraint is not None:
            pb.removeConstraint(self.constraint, physicsClientId=self.sim.cid)
            self.constraint = None
        for obj in self.objects.values():
            for body in (obj.body, obj.cover):
                pb.setCollisionFilterGroupMask(body, -1, *COLLIDE, physicsClientId=self.sim.cid)

    def reset(self, rng: np.random.Generator, options: dict) -> None:
        self.set_layout(self.choose_layout(rng, options))
        kind = options.get("object")
        if kind is None:
            kind = ("block", "cylinder")[int(rng.integers(2))]
        if kind not in self.objects:
            raise ValueError(f"object must be 'block' or 'cylinder', not {kind!r}")
        self.kind = kind
        side = options.get("side")
        if side is None:
            side = ("left", "right")[int(rng.integers(2))]
        if side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', not {side!r}")
        x = self.START_X + rng.uniform(-self.START_JITTER_X, self.START_JITTER_X)
        y = rng.uniform(*self.START_Y) * (1.0 if side == "left" else -1.0)
        yaw = rng.uniform(-0.2, 0.2) if kind == "block" else 0.0
        obj = self.objects[kind]
        for (
            other
        ) in self.objects.values():  # the absent pair stops colliding (and costing solver time)
            if other is not obj:
                for body in (other.body, other.cover):
                    pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.sim.cid)
        q = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
        self.sim.set_pose(obj.body, [x, y, obj.half_height], q)
        self.sim.set_pose(obj.cover, [x, y, 2 * obj.half_height + obj.cover_half_thickness], q)
        self.cover_taken = False
        self.steps = 0
        self.observe()
        self.obj0 = self.obj_pose[0]
        self.needs_uncovering = P.on_left(self.obj0)

    # --- covers -----------------------------------------------------------------------------
    def _take_cover(self) -> None:
        obj = self.objects[self.kind]
        sim, robot = self.sim, self.robot
        pb.setCollisionFilterGroupMask(obj.cover, -1, 0, 0, physicsClientId=sim.cid)
        ee_pos, ee_quat = robot.ee_pose()
        # between the fingers, 1 cm above the grasp target, level with the gripper
        carry = (0.0, 0.0, -0.01)
        pos, quat = pb.multiplyTransforms(ee_pos, ee_quat, carry, (1.0, 0.0, 0.0, 0.0))
        sim.set_pose(obj.cover, pos, quat)
        self.constraint = pb.createConstraint(
            robot.body,
            EE_LINK,
            obj.cover,
            -1,
            pb.JOINT_FIXED,
            [0, 0, 0],
            parentFramePosition=carry,
            childFramePosition=[0, 0, 0],
            parentFrameOrientation=(1.0, 0.0, 0.0, 0.0),
            childFrameOrientation=_IDENTITY,
            physicsClientId=sim.cid,
        )
        pb.changeConstraint(self.constraint, maxForce=50.0, physicsClientId=sim.cid)
        self.cover_taken = True

    def _cover_reached(self) -> bool:
        obj = self.objects[self.kind]
        if self.sim.contacts(self.robot.body, obj.cover):
            return True
        ee, _ = self.robot.ee_pose()
        cpos, _ = self.sim.pose(obj.cover)
        tip_z = ee[2] - self.robot.fingertip_offset
        top = cpos[2] + obj.cover_half_thickness
        reach_x, reach_y = self.robot.finger_footprint()
        return (
            abs(ee[0] - cpos[0]) <= obj.cover_half + reach_x
            and abs(ee[1] - cpos[1]) <= obj.cover_half + reach_y
            and top - 2 * obj.cover_half_thickness <= tip_z <= top + COVER_REACH
        )

    def substep_hook(self) -> None:
        if not self.cover_taken and self._cover_reached():
            self._take_cover()

    def after_step(self) -> None:
        self.substep_hook()

    # --- state ------------------------------------------------------------------------------
    def observe(self) -> None:
        obj = self.objects[self.kind]
        self.obj_pose = self.sim.pose(obj.body)
        self.cover_pose = self.sim.pose(obj.cover)

    def raw_state(self, ee: list[float]) -> np.ndarray:
        present = _pose6(*self.obj_pose) + _pose6(*self.cover_pose)
        absent = [*ABSENT_POSE, *ABSENT_POSE]
        slots = present + absent if self.kind == "block" else absent + present
        return np.array(ee + slots + self.region_state(), dtype=np.float32)

    def _covered(self) -> P.CoveredObject:
        obj = self.objects[self.kind]
        return P.CoveredObject(
            position=self.obj_pose[0],
            initial_position=self.obj0,
            cover_position=self.cover_pose[0],
            cover_taken=self.cover_taken,
            half_height=obj.half_height,
            half_width=obj.half_width,
            cover_half_thickness=obj.cover_half_thickness,
        )

    def predicates(self) -> np.ndarray:
        c = self._covered()
        cube, cyl = (c, None) if self.kind == "block" else (None, c)
        return P.remove_and_push_predicates(
            cube, cyl, self.blue_centre, self.yellow_centre, self.L1, self.L2
        )

    def target_centre(self) -> np.ndarray:
        return self.blue_centre if self.kind == "block" else self.yellow_centre

    def evaluate(self) -> tuple[float, bool, str | None]:
        c = self._covered()
        in_target = P.in_region(c.position, c.initial_position, self.target_centre())
        uncovered = not P.cover_rests_on(
            c.cover_position,
            c.position,
            object_half_height=c.half_height,
            cover_half_thickness=c.cover_half_thickness,
            object_half_width=c.half_width,
            cover_taken=c.cover_taken,
        )
        success = in_target and (uncovered or not self.needs_uncovering)
        failure = "off_table" if self.off_table(c.position) else None
        if failure:
            success = False
        return (50.0 if success else 0.0), success, failure

    def object_positions(self) -> dict[str, np.ndarray]:
        return {self.kind: np.array(self.obj_pose[0])}


TASKS: dict[str, type[RobotTask]] = {
    "push-simple": PushSimpleTask,
    "push": PushTask,
    "remove-and-push": RemoveAndPushTask,
}
