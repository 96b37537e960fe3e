"""Section 9 of ``make bench``: Pacman's buffers with each frame plane stored once, against every
row stored whole (``algorithm/frames.py``), for the same rows.

Each layout fills, in a fresh child process of its own, every buffer of a Pacman SQLfD+SE run at
the paper's capacities (D_RL 50,000 rows, D_success and D_failure 10,000 each, the held-out slices
20,000 each) with the same real Pacman steps of a uniformly random policy, episodes filed as
success and failure by turns so that every buffer fills. Each child reports the resident memory
the fill added, what the buffers say they hold, the bytes of their checkpoint (``torch.save`` of
their state, as in ``checkpoint.pt``) and a digest of 50 prioritized samples, their n-step windows'
frames and 50 draws of each outcome buffer. The digests must match (bit-identical samples); the
line's ratio is the shared layout's checkpoint bytes over the whole layout's, target <= 0.25.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .checks import FRAMES_TARGET, Check
from .settings import GIB, SEED

CHILD = (
    "import sys, json; from serlfd_cli.bench.frames import child; child(json.loads(sys.argv[1]))"
)


def _rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def _episodes(env, rng: np.random.Generator, steps: int):
    """Real Pacman episodes of a random policy, one dict of arrays each, ``steps`` in all."""
    from serlfd_cli.envs import split_observation

    done = 0
    while done < steps:
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        x, p = split_observation(obs, 2)
        rows: dict[str, list] = {k: [] for k in ("x", "p", "a", "r", "x2", "p2", "terminated")}
        rows["truncated"] = []
        while True:
            a = int(rng.integers(env.action_space.n))
            obs, r, term, trunc, _ = env.step(a)
            x2, p2 = split_observation(obs, 2)
            for k, v in zip(rows, (x, p, a, r, x2, p2, term, trunc), strict=True):
                rows[k].append(v)
            x, p, done = x2, p2, done + 1
            if term or trunc or done >= steps:
                rows["truncated"][-1] = not term
                break
        yield {k: np.asarray(v) for k, v in rows.items()}


def _digest(buffers) -> str:
    h = hashlib.sha256()
    buffers.replay.rng = np.random.default_rng(SEED)
    for _ in range(50):
        batch = buffers.replay.sample(64)
        for name in ("idx", "weights", "x", "p", "a", "r", "x2", "p2"):
            h.update(np.ascontiguousarray(getattr(batch, name)).tobytes())
        h.update(buffers.replay.gather("x", batch.nidx).tobytes())
    for buf in (buffers.success, buffers.failure, *buffers.heldout.values()):
        buf.rng = np.random.default_rng(SEED)
        for _ in range(50):
            h.update(buf.sample(64).x.tobytes())
    return h.hexdigest()


def child(settings: dict) -> None:
    """In a fresh process: fill one layout's buffers, print its measurements as one JSON line."""
    import torch

    from serlfd_cli.algorithm.buffers import Buffers
    from serlfd_cli.envs import make_env
    from serlfd_cli.recipes import load_recipe, recipe_path

    recipe = load_recipe(recipe_path("pacman", "sql"), "paper", settings["overrides"])
    env = make_env("pacman")
    space = env.observation_space
    spec = (space["frames"].shape, np.uint8, 2, (), np.int64)
    rng = np.random.default_rng(SEED)
    rss0 = _rss_bytes()
    buffers = Buffers(
        recipe,
        spec,
        rng,
        holdout=True,
        imitation=False,
        airl=False,
        n_demo_steps=0,
        share_frames=settings["share"],
    )
    rows = recipe.replay.capacity
    for k, ep in enumerate(_episodes(env, rng, rows)):
        buffers.add_episode(ep, success=k % 2 == 0, log_q=None)
    held = sum(b.memory_bytes() for b in buffers.named().values() if b is not None)
    out: dict[str, Any] = {"rows": len(buffers.replay), "rss_added": _rss_bytes() - rss0}
    out["memory_bytes"] = held
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "buffers.pt"
        torch.save(buffers.state_dict(), path)
        out["checkpoint_bytes"] = path.stat().st_size
    out["digest"] = _digest(buffers)
    print(json.dumps(out), flush=True)


def _measure(share: bool, overrides: list[str]) -> dict[str, Any]:
    settings = json.dumps({"share": share, "overrides": overrides})
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, settings], capture_output=True, text=True, timeout=1800
    )
    if proc.returncode != 0:
        raise RuntimeError(f"frames child failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_frames(tiny: bool, log) -> Check:
    overrides = (
        ["replay.capacity=600", "senet.success_capacity=200", "senet.failure_capacity=200"]
        if tiny
        else []
    )
    whole = _measure(False, overrides)
    shared = _measure(True, overrides)
    if whole["digest"] != shared["digest"]:
        raise RuntimeError("section 9: the shared planes' samples differ from the whole rows'")
    for key, title in (("rss_added", "RAM the fill added"), ("checkpoint_bytes", "checkpoint")):
        log(
            f"  {title}: whole rows {whole[key] / GIB:.2f} GiB, shared planes "
            f"{shared[key] / GIB:.3f} GiB ({shared[key] / whole[key]:.3f}x)"
        )
    ratio = shared["checkpoint_bytes"] / whole["checkpoint_bytes"]
    return Check(
        "frames",
        "9. Pacman buffers, shared planes / whole rows (bytes)",
        ratio,
        FRAMES_TARGET,
        "max",
        f"checkpoint {whole['checkpoint_bytes'] / GIB:.2f} -> "
        f"{shared['checkpoint_bytes'] / GIB:.3f} GiB, RAM {whole['rss_added'] / GIB:.2f} -> "
        f"{shared['rss_added'] / GIB:.3f} GiB, samples bit-identical",
        {"whole": whole, "shared": shared, "rows": shared["rows"]},
        compares=(
            "every buffer of a Pacman SQLfD+SE run at the paper's capacities, filled with the "
            f"same {shared['rows']:,} real random-policy steps: the checkpoint of the buffers "
            "with each frame plane stored once over the same rows stored whole (the RAM the "
            "fill added is shown beside it); the samples of both are checked bit for bit"
        ),
    )
