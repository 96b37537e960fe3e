"""How hard are our robot tasks, and how hard is the authors' environment? (issue 29)

    .venv/bin/python scripts/env_fidelity.py [--authors-mirror DIR] [--no-authors] [--quick]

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
together, and on Robot-Push each factor alone), and in the authors' own environment
(YantianZha/SERLfD, ``pushing_env_fetch.py`` for Push-Simple and ``pushing_env_2_fetch.py`` for
Push, their Fetch), run from a checkout written out of the fetched mirror into a temp folder.
That checkout is only read: two stand-ins let it import (a minimal ``gym`` with ``Env`` and
``spaces.Box``, and a ``cv2`` whose ``resize`` is never called with ``simple_observations``), and
two visual meshes missing from the stored repository (the Fetch's base and torso) are drawn
with their collision meshes; physics is unchanged. The authors' reward, success and failure are
their code's; episodes end where their ``_termination`` says (50 steps).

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
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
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
AUTHORS_MIRROR = Path("/work/.mirror/YantianZha+SERLfD/repo")
AUTHORS_TABLE_TOP = 0.365  # table_big.urdf: a 0.3 m box centred at z 0.215
AUTHORS_MODULES = {"robot-push-simple": "pushing_env_fetch", "robot-push": "pushing_env_2_fetch"}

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
PLAN_AUTHORS_CODE = {
    "robot-push-simple": {("random", 0.0): 30, ("zero", 0.0): 2, ("pusher", 0.0): 2},
    "robot-push": {("random", 0.0): 30, ("zero", 0.0): 4, ("pusher", 0.0): 4},
}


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


# --------------------------------------------------------------------------------------------------
# The authors' environment (run in a child process, from a checkout in a temp folder)
# --------------------------------------------------------------------------------------------------

AUTHORS_FILES = (
    "SERLfD_Robot/config/fetch_serl_push_env.yaml",
    "SERLfD_Robot/config/fetch_serl_push_env_2.yaml",
    "SERLfD_Robot/scripts/algorithms/common/load_config_utils.py",
    "SERLfD_Robot/scripts/envs/fetch/",
    "SERLfD_Robot/scripts/envs/models/",
)
SHIMS = {
    "gym/__init__.py": (
        '"""Stand-in for the old gym API: what the authors\' env imports."""\n'
        "from . import spaces\n\n\nclass Env:\n    pass\n"
    ),
    "gym/spaces.py": (
        "import numpy as np\n\n\nclass Box:\n"
        "    def __init__(self, low, high, shape=None, dtype='float32'):\n"
        "        if shape is not None and np.isscalar(low):\n"
        "            low, high = np.full(shape, low), np.full(shape, high)\n"
        "        self.low, self.high = np.asarray(low, float), np.asarray(high, float)\n"
        "        self.shape = self.low.shape\n"
    ),
    "cv2.py": (
        "def resize(*args, **kwargs):\n"
        "    raise RuntimeError('cv2 stand-in: use simple_observations=True')\n"
    ),
}


def authors_checkout(mirror: Path, dest: Path, commit: str) -> Path:
    """Write the files the two push envs need (at ``commit``) under ``dest``; return the folder
    to run them from (``SERLfD_Robot/scripts``). Files the stored repository lacks are skipped;
    a URDF visual mesh among them is replaced by that link's collision mesh."""
    git = ["git", "--git-dir", str(mirror)]
    names = subprocess.run(
        [*git, "ls-tree", "-r", "--name-only", commit, *AUTHORS_FILES],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split("\n")
    for name in filter(None, names):
        blob = subprocess.run([*git, "cat-file", "blob", f"{commit}:{name}"], capture_output=True)
        if blob.returncode == 0:
            path = dest / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(blob.stdout)
    urdf = dest / "SERLfD_Robot/scripts/envs/fetch/fetch_description_old/robots/fetch.urdf"
    meshes = dest / "SERLfD_Robot/scripts/envs/fetch/fetch_description/meshes"

    def visual(m: re.Match) -> str:
        block = m.group(0)
        ref = re.search(r'filename="package://fetch_description/meshes/([^"]+)"', block)
        if ref and not (meshes / ref.group(1)).exists():
            stem = Path(ref.group(1)).stem
            if (meshes / f"{stem}_collision.STL").exists():
                block = block.replace(ref.group(1), f"{stem}_collision.STL")
        return block

    urdf.write_text(re.sub(r"<visual>.*?</visual>", visual, urdf.read_text(), flags=re.S))
    for rel, text in SHIMS.items():
        path = dest / "shims" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return dest / "SERLfD_Robot/scripts"


class AuthorsPushWorld(PushWorld):
    """``PushWorld`` over the authors' env (their cube1 is the block, cylinder1 the "ring"). A
    move may ask for their full 0.2 m: their one-iteration IK (fetch_step.py:337-340) covers
    5 to 8 cm of a straight 0.2 m command (measured), about what our arm does with 6 cm."""

    HALF = {"block": 0.04, "ring": 0.0645}
    BODY = {"block": "cube1", "ring": "cylinder1"}
    TARGET = {"block": "insert_task_block_2", "ring": "insert_task_block_1"}
    max_step = 0.2
    gap = 0.035

    def __init__(self, env, record):
        self.env, self.record = env, record

    def ee_xy(self):
        return np.array(self.env.simple_states["ee"][:2])

    def objects(self):
        return [("block", self.HALF["block"]), ("ring", self.HALF["ring"])]

    def obj_xy(self, name):
        return np.array(self.env.simple_states[self.BODY[name]][:2])

    def target_xy(self, name):
        return np.array(self.env.simple_states[self.TARGET[name]][:2])

    def move(self, dxy):
        return self.record(np.array([*(dxy / self.max_step), 0.0, 0.0]))


def _authors_worker(config_path: str, out_path: str) -> None:
    """In the child: run the authors' env as ``config`` says, write the episodes as JSON."""
    config = json.loads(Path(config_path).read_text())
    os.chdir(config["scripts_dir"])
    sys.path[:0] = [str(Path(config["scripts_dir"]).parents[1] / "shims"), "."]
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # their code prints every step; pybullet writes to fd 1 from C
    import pybullet as pb

    module = __import__(f"envs.fetch.{config['module']}", fromlist=["fetchGraspingProceduralEnv"])
    np.random.seed(config["seed"])  # their env draws the Push layout from numpy's global RNG
    rng = np.random.default_rng(config["seed"] + 1)
    env = module.fetchGraspingProceduralEnv(render_mode="DIRECT", simple_observations=True)
    lo, hi = env.action_space.low, env.action_space.high
    episodes = []
    for policy, n in config["plan"]:
        for _ in range(n):
            env.reset()
            uid, cid = env._fetch.fetchUid, env.cid
            fingers = [
                j
                for j in range(pb.getNumJoints(uid, physicsClientId=cid))
                if b"finger" in pb.getJointInfo(uid, j, physicsClientId=cid)[12]
            ]
            s = env.simple_states
            start = {k: np.array(s[b][:2]) for k, b in AuthorsPushWorld.BODY.items()}
            target = {k: np.array(s[t][:2]) for k, t in AuthorsPushWorld.TARGET.items()}
            layout = (
                "straight"
                if np.sign(target["block"][1]) == np.sign(start["block"][1])
                else "crossed"
            )
            state = {"score": 0.0, "steps": 0, "moves": [], "tips": [], "done": False}
            prev = np.array(s["ee"][:2])

            def record(a, state=state, fingers=fingers, uid=uid, cid=cid):
                nonlocal prev
                _, r, done, _ = env.step(np.clip(a * (hi - lo) / 2 + (hi + lo) / 2, lo, hi))
                state["score"] += float(r)
                state["steps"] += 1
                ee = np.array(env.simple_states["ee"][:2])
                if state["steps"] > SKIP_STEPS:
                    state["moves"].append(float(np.linalg.norm(ee - prev)))
                prev = ee
                tip = min(pb.getAABB(uid, j, physicsClientId=cid)[0][2] for j in fingers)
                state["tips"].append(float(tip - AUTHORS_TABLE_TOP))
                state["done"] = bool(done)
                return bool(done)

            if policy == "pusher":
                waypoint_push(AuthorsPushWorld(env, record))
            else:
                while not state["done"]:
                    a = rng.uniform(-1, 1, 4) if policy == "random" else np.zeros(4)
                    record(a)
            s = env.simple_states
            fell = any(s[b][2] <= 0.35 for b in AuthorsPushWorld.BODY.values())
            end = {k: np.array(s[b][:2]) for k, b in AuthorsPushWorld.BODY.items()}
            episodes.append(
                {
                    "policy": policy,
                    **asdict(
                        Episode(
                            score=state["score"],
                            success=bool(env.success),
                            steps=state["steps"],
                            failure=None if env.success else ("off_table" if fell else "timeout"),
                            layout=layout,
                            touched=any(np.linalg.norm(end[k] - start[k]) > MOVED for k in start),
                            ee_step=float(np.mean(state["moves"] or [0.0])),
                            tip_height=float(np.mean(state["tips"])),
                            start_dist={
                                k: float(np.linalg.norm(start[k] - target[k])) for k in start
                            },
                        )
                    ),
                }
            )
    Path(out_path).write_text(json.dumps(episodes))


def measure_authors(
    domain: str,
    plan: dict[tuple[str, float], int],
    rng: np.random.Generator,
    mirror: Path,
    workdir: Path,
) -> dict[tuple[str, float], list[Episode]]:
    """The authors' env for ``domain`` (push-simple or push) in a child process."""
    from serlfd_cli.envs.fidelity import AUTHORS_COMMIT

    scripts = workdir / "SERLfD_Robot/scripts"
    if not scripts.is_dir():
        scripts = authors_checkout(mirror, workdir, AUTHORS_COMMIT)
    config = {
        "scripts_dir": str(scripts),
        "module": AUTHORS_MODULES[domain],
        "seed": int(rng.spawn(1)[0].integers(0, 2**31 - 2)),
        "plan": [(policy, n) for (policy, _), n in plan.items()],
    }
    cfg, out = workdir / f"{domain}.json", workdir / f"{domain}.out.json"
    cfg.write_text(json.dumps(config))
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--authors-worker", str(cfg), str(out)],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the authors' env failed for {domain}:\n{proc.stderr[-3000:]}")
    episodes: dict[tuple[str, float], list[Episode]] = {}
    for e in json.loads(out.read_text()):
        policy = e.pop("policy")
        episodes.setdefault((policy, 0.0), []).append(Episode(**e))
    return episodes


# --------------------------------------------------------------------------------------------------
# Summaries
# --------------------------------------------------------------------------------------------------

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


def run_all(
    rng: np.random.Generator, authors_mirror: Path | None, quick: bool = False
) -> tuple[list[dict], list[dict]]:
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
    if authors_mirror is not None:
        with tempfile.TemporaryDirectory(prefix="serlfd-authors-") as tmp:
            for domain, plan in PLAN_AUTHORS_CODE.items():
                if quick:
                    plan = {k: max(1, n // 10) for k, n in plan.items()}
                t0 = time.time()
                result = measure_authors(domain, plan, rng, authors_mirror, Path(tmp))
                elapsed = (time.time() - t0) / max(1, len(result))
                add("authors-code", domain, result, dict.fromkeys(result, elapsed))
    return rows, dist_rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--authors-mirror", type=Path, default=AUTHORS_MIRROR)
    parser.add_argument("--no-authors", action="store_true", help="skip the authors' env")
    parser.add_argument("--quick", action="store_true", help="a tenth of the episodes")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--authors-worker", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.authors_worker:
        _authors_worker(*args.authors_worker)
        return 0
    mirror = None if args.no_authors else args.authors_mirror
    if mirror is not None and not mirror.is_dir():
        print(f"no mirror of the authors' repository at {mirror}: skipping their env")
        mirror = None
    rng = np.random.default_rng(SEED)
    t0 = time.time()
    rows, dist_rows = run_all(rng, mirror, quick=args.quick)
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
