"""Soak test of the fault handling, outside CI: many more kill -9 / resume cycles than the tests.

    .venv/bin/python scripts/soak.py --rounds 30 --collect 30 --seed 1 [--workdir DIR]

Each training round starts ``serlfd train`` (the smoke profile, 8 episodes, a checkpoint and a
flush every episode), kills it with SIGKILL at a random point (while the store is being created,
at start-up, before the first checkpoint, or after K logged episodes, plus a random delay), half
the time kills the resume too, then checks what was left and recovers exactly as
``tests/test_faults.py`` does (same functions): the store intact, the checkpoint loadable, the
history 1..8 without gaps or duplicates, the run FINISHED. Each collect round kills ``serlfd
collect`` mid-typing or mid-save and checks that no saved episode is lost or partial.

Prints one line per round and a summary; exits 1 at the first failure (its traceback shown).
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_faults as faults  # noqa: E402  (the tests' own kill / check / recover functions)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--rounds", type=int, default=20, help="kill/resume cycles of `serlfd train`"
    )
    parser.add_argument("--collect", type=int, default=20, help="killed `serlfd collect` sessions")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--workdir", type=Path, default=None, help="default: a new temporary folder"
    )
    args = parser.parse_args()
    rng = random.Random(args.seed)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="serlfd-soak-"))
    workdir.mkdir(parents=True, exist_ok=True)
    shared = workdir / "results"
    left: Counter[str] = Counter()
    kills = 0
    t0 = time.perf_counter()
    try:
        for i in range(args.rounds):
            point = rng.choice(["store", "startup", "no-checkpoint", "logged"])
            if point == "logged":
                point = f"logged:{rng.randint(1, faults.EPISODES - 1)}"
            results = workdir / f"fresh{i}" if point == "store" else shared
            delay = {
                "store": rng.uniform(0, 3),
                "startup": rng.uniform(0.2, 4),
                "no-checkpoint": rng.uniform(0, 0.3),
            }.get(point, rng.uniform(0, 1.0))
            row = faults.kill_and_recover(results, 1000 + i, point, delay, rng.random() < 0.5, rng)
            kills += row["kills"]
            left[row["left"].split(",")[0]] += 1
            print(
                f"train round {i + 1}/{args.rounds}: kill at {point} + {delay:.2f} s left {row['left']}; "
                f"{row['kills']} kill(s); recovered, steps 1..{faults.EPISODES}",
                flush=True,
            )
        for i in range(args.collect):
            what = faults.kill_collect(workdir / f"collect{i}", workdir, rng, rng.random() < 0.5)
            kills += 1
            left[what] += 1
            print(
                f"collect round {i + 1}/{args.collect}: {what}; saved episodes intact", flush=True
            )
    except Exception:  # noqa: BLE001 - the soak reports the failure and stops
        traceback.print_exc()
        print(f"FAILED after {kills} kills; work folder kept: {workdir}", file=sys.stderr)
        return 1
    print(
        f"\n{kills} kills in {time.perf_counter() - t0:.0f} s, nothing lost. What the kills left:"
    )
    for what, n in sorted(left.items()):
        print(f"  {n:4d}  {what}")
    print(f"work folder: {workdir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
