"""Learning curves (the paper's Fig. 3 and its min/max companion).

One panel per (domain, agent) in the paper's order, one curve per variant in the paper's colours:
the mean over seeds of the 100-episode score at each episode, with a lighter band (mean +- std, or
min..max over seeds with ``minmax=True``), a dot on the last point, the legend above the panel.
A panel's y axis spans at least ``MIN_Y_SPAN`` score points: a short run's curves that differ by
1e-4 are drawn as the near-equal lines they are, not stretched over the whole panel.

Figures are built with ``matplotlib.figure.Figure`` directly (no pyplot, no display, nothing kept
alive in pyplot's figure registry).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, MaxNLocator

from serlfd_cli.plots.data import (
    aligned,
    label_colours,
    panel_keys,
    panel_title,
    require_columns,
    variant_keys,
    variant_label,
)

BAND_ALPHA = 0.2
PANEL_SIZE = (4.6, 3.5)  # inches per panel (legend included)
LEGEND_ROW_CHARS = 60  # label characters that fit in one legend row above a panel
MAX_COLUMNS = 3
MIN_Y_SPAN = 1.0  # score points: the least a panel's y axis shows


def curve_stats(group: pd.DataFrame, smooth: int = 1, minmax: bool = False) -> pd.DataFrame:
    """One (domain, agent, variant) group's curve: columns ``mean``, ``low``, ``high``, ``n``
    indexed by episode.

    Seeds are aligned on the episode and only the episodes that *every* seed reached are kept, so
    a seed that stopped early cuts the curve rather than letting the mean jump where seeds drop
    out. ``smooth > 1`` applies a trailing moving average over ``smooth`` episodes to each seed's
    curve first (``min_periods=1``). The band is mean +- std (sample std, ddof=1; 0 for a single
    seed) or, with ``minmax``, the min..max over seeds.
    """
    wide = aligned(group, "score_100")
    if smooth > 1:
        wide = wide.rolling(window=int(smooth), min_periods=1).mean()
    values = wide.to_numpy(dtype=float)
    n = values.shape[1]
    mean = values.mean(axis=1)
    if minmax:
        low, high = values.min(axis=1), values.max(axis=1)
    else:
        std = values.std(axis=1, ddof=1) if n > 1 else np.zeros_like(mean)
        low, high = mean - std, mean + std
    return pd.DataFrame({"mean": mean, "low": low, "high": high, "n": n}, index=wide.index)


def _episode_ticks(x: float, _pos: int) -> str:
    """500, 1k, 1.5k, ... like the paper's axis."""
    if abs(x) >= 1000:
        return f"{x / 1000:g}k"
    return f"{x:g}"


def _base_variants(panel: pd.DataFrame) -> dict[str, str]:
    """Each label's variant, where its runs share one (``base_variant``, from ``load_histories``)."""
    if "base_variant" not in panel.columns:
        return {}
    bases = panel.groupby("variant")["base_variant"].agg(lambda b: set(b.dropna().astype(str)))
    return {label: next(iter(b)) for label, b in bases.items() if len(b) == 1}


def plot_curves(df: pd.DataFrame, minmax: bool = False, smooth: int = 1) -> Figure:
    """The learning-curve figure from ``load_histories`` output.

    Args:
        df: per-episode histories (columns domain, agent, variant, run_id, episode, score_100).
        minmax: band = min..max over seeds instead of mean +- std (the paper's second figure).
        smooth: trailing moving-average window in episodes, applied per seed (1 = none; the
            100-episode score is already a running mean).

    Returns:
        a Figure with one Axes per (domain, agent) present, in the paper's order (Push-Simple TD3,
        Push TD3, Remove-and-Push TD3, Push-Simple SAC, Push SAC, Pacman SQL), titled e.g.
        "Robot-Push-Simple (TD3fD)". Per variant present: a line labelled ``Variant.label_for(agent)``
        (gid ``"<variant>"``) in the variant's colour (``label_colours``: a configuration's
        label gets its own) whose y-data is the mean over seeds on the
        episodes all seeds reached, and a band (gid ``"<variant>:band"``). Curves over seeds of
        different lengths are cut to the shortest (see ``curve_stats``).
    """
    require_columns(df, ["domain", "agent", "variant", "run_id", "episode", "score_100"], "curves")
    if smooth < 1:
        raise ValueError("smooth must be >= 1")
    panels = panel_keys(df)
    ncols = min(MAX_COLUMNS, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(PANEL_SIZE[0] * ncols, PANEL_SIZE[1] * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    band_name = "min/max over seeds" if minmax else "mean ± std over seeds"
    # one colour per label across every panel, so a configuration reads the same everywhere
    colours = label_colours(variant_keys(df["variant"].unique()), _base_variants(df))
    for ax, (domain, agent) in zip(axes.flat, panels, strict=False):
        panel = df[(df["domain"] == domain) & (df["agent"] == agent)]
        n_seeds = []
        for variant in variant_keys(panel["variant"].unique()):
            stats = curve_stats(panel[panel["variant"] == variant], smooth=smooth, minmax=minmax)
            if stats.empty:
                continue
            n_seeds.append(int(stats["n"].iloc[0]))
            x = stats.index.to_numpy(dtype=float)
            colour = colours[variant]
            (line,) = ax.plot(
                x,
                stats["mean"].to_numpy(),
                color=colour,
                lw=1.6,
                label=variant_label(variant, agent),
                gid=variant,
                marker="o",
                markevery=[len(x) - 1],
                markersize=4,
                zorder=3,
            )
            ax.fill_between(
                x,
                stats["low"].to_numpy(),
                stats["high"].to_numpy(),
                color=line.get_color(),
                alpha=BAND_ALPHA,
                linewidth=0,
                gid=f"{variant}:band",
                label=f"_{variant} band",
                zorder=2,
            )
        low, high = ax.get_ylim()
        if high - low < MIN_Y_SPAN:  # noise would otherwise fill the panel (autoscale)
            middle = 0.5 * (low + high)
            ax.set_ylim(middle - 0.5 * MIN_Y_SPAN, middle + 0.5 * MIN_Y_SPAN)
        ax.set_xlabel("Episode")
        ax.set_ylabel("Score (100-episode mean)")
        ax.xaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10], integer=True))
        ax.xaxis.set_major_formatter(FuncFormatter(_episode_ticks))
        ax.grid(axis="y", color="0.85", lw=0.8)
        ax.spines[["top", "right"]].set_visible(False)
        ax.tick_params(labelsize=8)
        seeds = sorted(set(n_seeds))
        seeds_txt = f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}–{seeds[-1]}"
        ax.text(
            0.99,
            0.02,
            f"{seeds_txt} seed{'s' if seeds != [1] else ''}",
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=7,
            color="0.45",
        )
        handles, labels = ax.get_legend_handles_labels()
        # Line-only legend handles (no end-of-curve dot), laid out above the axes like the paper's.
        proxies = [Line2D([], [], color=h.get_color(), lw=2.0) for h in handles]
        columns = legend_columns(labels)
        ax.legend(
            proxies,
            labels,
            loc="lower center",
            bbox_to_anchor=(0.5, 1.0),
            ncols=columns,
            frameon=False,
            fontsize=8,
            handlelength=1.2,
            handletextpad=0.4,
            columnspacing=1.0,
            borderaxespad=0.2,
        )
        # The title sits above the legend (the legend sits above the axes, as in the paper).
        legend_rows = math.ceil(len(labels) / columns)
        ax.set_title(
            panel_title(domain, agent), fontweight="bold", fontsize=11, pad=6 + 13 * legend_rows
        )
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(f"Learning curves ({band_name})", fontsize=12)
    return fig


def legend_columns(labels: list[str]) -> int:
    """Three legend columns above a panel, or two when three of these labels would not fit its
    width (at the legend's 8 pt, a panel holds about 60 characters of labels in a row)."""
    if len(labels) <= 1:
        return 1
    widest_three = sum(sorted((len(label) for label in labels), reverse=True)[:3])
    return 3 if len(labels) >= 3 and widest_three <= LEGEND_ROW_CHARS else 2


def save_figure(fig: Figure, out_stem: Path | str) -> list[Path]:
    """Write ``<out_stem>.png`` (dpi 150) and ``<out_stem>.pdf``; returns the two paths.

    The stem keeps any dots in its name (``curves.paper`` gives ``curves.paper.png``); folders are
    created; each file is written to a temporary name first and then renamed into place. The
    same figure gives the same bytes (the PDF carries no creation date).
    """
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        path = out_stem.with_name(f"{out_stem.name}.{ext}")
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            # no creation date in the PDF: the same figure gives the same bytes, and git no churn
            metadata = {"CreationDate": None} if ext == "pdf" else None
            fig.savefig(tmp, format=ext, dpi=150, metadata=metadata)
            tmp.replace(path)
        finally:
            tmp.unlink(missing_ok=True)
        paths.append(path)
    return paths
