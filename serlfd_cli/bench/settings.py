"""What every arm shares: the domain, the seed, torch's settings, the recipes and their overrides.

Every arm loads the paper profile of ``recipes/robot-push_{td3,sac}.yaml`` through ``load`` with
the run's overrides (``--tiny``: small budgets and buffers) and runs with one torch thread and
subnormals flushed, so that no arm is favoured by its settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[2]  # the repository
DOMAIN = "robot-push"
SEED = 0
GIB = 1024**3


def configure_torch() -> None:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)


@dataclass
class Settings:
    steps: int  # timed env steps per arm (all rounds together)
    reps: int
    tiny: bool
    rerun_every: int
    capacity: int  # memory check: replay / success / failure capacity
    demos: Path
    overrides: list[str] = field(default_factory=list)  # applied to every recipe

    @property
    def chunk(self) -> int:
        return max(1, math.ceil(self.steps / self.reps))


TINY_OVERRIDES = [
    "train.max_episode_steps=20",
    "train.initial_random_steps=100",
    "train.pretrain_steps=5",
    "replay.capacity=5000",
    "senet.success_capacity=5000",
    "senet.failure_capacity=5000",
]


def load(agent: str, s: Settings, extra: list[str] = ()) -> Any:
    from serlfd_cli.recipes import load_recipe, recipe_path

    overrides = ["tracking.rerun_every=0", *s.overrides, *extra]
    return load_recipe(recipe_path(DOMAIN, agent), profile="paper", overrides=overrides)


def recipe_rerun_every() -> int:
    """The paper recipe's own ``tracking.rerun_every`` (the tracking verdict is judged at it)."""
    from serlfd_cli.recipes import load_recipe, recipe_path

    return load_recipe(recipe_path(DOMAIN, "td3"), profile="paper").tracking.rerun_every
