"""A scripted keyboard demonstrator for the robot domains.

``robot_expert_key(env)`` reads the (unwrapped) env's true state and returns the next key of
``robot_env.ROBOT_KEYMAP``, exactly what a person at the keyboard may press: one unit action on one
axis per step. It re-plans from the current state every step (closed loop, no memory), so it recovers
when an object slides or turns:

1. Remove-and-Push, object started on the left and its cover still on: move over the cover, press
   down (the gripper takes it, see ``robot_tasks``).
2. Pick the next push: an object not yet well inside its target region, and the axis (x or y) to push
   it along, preferring a leg whose sweep does not run into the other object.
3. Pushing pose (fingers low, behind the object on that axis, aligned with it): press towards the
   target. Otherwise go there: move low while the fingers' sweep is clear of every object, else lift
   to a safe height first, move, and lower behind the object.

It only uses w/s/a/d/r/f (and q/e to undo a yaw drift). From a ``blue_on_L1`` reset it solves
Push-Simple and Push in about 18 steps (17 to 19) and Remove-and-Push in about 5 (the paper's
demonstrations: about 17, 19 and 5). It is tuned for the demonstration layout; in ``yellow_on_L1``
Push (objects crossing lanes) it often runs out of steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from serlfd_cli.envs import predicates as P
from serlfd_cli.envs.robot_tasks import PushSimpleTask, RemoveAndPushTask

DONE_TOLERANCE = 0.042  # an object this close (per axis) to its region centre is in: leave it
AIM_TOLERANCE = 0.015  # while pushing, stop once the remaining distance is below this
CLEARANCE = 0.006  # the fingers' gap to an object when lowered behind it
YAW_TOLERANCE = 0.15


@dataclass
class _Obj:
    name: str
    pos: np.ndarray  # xyz
    half: float  # half extent of its footprint in x and y (rotation included)
    top: float  # z of its top (with a resting cover)
    target: np.ndarray | None  # xy of its target region centre (None: nothing to do)


def _objects(task) -> list[_Obj]:
    if isinstance(task, RemoveAndPushTask):
        obj = task.objects[task.kind]
        pos = np.array(task.obj_pose[0])
        covered = not task.cover_taken and P.cover_rests_on(
            task.cover_pose[0],
            pos,
            object_half_height=obj.half_height,
            cover_half_thickness=obj.cover_half_thickness,
            object_half_width=obj.half_width,
        )
        top = pos[2] + obj.half_height + (2 * obj.cover_half_thickness if covered else 0.0)
        half = obj.half_width * (1.25 if obj.kind == "block" else 1.0)
        return [_Obj(task.kind, pos, half, top, np.asarray(task.target_centre()[:2]))]
    if isinstance(task, PushSimpleTask):
        t = task.targets()
        b = np.array(task.block_pose[0])
        r = np.array(task.ring_pose[0])
        bh = task.BLOCK_HALF[0] * 1.25  # covers the block's yaw jitter
        return [
            _Obj("ring", r, task.RING_OUTER, r[2] + task.RING_HALF_H, np.asarray(t["ring"][:2])),
            _Obj("block", b, bh, b[2] + task.BLOCK_HALF[2], np.asarray(t["block"][:2])),
        ]
    raise TypeError(f"no expert for task {type(task).__name__}")


def _error(o: _Obj) -> np.ndarray:
    return o.target - o.pos[:2]


def _done(o: _Obj) -> bool:
    return bool(np.all(np.abs(_error(o)) <= DONE_TOLERANCE))


def _rect_hits(lo: np.ndarray, hi: np.ndarray, o: _Obj, margin: float = 0.004) -> bool:
    """Does the axis-aligned rectangle [lo, hi] (xy) overlap object ``o``'s footprint?"""
    c, h = o.pos[:2], o.half + margin
    return bool(np.all(hi >= c - h) and np.all(lo <= c + h))


def _sweep(a: np.ndarray, b: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.minimum(a, b) - half, np.maximum(a, b) + half


def _key(axis: int, sign: float) -> str:
    return ("w" if sign > 0 else "s") if axis == 0 else ("a" if sign > 0 else "d")


def _plan(objs: list[_Obj]) -> tuple[_Obj, int, float] | None:
    """The next (object, axis, direction) to push along, or None when every object is done."""
    fallback = None
    for o in objs:
        if o.target is None or _done(o):
            continue
        err = _error(o)
        others = [q for q in objs if q is not o]
        axes = sorted((0, 1), key=lambda k: -abs(err[k]))
        for k in axes:
            if abs(err[k]) <= DONE_TOLERANCE:
                continue
            end = o.pos[:2].copy()
            end[k] = o.target[k]
            lo, hi = _sweep(o.pos[:2], end, np.array([o.half, o.half]))
            if not any(_rect_hits(lo, hi, q) for q in others):
                return o, k, float(np.sign(err[k]))
            if fallback is None:
                fallback = (o, k, float(np.sign(err[k])))
    return fallback


def robot_expert_key(env) -> str:
    """The next key (one of ROBOT_KEYMAP) a competent keyboard demonstrator would press."""
    u = getattr(env, "unwrapped", env)
    task, robot = u.task, u.robot
    ee, yaw = robot.ee_position_yaw()
    step = robot.ee_step
    finger = np.array(robot.finger_footprint(yaw))
    tip = ee[2] - robot.fingertip_offset
    z_push = robot.workspace_low[2]
    objs = _objects(task)
    # a move at the current height is free if the fingertips clear every object's top
    low_objs = [o for o in objs if tip < o.top + 0.004]

    if abs(yaw - robot.home_yaw) > YAW_TOLERANCE:
        return "e" if yaw > robot.home_yaw else "q"

    def move_towards(goal_xy: np.ndarray, tol: np.ndarray) -> str | None:
        """One axis move towards ``goal_xy`` at the current height if its sweep is clear."""
        err = goal_xy - ee[:2]
        for k in sorted((0, 1), key=lambda k: -abs(err[k]) / tol[k]):
            if abs(err[k]) <= tol[k]:
                continue
            nxt = ee[:2].copy()
            nxt[k] += np.sign(err[k]) * step
            lo, hi = _sweep(ee[:2], nxt, finger)
            if not any(_rect_hits(lo, hi, o) for o in low_objs):
                return _key(k, err[k])
        return None

    # 1. Remove-and-Push: take the cover first when the object started on the left
    if isinstance(task, RemoveAndPushTask) and task.needs_uncovering and not task.cover_taken:
        obj = task.objects[task.kind]
        cover = np.array(task.cover_pose[0])
        if P.cover_rests_on(
            cover,
            task.obj_pose[0],
            object_half_height=obj.half_height,
            cover_half_thickness=obj.cover_half_thickness,
            object_half_width=obj.half_width,
        ):
            reach = obj.cover_half + finger - 0.004
            if np.all(np.abs(cover[:2] - ee[:2]) <= reach):
                return "f"
            key = move_towards(cover[:2], np.maximum(reach, 1e-3))
            return key if key is not None else "r"

    # 2. the next push
    plan = _plan(objs)
    if plan is None:
        return "r"
    o, k, sign = plan
    lat = 1 - k
    reach_k = o.half + finger[k] + CLEARANCE  # EE distance behind the object's centre at contact
    behind = sign * (o.pos[k] - ee[k])
    aligned = abs(ee[lat] - o.pos[lat]) <= min(0.5 * step, o.half + finger[lat] - 0.012)
    low = ee[2] <= z_push + 0.02

    # 3. pushing pose: press towards the target
    if low and aligned and reach_k - 0.015 <= behind <= reach_k + step + 0.01:
        if sign * (o.target[k] - o.pos[k]) > AIM_TOLERANCE:
            return _key(k, sign)

    # 4. go to the pre-push pose: behind the object by reach_k .. reach_k + step, aligned laterally
    goal = o.pos[:2].copy()
    goal[k] = o.pos[k] - sign * (reach_k + 0.5 * step)
    tol = np.empty(2)
    tol[k] = 0.5 * step
    tol[lat] = min(0.5 * step, o.half + finger[lat] - 0.012)
    in_window = np.all(np.abs(goal - ee[:2]) <= tol)
    if in_window:
        if not low:
            return "f"
        # low, aligned, behind but the object is done along k: another plan next step
        return _key(k, sign)
    key = move_towards(goal, tol)
    if key is not None:
        return key
    return "r"


def expert_probe_states(
    domain: str, seeds: tuple[int, ...] = (0, 1, 2), max_steps: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """A fixed probe set for explanation metrics: every state of the scripted demonstrator's
    episodes from env seeds ``seeds`` in *each* colour layout (both, even where training keeps
    one), at most ``max_steps`` steps each. Returns ``(x, p)``; it depends on nothing but its
    arguments, so every run of a domain probes the same states."""
    from serlfd_cli.envs import make_env, split_observation
    from serlfd_cli.envs.predicates import LAYOUTS
    from serlfd_cli.envs.robot_env import ROBOT_KEYMAP

    env = make_env(domain)
    n_pred = len(env.unwrapped.predicate_names)
    xs, ps = [], []
    try:
        for layout in LAYOUTS:
            for seed in seeds:
                obs, _ = env.reset(seed=seed, options={"colour_layout": layout})
                for _ in range(max_steps):
                    x, p = split_observation(obs, n_pred)
                    xs.append(x)
                    ps.append(p)
                    obs, _, terminated, truncated, _ = env.step(ROBOT_KEYMAP[robot_expert_key(env)])
                    if terminated or truncated:
                        break
                x, p = split_observation(obs, n_pred)
                xs.append(x)
                ps.append(p)
    finally:
        env.close()
    return np.stack(xs).astype(np.float32), np.stack(ps).astype(np.float32)
