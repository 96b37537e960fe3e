"""Self-explanation figures (the paper's Figs. 5-6 and its appendix figures).

For one trajectory, at evenly chosen steps: the frame on top and, below it, a table of the
predicates with a ``p`` column (red = the predicate holds, white = it does not) and a ``u`` column
(white to red by the SE-Net's utility weight). Predicate names label the rows on the left, the step
number titles each column. The figure draws an explanation record (``tracking.explanations``: the
file format the trainer writes, and its reader ``load_explanation``).

Utility colours
---------------
The paper normalises each utility "by dividing over the sum of all utility weights across a
trajectory". Its u are unconstrained (a linear output), so that sum can be near zero or negative
and the ratio meaningless. We colour by **magnitude**: ``w = |u| / sum(|u|)`` over every step and
predicate of the recorded trajectory (each cell's share of the trajectory's total weight), on a
white-to-red scale from 0 to the trajectory's largest share, so the most relevant cell is full red
whatever T and N are. The sign is not lost: a cell whose u is negative carries a small "−". (A
negative u with p = +1 lowers the potential h = sum u_i p_i; the magnitude is how much the
predicate matters, which is what the paper's figure reads as relevance.)
"""

from __future__ import annotations

import numpy as np
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.table import Cell

from serlfd_cli.tracking.explanations import ExplanationRecord

TRUE_COLOUR = "#E03C31"  # p = +1 (and the top of the u scale)
FALSE_COLOUR = "#FFFFFF"  # p = -1 (and u = 0)
U_CMAP = LinearSegmentedColormap.from_list("serlfd_u", [FALSE_COLOUR, TRUE_COLOUR])


def normalised_utilities(u: np.ndarray) -> np.ndarray:
    """``|u| / sum(|u|)`` over the whole trajectory (all zeros if every u is 0); see the module
    docstring for why magnitudes."""
    mag = np.abs(np.asarray(u, dtype=float))
    total = mag.sum()
    return mag / total if total > 0 else np.zeros_like(mag)


def chosen_steps(n_steps: int, max_steps: int) -> np.ndarray:
    """Up to ``max_steps`` row indices spread evenly over 0..n_steps-1, first and last included."""
    k = max(1, min(int(max_steps), n_steps))
    return np.unique(np.linspace(0, n_steps - 1, k).round().astype(int))


def _text_width_in(texts, fontsize: float) -> float:
    """Width in inches of the widest text at ``fontsize`` (default font), measured, not guessed."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextToPath

    measure = TextToPath()
    prop = FontProperties(size=fontsize)
    widths = [measure.get_text_width_height_descent(str(t), prop, ismath=False)[0] for t in texts]
    return max(widths, default=0.0) / 72.0


def _title(record: ExplanationRecord) -> str:
    from serlfd_cli.plots.data import domain_title, variant_label

    meta = record.meta
    parts = []
    if "domain" in meta:
        parts.append(domain_title(str(meta["domain"])))
    if "variant" in meta:
        parts.append(variant_label(str(meta["variant"]), str(meta.get("agent", ""))))
    elif "agent" in meta:
        parts.append(str(meta["agent"]).upper())
    if "seed" in meta:
        parts.append(f"seed {meta['seed']}")
    if "episode" in meta:
        parts.append(f"episode {meta['episode']}")
    if meta.get("layout"):
        parts.append(f"layout {meta['layout']}")
    return "Self-explanations" + (": " + ", ".join(parts) if parts else "")


def plot_explanation(record: ExplanationRecord, max_steps: int = 8) -> Figure:
    """The self-explanation figure of one trajectory.

    Layout: a first column holding the predicate names (right-aligned row labels), then one
    column per chosen step (``chosen_steps``): the frame on top (an image Axes, gid
    ``"frame:<step>"``, titled ``"step <step>"``, with the step's reward below when recorded) and a
    two-column table below it (an Axes with gid ``"table:<step>"`` holding one
    ``matplotlib.table.Table``: row 0 is the header ``p | u``, row i+1 is predicate i; ``p`` cells
    are ``TRUE_COLOUR`` where p = +1 and white where p = -1, ``u`` cells follow ``U_CMAP`` on
    ``normalised_utilities`` scaled to the trajectory's maximum, with "−" where u < 0). Row
    heights are fixed in inches, so 20 predicates (Remove-and-Push) make a taller figure rather
    than smaller text, and 2 (Pacman) a short one.
    """
    if max_steps < 1:
        raise ValueError("max_steps must be >= 1")
    rows = chosen_steps(record.n_steps, max_steps)
    steps = record.step_numbers[rows]
    n = record.n_predicates
    weights = normalised_utilities(record.u)
    w_max = float(weights.max())
    scaled = weights / w_max if w_max > 0 else weights

    font = 7.0
    row_h = 0.20  # inches per table row
    col_w = 1.55  # inches per step column
    # A table cell pads its text by Cell.PAD of its width on each side.
    name_w = max(0.9, _text_width_in(record.predicate_names, font) / (1 - 2 * Cell.PAD) + 0.05)
    h, w = record.frames.shape[1:3]
    frame_h = float(np.clip(col_w * h / w, 0.35, 2.0))
    table_h = (n + 1) * row_h
    top, title_gap, bottom = 0.32, 0.22, 0.42  # suptitle, frame titles, footer (inches)
    fig_w = name_w + col_w * len(rows) + 0.3
    gap = 0.24 if record.rewards is not None else 0.1  # frame to table (the reward label)
    fig_h = top + title_gap + frame_h + gap + table_h + bottom
    fig = Figure(figsize=(fig_w, fig_h))
    grid = fig.add_gridspec(
        2,
        len(rows) + 1,
        width_ratios=[name_w] + [col_w] * len(rows),
        height_ratios=[frame_h, table_h],
        left=0.1 / fig_w,
        right=1 - 0.2 / fig_w,
        top=1 - (top + title_gap) / fig_h,
        bottom=bottom / fig_h,
        hspace=gap / ((frame_h + table_h) / 2),
        wspace=0.08,
    )

    names_ax = fig.add_subplot(grid[1, 0], gid="labels")
    names_ax.set_axis_off()
    names = names_ax.table(
        cellText=[[""]] + [[s] for s in record.predicate_names],
        cellLoc="right",
        bbox=[0, 0, 1, 1],
        edges="open",
    )
    names.auto_set_font_size(False)
    names.set_fontsize(font)

    for col, (row, step) in enumerate(zip(rows, steps, strict=True), start=1):
        frame_ax = fig.add_subplot(grid[0, col], gid=f"frame:{int(step)}")
        frame_ax.imshow(record.frames[row], interpolation="nearest")
        frame_ax.set_xticks([])
        frame_ax.set_yticks([])
        frame_ax.set_title(f"step {int(step)}", fontsize=9, fontweight="bold", pad=3)
        if record.rewards is not None:
            frame_ax.set_xlabel(f"r = {record.rewards[row]:.3g}", fontsize=7, labelpad=2)

        table_ax = fig.add_subplot(grid[1, col], gid=f"table:{int(step)}")
        table_ax.set_axis_off()
        colours = [["white", "white"]]
        text = [["p", "u"]]
        for i in range(n):
            p_colour = TRUE_COLOUR if record.p[row, i] > 0 else FALSE_COLOUR
            colours.append([p_colour, U_CMAP(float(scaled[row, i]))])
            text.append(["", "−" if record.u[row, i] < 0 else ""])
        table = table_ax.table(
            cellText=text, cellColours=colours, cellLoc="center", bbox=[0, 0, 1, 1]
        )
        table.auto_set_font_size(False)
        table.set_fontsize(font)
        for (r, _c), cell in table.get_celld().items():
            cell.set_edgecolor("0.6")
            cell.set_linewidth(0.5)
            if r == 0:
                cell.set_text_props(fontweight="bold", fontstyle="italic")
                cell.set_edgecolor("white")

    fig.suptitle(_title(record), fontsize=11, y=1 - 0.08 / fig_h, va="top")
    share = f"{100 * w_max:.2g}%" if w_max > 0 else "0%"
    key = (
        "p: red = predicate true, white = false.",
        f"u: white → red by |u| / Σ|u| over the trajectory (full red = {share} of the total); "
        "− marks u < 0.",
    )
    fig.text(
        0.1 / fig_w,
        0.1 / fig_h,
        ("   " if fig_w > 8 else "\n").join(key),
        fontsize=7,
        color="0.3",
        ha="left",
        va="bottom",
    )
    return fig


__all__ = [
    "TRUE_COLOUR",
    "chosen_steps",
    "normalised_utilities",
    "plot_explanation",
]
