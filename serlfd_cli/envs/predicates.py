"""The predicate vocabularies of the four domains and their rule-based classifiers.

Values are +1 (true) and -1 (false): the paper found {-1, +1} better than {0, 1}. The rules are pure
numpy over poses, so each can be tested on a hand-placed scene without a simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRUE, FALSE = 1.0, -1.0

PUSH_SIMPLE_PREDICATES: tuple[str, ...] = (
    "is_block_pushed",
    "is_ring_pushed",
    "block_at_yellow",
    "block_at_blue",
    "ring_at_yellow",
    "ring_at_blue",
)
PUSH_PREDICATES: tuple[str, ...] = PUSH_SIMPLE_PREDICATES + (
    "block_at_L1",
    "block_at_L2",
    "ring_at_L1",
    "ring_at_L2",
)
REMOVE_AND_PUSH_PREDICATES: tuple[str, ...] = tuple(
    f"is_{obj}_{rel}" if not rel.startswith("get") else f"is_get_{obj}"
    for obj in ("cube", "cylinder")
    for rel in (
        "get",
        "pushedTo_blue",
        "pushedTo_yellow",
        "pushedTo_L1",
        "pushedTo_L2",
        "initially_on_left",
        "initially_on_right",
        "on_left",
        "on_right",
        "not_opened",
    )
)
PACMAN_PREDICATES: tuple[str, ...] = ("is_ghost_nearby", "is_eat_capsule")

# What the robot domains' light registry (``robot_domains``) and their pybullet tasks
# (``robot_tasks``) both read, kept here below both: the colour layouts a reset can put the regions
# in (the demonstrations all show the first) and the step limit of a robot episode.
LAYOUTS = ("blue_on_L1", "yellow_on_L1")
ROBOT_MAX_EPISODE_STEPS = 50

GHOST_NEARBY_DISTANCE = 6  # Manhattan cells; "nearby" is strictly closer than this


def as_value(flag: bool | np.ndarray) -> np.ndarray:
    """Map booleans to the paper's {-1, +1} encoding."""
    return np.where(flag, TRUE, FALSE).astype(np.float32)


def pacman_predicates(
    pacman_cell: tuple[int, int],
    ghost_cells: list[tuple[int, int]],
    ghost_alive: list[bool],
    ghost_scared: list[bool],
) -> np.ndarray:
    """is_ghost_nearby: a living ghost within Manhattan distance < 6; is_eat_capsule: a ghost is scared."""
    near = any(
        alive and abs(gx - pacman_cell[0]) + abs(gy - pacman_cell[1]) < GHOST_NEARBY_DISTANCE
        for (gx, gy), alive in zip(ghost_cells, ghost_alive, strict=True)
    )
    scared = any(alive and s for alive, s in zip(ghost_alive, ghost_scared, strict=True))
    return as_value(np.array([near, scared]))


# --- Robot rules (filled in by the robot domain implementation) -------------------------------
#
# Conventions (world frame, metres): the table top is the plane z = 0 and its centre line is y = 0;
# the Panda stands at -x and faces +x, so "left as seen from the robot" is +y.
# Positions are the objects' base (centre of mass) positions; "initial" positions are frozen at reset.
# Every rule is pure: it takes positions (any length-3 sequence or array) and returns a bool, so a
# test can hand-place a scene without a simulator. A predicate of an object that is absent from the
# episode is false (the vector builders take ``None`` for an absent object).

PUSHED_DISTANCE = 0.03  # is_X_pushed: moved strictly more than this from the reset position
REGION_HALF_SIZE = 0.05  # the regions are 0.1 m x 0.1 m squares; the border counts as inside
REGION_Z_TOLERANCE = 0.075  # at a region only while z changed by strictly less than this
TABLE_CENTRE_Y = 0.0  # left: y > centre line, right: y < centre line (on the line: neither)
EDGE_EPS = 1e-9  # "on the border" survives float rounding (0.1 + 0.05 - 0.1 > 0.05 in binary)
COVER_Z_TOLERANCE = 0.01  # a cover rests on its object when its bottom is this close to its top


def is_pushed(position, initial_position, threshold: float = PUSHED_DISTANCE) -> bool:
    """X's position moved more than ``threshold`` (3-D distance) from where it was at reset."""
    dx = float(position[0]) - float(initial_position[0])
    dy = float(position[1]) - float(initial_position[1])
    dz = float(position[2]) - float(initial_position[2])
    return dx * dx + dy * dy + dz * dz > threshold * threshold


def in_region(
    position,
    initial_position,
    region_centre,
    half_size: float = REGION_HALF_SIZE,
    z_tolerance: float = REGION_Z_TOLERANCE,
) -> bool:
    """The (x, y) of X lies in the square around ``region_centre`` (border inclusive) and X's z
    changed by less than ``z_tolerance`` since reset (a lifted or fallen object is not "at" a region)."""
    edge = half_size + EDGE_EPS
    return (
        abs(float(position[0]) - float(region_centre[0])) <= edge
        and abs(float(position[1]) - float(region_centre[1])) <= edge
        and abs(float(position[2]) - float(initial_position[2])) < z_tolerance
    )


def on_left(position, centre_y: float = TABLE_CENTRE_Y) -> bool:
    """Left half of the table as seen from the robot (+y of the centre line)."""
    return float(position[1]) > centre_y


def on_right(position, centre_y: float = TABLE_CENTRE_Y) -> bool:
    """Right half of the table as seen from the robot (-y of the centre line)."""
    return float(position[1]) < centre_y


def cover_rests_on(
    cover_position,
    object_position,
    *,
    object_half_height: float,
    cover_half_thickness: float,
    object_half_width: float,
    cover_taken: bool = False,
    z_tolerance: float = COVER_Z_TOLERANCE,
) -> bool:
    """The cover still rests on its object: not taken by the gripper, its centre above the object's
    top face (within ``object_half_width`` in x and y) and its bottom within ``z_tolerance`` of that face."""
    if cover_taken:
        return False
    if abs(float(cover_position[0]) - float(object_position[0])) > object_half_width:
        return False
    if abs(float(cover_position[1]) - float(object_position[1])) > object_half_width:
        return False
    resting_z = float(object_position[2]) + object_half_height + cover_half_thickness
    return abs(float(cover_position[2]) - resting_z) <= z_tolerance


def push_predicates(
    block,
    block_initial,
    ring,
    ring_initial,
    blue_centre,
    yellow_centre,
    l1_centre=None,
    l2_centre=None,
) -> np.ndarray:
    """Robot-Push-Simple's 6 predicates, or Robot-Push's 10 when the L1/L2 centres are given,
    in the order of ``PUSH_SIMPLE_PREDICATES`` / ``PUSH_PREDICATES``."""
    flags = [
        is_pushed(block, block_initial),
        is_pushed(ring, ring_initial),
        in_region(block, block_initial, yellow_centre),
        in_region(block, block_initial, blue_centre),
        in_region(ring, ring_initial, yellow_centre),
        in_region(ring, ring_initial, blue_centre),
    ]
    if l1_centre is not None or l2_centre is not None:
        if l1_centre is None or l2_centre is None:
            raise ValueError("give both L1 and L2 centres, or neither")
        flags += [
            in_region(block, block_initial, l1_centre),
            in_region(block, block_initial, l2_centre),
            in_region(ring, ring_initial, l1_centre),
            in_region(ring, ring_initial, l2_centre),
        ]
    return as_value(np.array(flags, dtype=bool))


@dataclass(frozen=True)
class CoveredObject:
    """What the Remove-and-Push rules need to know about one object and its cover."""

    position: tuple[float, float, float]
    initial_position: tuple[float, float, float]
    cover_position: tuple[float, float, float]
    cover_taken: bool
    half_height: float
    half_width: float
    cover_half_thickness: float


def covered_object_predicates(
    obj: CoveredObject | None,
    blue_centre,
    yellow_centre,
    l1_centre,
    l2_centre,
    centre_y: float = TABLE_CENTRE_Y,
) -> np.ndarray:
    """The 10 Remove-and-Push predicates of one object (all false when it is absent), in the order
    get, pushedTo_blue, pushedTo_yellow, pushedTo_L1, pushedTo_L2, initially_on_left,
    initially_on_right, on_left, on_right, not_opened."""
    if obj is None:
        return as_value(np.zeros(10, dtype=bool))
    p, p0 = obj.position, obj.initial_position
    flags = [
        bool(obj.cover_taken),
        in_region(p, p0, blue_centre),
        in_region(p, p0, yellow_centre),
        in_region(p, p0, l1_centre),
        in_region(p, p0, l2_centre),
        on_left(p0, centre_y),
        on_right(p0, centre_y),
        on_left(p, centre_y),
        on_right(p, centre_y),
        cover_rests_on(
            obj.cover_position,
            p,
            object_half_height=obj.half_height,
            cover_half_thickness=obj.cover_half_thickness,
            object_half_width=obj.half_width,
            cover_taken=obj.cover_taken,
        ),
    ]
    return as_value(np.array(flags, dtype=bool))


def remove_and_push_predicates(
    cube: CoveredObject | None,
    cylinder: CoveredObject | None,
    blue_centre,
    yellow_centre,
    l1_centre,
    l2_centre,
    centre_y: float = TABLE_CENTRE_Y,
) -> np.ndarray:
    """Robot-Remove-and-Push's 20 predicates in the order of ``REMOVE_AND_PUSH_PREDICATES``."""
    regions = (blue_centre, yellow_centre, l1_centre, l2_centre, centre_y)
    return np.concatenate(
        [covered_object_predicates(cube, *regions), covered_object_predicates(cylinder, *regions)]
    )
