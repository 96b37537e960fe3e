"""Training throughput on Robot-Push against Stable-Baselines3 and against the compute floor.

    .venv/bin/python scripts/bench.py [--steps 1000] [--reps 8] [--tiny] [--out results/bench.json]

Everything runs side by side in this one process (the memory check in one fresh subprocess), with
the paper's settings from ``recipes/robot-push_{td3,sac}.yaml`` (batch 64, [400, 300] TD3 nets,
2 updates per env step, 5,000 random steps before learning, 200 pretraining updates). Every arm is
prepared first (untimed: setup, pretraining, random steps), then the timed part runs as ``--reps``
rounds; each round gives every arm one chunk of ``--steps / --reps`` env steps, the order rotating
from round to round, so a slow spell of the shared machine hits all arms alike. Each comparison is
a ratio of two arms of the same run: the median over rounds of the two arms' time-per-step ratio
in that round (robust to a round another job disturbed), printed with its target and PASS / FAIL,
and next to it the same ratio from process CPU time (informative: less sensitive to a busy
machine, blind to waiting). The verdict is on wall-clock time. Under each line, what it compares,
in words. The targets of 1, 2, 3 (late) and 5 are issue 26's, re-based on the measured work.

1. ours vs SB3: time per env step of ``Trainer.train_episode`` (TD3fD, rlfd variant, tracking
   off) against Stable-Baselines3's TD3 (same nets, batch, learning_starts, train_freq 1,
   gradient_steps 2, NormalActionNoise 0.1, the same env from ``make_env``) plus what TD3fD's own
   math adds to plain TD3's (the floor of 2 minus the plain-TD3 floor): SB3 doing TD3fD's
   updates. Target <= 1.10x. SB3 does plain TD3's math, 1.30x less matmul work than TD3fD's
   (counted), so the old ">= 1.2x SB3's steps/s" was ruled out by the work itself. Skipped (and
   said so) when ``stable_baselines3`` is not installed (``pip install -e '.[bench]'``).
2. ours vs a floor doing TD3fD's own math: the same env steps, each a bare env step with an action
   from a fixed random array and 2 of our own ``TD3fD.update`` on one fixed batch (1-step and
   n-step targets, priorities; no replay, batch building, acting or bookkeeping). Target <=
   1.10x. Also shown: the plain-TD3 floor (2 bare torch TD3 updates on fixed tensors, fused Adam),
   which the target was once set against.
3. the cost of self-explanation: TD3fD+SE vs TD3fD and SACfD+SE vs SACfD early in a run, target
   <= 15% more time per env step; and TD3fD+SE with a 50,000-row replay against TD3fD with the
   same replay plus the SE-Net's own multiply-adds (its forwards, training forwards and
   backwards of the sizes +SE ran per env step, counted in one untimed episode and run in bare
   torch by ``SENetMathArm``): target <= 5% beyond that math.
4. the environment: one ``env.step`` against the IK + motor command + ``stepSimulation`` x
   substeps it performs, called directly. Target <= 1.3x.
5. tracking: ``train()`` with MLflow (SQLite in a temp folder) and Rerun on, against the same run
   with both off (TD3fD+SE, which also writes the explanation artifacts). Target <= 3% more time
   per env step when recording every ``rerun_every`` episodes as the recipe does; the same with a
   recording every ``--rerun-every`` episodes is shown without a target. The two runs are threads
   of this process that hand a baton to each other every chunk (never running at once); a chunk
   is ``rerun_every`` episodes, so each holds one recording. Also printed: the cost of one
   recording and of MLflow per episode, and the overhead they project at the recipe's own
   ``rerun_every``.
8. numerics: TD3fD+SE (r-free) in portable numerics against native, each mode in a child process
   of its own (the mode is fixed when numpy and torch load), handed a baton chunk by chunk.
   Informative: what the same bits on every x86-64 CPU cost on this one.
9. frames: Pacman's buffers at the paper's capacities, filled with the same real random-policy
   steps, each frame plane stored once against every row stored whole, a fresh child process
   each: checkpoint bytes (target <= 0.25x) and the RAM the fill added; the samples of the two
   are checked bit for bit.
6. memory: peak resident memory (``ru_maxrss``) of a fresh process holding one paper-setting
   TD3fD+SE run whose replay, success and failure buffers are filled to 200,000 transitions each,
   after updates and a checkpoint. Target <= 2 GiB. It runs first: a child's ``ru_maxrss`` starts
   at its parent's resident size at fork (``VmHWM`` is reported too).

Every arm runs with ``torch.set_num_threads(1)`` and ``torch.set_flush_denormal(True)`` (SPEC
section 10: subnormal Adam moments slow CPU arithmetic; both sides get the flush). The JSON
(``--out``) holds the numbers, ratios, targets, machine info, torch threads and the git commit.
``--tiny`` is a seconds-long smoke run (tiny budgets and buffers; its numbers mean nothing).

This file is the command line, the order of the sections and the report; the pieces live in
``serlfd_cli/bench/``: ``arms.py`` (how arms are timed side by side and compared),
``checks.py`` (the targets, a verdict), ``throughput.py`` + ``floor.py`` (1-3), ``env.py`` (4),
``tracking.py`` (5), ``memory.py`` (6), ``settings.py`` / ``demos.py`` (what every arm shares)
and ``machine.py`` (where it ran).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from serlfd_cli.bench.checks import Check
from serlfd_cli.bench.demos import find_or_make_demos
from serlfd_cli.bench.env import run_env
from serlfd_cli.bench.frames import run_frames
from serlfd_cli.bench.machine import git_state, machine_info
from serlfd_cli.bench.memory import memory_child, run_memory
from serlfd_cli.bench.numerics import run_numerics
from serlfd_cli.bench.settings import (
    DOMAIN,
    SEED,
    TINY_OVERRIDES,
    Settings,
    configure_torch,
    recipe_rerun_every,
)
from serlfd_cli.bench.throughput import run_throughput
from serlfd_cli.bench.tracking import run_tracking

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("sb3", "floor", "se", "env", "tracking", "memory", "bf16", "numerics", "frames")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--steps", type=int, default=None, help="timed env steps per arm (default 1000; --tiny 40)"
    )
    ap.add_argument(
        "--reps", type=int, default=None, help="interleaved rounds (default 8; --tiny 2)"
    )
    ap.add_argument(
        "--tiny",
        action="store_true",
        help="seconds-long smoke run: tiny budgets, numbers meaningless",
    )
    ap.add_argument(
        "--rerun-every",
        type=int,
        default=None,
        help="tracking arm: record every K-th episode (default 10)",
    )
    ap.add_argument(
        "--capacity", type=int, default=None, help="memory check buffer capacity (default 200000)"
    )
    ap.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)}",
    )
    ap.add_argument(
        "--demos",
        default=None,
        help="demonstration folder (default demos/robot-push, else scripted)",
    )
    ap.add_argument("--out", default=str(ROOT / "results" / "bench.json"))
    ap.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    configure_torch()
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # no INFO lines among the results

    if args.memory_child:
        print(json.dumps(memory_child(args.capacity, args.demos, args.tiny)))
        return 0

    want = {w.strip() for w in args.sections.split(",") if w.strip()}
    unknown = want - set(SECTIONS)
    if unknown:
        ap.error(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")

    def log(msg: str) -> None:
        print(msg, flush=True)

    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="serlfd-bench-") as tmp_name:
        tmp = Path(tmp_name)
        if args.demos:
            demos, demo_note = Path(args.demos), args.demos
        else:
            demos, demo_note = find_or_make_demos(tmp)
        s = Settings(
            steps=args.steps or (40 if args.tiny else 1000),
            reps=args.reps or (2 if args.tiny else 8),
            tiny=args.tiny,
            rerun_every=args.rerun_every or (2 if args.tiny else 10),
            capacity=args.capacity or (5000 if args.tiny else 200_000),
            demos=demos,
            overrides=list(TINY_OVERRIDES) if args.tiny else [],
        )
        info = machine_info()
        log(
            f"serlfd bench on {DOMAIN}: {s.steps} timed env steps per arm in {s.reps} interleaved rounds"
            f"{' (TINY smoke run: numbers are meaningless)' if s.tiny else ''}"
        )
        log(
            f"  machine: {info['cpu']}, {info['cpu_count']} cores, torch {info['torch']}, "
            f"torch threads {info['torch_threads']}, load {info['load_average_start'][0]:.2f}"
        )
        log(
            "  every arm (ours, SB3, floor) runs with torch.set_num_threads(1) and torch.set_flush_denormal(True)"
        )
        log(f"  demonstrations: {demo_note}")

        checks: list[Check] = []
        if "memory" in want:  # first: ru_maxrss of a child starts at the parent's RSS at fork
            log("[6] peak memory with full buffers (fresh subprocess)")
            checks.append(run_memory(s, log))
        if "frames" in want:  # fresh children too; before the timed arms, like memory
            log("[9] Pacman buffers: frame planes stored once against rows stored whole")
            checks.append(run_frames(s.tiny, log))
        if want & {"sb3", "floor", "se"}:
            log("[1-3] training throughput (ours / SB3 / floor / +SE)")
            checks += run_throughput(s, tmp, want, log)
        if "env" in want:
            log("[4] environment step vs raw IK + physics")
            checks.append(run_env(s, log))
        if "tracking" in want:
            every = s.rerun_every * 5 if s.tiny else recipe_rerun_every()
            log(f"[5] tracking on vs off, recording every {every} episodes (the recipe's)")
            checks.append(run_tracking(s, tmp, log, every, verdict=True))
            log(f"[5] tracking on vs off, recording every {s.rerun_every} episodes")
            checks.append(run_tracking(s, tmp, log, s.rerun_every, verdict=False))
        if "numerics" in want:
            log("[8] portable against native numerics, a child process each, interleaved chunks")
            checks.append(run_numerics(s, log))

    bf16_rows = []
    if "bf16" in want:  # train.precision: fp32 against bf16, interleaved episodes, in this process
        from serlfd_cli.bench.bf16 import CASES, line, measure

        log("[7] bf16 against fp32 (train.precision), interleaved training episodes")
        for case in CASES if not args.tiny else CASES[:1] + CASES[-1:]:
            bf16_rows.append(measure(case, 1 if args.tiny else 4, tiny=args.tiny))
            log("  " + line(bf16_rows[-1]))

    info["load_average_end"] = os.getloadavg()
    total = time.perf_counter() - t_start
    log("")
    log(
        f"{'comparison':<52} {'ratio':>7}   {'(cpu)':>7}  target   (ratio: median over rounds of wall-clock ratios)"
    )
    log("-" * 100)
    for c in sorted(checks, key=lambda c: c.title):
        log(c.line())
    failed = [c.key for c in checks if c.passed is False]
    for row in bf16_rows:  # the bf16 lines: what each compares, in words, and its target
        log(line(row))
    failed += [f"bf16 {row['case']}" for row in bf16_rows if row["verdict"] == "FAIL"]
    n = len(checks) + len([r for r in bf16_rows if r["target"] is not None])
    log(
        f"\n{n - len(failed)} of {n} comparisons met their targets (or were skipped); "
        f"total {total:.0f} s"
    )
    report = {
        "domain": DOMAIN,
        "tiny": s.tiny,
        "steps_per_arm": s.steps,
        "reps": s.reps,
        "seed": SEED,
        "settings": {
            "demos": demo_note,
            "overrides": s.overrides,
            "rerun_every": s.rerun_every,
            "memory_capacity": s.capacity,
            "sections": sorted(want),
        },
        "machine": info,
        "git": git_state(),
        "total_seconds": total,
        "sections": {c.key: c.as_json() for c in checks},
        "bf16": bf16_rows,
        "failed": failed,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=float) + "\n")
    log(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
