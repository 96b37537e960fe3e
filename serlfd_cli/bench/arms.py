"""How the bench times things: arms, run side by side in rounds, compared round by round.

An arm is one thing being timed. ``prepare()`` is untimed (setup, pretraining, random steps);
``chunk(n)`` runs about ``n`` env steps and records (steps, wall seconds, CPU seconds). The
sections build arms (``throughput``, ``floor``, ``env``, ``tracking``) and hand them to
``interleave``, which gives each arm one chunk per round in an order rotating from round to round,
so that a slow spell of the shared machine hits every arm alike. ``time_ratio`` compares two arms:
the median over rounds of their time-per-step ratio in the same round.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .settings import Settings


class Arm:
    name = "arm"

    def __init__(self) -> None:
        self.steps = 0
        self.seconds = 0.0  # wall clock: what the comparisons use
        # CPU time of the process while the arm runs (only one arm runs at a time)
        self.cpu_seconds = 0.0
        self.rounds: list[tuple[int, float, float]] = []  # (steps, wall, cpu) of each chunk
        self.prepare_seconds = 0.0
        self.extra: dict[str, Any] = {}
        self._chunk_cpu: float | None = None  # set by _chunk when it measures CPU itself

    def prepare(self) -> None:
        t0 = time.perf_counter()
        self._prepare()
        self.prepare_seconds = time.perf_counter() - t0

    def _prepare(self) -> None:
        pass

    def chunk(self, n: int) -> None:
        self._chunk_cpu = None
        c0 = time.process_time()
        steps, seconds = self._chunk(n)
        cpu = time.process_time() - c0 if self._chunk_cpu is None else self._chunk_cpu
        self.steps += steps
        self.seconds += seconds
        self.cpu_seconds += cpu
        self.rounds.append((steps, seconds, cpu))

    def _chunk(self, n: int) -> tuple[int, float]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else float("nan")

    @property
    def s_per_step(self) -> float:
        return self.seconds / self.steps if self.steps else float("nan")

    @property
    def cpu_s_per_step(self) -> float:
        return self.cpu_seconds / self.steps if self.steps else float("nan")

    def summary(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "seconds": self.seconds,
            "steps_per_s": self.steps_per_s,
            "ms_per_step": 1e3 * self.s_per_step,
            "cpu_seconds": self.cpu_seconds,
            "cpu_ms_per_step": 1e3 * self.cpu_s_per_step,
            "prepare_seconds": self.prepare_seconds,
            **self.extra,
        }


def time_ratio(a: Arm, b: Arm, cpu: bool = False) -> float:
    """Time per step of ``a`` over ``b``: the median over rounds of the two arms' ratio in the same
    round (robust to a round disturbed by another job on the shared machine)."""
    k = 2 if cpu else 1
    per_round = [
        (ra[k] / ra[0]) / (rb[k] / rb[0])
        for ra, rb in zip(a.rounds, b.rounds, strict=True)
        if ra[0] and rb[0] and rb[k] > 0
    ]
    return float(np.median(per_round)) if per_round else float("nan")


def sum_ratio(a: Arm, parts: list[tuple[float, Arm]], cpu: bool = False) -> float:
    """Time per step of ``a`` over a floor built of other arms, ``sum(weight * arm)`` of their
    times per step in the same round (``[(1, sb3), (1, td3fd_floor), (-1, plain_floor)]``: SB3
    plus the extra math TD3fD does): the median over rounds, as ``time_ratio``."""
    k = 2 if cpu else 1
    per_round = []
    for i, ra in enumerate(a.rounds):
        rows = [arm.rounds[i] for _, arm in parts]
        if not ra[0] or any(not r[0] for r in rows):
            continue
        floor = sum(w * r[k] / r[0] for (w, _), r in zip(parts, rows, strict=True))
        if floor > 0:
            per_round.append((ra[k] / ra[0]) / floor)
    return float(np.median(per_round)) if per_round else float("nan")


def ratio_numbers(a: Arm, b: Arm) -> dict[str, Any]:
    k = [
        (ra[1] / ra[0]) / (rb[1] / rb[0])
        for ra, rb in zip(a.rounds, b.rounds, strict=True)
        if ra[0] and rb[0]
    ]
    return {
        "per_round_ratios": k,
        "ratio_of_totals": a.s_per_step / b.s_per_step,
        "cpu_ratio_of_totals": a.cpu_s_per_step / b.cpu_s_per_step,
    }


def interleave(arms: list[Arm], s: Settings, log) -> None:
    for arm in arms:
        log(f"  preparing {arm.name} ...")
        arm.prepare()
        log(f"  prepared {arm.name} in {arm.prepare_seconds:.1f} s")
    for rep in range(s.reps):
        order = arms[rep % len(arms) :] + arms[: rep % len(arms)]
        for arm in order:
            arm.chunk(s.chunk)
        log(
            f"  round {rep + 1}/{s.reps}: "
            + ", ".join(f"{a.name} {a.steps_per_s:.1f}/s" for a in arms)
        )
    for arm in arms:
        arm.close()
