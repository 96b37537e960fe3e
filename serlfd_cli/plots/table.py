"""The results table: final scores per (domain, agent, variant), beside the paper's reading.

Definitions (one group = the runs of one domain, agent and variant; one run per seed):

- **final score** of a run: its ``score_100`` (mean of its last 100 training-episode scores) at
  ``final_episode``, the last episode that *every* run of the group reached, so seeds that ran
  different lengths are compared at the same point.
- **mean**, **std**: over the group's runs; std is the sample std (ddof=1), NaN for one run.
- **IQM** (interquartile mean) and its **95 % CI**: rliable's ``aggregate_iqm`` and stratified
  bootstrap (``serlfd_cli.studies.stats.arm_stats``; Agarwal et al. 2021). The IQM trims
  ``floor(n/4)`` runs from each end, so with 3 seeds it is the mean, and a bootstrap interval of
  3 seeds lies within their range: the table prints n beside it.
- **paper**: the approximate final score read off the paper's figure (its Fig. 3,
  ``paper_final_scores()``); NaN where the paper gives none (Pacman).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pandas as pd

from serlfd_cli.plots.data import (
    agent_title,
    aligned,
    domain_title,
    panel_keys,
    require_columns,
    variant_keys,
    variant_label,
)
from serlfd_cli.studies.stats import BOOTSTRAP_REPS, BOOTSTRAP_SEED, arm_stats

# Approximate final scores read off the paper's Fig. 3 (each domain's
# ``paper_panels``), in this order of variants.
_PAPER_VARIANTS = ("rlfd", "se", "se-nu", "se-nrs", "gan-gcl")


def paper_final_scores() -> dict[tuple[str, str, str], float]:
    """(domain, agent, variant) -> the paper's final score, for every registered domain."""
    from serlfd_cli.envs import DOMAINS

    return {
        (domain, agent, variant): value
        for domain, spec in DOMAINS.items()
        for agent, row in spec.paper_panels.items()
        if row is not None
        for variant, value in zip(_PAPER_VARIANTS, row, strict=True)
    }


TABLE_COLUMNS = [
    "domain",
    "agent",
    "variant",
    "label",
    "n_seeds",
    "final_episode",
    "mean",
    "std",
    "iqm",
    "iqm_low",
    "iqm_high",
    "paper",
]


def final_scores(group: pd.DataFrame) -> tuple[int, pd.Series]:
    """(final_episode, score_100 of each run there) for one group; see the module docstring."""
    wide = aligned(group, "score_100")
    if wide.empty:
        return -1, pd.Series(dtype=float)
    last = int(wide.index.max())
    return last, wide.loc[last]


def results_table(df: pd.DataFrame) -> pd.DataFrame:
    """Final scores per (domain, agent, variant) from ``load_histories`` output.

    Columns ``TABLE_COLUMNS``: domain, agent, variant, label (``TD3fD+SE``), n_seeds,
    final_episode, mean, std, iqm, iqm_low, iqm_high, paper. Rows in the paper's panel order, then
    variant order. Groups whose runs share no episode are left out.
    """
    require_columns(df, ["domain", "agent", "variant", "run_id", "episode", "score_100"], "table")
    rows = []
    paper = paper_final_scores()
    for domain, agent in panel_keys(df):
        panel = df[(df["domain"] == domain) & (df["agent"] == agent)]
        for variant in variant_keys(panel["variant"].unique()):
            episode, scores = final_scores(panel[panel["variant"] == variant])
            if scores.empty:
                continue
            x = scores.to_numpy(dtype=float)
            arm = arm_stats(x)
            rows.append(
                {
                    "domain": domain,
                    "agent": agent,
                    "variant": variant,
                    "label": variant_label(variant, agent),
                    "n_seeds": arm.n,
                    "final_episode": episode,
                    "mean": arm.mean,
                    "std": arm.std,
                    "iqm": arm.iqm,
                    "iqm_low": arm.iqm_low,
                    "iqm_high": arm.iqm_high,
                    "paper": paper.get((domain, agent, variant), float("nan")),
                }
            )
    return pd.DataFrame(rows, columns=TABLE_COLUMNS)


def _num(value: float, digits: int = 2) -> str:
    return (
        "–"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else f"{value:.{digits}f}"
    )


def to_markdown(table: pd.DataFrame) -> str:
    """A readable Markdown table: ours (mean ± std, IQM, 95 % CI) with the paper's value beside."""
    head = [
        "Domain",
        "Agent",
        "Variant",
        "Seeds (n)",
        "Final episode",
        "Mean ± std",
        "IQM [95% CI]",
        "Paper (≈)",
    ]
    align = ["---", "---", "---", "--:", "--:", "--:", "--:", "--:"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(align) + "|"]
    for r in table.itertuples(index=False):
        std = "" if math.isnan(r.std) else f" ± {r.std:.2f}"
        paper = "–" if math.isnan(r.paper) else f"~{r.paper:g}"
        cells = [
            domain_title(r.domain),
            agent_title(r.agent),
            r.label,
            str(r.n_seeds),
            str(r.final_episode),
            f"{_num(r.mean)}{std}",
            f"{_num(r.iqm)} [{_num(r.iqm_low)}, {_num(r.iqm_high)}]",
            paper,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    notes = [
        "",
        "Final score: each seed's 100-episode mean score at the last episode all seeds of the row "
        "reached. Std: sample std over seeds. IQM and its 95% CI: rliable's interquartile mean "
        f"and stratified bootstrap ({BOOTSTRAP_REPS:,} resamples, seed {BOOTSTRAP_SEED}); with 3 "
        "seeds the IQM is the mean and the interval lies within the seeds' range. Paper: read "
        "off its Fig. 3; – where it gives no number.",
    ]
    early = [
        (r.label, r.final_episode, budget)
        for r in table.itertuples(index=False)
        if (budget := _paper_budget(r.domain, r.agent)) is not None and r.final_episode < budget
    ]
    if early:
        ends = sorted({episode for _, episode, _ in early})
        budgets = sorted({budget for _, _, budget in early})
        span = f"{ends[0]:,}" if len(ends) == 1 else f"{ends[0]:,} to {ends[-1]:,}"
        notes += [
            "",
            f"Caveat: {_which_rows(len(early), len(table))} at episode {span}, before the "
            f"{' or '.join(f'{b:,}' for b in budgets)} episodes the paper trained for (a smoke "
            "or quick profile, or runs still going). Their scores are early-training numbers: "
            "they cannot be set against the paper's column, whose scores are read at the end "
            "of its budget.",
        ]
    return "\n".join(lines + notes) + "\n"


def _which_rows(early: int, rows: int) -> str:
    """``the row ends``, ``all 3 rows end``, ``2 of these 3 rows end``."""
    if rows == 1:
        return "the row ends"
    if early == rows:
        return f"all {rows} rows end"
    return f"{early} of these {rows} rows {'ends' if early == 1 else 'end'}"


def _paper_budget(domain: str, agent: str) -> int | None:
    """The episodes the paper trained ``domain`` with ``agent`` for: ``train.episodes`` of the
    paper profile of its shipped recipe (read as YAML, so the table imports no torch); None
    without a recipe."""
    import yaml

    folder = Path(os.environ.get("SERLFD_RECIPES", Path(__file__).resolve().parents[2] / "recipes"))
    try:
        data = yaml.safe_load((folder / f"{domain}_{agent}.yaml").read_text())
        paper = (data.get("profiles") or {}).get("paper") or {}
        return int(paper.get("train.episodes", data["train"]["episodes"]))
    except (OSError, ValueError, TypeError, KeyError, AttributeError, yaml.YAMLError):
        return None


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def write_table(table: pd.DataFrame, out_stem: Path | str) -> list[Path]:
    """Write ``<out_stem>.md`` (``to_markdown``) and ``<out_stem>.csv`` (every column, full
    precision); returns the two paths."""
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    md = out_stem.with_name(f"{out_stem.name}.md")
    csv = out_stem.with_name(f"{out_stem.name}.csv")
    _atomic_write(md, to_markdown(table))
    _atomic_write(csv, table.to_csv(index=False))
    return [md, csv]
