"""fp32 against bf16 (``train.precision``), side by side in one process, interleaved.

For each case (domain, agent, variant, replay rows) two trainers are built from the same recipe
and seed, one per precision, set up, and their replays filled to ``rows`` (copies of their own
rows, ``serlfd_cli.grid.estimate.grow_replay``). Then ``rounds`` times: one training episode of the
fp32 trainer, one of the bf16 trainer, each timed per env step (its agent updates and SE-Net
updates included). The line gives each one's best and median seconds per step and the ratio of
env steps per second, bf16 over fp32 (medians). One torch thread, as a worker of the grid runs.

    python -m serlfd_cli.bench.bf16            # every case, 5 rounds
    python -m serlfd_cli.bench.bf16 --quick    # 2 rounds, for a check
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from dataclasses import dataclass

import torch

from serlfd_cli.algorithm import Trainer
from serlfd_cli.algorithm.precision import BF16_CPU_FLAGS, cpu_flags
from serlfd_cli.grid.estimate import grow_replay
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.variants import get_variant


@dataclass(frozen=True)
class Case:
    name: str
    domain: str
    agent: str
    variant: str
    rows: int  # replay rows when timed
    target: float | None = None  # the bf16 / fp32 steps-per-second ratio aimed at
    max_episode_steps: int | None = None  # long episodes are cut to this while timing


CASES = (
    Case("TD3fD", "robot-push-simple", "td3", "rlfd", 5_000),
    Case("TD3fD+SE (early)", "robot-push-simple", "td3", "se-rfree", 5_000),
    Case("TD3fD+SE (51,200 rows)", "robot-push-simple", "td3", "se-rfree", 51_200, 1.25),
    Case("SACfD+SE", "robot-push-simple", "sac", "se-rfree", 5_000),
    Case("SQLfD+SE on Pacman", "pacman", "sql", "se", 5_000, 2.0, max_episode_steps=60),
)


def trainer_for(case: Case, precision: str, tmp: str, tiny: bool = False) -> Trainer:
    overrides = [
        f"train.precision={precision}",
        "train.initial_random_steps=300",
        "train.pretrain_steps=0",
        "tracking.rerun_every=0",
    ]
    if tiny:  # a check that the section runs: seconds, numbers meaningless
        overrides += ["train.max_episode_steps=8", "train.initial_random_steps=40"]
    elif case.max_episode_steps is not None:
        overrides.append(f"train.max_episode_steps={case.max_episode_steps}")
    recipe = load_recipe(recipe_path(case.domain, case.agent), "quick", overrides)
    trainer = Trainer(recipe, get_variant(case.variant), seed=0)
    trainer.setup()
    grow_replay(trainer.replay, 300 if tiny else case.rows)
    return trainer


def time_episode(trainer: Trainer) -> float:
    steps0, t0 = trainer.env_steps, time.perf_counter()
    trainer.train_episode()
    return (time.perf_counter() - t0) / max(1, trainer.env_steps - steps0)


def no_bf16_units() -> str | None:
    """Why bf16 is not timed here: on a CPU without bf16 units it is emulated, and slower by
    design (the run itself refuses it, ``check_bf16``); None where the units are there."""
    if set(BF16_CPU_FLAGS) & cpu_flags():
        return None
    return "this CPU has no bfloat16 units (neither avx512_bf16 nor amx_bf16): bf16 is emulated"


def measure(case: Case, rounds: int, tiny: bool = False) -> dict:
    reason = no_bf16_units()
    if reason is not None:
        return {"case": case.name, "rows": 0, "steps_per_s_ratio": None, "target": case.target,
                "verdict": None, "skipped": reason}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {p: trainer_for(case, p, tmp, tiny) for p in ("fp32", "bf16")}
        rows = len(trainers["fp32"].replay)
        for trainer in trainers.values():  # one untimed episode each: caches and allocators warm
            time_episode(trainer)
        times: dict[str, list[float]] = {"fp32": [], "bf16": []}
        for _ in range(rounds):
            for precision, trainer in trainers.items():
                times[precision].append(time_episode(trainer))
    median = {p: statistics.median(t) for p, t in times.items()}
    ratio = median["fp32"] / median["bf16"]
    return {
        "case": case.name,
        "rows": rows,
        "fp32_ms_per_step": median["fp32"] * 1e3,
        "bf16_ms_per_step": median["bf16"] * 1e3,
        "fp32_best_ms": min(times["fp32"]) * 1e3,
        "bf16_best_ms": min(times["bf16"]) * 1e3,
        "steps_per_s_ratio": ratio,
        "target": case.target,
        "verdict": None if case.target is None else ("ok" if ratio >= case.target else "FAIL"),
        "skipped": None,
    }


def line(row: dict) -> str:
    if row.get("skipped"):
        return f"{row['case']:24s} SKIPPED: {row['skipped']}"
    aim = "" if row["target"] is None else f" (target >= {row['target']:.2f}x: {row['verdict']})"
    return (
        f"{row['case']:24s} {row['rows']:>7,} rows: fp32 {row['fp32_ms_per_step']:6.1f} ms/step, "
        f"bf16 {row['bf16_ms_per_step']:6.1f} ms/step: bf16 runs {row['steps_per_s_ratio']:.2f}x "
        f"the env steps per second of fp32{aim}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="2 rounds")
    parser.add_argument("--only", default=None, help="cases whose name contains this")
    parser.add_argument("--json", default=None, help="write the rows here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    rounds = 2 if args.quick else args.rounds
    rows = []
    print("bf16 against fp32, one thread, interleaved episodes (median seconds per env step):")
    for case in CASES:
        if args.only and args.only not in case.name:
            continue
        rows.append(measure(case, rounds))
        print("  " + line(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=1)


if __name__ == "__main__":
    main()
