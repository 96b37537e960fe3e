"""The SE-Net's utilities of replay rows, remembered while neither the net nor the rows change.

Within an episode the SE-Net is fixed (it learns at the episode's start) and the replay only grows
at its end, yet every agent update runs the net over the states of 64 n-step windows (6 states a
row at n = 5, twice per env step). Those windows meet the same rows again and again: about 75% of
the states an episode asks for were asked before in that episode at 5,000 replay rows, about a
quarter at 50,000 (the ``se_cache_reuse`` metric). ``ReplayUtilities`` keeps ``u`` per (field,
row) and sends only the rows it does not know through the net, the new rows of an update's
fields in one forward.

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
        self._stamp = np.zeros(capacity, dtype=np.int64)  # scratch for dropping repeated rows
        self.asked = self.computed = 0  # states asked for / sent through the net since forget()

    def forget(self) -> None:
        """The replay was written or the SE-Net learned: nothing remembered holds any more."""
        for known in self.known.values():
            known[:] = False
        self.asked = self.computed = 0

    def _weights_version(self) -> tuple[int, ...]:
        return tuple(p._version for p in self.parameters)

    def __call__(self, *requests: tuple[str, np.ndarray]) -> list[torch.Tensor]:
        """``SE-Net(replay.gather(field, rows))`` for each ``(field, rows)`` (flat row arrays), as
        ``(len(rows), U)`` tensors. The rows no field knows yet go through the net together, in
        one forward (one call's overhead and the better efficiency of a larger batch)."""
        versions = self._weights_version()
        if versions != self._versions:
            self.forget()
            self._versions = versions
        if len({field for field, _ in requests}) != len(requests):
            raise ValueError("ReplayUtilities: ask for each field once (join its rows)")
        new = {}
        for field, rows in requests:
            new[field] = self._distinct(rows[~self.known[field][rows]])
            self.asked += rows.size
        n_new = sum(rows.size for rows in new.values())
        if n_new:
            self.computed += n_new
            states = np.concatenate([self.replay.gather(f, rows) for f, rows in new.items()])
            if n_new < MIN_ROWS:
                states = np.resize(states, (MIN_ROWS, *states.shape[1:]))
            u = self.utilities(torch.as_tensor(states, device=self.device))
            start = 0
            for field, rows in new.items():
                if not rows.size:
                    continue
                if self.values[field] is None:
                    self.values[field] = u.new_empty((self.known[field].size, u.shape[-1]))
                part = u[start : start + rows.size]
                if _numpy_view(part) is not None:
                    _numpy_view(self.values[field])[rows] = _numpy_view(part)
                else:
                    self.values[field][torch.as_tensor(rows, device=self.device)] = part
                self.known[field][rows] = True
                start += rows.size
        return [self._remembered(field, rows) for field, rows in requests]

    def _distinct(self, rows: np.ndarray) -> np.ndarray:
        """``rows`` without repeats (in no particular order: a row's u does not depend on the
        other rows of its batch)."""
        order = np.arange(rows.size)
        self._stamp[rows] = order  # a repeated row keeps its last position
        return rows[self._stamp[rows] == order]

    def _remembered(self, field: str, rows: np.ndarray) -> torch.Tensor:
        values = self.values[field]
        view = _numpy_view(values)
        if view is not None:
            return torch.from_numpy(view[rows])
        return values[torch.as_tensor(rows, device=self.device)]

    @property
    def reuse(self) -> float:
        """The share of asked-for states that did not need the net since ``forget()``."""
        return 1.0 - self.computed / self.asked if self.asked else 0.0


def _numpy_view(t: torch.Tensor) -> np.ndarray | None:
    """A numpy view of a CPU float tensor's memory, else None. On the CPU a fancy index of a few
    hundred rows through numpy costs a fifth of torch's ``index`` / ``index_put_``; the values
    are the same bits either way."""
    if t.device.type != "cpu" or t.dtype not in (torch.float32, torch.float64):
        return None
    return t.numpy()
