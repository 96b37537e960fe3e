"""Section 8 of ``make bench``: portable numerics against native, side by side.

A numerics mode is fixed when a process loads numpy and torch, so each mode trains in a child
process of its own: TD3fD+SE (r-free logit) on the bench's domain at the paper's settings,
prepared untimed (setup, pretraining, random steps). The parent then hands the two children a
baton round by round (never both at once, the order rotating), each round one chunk of env
steps, and the ratio is the median over rounds of portable's time per env step over native's.
Informative (no target): what portable mode costs on this CPU.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

from serlfd_cli.bench.checks import Check
from serlfd_cli.bench.settings import SEED, Settings, configure_torch, load
from serlfd_cli.system import numerics

VARIANT = "se-rfree"


def child(settings: dict) -> None:
    """In a child: prepare the run, then train one chunk per line read, answering its times."""
    from pathlib import Path

    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.variants import get_variant

    configure_torch()
    s = Settings(**{**settings, "demos": Path(settings["demos"])})
    recipe = load("td3", s)
    trainer = Trainer(recipe, get_variant(VARIANT), SEED, device="cpu", demos=s.demos)
    trainer.setup()
    print(json.dumps({"ready": numerics.mode()}), flush=True)
    for _ in sys.stdin:
        steps0, wall0, cpu0 = trainer.env_steps, time.perf_counter(), time.process_time()
        while trainer.env_steps - steps0 < s.chunk:
            trainer.train_episode()
        steps = trainer.env_steps - steps0
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        print(json.dumps({"wall": wall / steps, "cpu": cpu / steps}), flush=True)


def _start(mode: str, s: Settings) -> subprocess.Popen:
    env = dict(os.environ, **{numerics.MODE_ENV: mode})
    settings = {**s.__dict__, "demos": str(s.demos)}
    code = "import sys, json; from serlfd_cli.bench.numerics import child; child(json.loads(sys.argv[1]))"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, json.dumps(settings)],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"the {mode} child did not start")
    return proc


def run_numerics(s: Settings, log) -> Check:
    title = "8. portable vs native numerics (time/step)"
    compares = (
        "TD3fD+SE (r-free) at the paper's settings, portable numerics (AVX2 kernels, oneMKL's "
        "strict AVX2 branch) over native (the CPU's own), each in its own process, interleaved "
        "chunks; no target: what reproducible bits cost on this CPU"
    )
    procs = {mode: _start(mode, s) for mode in ("portable", "native")}
    times: dict[str, list[dict]] = {mode: [] for mode in procs}
    try:
        for rep in range(s.reps):
            order = list(procs) if rep % 2 == 0 else list(procs)[::-1]
            for mode in order:
                procs[mode].stdin.write("go\n")
                procs[mode].stdin.flush()
                times[mode].append(json.loads(procs[mode].stdout.readline()))
    finally:
        for proc in procs.values():
            proc.stdin.close()
            proc.wait(timeout=60)
    ratios = [
        p["wall"] / n["wall"] for p, n in zip(times["portable"], times["native"], strict=True)
    ]
    cpu = [p["cpu"] / n["cpu"] for p, n in zip(times["portable"], times["native"], strict=True)]
    ms = {mode: 1000 * statistics.median(t["wall"] for t in times[mode]) for mode in times}
    detail = f"portable {ms['portable']:.2f} ms/step, native {ms['native']:.2f} ms/step"
    log(f"  {detail}")
    return Check(
        key="numerics",
        title=title,
        ratio=statistics.median(ratios),
        target=float("inf"),
        direction="max",
        detail=detail,
        numbers={"ms_per_step": ms, "ratios": ratios},
        cpu_ratio=statistics.median(cpu),
        compares=compares,
    )
