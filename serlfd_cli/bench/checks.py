"""The targets and one comparison's verdict: a ratio against its target, as a line and as JSON.

The targets are those of issue 14, re-based by issue 26 where the measured work rules the old
ones out: lines 1 and 2 against a floor that does TD3fD's own math (not plain TD3's: 1.30x the
matmul work), line 3 late in a run over the SE-Net's own multiply-adds, line 5 at 3%. Every
section reads them from here; every line says what it compares, in words (``Check.compares``).
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from typing import Any

SB3_TARGET = 1.10  # ours over SB3's TD3 plus TD3fD's extra math, time per step, at most
FLOOR_TARGET = 1.10  # ours over bare env steps + our TD3fD update, time per step, at most
SE_TARGET = 1.15  # +SE over without, early in a run, time per step, at most
SE_LATE_TARGET = 1.05  # +SE late over without + the SE-Net's own math, time per step, at most
ENV_TARGET = 1.3  # env.step over its raw IK + physics, time per step, at most
TRACKING_TARGET = 1.03  # tracking on over off at the recipe's rerun_every, time per step, at most
MEMORY_TARGET_GIB = 2.0  # peak resident memory with full buffers, at most
FRAMES_TARGET = 0.25  # Pacman's buffers with shared frame planes over whole rows, bytes, at most
LATE_REPLAY_ROWS = 50_000  # the replay of the "later in a run" +SE arms


@dataclass
class Check:
    key: str
    title: str
    ratio: float | None
    target: float
    direction: str  # "min" (ratio >= target) or "max" (ratio <= target)
    detail: str
    numbers: dict[str, Any]
    skipped: str | None = None
    unit: str = "x"
    cpu_ratio: float | None = None  # the same ratio from CPU time (informative)
    compares: str = ""  # what over what, in words (printed under the line)

    @property
    def passed(self) -> bool | None:
        if self.skipped or self.ratio is None or not math.isfinite(self.ratio):
            return None
        if not math.isfinite(self.target):  # an informative line
            return None
        return self.ratio >= self.target if self.direction == "min" else self.ratio <= self.target

    def line(self) -> str:
        """The verdict line, and under it what the ratio compares (wrapped, indented)."""
        return self._verdict() + "".join(f"\n    {t}" for t in textwrap.wrap(self.compares, 92))

    def _verdict(self) -> str:
        if self.skipped:
            return f"{self.title:<52} SKIPPED  ({self.skipped})"
        op = ">=" if self.direction == "min" else "<="
        verdict = {True: "PASS", False: "FAIL", None: "INFO"}[self.passed]
        u = self.unit
        cpu = f"{self.cpu_ratio:6.3f}x" if self.cpu_ratio is not None else " " * 7
        target = f"target {op} {self.target:.2f}{u:<3}" if math.isfinite(self.target) else " " * 17
        return f"{self.title:<52} {self.ratio:6.3f}{u:<3} {cpu}  {target} {verdict}   {self.detail}"

    def as_json(self) -> dict[str, Any]:
        return {
            "title": self.title,
            "compares": self.compares,
            "cpu_ratio": self.cpu_ratio,
            "ratio": self.ratio,
            "target": self.target if math.isfinite(self.target) else None,
            "unit": self.unit,
            "target_rule": f"ratio {'>=' if self.direction == 'min' else '<='} target",
            "passed": self.passed,
            "skipped": self.skipped,
            "detail": self.detail,
            **self.numbers,
        }
