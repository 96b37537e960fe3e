"""The predicate vocabularies of the four domains and their rule-based classifiers.

Values are +1 (true) and -1 (false): the paper found {-1, +1} better than {0, 1}. The rules are pure
numpy over poses, so each can be tested on a hand-placed scene without a simulator.
"""

from __future__ import annotations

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

PREDICATE_NAMES: dict[str, tuple[str, ...]] = {
    "robot-push-simple": PUSH_SIMPLE_PREDICATES,
    "robot-push": PUSH_PREDICATES,
    "robot-remove-and-push": REMOVE_AND_PUSH_PREDICATES,
    "pacman": PACMAN_PREDICATES,
}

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
