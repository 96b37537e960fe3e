"""SE-Net diagnostics over episodes: one figure per (domain, agent), one colour per group of runs.

``serlfd plot diagnostics`` draws, for one (domain, agent), the per-episode diagnostics the trainer
logs (``PLOTTED_METRICS``, MLflow metrics with ``step = episode``) as a grid of panels
(``PANELS``): episode outcomes, the held-out discriminator (loss, AUC, balanced accuracy, accuracy
on success and on failure transitions), the parts of its logit that come from h and from r, the
shaping term, the utility magnitudes and the explanation accuracy. Every line is the mean over
the seeds of one group of runs, with a lighter mean +- std band (sample std; none for one seed).

Groups. Runs are grouped by their label (``run_labels``): ``load_histories`` puts the run's
``serlfd.label`` tag (e.g. ``rlfd``, ``se``, ``se-frozen``; the variant when not set) in its
``variant`` column and the variant itself in ``base_variant``; a frame with a separate ``label``
column uses that where it is not empty. A group takes its variant's colour
(``serlfd_cli.plots.data.label_colours``: of the label, else of ``base_variant``) unless another
group already has it (two labels of one variant) or the variant is unknown; those take the next
tab10 colour not close to one already used. Within a panel, one group's series differ by line
style: solid for success (or the panel's main series), dashed for failure, dash-dot / dotted for
the others (each panel's small legend says which). The groups' colours are in one legend for
the figure, in the grid's empty cells (or below the grid).

Several (domain, agent). ``plot_diagnostics`` draws one of them and refuses a frame with more;
``serlfd plot diagnostics`` makes one figure per (domain, agent) left after its filters, written
to ``<out>.png|pdf`` when there is one and to ``<out>_<domain>_<agent>.png|pdf`` each otherwise.

Missing data. A metric may be absent from the frame or NaN for some runs (a baseline without an
SE-Net logs only the episode outcomes): a series with no data for a group is not drawn, a panel
with no data for any group is left out (the grid closes up), and a run without a metric does
not count among that series' seeds.

Figures are built with ``matplotlib.figure.Figure`` directly (no pyplot), like ``plots.curves``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, LogFormatter, MaxNLocator

from serlfd_cli.errors import SerlfdError
from serlfd_cli.plots.curves import BAND_ALPHA, _episode_ticks
from serlfd_cli.plots.data import (
    label_colours,
    panel_keys,
    panel_title,
    require_columns,
    variant_colour,
    variant_keys,
    variant_label,
)

LOSS_CHANCE = 2.0 * math.log(2.0)  # the held-out loss of a discriminator that always says 1/2
ACC_CHANCE = 0.5
PANEL_SIZE = (4.4, 3.0)  # inches per panel
MAX_COLUMNS = 3
DEFAULT_SMOOTH = 20
CHANCE_GID = "chance"
CHANCE_COLOUR = "0.35"
LEGEND_GID = "legend"  # the spare grid cell holding the groups' legend
TAB10 = [to_hex(c) for c in colormaps["tab10"].colors]


@dataclass(frozen=True)
class Series:
    """One metric of a panel: its column, its name in the panel's legend, its line style."""

    metric: str
    name: str
    style: str | tuple = "-"


@dataclass(frozen=True)
class Panel:
    """One axes of the grid: title, y label (with the unit), series, chance level, y scale."""

    key: str
    title: str
    ylabel: str
    series: tuple[Series, ...]
    chance: float | None = None
    unit_range: bool = False  # a share or accuracy: y from 0 to 1
    log_y: bool = False  # log y when every value drawn is positive
    symlog_y: bool = False  # symmetric log y: values of both signs over many decades (logits)


SUCCESS, FAILURE, OTHER, THIRD = "-", "--", "-.", ":"

PANELS: tuple[Panel, ...] = (
    Panel("score", "Score", "Score (100-episode mean)", (Series("score_100", "score"),)),
    Panel(
        "rates",
        "Episode outcomes",
        "Share of the last 100 episodes",
        (
            Series("success_rate_100", "success", SUCCESS),
            Series("one_object_rate_100", "one object in target", OTHER),
        ),
        unit_range=True,
    ),
    Panel(
        "explanation",
        "Explanation accuracy",
        "Ranking accuracy (share of pairs)",
        (
            Series("se_explanation_accuracy", "signed u", SUCCESS),
            Series("se_explanation_accuracy_abs", "|u|", OTHER),
        ),
        chance=ACC_CHANCE,
        unit_range=True,
    ),
    Panel(
        "heldout_loss",
        "Held-out discriminator loss",
        "Loss (nats)",
        (Series("se_heldout_loss", "loss"),),
        chance=LOSS_CHANCE,
    ),
    Panel(
        "heldout_auc",
        "Held-out AUC and balanced accuracy",
        "AUC / accuracy",
        (
            Series("se_heldout_auc", "AUC", SUCCESS),
            Series("se_heldout_acc", "balanced accuracy", OTHER),
        ),
        chance=ACC_CHANCE,
        unit_range=True,
    ),
    Panel(
        "heldout_acc_split",
        "Held-out accuracy by outcome",
        "Accuracy (share of transitions)",
        (
            Series("se_heldout_acc_success", "success", SUCCESS),
            Series("se_heldout_acc_failure", "failure", FAILURE),
        ),
        chance=ACC_CHANCE,
        unit_range=True,
    ),
    Panel(
        "delta_h",
        "Logit part from h",
        "Δ logit (h's part)",
        (
            Series("se_delta_h_success", "success", SUCCESS),
            Series("se_delta_h_failure", "failure", FAILURE),
        ),
    ),
    Panel(
        "logit_r",
        "Logit part from r",
        "Logit (r's part)",
        (
            Series("se_logit_r_success", "success", SUCCESS),
            Series("se_logit_r_failure", "failure", FAILURE),
        ),
    ),
    Panel(
        "shaping",
        "Shaping term",
        "Mean shaping term (reward units)",
        (
            Series("shaping_success", "held-out success", SUCCESS),
            Series("shaping_failure", "held-out failure", FAILURE),
            Series("shaping_batch", "training batch", THIRD),
        ),
    ),
    Panel(
        "utilities",
        "Utility magnitude",
        "|u| (log scale)",
        (Series("se_u_abs_mean", "mean |u|", SUCCESS), Series("se_u_abs_max", "max |u|", OTHER)),
        log_y=True,
    ),
)

# The discriminator's training-batch guards (issue 16): what a blown-up discriminator looks like
# (loss far above chance, logits in the thousands, log q of stored actions running away).
_PANEL = {p.key: p for p in PANELS}
# a symmetric-log panel whose values all stay below this in size is drawn on a linear axis
SYMLOG_FROM = 20.0
DISCRIMINATOR_PANELS: tuple[Panel, ...] = (
    _PANEL["score"],
    Panel(
        "train_loss",
        "Discriminator loss (training batch)",
        "Loss (nats, log scale)",
        (Series("se_loss", "loss"),),
        chance=LOSS_CHANCE,
        log_y=True,
    ),
    Panel(
        "train_logits",
        "Mean logit (training batch)",
        "Logit (symmetric log scale)",
        (
            Series("se_logit_success", "success", SUCCESS),
            Series("se_logit_failure", "failure", FAILURE),
        ),
        symlog_y=True,
    ),
    Panel(
        "large_logits",
        "Large logits",
        "Share of |logit| > 20",
        (Series("se_logit_large_share", "share"),),
        unit_range=True,
    ),
    Panel(
        "log_q",
        "log q(a|s) of the batch's actions",
        "log q (symmetric log scale)",
        (Series("se_log_q_min", "min", FAILURE), Series("se_log_q_max", "max", SUCCESS)),
        symlog_y=True,
    ),
    _PANEL["heldout_auc"],
)

PLOTTED_METRICS: tuple[str, ...] = tuple(
    dict.fromkeys(s.metric for p in PANELS + DISCRIMINATOR_PANELS for s in p.series)
)


@dataclass(frozen=True)
class Group:
    """One line colour: the runs of one label in the figure's (domain, agent)."""

    label: str
    variant: str
    legend: str
    colour: str
    runs: pd.DataFrame


def run_labels(df: pd.DataFrame) -> pd.Series:
    """Each row's group label: its ``label`` where that column exists and is not empty, else its
    ``variant`` (which ``load_histories`` fills from the ``serlfd.label`` tag)."""
    variant = df["variant"].astype(str)
    if "label" not in df.columns:
        return variant
    label = df["label"].astype("string").str.strip()
    return label.where(label.notna() & (label != ""), variant).astype(str)


def _legend_name(label: str, agent: str) -> str:
    from serlfd_cli.variants import VARIANTS

    if label in VARIANTS:
        return variant_label(label, agent)  # e.g. "TD3fD+SE"
    return label  # a configuration's own name, e.g. "se-frozen"


def diagnostic_groups(df: pd.DataFrame) -> list[Group]:
    """The groups of one (domain, agent) frame with their colours, in the order of ``VARIANTS``
    (by base variant; a label that is its variant's name before the variant's other labels)."""
    labels = run_labels(df)
    base = df["base_variant"] if "base_variant" in df.columns else df["variant"]
    agent = str(df["agent"].iloc[0])
    keys = []
    for label, rows in df.groupby(labels, sort=False):
        label = str(label)
        bases = sorted(set(base.loc[rows.index].astype(str)) - {"", "nan"})
        variant = (
            label if variant_colour(label) is not None else (bases[0] if len(bases) == 1 else "")
        )
        keys.append((label, variant, rows))
    order = {v: i for i, v in enumerate(variant_keys({v for _, v, _ in keys if v}))}
    keys.sort(key=lambda k: (order.get(k[1], len(order)), k[0] != k[1], k[0]))
    colours = label_colours([k[0] for k in keys], {label: variant for label, variant, _ in keys})
    return [
        Group(label, variant, _legend_name(label, agent), colours[label], rows)
        for label, variant, rows in keys
    ]


def series_stats(runs: pd.DataFrame, metric: str, smooth: int = 1) -> pd.DataFrame:
    """One group's ``metric`` over episodes: columns ``mean``, ``low``, ``high``, ``n``.

    Runs without any value of the metric are left out (``n`` counts the others). With
    ``smooth > 1`` each run's values get a trailing moving average over ``smooth`` episodes
    (missing episodes skipped, ``min_periods=1``), within that run's first..last logged episode.
    Only the episodes that some run logged and every counted run has a value for are kept (runs
    that stopped early cut the line, as in ``plots.curves``). The band is mean +- std (ddof=1; 0
    for one run). Empty when no run has the metric.
    """
    empty = pd.DataFrame({"mean": [], "low": [], "high": [], "n": []}, dtype=float)
    if metric not in runs.columns:
        return empty
    sub = runs[["run_id", "episode", metric]].dropna(subset=[metric])
    if sub.empty:
        return empty
    wide = sub.pivot_table(index="episode", columns="run_id", values=metric, aggfunc="last")
    wide = wide.reindex(columns=sorted(wide.columns)).sort_index()
    if smooth > 1:
        logged = wide.index
        full = wide.reindex(np.arange(int(logged.min()), int(logged.max()) + 1))
        smoothed = full.rolling(window=int(smooth), min_periods=1).mean()
        idx = smoothed.index.to_numpy()
        for col in full.columns:
            first, last = full[col].first_valid_index(), full[col].last_valid_index()
            smoothed.loc[(idx < first) | (idx > last), col] = np.nan
        wide = smoothed.loc[logged]
    wide = wide.dropna(how="any")
    values = wide.to_numpy(dtype=float)
    n = values.shape[1]
    if values.shape[0] == 0:
        return empty
    mean = values.mean(axis=1)
    std = values.std(axis=1, ddof=1) if n > 1 else np.zeros_like(mean)
    return pd.DataFrame(
        {"mean": mean, "low": mean - std, "high": mean + std, "n": n}, index=wide.index
    )


def _panel_curves(panel: Panel, groups: list[Group], smooth: int) -> list[tuple]:
    """(group, series, stats) of every line the panel has data for."""
    curves = []
    for g in groups:
        for s in panel.series:
            stats = series_stats(g.runs, s.metric, smooth=smooth)
            if not stats.empty:
                curves.append((g, s, stats))
    return curves


def _any_outcome_senet(df: pd.DataFrame) -> bool:
    """Whether a run of ``df`` trains the outcome SE-Net of +SE (by its variant; SA-GAN-GCL logs
    its discriminator under the same ``se_*`` names)."""
    from serlfd_cli.variants import VARIANTS

    column = "base_variant" if "base_variant" in df else "variant"
    names = df[column].dropna().unique()
    return any(VARIANTS[n].se_mode == "outcome" for n in names if n in VARIANTS)


def plot_diagnostics(
    df: pd.DataFrame,
    smooth: int = DEFAULT_SMOOTH,
    panels: Sequence[Panel] = PANELS,
    title: str = "SE-Net diagnostics",
) -> Figure:
    """The SE-Net diagnostics figure of one (domain, agent) from ``load_histories`` output.

    Args:
        df: per-episode histories (columns domain, agent, variant, run_id, episode, optional
            ``base_variant`` and ``label``, and any of ``PLOTTED_METRICS``, absent or NaN where
            not logged) of **one** (domain, agent); a frame with several is an error
            (``serlfd plot diagnostics`` makes one figure per pair).
        smooth: trailing moving-average window in episodes, per run (1 = none; see
            ``series_stats``).
        panels: the panels to draw (``PANELS``; ``DISCRIMINATOR_PANELS`` for the
            discriminator's training-batch guards).
        title: the suptitle's first words.

    Returns:
        a Figure with one Axes per panel of ``PANELS`` that has data (in that order, three
        columns), each titled with the panel's title, x label "Episode" and a y label with the
        unit. Per group (``diagnostic_groups``) and series with data: a line in the group's colour
        and the series' style, labelled ``"<group legend>: <series name>"`` (just the group's
        legend in a one-series panel), gid ``"<label>:<metric>"``, with a band (gid
        ``"<label>:<metric>:band"``). Panels with a chance level have a grey dashed horizontal
        line (gid ``"chance"``, label ``"chance (<value>)"``). Each panel with several series
        or a chance line has a small legend of the series' styles and the chance level. The
        groups' colours and seed counts are in one legend (``group_legend(fig)``): that of the
        first empty grid cell (an Axes with gid ``"legend"``, axis off) when there is one, else a
        figure legend below the grid. The suptitle names the (domain, agent), the band and the
        smoothing. Line style encodes the series, so a group's success and failure lines share
        its colour: solid success, dashed failure.
    """
    require_columns(df, ["domain", "agent", "variant", "run_id", "episode"], "diagnostics")
    if smooth < 1:
        raise ValueError("smooth must be >= 1")
    pairs = panel_keys(df)
    if len(pairs) != 1:
        have = ", ".join(f"{d}/{a}" for d, a in pairs)
        raise SerlfdError(
            f"diagnostics: one (domain, agent) per figure, the histories have {have}",
            field="--domain",
        )
    domain, agent = pairs[0]
    groups = diagnostic_groups(df)
    drawn = [(p, c) for p in panels if (c := _panel_curves(p, groups, smooth))]
    if not drawn:
        raise SerlfdError(
            "diagnostics: the runs logged none of the diagnostic metrics "
            f"({', '.join([s.metric for p in panels for s in p.series][:3])}, ...)",
            field="histories",
        )
    ncols = min(MAX_COLUMNS, len(drawn))
    nrows = math.ceil(len(drawn) / ncols)
    spare = nrows * ncols - len(drawn)
    height = PANEL_SIZE[1] * nrows + (0.6 if spare else 1.0)
    fig = Figure(figsize=(PANEL_SIZE[0] * ncols, height), layout="constrained")
    fig.get_layout_engine().set(h_pad=0.06, w_pad=0.06, hspace=0.05, wspace=0.04)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    seeds: dict[str, set[int]] = {g.label: set() for g in groups}
    for ax, (panel, curves) in zip(axes.flat, drawn, strict=False):
        _draw_panel(ax, panel, curves, seeds)
    for ax in list(axes.flat)[len(drawn) :]:
        ax.set_axis_off()

    handles, labels = [], []
    for g in groups:
        n = sorted(seeds[g.label]) or [int(g.runs["run_id"].nunique())]
        n_txt = f"{n[0]}" if len(n) == 1 else f"{n[0]}–{n[-1]}"
        handles.append(Line2D([], [], color=g.colour, lw=2.4))
        labels.append(f"{g.legend} ({n_txt} seed{'' if n == [1] else 's'})")
    legend_kw = dict(frameon=False, fontsize=9, handlelength=2.0)
    if spare:
        cell = list(axes.flat)[len(drawn)]
        cell.set_gid(LEGEND_GID)
        cell.legend(handles, labels, loc="center", title="Runs", title_fontsize=9, **legend_kw)
    else:
        # below the grid: "outside upper center" would collide with the suptitle
        fig.legend(
            handles, labels, loc="outside lower center", ncols=min(4, len(labels)), **legend_kw
        )
    smooth_txt = f"{smooth}-episode moving average" if smooth > 1 else "no smoothing"
    if title == "SE-Net diagnostics" and not _any_outcome_senet(df):
        title = (
            "Training diagnostics"  # TD3fD, SA-GAN-GCL: their se_* metrics are a discriminator's
        )
    fig.suptitle(
        f"{title}: {panel_title(domain, agent)} (mean ± std over seeds, {smooth_txt})",
        fontsize=12,
    )
    return fig


def group_legend(fig: Figure):
    """The figure's legend of groups (the spare cell's legend, else the figure legend)."""
    for ax in fig.axes:
        if ax.get_gid() == LEGEND_GID:
            return ax.get_legend()
    return fig.legends[0] if fig.legends else None


class _PlainLogFormatter(LogFormatter):
    """Log-axis tick labels as plain numbers (0.4, 1, 3), on the ticks LogFormatter labels."""

    def __call__(self, x, pos=None):
        return f"{x:g}" if super().__call__(x, pos) else ""


def _draw_panel(ax, panel: Panel, curves: list[tuple], seeds: dict) -> None:
    log_y = panel.log_y and bool(curves) and all((c[2]["mean"] > 0).all() for c in curves)
    floor = min(float(c[2]["mean"].min()) for c in curves) / 3.0 if log_y else None
    drawn: list[Series] = []
    for g, s, stats in curves:
        if s not in drawn:
            drawn.append(s)
        seeds[g.label].add(int(stats["n"].iloc[0]))
        x = stats.index.to_numpy(dtype=float)
        label = g.legend if len(panel.series) == 1 else f"{g.legend}: {s.name}"
        gid = f"{g.label}:{s.metric}"
        ax.plot(
            x, stats["mean"], color=g.colour, ls=s.style, lw=1.5, label=label, gid=gid, zorder=3
        )
        low = stats["low"].to_numpy()
        if floor is not None:  # on a log axis a band reaching down to 0 stops at the floor
            low = np.maximum(low, floor)
        ax.fill_between(
            x,
            low,
            stats["high"].to_numpy(),
            color=g.colour,
            alpha=BAND_ALPHA * 0.8,
            linewidth=0,
            gid=f"{gid}:band",
            label=f"_{gid} band",
            zorder=2,
        )
    items = []
    if len(panel.series) > 1 and drawn:  # which series is which (even when only one has data)
        items = [(Line2D([], [], color="0.2", ls=s.style, lw=1.4), s.name) for s in drawn]
    if panel.chance is not None:
        style = {"color": CHANCE_COLOUR, "ls": (0, (4, 3)), "lw": 1.0}
        text = f"chance ({panel.chance:.3g})"
        ax.axhline(panel.chance, gid=CHANCE_GID, label=text, zorder=1, **style)
        items.append((Line2D([], [], **style), text))
    if log_y:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(_PlainLogFormatter(labelOnlyBase=False))
        ax.yaxis.set_minor_formatter(
            _PlainLogFormatter(labelOnlyBase=False, minor_thresholds=(1, 0.5))
        )
        ax.set_ylabel(panel.ylabel)
    elif panel.symlog_y:
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel(panel.ylabel)
        if max(abs(v) for v in ax.get_ylim()) < SYMLOG_FROM:  # TD3's constant log q, say
            ax.set_yscale("linear")  # a symmetric log axis would show one tick, or none
            ax.set_ylabel(panel.ylabel.replace(" (symmetric log scale)", ""))
    else:
        ax.set_ylabel(panel.ylabel.replace(" (log scale)", ""))
    if panel.unit_range:
        ax.set_ylim(-0.03, 1.03)
    ax.set_title(panel.title, fontsize=10, fontweight="bold")
    ax.set_xlabel("Episode")
    ax.xaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10], integer=True))
    ax.xaxis.set_major_formatter(FuncFormatter(_episode_ticks))
    ax.grid(axis="y", color="0.88", lw=0.8)
    ax.spines[["top", "right"]].set_visible(False)
    ax.tick_params(labelsize=8)
    if items:
        ax.legend(
            [h for h, _ in items],
            [t for _, t in items],
            loc="best",
            fontsize=7,
            frameon=True,
            framealpha=0.8,
            edgecolor="none",
            handlelength=2.2,
            borderpad=0.3,
            labelspacing=0.25,
        )


__all__ = [
    "ACC_CHANCE",
    "DEFAULT_SMOOTH",
    "LOSS_CHANCE",
    "PANELS",
    "PLOTTED_METRICS",
    "Panel",
    "Series",
    "diagnostic_groups",
    "group_legend",
    "plot_diagnostics",
    "run_labels",
    "series_stats",
]
