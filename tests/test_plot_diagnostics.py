"""`serlfd plot diagnostics`: the SE-Net diagnostics figure.

``plot_diagnostics`` is checked on synthetic histories in the format ``load_histories`` returns
(two groups of two seeds, some metrics missing), and ``diagnostics_command`` on a real SQLite
MLflow store tracked the way the trainer tracks (the pattern of ``tests/test_plots.py``).
"""

from __future__ import annotations

import math
import os
import zlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
import typer
from matplotlib.colors import to_rgba
from typer.testing import CliRunner

from serlfd_cli.errors import SerlfdError
from serlfd_cli.plots.commands import _filter_runs, diagnostics_command
from serlfd_cli.plots.curves import save_figure
from serlfd_cli.plots.data import HISTORY_COLUMNS, load_histories
from serlfd_cli.plots.diagnostics import (
    DISCRIMINATOR_PANELS,
    LEGEND_GID,
    LOSS_CHANCE,
    PANELS,
    PLOTTED_METRICS,
    TAB10,
    group_legend,
    plot_diagnostics,
    series_stats,
)
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.tracking import KIND_PARENT, KIND_TAG, PROFILE_TAG
from serlfd_cli.tracking.mlflow import MlflowTracker
from serlfd_cli.variants import VARIANTS

EPISODES = 40
PREVIEW = Path(os.environ.get("SERLFD_PLOTS_PREVIEW", "/tmp/plots_preview"))
SE_METRICS = [m for m in PLOTTED_METRICS if m not in ("score_100", "success_rate_100")]
TITLES = {p.key: p.title for p in PANELS}


def _metric(name: str, seed: int, label: str, n: int) -> np.ndarray:
    rng = np.random.default_rng(zlib.crc32(f"{name}/{seed}/{label}".encode()))
    t = np.linspace(0.0, 1.0, n)
    if name == "score_100":
        return 5.0 + 20.0 * t + rng.normal(0, 1, n)
    if name.startswith("se_u_abs"):
        return np.exp(rng.normal(0, 0.2, n)) * (3.0 if name.endswith("max") else 0.5)
    if name == "se_heldout_loss":
        return LOSS_CHANCE - 0.6 * t + rng.normal(0, 0.05, n)
    if "rate" in name or "acc" in name or "auc" in name:
        return np.clip(0.5 + 0.4 * t + rng.normal(0, 0.05, n), 0, 1)
    return rng.normal(1.0 if "success" in name else -1.0, 0.3, n) * t


def synthetic_histories(
    groups=(("se", "se"), ("rlfd", "rlfd")),
    seeds=(777, 92),
    drop=(),
    se_free=("rlfd",),
    domain="robot-push",
    agent="td3",
    short: int | None = None,
) -> pd.DataFrame:
    """Histories as ``load_histories`` returns them (``HISTORY_COLUMNS``; ``variant`` is the
    run's label, ``base_variant`` its variant), plus any plotted metric ``HISTORY_COLUMNS`` lacks:
    per (label, variant) group, one run per seed of ``EPISODES`` episodes. Groups in ``se_free``
    have NaN SE-Net metrics (a baseline); metrics nobody logs here are NaN; columns in ``drop`` are
    absent. With ``short``, the last seed of the first group stops after that many episodes."""
    frames = []
    for label, variant in groups:
        for seed in seeds:
            n = short if short and (label, seed) == (groups[0][0], seeds[-1]) else EPISODES
            frame = pd.DataFrame(
                {
                    "domain": domain,
                    "agent": agent,
                    "variant": label,
                    "base_variant": variant,
                    "seed": seed,
                    "profile": "smoke",
                    "run_id": f"{domain}-{agent}-{label}-{seed}",
                    "episode": np.arange(1, n + 1, dtype="int64"),
                }
            )
            frame["score_100"] = _metric("score_100", seed, label, n)
            frame["score"] = frame["score_100"] + 1.0
            frame["success"] = (frame["score"] > 15).astype(float)
            frame["success_rate_100"] = _metric("success_rate_100", seed, label, n)
            for m in SE_METRICS:
                frame[m] = np.nan if label in se_free else _metric(m, seed, label, n)
            frames.append(frame)
    df = pd.concat(frames, ignore_index=True)
    df = df.sort_values(["domain", "agent", "variant", "seed", "run_id", "episode"])
    cols = HISTORY_COLUMNS + [m for m in PLOTTED_METRICS if m not in HISTORY_COLUMNS]
    df = df.reindex(columns=cols).reset_index(drop=True)
    for c in df.columns:
        if c not in ("domain", "agent", "variant", "base_variant", "profile", "run_id"):
            df[c] = df[c].astype("int64" if c in ("seed", "episode") else "float64")
    return df.drop(columns=list(drop))


def _panels(fig) -> dict[str, object]:
    """Panel title -> Axes (the legend cell left out)."""
    return {ax.get_title(): ax for ax in fig.axes if ax.get_gid() != LEGEND_GID and ax.axison}


def _data_lines(ax) -> list:
    return [ln for ln in ax.get_lines() if ln.get_gid() != "chance"]


def _chance(ax) -> list[float]:
    return [ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_gid() == "chance"]


# --- plot_diagnostics on synthetic histories -------------------------------------------------


def test_panels_lines_chance_and_missing_metrics():
    # no one-object rate, no |u| at all (its panel goes), rlfd a baseline without an SE-Net
    df = synthetic_histories(drop=("one_object_rate_100", "se_u_abs_mean", "se_u_abs_max"))
    fig = plot_diagnostics(df, smooth=1)
    panels = _panels(fig)
    expected = [p.title for p in PANELS if p.key != "utilities"]
    assert list(panels) == expected  # 9 panels, 3 x 3, in PANELS order
    assert fig.get_suptitle().startswith("SE-Net diagnostics: Robot-Push (TD3fD)")
    for ax in panels.values():
        assert ax.get_xlabel() == "Episode" and ax.get_ylabel()
    se, rlfd = VARIANTS["se"].label_for("td3"), VARIANTS["rlfd"].label_for("td3")

    # outcomes: both groups; the rates panel has only the success rate (one-object is absent)
    score = panels[TITLES["score"]]
    assert [ln.get_label() for ln in _data_lines(score)] == [rlfd, se]  # VARIANTS order
    assert [ln.get_gid() for ln in _data_lines(score)] == ["rlfd:score_100", "se:score_100"]
    assert score.get_ylabel() == "Score (100-episode mean)" and not _chance(score)
    rates = panels[TITLES["rates"]]
    assert [ln.get_label() for ln in _data_lines(rates)] == [f"{rlfd}: success", f"{se}: success"]

    # SE-Net panels: the se group only, success solid, failure dashed, in se's colour
    split = panels[TITLES["heldout_acc_split"]]
    lines = _data_lines(split)
    assert [ln.get_label() for ln in lines] == [f"{se}: success", f"{se}: failure"]
    assert [ln.get_linestyle() for ln in lines] == ["-", "--"]
    assert all(to_rgba(ln.get_color()) == to_rgba(VARIANTS["se"].colour) for ln in lines)
    assert _chance(split) == [0.5]
    legend = [t.get_text() for t in split.get_legend().get_texts()]
    assert legend == ["success", "failure", "chance (0.5)"]
    assert _chance(panels[TITLES["heldout_auc"]]) == [0.5]
    assert _chance(panels[TITLES["explanation"]]) == [0.5]
    assert np.isclose(_chance(panels[TITLES["heldout_loss"]])[0], 2 * math.log(2))
    shaping = _data_lines(panels[TITLES["shaping"]])
    assert [ln.get_gid() for ln in shaping] == [
        "se:shaping_success",
        "se:shaping_failure",
        "se:shaping_batch",
    ]
    assert (
        sum(len(_data_lines(ax)) for ax in panels.values()) == 2 + 2 + 2 + 1 + 2 + 2 + 2 + 2 + 3
    )  # score, rates, expl., loss, auc, split, h, r, shaping
    for ax in panels.values():  # one band per line
        bands = {c.get_gid() for c in ax.collections}
        assert bands == {f"{ln.get_gid()}:band" for ln in _data_lines(ax)}

    # the mean over seeds, exactly (no smoothing)
    ln = _data_lines(panels[TITLES["delta_h"]])[1]
    runs = df[df["variant"] == "se"].pivot(
        index="episode", columns="run_id", values=ln.get_gid()[3:]
    )
    np.testing.assert_array_equal(ln.get_xdata(), np.arange(1, EPISODES + 1))
    np.testing.assert_allclose(ln.get_ydata(), runs.mean(axis=1))

    # groups' legend above the grid (no spare cell): colours and seed counts
    legend = group_legend(fig)
    assert legend in fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [f"{rlfd} (2 seeds)", f"{se} (2 seeds)"]


def test_discriminator_panels_show_a_blow_up_on_symmetric_log_axes():
    df = synthetic_histories(groups=(("se", "se"), ("se-q1e-6", "se")), se_free=())
    blown = df.variant == "se-q1e-6"
    df["se_loss"] = np.where(blown, 40.0, 1.2)
    df["se_logit_success"] = np.where(blown, 2000.0, 0.5)
    df["se_logit_failure"] = np.where(blown, 40.0, -0.5)
    df["se_log_q_min"] = np.where(blown, -5000.0, -4.0)
    fig = plot_diagnostics(df, smooth=1, panels=DISCRIMINATOR_PANELS, title="Discriminator")
    panels = _panels(fig)
    assert list(panels) == [p.title for p in DISCRIMINATOR_PANELS]
    assert fig.get_suptitle().startswith("Discriminator: ")
    titles = {p.key: p.title for p in DISCRIMINATOR_PANELS}
    logits = panels[titles["train_logits"]]
    assert logits.get_yscale() == "symlog" and panels[titles["log_q"]].get_yscale() == "symlog"
    blown_line = [ln for ln in _data_lines(logits) if ln.get_gid() == "se-q1e-6:se_logit_success"]
    assert np.allclose(blown_line[0].get_ydata(), 2000.0)
    loss = panels[titles["train_loss"]]
    assert loss.get_yscale() == "log" and np.isclose(_chance(loss)[0], LOSS_CHANCE)
    assert panels[titles["large_logits"]].get_ylim() == (-0.03, 1.03)
    PREVIEW.mkdir(parents=True, exist_ok=True)
    save_figure(fig, PREVIEW / "discriminator_test")


def test_a_symmetric_log_panel_within_a_decade_is_drawn_linear_with_its_ticks():
    """TD3's log q is one constant and its logits stay within 1 to 7: on a symmetric log axis
    such a panel had no tick in view, so a panel whose values stay below SYMLOG_FROM in size is
    drawn on a linear axis (the blow-up test keeps the symmetric log axis)."""
    df = synthetic_histories(groups=(("se", "se"),), se_free=())
    df["se_log_q_min"] = df["se_log_q_max"] = -2.30259
    df["se_logit_success"] = 4.0 + np.sin(df["episode"].to_numpy(dtype=float))
    df["se_logit_failure"] = 1.5
    fig = plot_diagnostics(df, smooth=1, panels=DISCRIMINATOR_PANELS, title="Discriminator")
    panels = _panels(fig)
    titles = {p.key: p.title for p in DISCRIMINATOR_PANELS}
    for key in ("train_logits", "log_q"):
        ax = panels[titles[key]]
        low, high = ax.get_ylim()
        in_view = [t for t in ax.get_yticks() if low <= t <= high]
        assert ax.get_yscale() == "linear" and len(in_view) >= 2, key
        assert "symmetric log" not in ax.get_ylabel()


def test_labels_share_a_variant_smoothing_short_seed_and_log_axis():
    # two labels of the se variant: the second gets a tab10 colour; one seed stops at 30
    df = synthetic_histories(groups=(("se", "se"), ("se-frozen", "se")), se_free=(), short=30)
    fig = plot_diagnostics(df, smooth=5)
    panels = _panels(fig)
    assert list(panels) == [p.title for p in PANELS]  # 10 panels: 4 x 3, two spare cells
    legend = group_legend(fig)
    assert legend is not None and legend.axes.get_gid() == LEGEND_GID
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts == [f"{VARIANTS['se'].label_for('td3')} (2 seeds)", "se-frozen (2 seeds)"]
    score = _data_lines(panels[TITLES["score"]])
    assert to_rgba(score[0].get_color()) == to_rgba(VARIANTS["se"].colour)
    assert to_rgba(score[1].get_color()) in [to_rgba(c) for c in TAB10]
    assert to_rgba(score[1].get_color()) != to_rgba(score[0].get_color())
    # the short seed cuts its group's line to 30 episodes; the smoothing is per seed, then mean
    assert len(score[0].get_xdata()) == 30 and len(score[1].get_xdata()) == EPISODES
    wide = df[df["variant"] == "se-frozen"].pivot(
        index="episode", columns="run_id", values="score_100"
    )
    np.testing.assert_allclose(
        score[1].get_ydata(), wide.rolling(5, min_periods=1).mean().mean(axis=1)
    )
    stats = series_stats(df[df["variant"] == "se"], "score_100", smooth=5)
    assert int(stats["n"].iloc[0]) == 2 and stats.index.max() == 30
    assert panels[TITLES["utilities"]].get_yscale() == "log"
    PREVIEW.mkdir(parents=True, exist_ok=True)
    paths = save_figure(fig, PREVIEW / "diagnostics_test")
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_baselines_only_no_diagnostics_and_ambiguous_pairs():
    # a frame with only load_histories' own columns: the outcome panels, no crash
    base = synthetic_histories(se_free=("se", "rlfd"))[HISTORY_COLUMNS]
    fig = plot_diagnostics(base)
    assert list(_panels(fig)) == [TITLES["score"], TITLES["rates"]]
    alone = plot_diagnostics(synthetic_histories(groups=(("rlfd", "rlfd"),)))
    assert alone._suptitle.get_text().startswith("Training diagnostics:")  # no SE-Net here
    with_se = plot_diagnostics(synthetic_histories())
    assert with_se._suptitle.get_text().startswith("SE-Net diagnostics:")
    # SA-GAN-GCL logs its discriminator as se_*: still no SE-Net
    gail = synthetic_histories(groups=(("gan-gcl", "gan-gcl"),), se_free=())
    assert plot_diagnostics(gail)._suptitle.get_text().startswith("Training diagnostics:")
    assert len(_data_lines(_panels(fig)[TITLES["rates"]])) == 2
    # sparse logging (every 5th episode, NaN between) and a NaN-only series are fine
    sparse = synthetic_histories()
    sparse.loc[sparse["episode"] % 5 != 0, "se_heldout_auc"] = np.nan
    sparse["se_heldout_acc"] = np.nan
    fig = plot_diagnostics(sparse, smooth=1)
    auc = _data_lines(_panels(fig)[TITLES["heldout_auc"]])
    assert [ln.get_gid() for ln in auc] == ["se:se_heldout_auc"]
    np.testing.assert_array_equal(auc[0].get_xdata(), np.arange(5, EPISODES + 1, 5))
    with pytest.raises(SerlfdError, match="none of the diagnostic metrics"):
        plot_diagnostics(base.drop(columns=["score_100", "success_rate_100"]))
    two = pd.concat([synthetic_histories(), synthetic_histories(domain="robot-push-simple")])
    with pytest.raises(SerlfdError, match="one \\(domain, agent\\) per figure"):
        plot_diagnostics(two)
    with pytest.raises(SerlfdError):
        plot_diagnostics(base.iloc[0:0])


def test_a_label_column_groups_runs_where_not_empty():
    df = synthetic_histories(groups=(("se", "se"), ("rlfd", "rlfd")))
    df["label"] = np.where(df["seed"] == 92, "", df["variant"] + "-x")  # seed 92: no label
    lines = _data_lines(_panels(plot_diagnostics(df, smooth=1))[TITLES["score"]])
    assert [ln.get_label() for ln in lines] == ["TD3fD", "rlfd-x", "TD3fD+SE (paper logit)", "se-x"]
    assert [ln.get_gid() for ln in lines][::2] == ["rlfd:score_100", "se:score_100"]
    colours = [to_rgba(ln.get_color()) for ln in lines]
    assert colours[0] == to_rgba(VARIANTS["rlfd"].colour) and len(set(colours)) == 4


def test_render_preview():
    """A full figure to look at: /tmp/diag_check.png (or $SERLFD_DIAG_PREVIEW)."""
    df = synthetic_histories(
        groups=(("rlfd", "rlfd"), ("se", "se"), ("se-frozen", "se")),
        seeds=(777, 92, 450),
        se_free=("rlfd",),
    )
    out = Path(os.environ.get("SERLFD_DIAG_PREVIEW", "/tmp/diag_check"))
    paths = save_figure(plot_diagnostics(df, smooth=5), out)
    assert paths[0].stat().st_size > 20_000 and paths[1].read_bytes()[:5] == b"%PDF-"


# --- the command, on a real store ------------------------------------------------------------


def _track(tracker, recipe, variant, seed, hist, parent=None, name=None):
    """One seed run as the trainer makes it (as in tests/test_plots.py)."""
    run_id = tracker.start(recipe, variant, seed, "smoke", parent_run_id=parent, run_name=name)
    n = len(next(iter(hist.values())))
    for i in range(n):
        tracker.log_episode(i + 1, {key: float(values[i]) for key, values in hist.items()})
        if (i + 1) % recipe.tracking.log_every == 0:
            tracker.flush()
    tracker.set_terminated("FINISHED")
    return run_id


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Robot-Push TD3 (rlfd baseline, se, and se runs tagged serlfd.label = se-frozen) and
    Robot-Push-Simple TD3 (se), two seeds each, with synthetic diagnostics."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        results = tmp_path_factory.mktemp("results")
        tracker = MlflowTracker(results)
    layout = {
        "robot-push": (("rlfd", "rlfd"), ("se", "se"), ("se-frozen", "se")),
        "robot-push-simple": (("se", "se"),),
    }
    for domain, groups in layout.items():
        recipe = load_recipe(recipe_path(domain, "td3"), profile="smoke")
        parent = tracker.start_parent(domain, "td3", "smoke", "ablation")
        tracker.set_terminated("FINISHED", run_id=parent)
        df = synthetic_histories(groups=groups, domain=domain)
        for _, run in df.groupby("run_id", sort=False):
            label, variant = run["variant"].iloc[0], run["base_variant"].iloc[0]
            metrics = ["score", "score_100", "success", "success_rate_100"]
            if variant != "rlfd":
                metrics += SE_METRICS
            hist = {m: run[m].to_numpy() for m in metrics}
            seed = int(run["seed"].iloc[0])
            tracked = _track(tracker, recipe, variant, seed, hist, parent, f"{label}-seed{seed}")
            tracker.client.set_tag(tracked, "serlfd.label", label)  # as `train --label` does
    return results, tracker.tracking_uri


@pytest.fixture
def plot_app(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    app = typer.Typer(pretty_exceptions_enable=False, add_completion=False)
    app.command("diagnostics")(diagnostics_command)
    app.command("other")(lambda: None)  # two commands: "diagnostics" stays a subcommand
    return app


def _invoke(app, *args):
    result = CliRunner().invoke(app, ["diagnostics", *map(str, args)])
    return result


def _figures_run(uri, domain):
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(f"{domain}/td3")
    runs = client.search_runs(
        [exp.experiment_id],
        filter_string=f"attributes.run_name = 'figures' and tags.`{PROFILE_TAG}` = 'smoke'",
    )
    assert len(runs) == 1 and runs[0].data.tags[KIND_TAG] == KIND_PARENT
    return client, runs[0].info.run_id


def test_diagnostics_command_writes_png_pdf_and_logs(store, plot_app, tmp_path):
    results, uri = store
    args = ("--results", results, "--profile", "smoke", "--domain", "robot-push", "--smooth", 5)
    result = _invoke(plot_app, *args)
    assert result.exit_code == 0, (result.output, result.exception)
    stem = results / "figures" / "diagnostics"
    png, pdf = stem.with_name("diagnostics.png"), stem.with_name("diagnostics.pdf")
    assert f"{png}\n{pdf}\n" in result.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and pdf.read_bytes()[:5] == b"%PDF-"
    # the same figure as plot_diagnostics on the store's histories (labels from the tag)
    df = _filter_runs(load_histories(uri, profile="smoke"), "robot-push", None, None, None)
    assert set(df["variant"]) == {"rlfd", "se", "se-frozen"}
    fig = plot_diagnostics(df, smooth=5)
    assert png.read_bytes() == save_figure(fig, tmp_path / "direct")[0].read_bytes()
    legend = [t.get_text() for t in group_legend(fig).get_texts()]
    assert legend == ["TD3fD (2 seeds)", "TD3fD+SE (paper logit) (2 seeds)", "se-frozen (2 seeds)"]
    assert len(_panels(fig)) == len(PANELS)
    client, run_id = _figures_run(uri, "robot-push")
    assert f"logged figures/diagnostics.png, figures/diagnostics.pdf to MLflow run {run_id}" in (
        result.stdout
    )
    assert {"figures/diagnostics.png", "figures/diagnostics.pdf"} <= {
        a.path for a in client.list_artifacts(run_id, "figures")
    }

    # every (domain, agent): one figure each, suffixed; filters; no MLflow logging
    out = tmp_path / "figs" / "diag"
    result = _invoke(
        plot_app, "--results", results, "--profile", "smoke", "--out", out, "--label", "se",
        "--no-log-to-mlflow",
    )  # fmt: skip
    assert result.exit_code == 0, (result.output, result.exception)
    for domain in ("robot-push", "robot-push-simple"):
        for ext in ("png", "pdf"):
            assert (out.parent / f"diag_{domain}_td3.{ext}").is_file()
    assert "logged" not in result.stdout and not out.with_name("diag.png").exists()


def test_diagnostics_command_bad_input(store, plot_app, tmp_path):
    results, _uri = store
    result = _invoke(plot_app, "--results", results, "--label", "nope")
    assert isinstance(result.exception, SerlfdError)
    assert result.exception.field == "--label" and "se-frozen" in str(result.exception)
    result = _invoke(plot_app, "--results", results, "--domain", "pacman")
    assert isinstance(result.exception, SerlfdError) and result.exception.field == "--domain"
    result = _invoke(plot_app, "--results", tmp_path / "empty")
    assert "tracking store not found" in str(result.exception)
    result = _invoke(plot_app, "--results", results, "--smooth", 0)
    assert result.exit_code == 2
