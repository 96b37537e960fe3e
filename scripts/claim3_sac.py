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
  stored actions down to -6,000 as the policy narrows);
- ``rlfd-stepcost``: SACfD with a constant reward per step equal to the mean shaping of the fixed
  +SE runs on Push (claim 1's control, measured when the runs start), and seeds 11, 12, 13 of
  ``rlfd`` and ``se`` on Push: the two checks the README fixed after the first grid.

    python scripts/claim3_sac.py run       # the grid (rerun after a kill: finished runs skip)
    python scripts/claim3_sac.py report    # results/claim3-sac/, in the format of results/claim1/

The report also writes ``histories.csv.gz`` (every finished run, episode by episode), which is
committed: on a fresh checkout ``run`` starts only the runs it lacks and ``report`` draws them all.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import claim1  # scripts/claim1.py: run_cells
import claim1_report  # scripts/claim1_report.py: the tables and figures
import pandas as pd

from serlfd_cli.plots.data import DISCRIMINATOR_METRICS

OUT = Path("results/claim3-sac")
# Every finished run's per-episode metrics, committed: the store is not (it stays on the machine
# that ran the grid), so a fresh checkout reports from this and runs only what it lacks.
HISTORIES = OUT / "histories.csv.gz"
KEY = ["domain", "variant", "seed"]  # one run: variant holds the run's label (load_histories)
GUARDS = [
    *DISCRIMINATOR_METRICS,
    "se_heldout_auc",
    "se_explanation_accuracy",
    "shaping_success",
    "shaping_failure",
    "se_u_abs_mean",
]

SEEDS = "777,92,450"
SEED_LIST = [int(seed) for seed in SEEDS.split(",")]
NEW_SEEDS = "11,12,13"  # fixed in the README after the first grid, seen by nothing before
NEW_SEED_LIST = [int(seed) for seed in NEW_SEEDS.split(",")]
NEW_OUT = OUT / "new-seeds"  # SACfD and fixed +SE on Push: seeds 11-13 alone, and all six pooled


def push_step_cost() -> list[str]:
    """``train.step_cost`` = the mean shaping per agent update over every episode of the fixed
    +SE runs on Push (as claim 1's ``measured_shaping`` for TD3), measured when a run starts."""
    _, df = histories()
    se = df[(df.domain == "robot-push") & (df.variant == "se") & df.seed.isin(SEED_LIST)]
    if se.empty or se.shaping_batch.isna().all():
        raise SystemExit("no finished fixed +SE runs on robot-push: run the grid's first cells")
    cost = float(se.shaping_batch.mean())
    print(f"step cost = mean shaping of the fixed +SE Push runs = {cost:.5f}", flush=True)
    return [f"train.step_cost={cost:.5f}"]


GROUPS = {
    "rlfd": ("rlfd", []),
    "se": ("se", []),
    "se-q1e-6": ("se", ["sac.log_q_epsilon=1e-6"]),
    # planned after the first Push-Simple runs (issue 16 note): log q floored at -10
    "se-logq-floor": ("se", ["sac.log_q_min=-10"]),
    # fixed in the README after the first grid (its "what would settle it next")
    "rlfd-stepcost": ("rlfd", push_step_cost),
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
    ("robot-push", ("rlfd-stepcost",)),
    ("robot-push", ("rlfd", "se"), NEW_SEEDS),
]
CELLS = [
    (entry[0], GROUPS[label][0], label, GROUPS[label][1], seed, "quick")
    for entry in ORDER
    for seed in (entry[2] if len(entry) > 2 else SEEDS).split(",")
    for label in entry[1]
]


def recorded() -> pd.DataFrame:
    """The committed record ``histories.csv.gz`` (empty when there is none)."""
    if not HISTORIES.exists():
        return pd.DataFrame(columns=["domain", "variant", "seed"])
    return pd.read_csv(HISTORIES)


def histories() -> tuple[str, pd.DataFrame]:
    """The tracking URI and every finished run of this grid: the store's, plus the runs that only
    the committed record holds (those of an earlier checkout, whose store is gone)."""
    uri, df = claim1_report.load("sac")
    df = df[df.variant.isin(GROUPS)]
    in_store = set(df[KEY].itertuples(index=False, name=None))
    old = recorded()
    old = old[[key not in in_store for key in old[KEY].itertuples(index=False, name=None)]]
    return uri, pd.concat([df, old], ignore_index=True) if len(old) else df


def pending_cells() -> list:
    """CELLS less those the committed record already holds (ablate skips the store's own)."""
    done = set(recorded()[KEY].itertuples(index=False, name=None))
    return [c for c in CELLS if (c[0], c[2], int(c[4])) not in done]


def discriminator_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per run, the discriminator's training-batch guards at the start (episodes 1-100) and the
    end (the last 100 episodes): loss, mean logit per class, large-logit share, log q range,
    and claim 1's diagnostics (held-out AUC, explanation accuracy, shaping per class, mean |u|)."""
    rows = []
    for (domain, label, seed), run in df.groupby(KEY):
        if run[GUARDS].isna().all().all():
            continue  # SACfD has no discriminator
        last = run.episode.max()
        for window, part in (
            ("first100", run[run.episode <= 100]),
            ("last100", run[run.episode > last - 100]),
        ):
            row = {"domain": domain, "label": label, "seed": seed, "window": window}
            row |= {g: part[g].mean() for g in GUARDS}
            row["se_log_q_min"], row["se_log_q_max"] = (
                part.se_log_q_min.min(),
                part.se_log_q_max.max(),
            )
            rows.append(row)
    return pd.DataFrame(rows)


def report() -> None:
    uri, df = histories()
    OUT.mkdir(parents=True, exist_ok=True)
    keep = [c for c in df.columns if not df[c].isna().all()]
    # mtime 0: the same histories give the same bytes, so a rerun of the report leaves no diff
    gzip = {"method": "gzip", "mtime": 0}
    df[keep].to_csv(HISTORIES, index=False, float_format="%.6g", compression=gzip)
    # the grid's seeds; the new Push seeds are reported on their own (NEW_OUT) and pooled
    main = df[df.seed.isin(SEED_LIST)]
    pairs = [("se", "rlfd"), ("se-q1e-6", "rlfd"), ("se", "se-q1e-6"), ("se-logq-floor", "rlfd")]
    pairs += [("se-logq-floor", "se"), ("rlfd-stepcost", "rlfd"), ("se", "rlfd-stepcost")]
    claim1_report.write_tables(main, OUT, pairs)
    claim1_report.write_figures(main, OUT)
    push = df[(df.domain == "robot-push") & df.variant.isin(["rlfd", "se"])]
    fresh = push[push.seed.isin(NEW_SEED_LIST)]
    if not fresh.empty:
        new, pool = f"-seeds{NEW_SEED_LIST[0]}-{NEW_SEED_LIST[-1]}", f"-{push.seed.nunique()}seeds"
        fresh = fresh.assign(variant=fresh.variant + new)
        pooled = push.assign(variant=push.variant + pool)
        both = pd.concat([fresh, pooled], ignore_index=True)
        pairs = [(f"se{new}", f"rlfd{new}"), (f"se{pool}", f"rlfd{pool}")]
        claim1_report.write_tables(both, NEW_OUT, pairs)
        claim1_report.write_figures(both, NEW_OUT)
    from serlfd_cli.plots.curves import save_figure
    from serlfd_cli.plots.diagnostics import DISCRIMINATOR_PANELS, plot_diagnostics

    for domain in sorted(set(main.domain)):
        here = main[(main.domain == domain) & ~main.variant.str.startswith("rlfd")]
        if here.empty:
            continue
        fig = plot_diagnostics(here, smooth=10, panels=DISCRIMINATOR_PANELS, title="Discriminator")
        save_figure(fig, OUT / f"discriminator_{domain}")
    table = discriminator_table(df)
    table.to_csv(OUT / "discriminator.csv", index=False, float_format="%.4g")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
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
    claim1.run_cells(pending_cells())


if __name__ == "__main__":
    main()
