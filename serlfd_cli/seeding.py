"""One explicit generator per run.

Every random draw of a run (env resets, exploration noise, replay sampling, network init) comes from
the ``RunRNG`` made from the run's seed, never from global state, so the same seed on the same
machine gives the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from serlfd_cli.errors import SerlfdError


def check_seed(seed: object, field: str = "--seed") -> int:
    """A run's seed is a non-negative integer (numpy's SeedSequence takes no negative one)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SerlfdError(f"a seed must be a non-negative integer, got {seed!r}", field=field)
    return seed


@dataclass
class RunRNG:
    seed: int
    np: np.random.Generator = field(init=False)
    torch: torch.Generator = field(init=False)

    def __post_init__(self) -> None:
        check_seed(self.seed, field="seed")
        root = np.random.SeedSequence(self.seed)
        np_seq, torch_seq, self._env_seq = root.spawn(3)
        self.np = np.random.Generator(np.random.PCG64(np_seq))
        self.torch = torch.Generator().manual_seed(
            int(torch_seq.generate_state(1, np.uint64)[0] >> 1)
        )
        self._env_rng = np.random.Generator(np.random.PCG64(self._env_seq))

    def env_seed(self) -> int:
        """A fresh seed for the next env reset, drawn from the run's own stream."""
        return int(self._env_rng.integers(0, 2**31 - 1))

    def state(self) -> dict:
        return {
            "seed": self.seed,
            "np": self.np.bit_generator.state,
            "env": self._env_rng.bit_generator.state,
            "torch": self.torch.get_state(),
        }

    def load_state(self, state: dict) -> None:
        self.np.bit_generator.state = state["np"]
        self._env_rng.bit_generator.state = state["env"]
        self.torch.set_state(state["torch"])
