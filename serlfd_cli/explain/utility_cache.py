"""The SE-Net's utilities of replay rows, remembered while neither the net nor the rows change.

Within an episode the SE-Net is fixed (it learns at the episode's start) and the replay only grows
at its end, yet every agent update runs the net over the states of 64 n-step windows (6 states a
row at n = 5, twice per env step). Those windows meet the same rows again and again: about 75% of
the states an episode asks for were asked before in that episode at 5,000 replay rows, about a
quarter at 50,000 (the ``se_cache_reuse`` metric). ``ReplayUtilities`` keeps ``u`` per (field, row) and sends only the rows it does not
know through the net.

The numbers stay those of one forward over the whole window: on the CPU, a matmul of 16 rows or
more gives every row the same bits whatever the other rows are (below 16 torch takes another
kernel), so rows are computed at least ``MIN_ROWS`` at a time, padded with repeats.
``tests/test_speedups.py`` checks both that property and whole runs with the cache on and off.
On a GPU the kernel may depend on the batch's size, so there a run with the cache can differ in
the last bits from one without it; the same seed still gives the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

MIN_ROWS = 16  # the smallest batch whose rows match a larger batch's bit for bit (CPU matmul)


class ReplayUtilities:
    """``u`` of ``replay.gather(field, rows)`` for the replay's fields ``x`` and ``x2``."""

    def __init__(
        self,
        replay,
        utilities: Callable[[torch.Tensor], torch.Tensor],
        parameters: list[torch.Tensor],
        device: torch.device,
        fields: tuple[str, ...] = ("x", "x2"),
    ):
        self.replay, self.utilities, self.device = replay, utilities, device
        # the SE-Net's weights: an in-place edit or a load bumps their version counters, and
        # everything remembered is dropped (optimizer steps do not: the owner calls forget())
        self.parameters = list(parameters)
        self._versions = self._weights_version()
        capacity = replay.config.capacity
        self.known = {f: np.zeros(capacity, dtype=bool) for f in fields}
        self.values: dict[str, torch.Tensor | None] = {f: None for f in fields}
        self.asked = self.computed = 0  # states asked for / sent through the net since forget()

    def forget(self) -> None:
        """The replay was written or the SE-Net learned: nothing remembered holds any more."""
        for known in self.known.values():
            known[:] = False
        self.asked = self.computed = 0

    def _weights_version(self) -> tuple[int, ...]:
        return tuple(p._version for p in self.parameters)

    def __call__(self, field: str, rows: np.ndarray) -> torch.Tensor:
        """``SE-Net(replay.gather(field, rows))`` for a flat array of rows, ``(len(rows), U)``."""
        versions = self._weights_version()
        if versions != self._versions:
            self.forget()
            self._versions = versions
        known = self.known[field]
        new = np.unique(rows[~known[rows]])
        self.asked += rows.size
        if new.size:
            self.computed += new.size
            batch = new if new.size >= MIN_ROWS else np.resize(new, MIN_ROWS)
            x = torch.as_tensor(self.replay.gather(field, batch), device=self.device)
            u = self.utilities(x)[: new.size]
            if self.values[field] is None:
                self.values[field] = u.new_empty((known.size, u.shape[-1]))
            self.values[field][torch.as_tensor(new, device=self.device)] = u
            known[new] = True
        return self.values[field][torch.as_tensor(rows, device=self.device)]

    @property
    def reuse(self) -> float:
        """The share of asked-for states that did not need the net since ``forget()``."""
        return 1.0 - self.computed / self.asked if self.asked else 0.0
