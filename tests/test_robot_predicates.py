"""The robot predicate rules on hand-placed scenes (pure numpy, no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from serlfd_cli.envs import predicates as P

L1 = np.array([0.10, 0.10, 0.0])
L2 = np.array([0.10, -0.10, 0.0])
Z0 = 0.02  # an object's resting height


def _at(x, y, z=Z0):
    return np.array([x, y, z])


# --- is_pushed ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("moved", "expected"),
    [(0.0, False), (0.029, False), (0.031, True), (0.2, True)],
)
def test_is_pushed_threshold_along_each_axis(moved, expected):
    start = _at(-0.06, 0.1)
    for axis in range(3):
        pos = start.copy()
        pos[axis] += moved
        assert P.is_pushed(pos, start) is expected
        pos[axis] -= 2 * moved
        assert P.is_pushed(pos, start) is expected


def test_is_pushed_uses_3d_distance():
    start = _at(0.0, 0.0)
    # 0.025 in x and 0.025 in y: each below 0.03, together 0.0354 > 0.03
    assert P.is_pushed(start + [0.025, 0.025, 0.0], start)
    assert not P.is_pushed(start + [0.02, 0.02, 0.0], start)


# --- regions -------------------------------------------------------------------------------------
def test_in_region_inside_outside_and_on_the_edge():
    start = _at(-0.06, 0.1)
    half = P.REGION_HALF_SIZE
    assert P.in_region(_at(0.10, 0.10), start, L1)
    assert P.in_region(_at(0.13, 0.07), start, L1)
    assert not P.in_region(_at(0.10, 0.10), start, L2)
    # exactly on the border counts as inside, just past it does not
    for dx, dy in [(half, 0.0), (-half, 0.0), (0.0, half), (0.0, -half), (half, half)]:
        assert P.in_region(L1 + [dx, dy, Z0], start, L1), (dx, dy)
    for dx, dy in [(half + 1e-4, 0.0), (0.0, -half - 1e-4), (0.3, 0.3)]:
        assert not P.in_region(L1 + [dx, dy, Z0], start, L1), (dx, dy)


def test_in_region_needs_z_to_stay_put():
    start = _at(-0.06, 0.1)
    inside = _at(0.1, 0.1)
    assert P.in_region(inside + [0, 0, 0.074], start, L1)  # lifted a little
    assert not P.in_region(inside + [0, 0, 0.076], start, L1)  # lifted: not "at" the region
    assert not P.in_region(inside - [0, 0, 0.076], start, L1)  # fell: not "at" it either


# --- left / right ----------------------------------------------------------------------------------
def test_left_right_of_the_centre_line():
    assert P.on_left(_at(0.0, 0.01)) and not P.on_right(_at(0.0, 0.01))
    assert P.on_right(_at(0.0, -0.01)) and not P.on_left(_at(0.0, -0.01))
    # exactly on the line: neither
    assert not P.on_left(_at(0.3, 0.0)) and not P.on_right(_at(0.3, 0.0))
    # x does not matter; a shifted centre line does
    assert P.on_left(_at(-0.5, 0.02), centre_y=0.01)
    assert P.on_right(_at(-0.5, 0.005), centre_y=0.01)


# --- covers ----------------------------------------------------------------------------------------
COVER = {"object_half_height": 0.015, "cover_half_thickness": 0.0075, "object_half_width": 0.022}


def _resting(obj):
    return obj + [0.0, 0.0, 0.015 + 0.0075]


def test_cover_rests_on_object():
    obj = _at(-0.05, 0.02, 0.015)
    assert P.cover_rests_on(_resting(obj), obj, **COVER)
    assert P.cover_rests_on(_resting(obj) + [0.01, -0.01, 0.005], obj, **COVER)  # shifted a bit
    assert not P.cover_rests_on(_resting(obj), obj, cover_taken=True, **COVER)  # in the gripper
    assert not P.cover_rests_on(_resting(obj) + [0.03, 0.0, 0.0], obj, **COVER)  # slid off sideways
    assert not P.cover_rests_on(_resting(obj) + [0.0, 0.0, 0.02], obj, **COVER)  # lifted off
    assert not P.cover_rests_on(_at(0.2, 0.2, 0.0075), obj, **COVER)  # lying on the table
    # the cover rides along when its object is pushed
    moved = obj + [0.1, -0.05, 0.0]
    assert P.cover_rests_on(_resting(moved), moved, **COVER)


# --- vectors in the names' order --------------------------------------------------------------------
def _flags(values, names):
    return {n for n, v in zip(names, values, strict=True) if v > 0}


def test_push_simple_vector_order_and_encoding():
    block0, ring0 = _at(-0.06, -0.1), _at(-0.06, 0.1, 0.015)
    blue, yellow = L1, L2  # blue_on_L1
    v = P.push_predicates(block0, block0, ring0, ring0, blue, yellow)
    assert v.dtype == np.float32 and v.shape == (6,)
    assert set(np.unique(v)) <= {-1.0, 1.0}
    assert _flags(v, P.PUSH_SIMPLE_PREDICATES) == set()
    block = _at(0.1, -0.1)  # into yellow (L2)
    ring = _at(0.1, 0.1, 0.015)  # into blue (L1)
    v = P.push_predicates(block, block0, ring, ring0, blue, yellow)
    assert _flags(v, P.PUSH_SIMPLE_PREDICATES) == {
        "is_block_pushed",
        "is_ring_pushed",
        "block_at_yellow",
        "ring_at_blue",
    }


def test_push_vector_separates_colour_from_location():
    block0, ring0 = _at(-0.06, -0.1), _at(-0.06, 0.1, 0.015)
    block, ring = _at(0.1, -0.1), _at(0.1, 0.1, 0.015)
    # yellow_on_L1: the same scene now has the block at blue / L2 and the ring at yellow / L1
    v = P.push_predicates(block, block0, ring, ring0, L2, L1, L1, L2)
    assert v.shape == (10,)
    assert _flags(v, P.PUSH_PREDICATES) == {
        "is_block_pushed",
        "is_ring_pushed",
        "block_at_blue",
        "ring_at_yellow",
        "block_at_L2",
        "ring_at_L1",
    }
    with pytest.raises(ValueError):
        P.push_predicates(block, block0, ring, ring0, L2, L1, L1, None)


def _cube(pos, start, cover=None, taken=False):
    return P.CoveredObject(
        position=tuple(pos),
        initial_position=tuple(start),
        cover_position=tuple(_resting(np.asarray(pos)) if cover is None else cover),
        cover_taken=taken,
        half_height=0.015,
        half_width=0.022,
        cover_half_thickness=0.0075,
    )


def test_remove_and_push_vector():
    names = P.REMOVE_AND_PUSH_PREDICATES
    assert len(names) == 20
    start = _at(-0.05, 0.02, 0.015)
    cube = _cube(start, start)
    v = P.remove_and_push_predicates(cube, None, L1, L2, L1, L2)
    assert v.shape == (20,) and v.dtype == np.float32
    assert _flags(v, names) == {
        "is_cube_initially_on_left",
        "is_cube_on_left",
        "is_cube_not_opened",
    }
    # cover taken, cube pushed across the centre line into L2 (yellow when blue is on L1)
    moved = _at(0.10, -0.10, 0.015)
    cube = _cube(moved, start, cover=(0.0, 0.0, 0.2), taken=True)
    v = P.remove_and_push_predicates(cube, None, L1, L2, L1, L2)
    assert _flags(v, names) == {
        "is_get_cube",
        "is_cube_pushedTo_yellow",
        "is_cube_pushedTo_L2",
        "is_cube_initially_on_left",
        "is_cube_on_right",
    }


def test_absent_object_predicates_are_all_false():
    start = _at(-0.05, -0.02, 0.015)
    cyl = _cube(start, start)
    v = P.remove_and_push_predicates(None, cyl, L1, L2, L1, L2)
    names = P.REMOVE_AND_PUSH_PREDICATES
    assert all(v[i] == -1.0 for i, n in enumerate(names) if "cube" in n)
    assert _flags(v, names) == {
        "is_cylinder_initially_on_right",
        "is_cylinder_on_right",
        "is_cylinder_not_opened",
    }
    assert np.all(P.covered_object_predicates(None, L1, L2, L1, L2) == -1.0)
