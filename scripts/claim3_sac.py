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
GROUPS = {
    "rlfd": ("rlfd", []),
    "se": ("se", []),
    "se-q1e-6": ("se", ["sac.log_q_epsilon=1e-6"]),
    # planned after the first Push-Simple runs (issue 16 note): log q floored at -10
    "se-logq-floor": ("se", ["sac.log_q_min=-10"]),
}
# The order runs start in: the pair the verdict rests on (SACfD, SACfD+SE with the fix) on both
# domains first, then the paper-literal q, then the log-q floor; a session that stops partway
# leaves the most important comparisons finished.
ORDER = [
    ("robot-push-simple", ("rlfd", "se")),
    ("robot-push", ("rlfd", "se")),
    ("robot-push-simple", ("se-q1e-6",)),
    ("robot-push", ("se-q1e-6",)),
    ("robot-push-simple", ("se-logq-floor",)),
    ("robot-push", ("se-logq-floor",)),
]
CELLS = [
    (domain, GROUPS[label][0], label, GROUPS[label][1], seed, "quick")
    for domain, labels in ORDER
    for seed in SEEDS.split(",")
    for label in labels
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
