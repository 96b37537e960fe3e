"""Claim 3 for SAC (issue 16): SACfD against SACfD+SE once SAC's q(a|s) is sound at the bounds.

On Push-Simple and Push, seeds 777, 92, 450, the quick profile (1,000 episodes at the paper's
settings), four groups per domain, two runs at a time, every run tracked and resumable:

- ``rlfd``: SACfD (it never evaluates q, so the fix cannot touch it);
- ``se``: SACfD+SE with stored actions clipped 1e-3 inside the bounds (``sac.log_q_epsilon``,
  the default);
- ``se-q1e-6``: SACfD+SE as the first build ran it (clipped 1e-6 inside: log q of a keyboard
  action about -17), the blown-up discriminator of issue 16;
- ``se-logq-floor``: SACfD+SE with the discriminator's log q floored at -10 (``sac.log_q_min``),
  added once the first Push-Simple runs showed the 1e-3 clip alone still blows up (log q of
  stored actions down to -6,000 as the policy narrows).

    python scripts/claim3_sac.py run       # the grid (rerun after a kill: finished runs skip)
    python scripts/claim3_sac.py report    # results/claim3-sac/, in the format of results/claim1/
"""

from __future__ import annotations

import argparse
from pathlib import Path

import claim1  # scripts/claim1.py: run_cells
import claim1_report  # scripts/claim1_report.py: the tables and figures

OUT = Path("results/claim3-sac")

SEEDS = "777,92,450"
CELLS = [
    (domain, variant, label, overrides, SEEDS, "quick")
    for domain in ("robot-push-simple", "robot-push")
    for variant, label, overrides in (
        ("rlfd", "rlfd", []),
        ("se", "se", []),
        ("se", "se-q1e-6", ["sac.log_q_epsilon=1e-6"]),
        # planned after the first Push-Simple runs (issue 16 note): log q floored at -10
        ("se", "se-logq-floor", ["sac.log_q_min=-10"]),
    )
]


def report() -> None:
    uri, df = claim1_report.load("sac")
    pairs = [("se", "rlfd"), ("se-q1e-6", "rlfd"), ("se", "se-q1e-6"), ("se-logq-floor", "rlfd")]
    claim1_report.write_tables(df, OUT, pairs)
    claim1_report.write_figures(df, OUT)
    claim1_report.explanation_figures(
        uri, OUT, "sac", {"se": "fixed", "se-q1e-6": "q1e-6", "se-logq-floor": "logq-floor"}
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("stage", choices=["run", "report"])
    if parser.parse_args().stage == "report":
        report()
        return
    claim1.AGENT = "sac"
    claim1.run_cells(CELLS)


if __name__ == "__main__":
    main()
