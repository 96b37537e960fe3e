"""The results table: final scores per (domain, agent, variant), beside the paper's reading.

Definitions (one group = the runs of one domain, agent and variant; one run per seed):

- **final score** of a run: its ``score_100`` (mean of its last 100 training-episode scores) at
  ``final_episode``, the last episode that *every* run of the group reached, so seeds that ran
  different lengths are compared at the same point.
- **mean**, **std**: over the group's runs; std is the sample std (ddof=1), NaN for one run.
- **IQM** (interquartile mean): the mean of the middle 50 % of the final scores, computed as a
  trimmed mean that cuts 25 % of the probability mass from each end *with fractional weights*:
  sorted score i (of n) covers the quantile interval [i/n, (i+1)/n] and is weighted by its overlap
  with [0.25, 0.75]. With n divisible by 4 this is the usual IQM; with 3 seeds it weights the
  middle seed 1 and the others 0.25 (the integer trim of scipy's ``trim_mean``, which rliable's
  ``aggregate_iqm`` uses, would cut nothing from 3 seeds and return the plain mean). One seed: the
  score itself; two seeds: their mean.
- **95 % CI**: percentile bootstrap of the mean over runs: 10,000 resamples of the n final
  scores with replacement, the 2.5th and 97.5th percentiles of the resampled means. Each group uses
  a fresh ``numpy.random.default_rng(BOOTSTRAP_SEED)``, so the table is reproducible and a group's
  interval does not depend on which other groups are in the table. One run: the interval is that
  score.
- **paper**: the approximate final score read off the paper's figure (SPEC section 8,
  ``paper_final_scores()``); NaN where the paper gives none (Pacman).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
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

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20240220
CI_LEVEL = 0.95

# SPEC section 8: approximate final scores read off the paper's Fig. 3 (each domain's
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
    "ci_low",
    "ci_high",
    "paper",
]


def interquartile_mean(values: np.ndarray) -> float:
    """Mean of the middle 50 % with fractional weights at the quartiles (see the module docstring)."""
    x = np.sort(np.asarray(values, dtype=float).ravel())
    n = x.size
    if n == 0:
        return float("nan")
    lo = np.arange(n) / n
    hi = (np.arange(n) + 1) / n
    weights = np.clip(np.minimum(hi, 0.75) - np.maximum(lo, 0.25), 0.0, None)
    return float(np.sum(weights * x) / np.sum(weights))


def bootstrap_ci(
    values: np.ndarray,
    resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = CI_LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the mean (see the module docstring)."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        return float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    # Resampled means lie in [min, max]; clip the last-ulp noise of averaging equal values.
    # The interval always holds the sample mean (all-equal scores: a zero-width interval at it).
    low, high = np.clip([low, high], x.min(), x.max())
    mean = x.mean()
    return float(min(low, mean)), float(max(high, mean))


def bootstrap_difference_ci(
    a: np.ndarray,
    b: np.ndarray,
    resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = CI_LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float, float]:
    """``mean(a) - mean(b)`` and its percentile-bootstrap interval, each group resampled with
    replacement on its own (the runs of two variants are independent)."""
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    da = a[rng.integers(0, a.size, size=(resamples, a.size))].mean(axis=1)
    db = b[rng.integers(0, b.size, size=(resamples, b.size))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(da - db, [tail, 100.0 - tail])
    return float(a.mean() - b.mean()), float(low), float(high)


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
    final_episode, mean, std, iqm, ci_low, ci_high, paper. Rows in the paper's panel order, then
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
            low, high = bootstrap_ci(x)
            rows.append(
                {
                    "domain": domain,
                    "agent": agent,
                    "variant": variant,
                    "label": variant_label(variant, agent),
                    "n_seeds": int(x.size),
                    "final_episode": episode,
                    "mean": float(x.mean()),
                    "std": float(x.std(ddof=1)) if x.size > 1 else float("nan"),
                    "iqm": interquartile_mean(x),
                    "ci_low": low,
                    "ci_high": high,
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
        "Seeds",
        "Final episode",
        "Mean ± std",
        "IQM",
        "95% CI (bootstrap)",
        "Paper (≈)",
    ]
    align = ["---", "---", "---", "--:", "--:", "--:", "--:", ":-:", "--:"]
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
            _num(r.iqm),
            f"[{_num(r.ci_low)}, {_num(r.ci_high)}]",
            paper,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    notes = [
        "",
        "Final score: each seed's 100-episode mean score at the last episode all seeds of the row "
        "reached. Std: sample std over seeds. IQM: mean of the middle 50 % of seeds (fractional "
        "trimming). 95% CI: percentile bootstrap of the mean over seeds, "
        f"{BOOTSTRAP_RESAMPLES:,} resamples (seed {BOOTSTRAP_SEED}). Paper: read off its Fig. 3 "
        "(SPEC section 8); – where it gives no number.",
    ]
    return "\n".join(lines + notes) + "\n"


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
