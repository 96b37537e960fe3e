"""Session-wide reporting: how many fuzz examples ran, and with what outcome (see fuzzing.py)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import fuzzing  # noqa: E402

_OUTCOMES: dict[str, str] = {}


def pytest_runtest_logreport(report) -> None:
    if "fuzz" in report.keywords and (report.when == "call" or report.outcome != "passed"):
        _OUTCOMES[report.nodeid] = report.outcome


def pytest_terminal_summary(terminalreporter) -> None:
    if not fuzzing.TRIED:
        return
    counts = ", ".join(f"{target} {n:,}" for target, n in sorted(fuzzing.TRIED.items()))
    failed = sorted(node for node, outcome in _OUTCOMES.items() if outcome == "failed")
    outcome = (
        f"{len(failed)} of {len(_OUTCOMES)} property tests FAILED ({', '.join(failed)}); "
        "hypothesis printed the falsifying example above"
        if failed
        else f"all {len(_OUTCOMES)} property tests passed"
    )
    terminalreporter.write_line(
        f"fuzz: {sum(fuzzing.TRIED.values()):,} examples ({counts}); {outcome}"
    )
