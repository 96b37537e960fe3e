"""How long a grid will take on this machine, measured rather than guessed.

A short calibration trains each panel's recipe (one torch thread, as one worker of the pool runs)
for a couple of episodes and times the environment steps with their agent updates, once for the
variants without an SE-Net and once for those with one. Before timing, the replay is filled to the
size it has halfway through a run (copies of its own rows): what an update costs depends on it,
through the SE-Net utilities a trainer remembers within an episode. The grid's time is then
(episodes x steps per episode + random steps) x seconds per step, summed over variants and seeds
and divided by the workers. Robot episodes are counted at their 50-step limit (an upper bound:
successes end sooner); Pacman at the mean length of the calibration episodes, since its
2,000-step limit is rarely reached.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from serlfd_cli.algorithm import Trainer
from serlfd_cli.demos.transitions import TRANSITION_FIELDS
from serlfd_cli.envs import DOMAINS
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.variants import get_variant

CALIBRATION_STEPS = 60  # longer episodes are cut to this while calibrating


@dataclass
class PanelEstimate:
    domain: str
    agent: str
    runs: int
    steps_per_run: float
    seconds_per_step: float  # the mean over the panel's runs (with and without an SE-Net)
    detail: str = ""

    @property
    def cpu_seconds(self) -> float:
        return self.runs * self.steps_per_run * self.seconds_per_step


@dataclass
class Estimate:
    profile: str
    workers: int
    panels: list[PanelEstimate] = field(default_factory=list)

    @property
    def seconds(self) -> float:
        return sum(p.cpu_seconds for p in self.panels) / self.workers

    def describe(self) -> str:
        lines = [f"estimated time on this machine ({self.workers} workers, measured per panel):"]
        for p in self.panels:
            lines.append(
                f"  {p.domain:22s} {p.agent}: {p.runs} runs x {p.steps_per_run:,.0f} steps x "
                f"{p.seconds_per_step * 1e3:.1f} ms/step = {p.cpu_seconds / 3600:.1f} CPU-hours"
                + (f" ({p.detail})" if p.detail else "")
            )
        lines.append(
            f"  total: about {self.seconds / 3600:.1f} hours ({self.seconds / 60:.0f} min) wall time"
        )
        return "\n".join(lines)


def grow_replay(replay, rows: int, episode_steps: int = 50) -> None:
    """Fill ``replay`` to ``rows`` (at most its capacity) with copies of its agent rows, as
    ``episode_steps``-step episodes: the size a run reaches later, for timing only."""
    arrays = replay._arrays
    start = int(arrays["is_demo"].sum())  # the demonstrations fill the first rows
    have = len(replay)
    rows = min(rows, replay.config.capacity)
    if have <= start:
        return
    i = start
    while len(replay) < rows:
        j = min(i + episode_steps, have, i + rows - len(replay))
        chunk = {k: arrays[k][i:j] for k in TRANSITION_FIELDS if k != "truncated"}
        truncated = np.zeros(j - i, dtype=bool)
        truncated[-1] = not chunk["terminated"][-1]
        replay.add_episode(**chunk, truncated=truncated)
        i = start if j >= have else j


def calibrate(
    domain: str, agent: str, profile: str, variant: str = "se", episodes: int = 2
) -> tuple[float, float]:
    """(seconds per training env step, mean episode length) from a short real training, with the
    replay filled to its size halfway through a run of ``profile``."""
    full = load_recipe(recipe_path(domain, agent), profile=profile)
    spec = DOMAINS[domain]
    limit = full.train.max_episode_steps or spec.max_episode_steps
    midway = full.train.initial_random_steps + full.train.episodes * min(limit, 50) // 2
    overrides = [
        "train.initial_random_steps=200",
        "train.pretrain_steps=0",
        "tracking.rerun_every=0",
    ]
    if spec.max_episode_steps > CALIBRATION_STEPS:
        overrides.append(f"train.max_episode_steps={CALIBRATION_STEPS}")
    recipe = load_recipe(recipe_path(domain, agent), profile=profile, overrides=overrides)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        trainer = Trainer(recipe, get_variant(variant), seed=0)
        trainer.setup()
        grow_replay(trainer.replay, midway)
        lengths = []
        t0, steps0 = time.perf_counter(), trainer.env_steps
        for _ in range(episodes):
            _, ep = trainer.train_episode()
            lengths.append(len(ep.r))
        per_step = (time.perf_counter() - t0) / max(1, trainer.env_steps - steps0)
    finally:
        torch.set_num_threads(threads)
    return per_step, sum(lengths) / len(lengths)


def estimate_grid(
    panels, profile: str, variants: list[str], n_seeds: int, workers: int | None = None
) -> Estimate:
    """The grid of ``panels`` x ``variants`` x ``n_seeds`` seeds at ``profile``, on ``workers``."""
    workers = workers or os.cpu_count() or 1
    est = Estimate(profile, workers)
    with_se = [v for v in variants if get_variant(v).uses_se]
    for domain, agent in panels:
        recipe = load_recipe(recipe_path(domain, agent), profile=profile)
        timed = {}  # variant kind -> (seconds per step, mean length)
        if len(with_se) < len(variants):
            timed["without SE"] = calibrate(domain, agent, profile, "rlfd")
        if with_se:
            timed["with SE"] = calibrate(domain, agent, profile, "se")
        counts = {"without SE": len(variants) - len(with_se), "with SE": len(with_se)}
        per_step = sum(counts[k] * t[0] for k, t in timed.items()) / len(variants)
        mean_length = sum(counts[k] * t[1] for k, t in timed.items()) / len(variants)
        spec = DOMAINS[domain]
        limit = recipe.train.max_episode_steps or spec.max_episode_steps
        # long episodes (Pacman's) end when they end: their calibrated mean; short ones run out
        length = mean_length if spec.max_episode_steps > CALIBRATION_STEPS else limit
        # random steps make no updates (~0.1 of a training step); pretraining is updates alone
        steps = (
            recipe.train.episodes * length
            + recipe.train.initial_random_steps * 0.1
            + recipe.train.pretrain_steps / max(1, recipe.train.updates_per_step)
        )
        detail = ", ".join(f"{k} {t[0] * 1e3:.1f} ms/step" for k, t in timed.items())
        est.panels.append(
            PanelEstimate(domain, agent, len(variants) * n_seeds, steps, per_step, detail)
        )
    return est
