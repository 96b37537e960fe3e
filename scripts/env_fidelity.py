"""How hard are our robot tasks, and how hard is the authors' environment? (issue 29)

    .venv/bin/python scripts/env_fidelity.py [--quick]

Measured, not guessed, on each robot domain (robot-push-simple, robot-push, robot-remove-and-push):

- a uniformly random policy and a zero-action policy: score (sum of env rewards, the curves'
  y value), success, episode length, how often an object falls off or the 50 steps run out, how
  often an object is moved at all, how far the gripper moves per step and how high its
  fingertips are above the table;
- the scripted keyboard expert (``serlfd_cli/envs/robot_expert.py``) with Gaussian action noise
  (std 0, 0.1, 0.3, 0.5, 1.0 of the action's half-range, added to its unit action and clipped);
- a waypoint pusher (``waypoint_push``: for each object, go behind it along the axis of its larger
  error, push it there, repeat), the same logic in our env and in the authors': how many env steps
  a scripted push needs against the 50-step limit;
- how far each object starts from its target region (``start-distances.csv``).

The same measures run with the authors' settings (``serlfd_cli/envs/fidelity.py``: all factors
together, and on Robot-Push each factor alone). The rows of source ``authors-code`` were measured
once in the authors' own environment (YantianZha/SERLfD at ``serlfd_cli.envs.fidelity.AUTHORS_COMMIT``, their Fetch, their
reward, success and failure), run beside ours from a temporary checkout; that runner is not in
this repository, since their code and whatever builds it are never committed here, and a rerun of
this script keeps those rows (``kept_rows``).

Writes ``results/env-fidelity/difficulty.csv`` (one row per setting, domain, policy and noise;
``seconds`` is the block's CPU time in our env, and for the authors' env the child process's wall
time shared evenly among its blocks) and ``start-distances.csv``, and prints a table. Seeded
through one ``numpy`` Generator (``SEED``): each block of episodes gets a child of it, and every
reset seed and random action comes from that child (the authors' env draws its Push layout from
numpy's global RNG, seeded from it too). About 8 CPU-minutes.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "env-fidelity"
SEED = 29
DOMAINS = ("robot-push-simple", "robot-push", "robot-remove-and-push")
NOISE_LEVELS = (0.0, 0.1, 0.3, 0.5, 1.0)
MOVED = 0.03  # an object "touched": its (x, y) moved more than this from where it started
PUSHER_STEP = 0.06  # metres: the most one waypoint move asks of our arm
SKIP_STEPS = 2  # the gripper's motion per step is averaged from the third step on (the authors'
# arm swings down from its stretched start pose in its first two steps)

# episodes per block: (policy, noise) -> n, per kind of setting
PLAN_OURS = {("random", 0.0): 100, ("zero", 0.0): 100, ("pusher", 0.0): 20} | {
    ("expert", s): 50 for s in NOISE_LEVELS
}
PLAN_AUTHORS_SETTINGS = {
    ("random", 0.0): 50,
    ("zero", 0.0): 10,
    ("pusher", 0.0): 10,
    ("expert", 0.0): 10,
}
PLAN_FACTOR = PLAN_AUTHORS_SETTINGS | {("random", 0.0): 40}


@dataclass
class Episode:
    """One episode's outcome and what happened in it."""

    score: float
    success: bool
    steps: int
    failure: str | None  # "off_table", "timeout" or None
    layout: str  # "straight" (each object in its own lane) or "crossed"; "-" for remove-and-push
    touched: bool  # some object's (x, y) moved more than MOVED
    ee_step: float  # mean (x, y) displacement of the gripper per step (from step 3), metres
    tip_height: float  # mean fingertip height above the table, metres
    start_dist: dict[str, float] = field(default_factory=dict)  # object -> xy distance to target


# --------------------------------------------------------------------------------------------------
# The waypoint pusher: one logic for both environments
# --------------------------------------------------------------------------------------------------


class PushWorld:
    """What ``waypoint_push`` needs from an env: positions, sizes and one Cartesian move."""

    max_step: float  # metres per unit action
    gap: float  # gripper reference point to an object's face when pushing it

    def ee_xy(self) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def objects(self) -> list[tuple[str, float]]:  # (name, half footprint), in push order
        raise NotImplementedError

    def obj_xy(self, name: str) -> np.ndarray:
        raise NotImplementedError

    def target_xy(self, name: str) -> np.ndarray:
        raise NotImplementedError

    def move(self, dxy: np.ndarray) -> bool:  # True when the episode has ended
        raise NotImplementedError


def waypoint_push(world: PushWorld, done_tol: float = 0.03, max_legs: int = 6) -> None:
    """Push every object into its target, one straight leg at a time (x or y, whichever error is
    larger), until the episode ends. A leg: back off along the push axis, line up across it, move
    to just behind the object, push by the remaining error. Each move aims at its waypoint with
    the largest action that does not overshoot it (closed loop on the measured gripper pose)."""
    ended = False

    def go(goal: np.ndarray, tol: float, max_moves: int) -> None:
        nonlocal ended
        for _ in range(max_moves):
            if ended or np.linalg.norm(world.ee_xy() - goal) < tol:
                return
            ended = world.move(np.clip(goal - world.ee_xy(), -world.max_step, world.max_step))

    for name, half in world.objects():
        for _ in range(max_legs):
            if ended:
                return
            err = world.target_xy(name) - world.obj_xy(name)
            if np.all(np.abs(err) < done_tol):
                break
            k = 0 if abs(err[0]) >= abs(err[1]) else 1
            sign = float(np.sign(err[k]))
            behind = world.obj_xy(name).copy()
            behind[k] -= sign * (half + world.gap)
            via = world.ee_xy().copy()
            via[k] = behind[k] - sign * 0.03
            go(via, 0.02, 4)
            across = via.copy()
            across[1 - k] = behind[1 - k]
            go(across, 0.02, 4)
            go(behind, 0.015, 3)
            goal = behind.copy()
            goal[k] += err[k]
            for _ in range(8):
                if ended or sign * (world.target_xy(name)[k] - world.obj_xy(name)[k]) < 0.01:
                    break
                ended = world.move(np.clip(goal - world.ee_xy(), -world.max_step, world.max_step))
    while not ended:  # done early: wait out the episode without touching anything
        ended = world.move(np.zeros(2))


# --------------------------------------------------------------------------------------------------
# Our environment
# --------------------------------------------------------------------------------------------------


def make_our_env(domain: str, task_options: dict | None = None):
    from serlfd_cli.envs import make_env

    return make_env(domain, task_options=task_options) if task_options else make_env(domain)


def _targets(task) -> dict[str, np.ndarray]:
    if hasattr(task, "targets"):
        return {k: np.asarray(v[:2]) for k, v in task.targets().items()}
    return {task.kind: np.asarray(task.target_centre()[:2])}


def _layout(task) -> str:
    if not hasattr(task, "targets"):
        return "-"
    return "straight" if task.colour_layout == "blue_on_L1" else "crossed"


class OurPushWorld(PushWorld):
    """``PushWorld`` over one of our push envs; the fingers stay at the lowest height, and a move
    asks for at most ``PUSHER_STEP`` (a careful demonstrator's step: where the per-step limit is
    larger, our arm covers a 20 cm command within 0.2 s and can throw an object off the table)."""

    def __init__(self, env, record: Callable[[np.ndarray], bool]):
        self.env, self.u, self.record = env, env.unwrapped, record
        self.ee_step = float(self.u.robot.ee_step)
        self.max_step = min(self.ee_step, PUSHER_STEP)
        self.gap = float(self.u.robot.finger_half_extents[0]) + 0.012

    def ee_xy(self):
        return np.array(self.u.robot.ee_position_yaw()[0][:2])

    def objects(self):
        t = self.u.task
        return [("ring", t.RING_OUTER), ("block", t.BLOCK_HALF[0])]

    def obj_xy(self, name):
        return np.array(self.u.task.object_positions()[name][:2])

    def target_xy(self, name):
        return _targets(self.u.task)[name]

    def move(self, dxy):
        a = np.zeros(4, dtype=np.float32)
        a[:2] = dxy / self.ee_step
        a[2] = -1.0  # as low as the workspace allows
        return self.record(a)


def expert_action(env, rng: np.random.Generator, sigma: float) -> np.ndarray:
    from serlfd_cli.envs.robot_env import ROBOT_KEYMAP
    from serlfd_cli.envs.robot_expert import robot_expert_key

    a = ROBOT_KEYMAP[robot_expert_key(env)].astype(np.float64)
    if sigma > 0:
        a = a + rng.normal(0.0, sigma, a.shape)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def run_our_episode(env, policy: str, noise: float, seed: int, rng: np.random.Generator) -> Episode:
    """One episode of ``policy`` ("random", "zero", "expert" or "pusher") from reset ``seed``."""
    u = env.unwrapped
    env.reset(seed=int(seed))
    task, robot = u.task, u.robot
    start = {k: np.array(v[:2]) for k, v in task.object_positions().items()}
    targets = _targets(task)
    start_dist = {k: float(np.linalg.norm(start[k] - targets[k])) for k in start}
    layout = _layout(task)
    score, steps, ee_moves, tips = 0.0, 0, [], []
    prev = np.array(robot.ee_position_yaw()[0])
    info: dict = {"is_success": False, "failure": None}

    def record(action: np.ndarray) -> bool:
        nonlocal score, steps, prev, info
        _, r, terminated, truncated, info = env.step(action)
        score += float(r)
        steps += 1
        ee = np.array(robot.ee_position_yaw()[0])
        if steps > SKIP_STEPS:
            ee_moves.append(float(np.linalg.norm(ee[:2] - prev[:2])))
        tips.append(float(ee[2] - robot.fingertip_offset))
        prev = ee
        return bool(terminated or truncated)

    if policy == "pusher":
        waypoint_push(OurPushWorld(env, record))
    else:
        ended = False
        while not ended:
            if policy == "random":
                a = rng.uniform(-1.0, 1.0, 4).astype(np.float32)
            elif policy == "zero":
                a = np.zeros(4, dtype=np.float32)
            elif policy == "expert":
                a = expert_action(env, rng, noise)
            else:
                raise ValueError(f"unknown policy {policy!r}")
            ended = record(a)
    end = task.object_positions()
    touched = any(np.linalg.norm(np.array(end[k][:2]) - start[k]) > MOVED for k in start)
    return Episode(
        score=score,
        success=bool(info["is_success"]),
        steps=steps,
        failure=info["failure"],
        layout=layout,
        touched=bool(touched),
        ee_step=float(np.mean(ee_moves or [0.0])),
        tip_height=float(np.mean(tips)),
        start_dist=start_dist,
    )


def measure_ours(
    domain: str,
    plan: dict[tuple[str, float], int],
    rng: np.random.Generator,
    task_options: dict | None = None,
) -> tuple[dict[tuple[str, float], list[Episode]], dict[tuple[str, float], float]]:
    """Every (policy, noise) block of ``plan`` in one env; the episodes and each block's CPU
    seconds. Each block draws its reset seeds and actions from its own child of ``rng``."""
    env = make_our_env(domain, task_options)
    out, seconds = {}, {}
    try:
        for (policy, noise), n in plan.items():
            block = rng.spawn(1)[0]
            if policy == "pusher" and domain == "robot-remove-and-push":
                continue  # one covered object and no lanes: the pusher does not apply
            t0 = time.process_time()
            seeds = block.integers(0, 2**31 - 1, n)
            out[(policy, noise)] = [run_our_episode(env, policy, noise, s, block) for s in seeds]
            seconds[(policy, noise)] = time.process_time() - t0
    finally:
        env.close()
    return out, seconds


COLUMNS = (
    "source",
    "domain",
    "policy",
    "noise",
    "episodes",
    "score_mean",
    "score_sd",
    "score_min",
    "score_max",
    "success",
    "success_straight",
    "success_crossed",
    "steps_mean",
    "steps_success",
    "off_table",
    "timeout",
    "touched",
    "ee_step_cm",
    "tip_cm",
    "start_dist_cm",
    "seconds",
)


def _rate(flags: Iterable[bool]) -> float:
    flags = list(flags)
    return float(np.mean(flags)) if flags else math.nan


def summarize(
    source: str, domain: str, policy: str, noise: float, eps: list[Episode], seconds: float
) -> dict:
    scores = np.array([e.score for e in eps])
    wins = [e.steps for e in eps if e.success]
    return {
        "source": source,
        "domain": domain,
        "policy": policy,
        "noise": noise,
        "episodes": len(eps),
        "score_mean": float(scores.mean()),
        "score_sd": float(scores.std(ddof=1)) if len(eps) > 1 else 0.0,
        "score_min": float(scores.min()),
        "score_max": float(scores.max()),
        "success": _rate(e.success for e in eps),
        "success_straight": _rate(e.success for e in eps if e.layout == "straight"),
        "success_crossed": _rate(e.success for e in eps if e.layout == "crossed"),
        "steps_mean": float(np.mean([e.steps for e in eps])),
        "steps_success": float(np.mean(wins)) if wins else math.nan,
        "off_table": _rate(e.failure == "off_table" for e in eps),
        "timeout": _rate(e.failure == "timeout" for e in eps),
        "touched": _rate(e.touched for e in eps),
        "ee_step_cm": 100 * float(np.mean([e.ee_step for e in eps])),
        "tip_cm": 100 * float(np.mean([e.tip_height for e in eps])),
        "start_dist_cm": 100 * float(np.mean([np.mean(list(e.start_dist.values())) for e in eps])),
        "seconds": seconds,
    }


def start_distance_rows(source: str, domain: str, eps: list[Episode]) -> list[dict]:
    rows = []
    for layout in sorted({e.layout for e in eps}):
        chosen = [e for e in eps if e.layout == layout]
        for obj in sorted({o for e in chosen for o in e.start_dist}):
            d = 100 * np.array([e.start_dist[obj] for e in chosen if obj in e.start_dist])
            rows.append(
                {
                    "source": source,
                    "domain": domain,
                    "layout": layout,
                    "object": obj,
                    "resets": len(d),
                    "mean_cm": float(d.mean()),
                    "min_cm": float(d.min()),
                    "max_cm": float(d.max()),
                }
            )
    return rows


def _fmt(v) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def print_table(rows: list[dict], stream=sys.stdout) -> None:
    cols = (
        "source",
        "domain",
        "policy",
        "noise",
        "episodes",
        "score_mean",
        "score_sd",
        "success",
        "steps_mean",
        "steps_success",
        "off_table",
        "touched",
        "ee_step_cm",
        "tip_cm",
        "start_dist_cm",
    )
    table = [[_fmt(r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(t[i]) for t in table)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)), file=stream)
    for t in table:
        print("  ".join(v.ljust(w) for v, w in zip(t, widths, strict=True)), file=stream)


def write_csv(path: Path, rows: list[dict], columns: Iterable[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()})


# --------------------------------------------------------------------------------------------------
# The whole measurement
# --------------------------------------------------------------------------------------------------


def settings(quick: bool = False) -> list[tuple[str, str, dict | None, dict]]:
    """(source label, domain, task options, plan) for every block of our env, in run order."""
    from serlfd_cli.envs.fidelity import FACTORS, authors_task_options

    def plan(p: dict) -> dict:
        return {k: max(2, n // 10) for k, n in p.items()} if quick else p

    out = [("ours", d, None, plan(PLAN_OURS)) for d in DOMAINS]
    for d in ("robot-push-simple", "robot-push"):
        out.append(("ours+authors", d, authors_task_options(d), plan(PLAN_AUTHORS_SETTINGS)))
    for factor in FACTORS:
        opts = authors_task_options("robot-push", [factor])
        out.append((f"ours+{factor}", "robot-push", opts, plan(PLAN_FACTOR)))
    return out


def run_all(rng: np.random.Generator, quick: bool = False) -> tuple[list[dict], list[dict]]:
    rows, dist_rows = [], []

    def add(source: str, domain: str, result: dict, seconds: dict) -> None:
        for (policy, noise), eps in result.items():
            rows.append(summarize(source, domain, policy, noise, eps, seconds[(policy, noise)]))
            print(
                f"  {source:24s} {domain:22s} {policy:7s} {noise:4.1f}  n={len(eps):3d}  "
                f"score {rows[-1]['score_mean']:7.2f}  success {rows[-1]['success']:.2f}",
                flush=True,
            )
        first = next(iter(result.values()))
        dist_rows.extend(start_distance_rows(source, domain, first))

    for source, domain, opts, plan in settings(quick):
        add(source, domain, *measure_ours(domain, plan, rng, opts))
    return rows, dist_rows


def kept_rows(path: Path, source: str) -> list[dict]:
    """The rows of ``source`` already in ``path``: the authors' env was measured once, on
    2026-12-18, from a temporary checkout of their repository at ``fidelity.AUTHORS_COMMIT`` that ran
    beside ours on this machine; that runner is not part of this repository (their code, and
    what builds it, is never committed), so a rerun keeps those rows as they were."""
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return [row for row in csv.DictReader(handle) if row.get("source") == source]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the episodes")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(SEED)
    t0 = time.time()
    rows, dist_rows = run_all(rng, quick=args.quick)
    rows += kept_rows(args.out / "difficulty.csv", "authors-code")  # measured once, see below
    dist_rows += kept_rows(args.out / "start-distances.csv", "authors-code")
    write_csv(args.out / "difficulty.csv", rows, COLUMNS)
    write_csv(
        args.out / "start-distances.csv",
        dist_rows,
        ("source", "domain", "layout", "object", "resets", "mean_cm", "min_cm", "max_cm"),
    )
    print()
    print_table(rows)
    print(f"\n{len(rows)} rows, {time.time() - t0:.0f} s; wrote {args.out / 'difficulty.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
