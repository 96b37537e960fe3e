"""Pacman SQLfD+SE in fp32: channels-last convolutions (the default) against NCHW, side by side.

Two trainers from one recipe and seed, each with its replay grown to ``--rows``; then training
episodes alternate between them (cut to ``--steps`` env steps, as the bf16 benchmark does), one
thread. Prints the median time per env step of each and the median of their per-round ratios.
The NCHW trainer is the same trainer with its convolutional networks put back in torch's
default layout, which is what every run did before channels-last.

.venv/bin/python scripts/bench_pacman_layout.py [--rounds 6] [--rows 5000] [--steps 60]
"""

from __future__ import annotations

import argparse
import statistics

import torch

from serlfd_cli.algorithm import Trainer
from serlfd_cli.algorithm.precision import has_conv
from serlfd_cli.bench.bf16 import time_episode
from serlfd_cli.grid.estimate import grow_replay
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.variants import get_variant


def trainer(layout: str, rows: int, steps: int, variant: str) -> Trainer:
    overrides = [
        "train.initial_random_steps=300",
        "train.pretrain_steps=0",
        "tracking.rerun_every=0",
        f"train.max_episode_steps={steps}",
    ]
    recipe = load_recipe(recipe_path("pacman", "sql"), "quick", overrides)
    tr = Trainer(recipe, get_variant(variant), seed=0)
    if layout == "nchw":
        learned = (tr.explainer, tr.discriminator)
        nets = [*tr.agent._nets.values(), *(m.net for m in learned if m is not None)]
        for net in nets:
            if has_conv(net):
                net.to(memory_format=torch.contiguous_format)
    tr.setup()
    grow_replay(tr.replay, rows)
    return tr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--rows", type=int, default=5000)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--variant", default="se")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    trainers = {lay: trainer(lay, args.rows, args.steps, args.variant) for lay in ("cl", "nchw")}
    for tr in trainers.values():  # one untimed episode each: caches and allocators warm
        time_episode(tr)
    times: dict[str, list[float]] = {lay: [] for lay in trainers}
    for _ in range(args.rounds):
        for lay, tr in trainers.items():
            times[lay].append(time_episode(tr))
    ratio = statistics.median(n / c for n, c in zip(times["nchw"], times["cl"], strict=True))
    med = {lay: 1e3 * statistics.median(t) for lay, t in times.items()}
    print(
        f"Pacman SQLfD+{args.variant}, fp32, {len(trainers['cl'].replay):,} replay rows, "
        f"{args.rounds} rounds: channels-last {med['cl']:.1f} ms/step, NCHW {med['nchw']:.1f} "
        f"ms/step; channels-last runs {ratio:.2f}x the env steps per second of NCHW"
    )


if __name__ == "__main__":
    main()
