"""Section 6, memory: the peak resident memory of a run whose buffers are full.

``run_memory`` starts ``bench.py --memory-child`` as a fresh process (a child's ``ru_maxrss``
starts at its parent's resident size at fork, so the bench runs it first), which holds one
paper-setting TD3fD+SE run with its replay, success and failure buffers filled to ``--capacity``
rows each, runs updates and writes a checkpoint, and prints its measurements as one JSON line.
"""

from __future__ import annotations

import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .checks import MEMORY_TARGET_GIB, Check
from .settings import DOMAIN, GIB, ROOT, SEED, Settings, configure_torch

BENCH = ROOT / "scripts" / "bench.py"  # the entry point, with --memory-child


def memory_child(capacity: int, demos: str, tiny: bool) -> dict[str, Any]:
    """Fresh process: a paper-setting TD3fD+SE trainer with full buffers, updates, a checkpoint."""
    configure_torch()
    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.grid.checkpoints import save_checkpoint
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    def rss() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / GIB

    def vm_hwm() -> (
        float
    ):  # the kernel's peak RSS of this process image (reset by exec, unlike ru_maxrss)
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024 / GIB
        except OSError:
            pass
        return float("nan")

    out: dict[str, Any] = {"rss_after_imports_gib": rss()}
    overrides = [
        "tracking.rerun_every=0",
        "train.initial_random_steps=0",
        f"replay.capacity={capacity}",
        f"senet.success_capacity={capacity}",
        f"senet.failure_capacity={capacity}",
    ]
    if tiny:
        overrides.append("train.pretrain_steps=5")
    recipe = load_recipe(recipe_path(DOMAIN, "td3"), profile="paper", overrides=overrides)
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(recipe, get_variant("se"), SEED, demos=demos)
        tr.setup()
        out["rss_after_setup_gib"] = rss()
        # realistic rows: 500 real random-policy steps, tiled with a little noise, 50-step episodes
        env, n_pred = tr.env, len(tr.predicate_names)
        rng = np.random.default_rng(SEED)
        obs, _ = env.reset(seed=SEED)
        real = []
        for _ in range(500):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            obs2, r, term, trunc, _ = env.step(a)
            real.append((obs, a, r, obs2))
            obs = obs2
            if term or trunc:
                obs, _ = env.reset()
        o = np.stack([t[0] for t in real])
        a = np.stack([t[1] for t in real])
        r = np.array([t[2] for t in real], dtype=np.float32)
        o2 = np.stack([t[3] for t in real])
        x, p = o[:, :-n_pred], o[:, -n_pred:]
        x2, p2 = o2[:, :-n_pred], o2[:, -n_pred:]
        T = 50
        t0 = time.perf_counter()
        for buf, protected in (
            (tr.replay, tr.replay.n_demos),
            (tr.buffers.success, len(tr.buffers.success)),
            (tr.buffers.failure, 0),
        ):
            for k in range(math.ceil((capacity - protected) / T)):
                i = (k * T) % (len(r) - T)
                jitter = rng.normal(0, 1e-3, (T, x.shape[1])).astype(np.float32)
                ep = {
                    "x": x[i : i + T] + jitter,
                    "p": p[i : i + T],
                    "a": a[i : i + T],
                    "r": r[i : i + T],
                    "x2": x2[i : i + T] + jitter,
                    "p2": p2[i : i + T],
                }
                if buf is tr.replay:
                    term = np.zeros(T, bool)
                    buf.add_episode(
                        **ep, terminated=term, truncated=np.r_[np.zeros(T - 1, bool), True]
                    )
                else:
                    buf.add_episode(**ep)
        out["fill_seconds"] = time.perf_counter() - t0
        out["buffer_rows"] = {
            "replay": len(tr.replay),
            "success": len(tr.buffers.success),
            "failure": len(tr.buffers.failure),
        }
        out["buffer_bytes"] = {
            "replay": tr.replay.memory_bytes(),
            "success": tr.buffers.success.memory_bytes(),
            "failure": tr.buffers.failure.memory_bytes(),
        }
        out["rss_after_fill_gib"] = rss()
        for _ in range(1 if tiny else 3):
            tr.train_episode()
        out["rss_after_updates_gib"] = rss()
        save_checkpoint(tr, Path(run_dir))
        out["checkpoint_bytes"] = (Path(run_dir) / "checkpoint.pt").stat().st_size
        out["rss_after_checkpoint_gib"] = rss()
    out["peak_rss_gib"] = rss()
    out["vm_hwm_gib"] = vm_hwm()
    return out


def run_memory(s: Settings, log) -> Check:
    cmd = [
        sys.executable,
        str(BENCH),
        "--memory-child",
        "--capacity",
        str(s.capacity),
        "--demos",
        str(s.demos),
    ] + (["--tiny"] if s.tiny else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=str(ROOT))
    if proc.returncode != 0:
        raise RuntimeError(f"memory child failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    peak = data["peak_rss_gib"]
    log(
        "  memory child (GiB): "
        + ", ".join(f"{k[:-4]} {v:.2f}" for k, v in data.items() if k.endswith("gib"))
    )
    return Check(
        "memory",
        f"6 peak RSS, {s.capacity:,}-row buffers (GiB)",
        peak,
        MEMORY_TARGET_GIB,
        "max",
        f"peak {peak:.2f} GiB (after fill {data['rss_after_fill_gib']:.2f}, checkpoint "
        f"{data['checkpoint_bytes'] / GIB:.2f} GiB on disk)",
        {"memory": data, "capacity": s.capacity},
        unit="GiB",
        compares=f"peak resident memory (ru_maxrss) of a fresh process holding one paper-setting "
        f"TD3fD+SE run with its replay, success and failure buffers full at {s.capacity:,} "
        "rows each, after updates and a checkpoint",
    )
