"""``results/fig3.png``: the paper's Fig. 3 from the committed ledgers alone.

The paper's layout, TD3 above SAC across Robot-Push-Simple, Robot-Push and Robot-Remove-and-Push,
plus Pacman (SQL), which the paper reports without numbers. Each panel draws every variant a
study's ledger has runs of (arms that change a variant's settings are left to their study's
page), in the paper's colours: the mean over seeds of the 100-episode score
with a mean ± std band, as ``serlfd plot curves`` does. The paper's final value of each variant
is a hollow diamond at the paper's budget. The title gives the budget our runs reached and n
seeds; a variant the paper shows that has no run is listed as "not run", and a panel with no run
at all says so in place.

Each panel's runs come from one study (``PANEL_STUDIES``, first with runs wins): the one at the
paper's budget, else the longest one that ran.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from serlfd_cli.plots.curves import BAND_ALPHA, curve_stats
from serlfd_cli.plots.data import domain_title, label_colours, variant_keys, variant_label

# (row, column) -> panel; row 0 TD3, row 1 SAC, row 2 Pacman
LAYOUT = {
    (0, 0): ("robot-push-simple", "td3"),
    (0, 1): ("robot-push", "td3"),
    (0, 2): ("robot-remove-and-push", "td3"),
    (1, 0): ("robot-push-simple", "sac"),
    (1, 1): ("robot-push", "sac"),
    (1, 2): ("robot-remove-and-push", "sac"),
    (2, 0): ("pacman", "sql"),
}
PANEL_STUDIES = {
    ("robot-push-simple", "td3"): ["push-simple-td3-3000", "push-simple-td3"],
    ("robot-push", "td3"): ["push-td3-3000", "claim1"],
    ("robot-remove-and-push", "td3"): ["remove-and-push-td3"],
    ("robot-push-simple", "sac"): ["claim3-sac-rfree", "claim3-sac"],
    ("robot-push", "sac"): ["claim3-sac-rfree", "claim3-sac"],
    ("robot-remove-and-push", "sac"): [],
    ("pacman", "sql"): ["claim5-pacman"],
}
# The paper's variants in its legend order, as our arms' variants name them.
PAPER_VARIANTS = ("rlfd", "se", "se-nu", "se-nrs", "gan-gcl")
# The paper's final scores, read off its Fig. 3 (a study file's own ``paper`` values come first).
PAPER_VALUES = {
    ("robot-push-simple", "td3"): {"rlfd": 1, "se": 37, "se-nu": 23, "se-nrs": 41, "gan-gcl": 6},
    ("robot-push", "td3"): {"rlfd": 0.5, "se": 29, "se-nu": 4, "se-nrs": 28, "gan-gcl": 3},
    ("robot-remove-and-push", "td3"): {
        "rlfd": 3.5,
        "se": 11,
        "se-nu": 0,
        "se-nrs": 13,
        "gan-gcl": 0,
    },
    ("robot-push-simple", "sac"): {"rlfd": 39.5, "se": 35, "se-nu": 26, "se-nrs": 29, "gan-gcl": 1},
    ("robot-push", "sac"): {"rlfd": 4.5, "se": 29, "se-nu": 4.5, "se-nrs": 13, "gan-gcl": 4},
}


def paper_budget(domain: str, agent: str) -> int | None:
    """The paper's episodes for a panel: its recipe's paper profile; None for a panel whose
    curves the paper's figure does not give (Pacman's: no values in ``PAPER_VALUES``)."""
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.recipes import load_recipe, recipe_path

    if (domain, agent) not in PAPER_VALUES:
        return None
    try:
        return load_recipe(recipe_path(domain, agent), profile="paper").train.episodes
    except SerlfdError:
        return None


def panel_runs(panel: tuple[str, str], results: Path):
    """(the first study with runs of this panel, its histories there joined by the arms of the
    later studies in ``PANEL_STUDIES`` at the same budget that it lacks, their paper values)."""
    from serlfd_cli.studies.run import ledger_for
    from serlfd_cli.studies.schema import load_study, study_path

    domain, agent = panel
    first, frames, paper, budget = None, [], {}, None
    for name in PANEL_STUDIES[panel]:
        study = load_study(study_path(name))
        df = ledger_for(study, results).histories()
        # the paper's variants as they are (an arm with overrides of its own is not one)
        df = df[(df.domain == domain) & (df.agent == agent) & (df.variant == df.base_variant)]
        if not len(df) or (budget is not None and study.episodes != budget):
            continue
        if first is None:
            first, budget = study, study.episodes
        have = {label for frame in frames for label in frame.variant.unique()}
        frames.append(df[~df.variant.isin(have)])
        paper = {**study.paper.get(f"{domain}/{agent}", {}), **paper}
    if first is None:
        return None, pd.DataFrame(), {}
    return first, pd.concat(frames, ignore_index=True), paper


def _paper_marks(values: dict[str, float], labels: list[str], bases: dict[str, str]) -> dict:
    """label -> the paper's value for it (by label, else by its variant's name)."""
    out = {}
    for label in labels:
        for key in (label, bases.get(label, label)):
            if key in values:
                out[label] = values[key]
                break
    return out


def _draw(ax, panel, results: Path) -> None:
    domain, agent = panel
    study, df, paper = panel_runs(panel, results)
    budget = paper_budget(domain, agent)
    values = {**PAPER_VALUES.get(panel, {}), **paper}
    title = f"{domain_title(domain)} ({agent.upper()})"
    ax.xaxis.set_major_formatter(
        FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x >= 1000 else f"{x:g}")
    )
    ax.grid(axis="y", alpha=0.3)
    ax.set_xlabel("episode", fontsize=8)
    ax.set_ylabel("score (100-episode mean)", fontsize=8)
    if study is None:
        ax.set_title(f"{title}\nnot run", fontsize=9)
        ax.text(0.5, 0.5, "not run", transform=ax.transAxes, ha="center", va="center",
                fontsize=14, color="0.5")  # fmt: skip
        ax.set_xticks([])
        ax.set_yticks([])
        return
    bases = dict(df.groupby("variant")["base_variant"].first())
    labels = variant_keys(df["variant"].unique())
    colours = label_colours(labels, bases)
    reached, seeds = 0, set()
    handles = []
    for label in labels:
        stats = curve_stats(df[df.variant == label])
        if stats.empty:
            continue
        x = stats.index.to_numpy(dtype=float)
        reached = max(reached, int(x[-1]))
        n = int(stats["n"].iloc[0])
        seeds.add(n)
        (line,) = ax.plot(x, stats["mean"], color=colours[label], lw=1.4, zorder=3,
                          label=f"{variant_label(label, agent)} (n {n})")  # fmt: skip
        ax.fill_between(x, stats["low"], stats["high"], color=colours[label], alpha=BAND_ALPHA,
                        linewidth=0)  # fmt: skip
        handles.append(line)
    for label, value in _paper_marks(values, labels, bases).items():
        ax.plot([budget or reached], [value], marker="D", mfc="none", mec=colours[label], ms=7,
                mew=1.5, zorder=4, clip_on=False)  # fmt: skip
    drawn_bases = {bases.get(label, label) for label in labels}
    missing = [v for v in PAPER_VARIANTS if v in values and v not in drawn_bases]
    for variant in missing:
        handles.append(
            Line2D([], [], color="0.6", lw=0, label=f"{variant_label(variant, agent)}: not run")
        )
    handles.append(
        Line2D([], [], color="0.3", marker="D", mfc="none", lw=0, label="the paper's final value")
    )
    n_text = "/".join(str(n) for n in sorted(seeds))
    of = f" of the paper's {budget:,}" if budget and budget != reached else ""
    ax.set_title(f"{title}: {reached:,}{of} episodes, n {n_text}\n(study {study.name})", fontsize=9)
    if budget:
        ax.set_xlim(0, max(budget, reached) * 1.02)
    ax.legend(handles=handles, fontsize=6.5, loc="upper left", frameon=False, ncols=2)


def plot_fig3(results: Path = Path("results")) -> Figure:
    """The seven panels (see the module docstring)."""
    fig = Figure(figsize=(16, 13), layout="constrained")
    axes = fig.subplots(3, 3, squeeze=False)
    for (row, col), panel in LAYOUT.items():
        _draw(axes[row][col], panel, Path(results))
    for row, col in ((2, 1), (2, 2)):
        axes[row][col].set_axis_off()
    axes[2][1].text(
        0.0,
        0.9,
        "Fig. 3 of the paper, regenerated from the committed ledgers (make reports).\n"
        "Lines: mean over seeds of the 100-episode score; bands: ± std over seeds.\n"
        "Hollow diamonds: the paper's final value of each variant, read off its Fig. 3,\n"
        "at the paper's budget. Pacman: the paper gives no numbers.\n"
        "TD3fD+SE is the paper's logit; (r-free) takes r out of the SE-Net's logit.",
        transform=axes[2][1].transAxes,
        va="top",
        fontsize=9,
    )
    fig.suptitle("SERLfD (AAAI 2024), Fig. 3: learning curves, ours", fontsize=13)
    return fig


def write_fig3(results: Path = Path("results")) -> Path:
    from serlfd_cli.plots.curves import save_figure

    out = Path(results) / "fig3"
    save_figure(plot_fig3(results), out)
    return out.with_suffix(".png")
