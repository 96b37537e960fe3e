"""Plots from real tracked runs: MLflow (SQLite) -> histories -> curves, table; explanation records;
the `serlfd plot curves|table|explain` commands.

Runs are tracked the way the trainer tracks them (``MlflowTracker.start`` with a smoke recipe, one
parent run per experiment, ``log_episode`` / ``flush`` / ``set_terminated``) in a temporary SQLite
store, with synthetic but known score histories, and every check compares matplotlib objects /
table numbers with values computed here directly from those histories.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
import typer
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from typer.testing import CliRunner

from serlfd_cli.errors import SerlfdError
from serlfd_cli.plots.commands import curves_command, explain_command, table_command
from serlfd_cli.plots.curves import plot_curves, save_figure
from serlfd_cli.plots.data import HISTORY_COLUMNS, load_histories
from serlfd_cli.plots.explain import (
    TRUE_COLOUR,
    U_CMAP,
    chosen_steps,
    normalised_utilities,
    plot_explanation,
)
from serlfd_cli.plots.table import (
    paper_final_scores,
    results_table,
    write_table,
)
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.tracking import (
    KIND_PARENT,
    KIND_SEED,
    KIND_TAG,
    MLFLOW_PARENT_TAG,
    PROFILE_TAG,
    SEED_TAG,
)
from serlfd_cli.tracking.explanations import artifact_path, load_explanation, save_explanation
from serlfd_cli.tracking.mlflow import MlflowTracker
from serlfd_cli.variants import VARIANTS

# (domain, agent) -> variant -> seeds; one seed of ("robot-push", "td3", "se") stops early.
LAYOUT = {
    ("robot-push", "td3"): {"rlfd": [777, 92, 450], "se": [777, 92, 450], "se-nrs": [777, 92]},
    ("robot-push-simple", "sac"): {"rlfd": [777, 92], "gan-gcl": [777, 92, 450]},
}
EPISODES = 30
SHORT = ("robot-push", "td3", "se", 450, 24)  # this seed stops after 24 episodes
PREVIEW = Path(os.environ.get("SERLFD_PLOTS_PREVIEW", "/tmp/plots_preview"))


def _scores(domain: str, agent: str, variant: str, seed: int, n: int) -> np.ndarray:
    """A deterministic, distinct score history per run."""
    rng = np.random.default_rng(zlib.crc32(f"{domain}/{agent}/{variant}/{seed}".encode()))
    base = {"rlfd": 1.0, "se": 30.0, "se-nrs": 25.0, "gan-gcl": 4.0}[variant]
    return np.round(rng.normal(0.0, 3.0, n) + np.linspace(0, base, n), 3)


@pytest.fixture(autouse=True)
def _no_env_uri(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


def _track(tracker: MlflowTracker, recipe, variant, seed, profile, hist, parent=None, finish=True):
    """One seed run as the trainer makes it: start, an episode at a time, flush every log_every."""
    run_id = tracker.start(recipe, variant, seed, profile, parent_run_id=parent)
    n = len(next(iter(hist.values())))
    for i in range(n):
        tracker.log_episode(i + 1, {key: float(values[i]) for key, values in hist.items()})
        if (i + 1) % recipe.tracking.log_every == 0:
            tracker.flush()
    if finish:
        tracker.set_terminated("FINISHED")
    else:
        tracker.flush()  # left RUNNING
    return run_id


class Store(NamedTuple):
    uri: str  # sqlite:///<results>/mlflow.db
    truth: dict[tuple, dict[str, np.ndarray]]  # (domain, agent, variant, seed) -> metric -> values
    results: Path
    run_ids: dict[tuple, str]  # (domain, agent, variant, seed) -> run id


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Store:
    """A results folder with its embedded store, tracked as the trainer tracks."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        results = tmp_path_factory.mktemp("results")
        tracker = MlflowTracker(results)
    uri, client = tracker.tracking_uri, tracker.client
    truth: dict[tuple, dict[str, np.ndarray]] = {}
    run_ids: dict[tuple, str] = {}
    for (domain, agent), variants in LAYOUT.items():
        recipe = load_recipe(recipe_path(domain, agent), profile="smoke")
        # The parent of the seeds, with a score of its own: it must be skipped.
        parent = tracker.start_parent(domain, agent, "smoke", "ablation")
        client.log_metric(parent, "score_100", 123.0, step=1)
        tracker.set_terminated("FINISHED", run_id=parent)
        for variant, seeds in variants.items():
            for seed in seeds:
                n = SHORT[4] if (domain, agent, variant, seed) == SHORT[:4] else EPISODES
                score = _scores(domain, agent, variant, seed, n)
                success = (score > 10).astype(float)
                hist = {
                    "score": score,
                    "score_100": np.cumsum(score) / np.arange(1, n + 1),
                    "success": success,
                    "success_rate_100": np.cumsum(success) / np.arange(1, n + 1),
                }
                key = (domain, agent, variant, seed)
                run_ids[key] = _track(tracker, recipe, variant, seed, "smoke", hist, parent=parent)
                truth[key] = hist
        # Noise that must be skipped: a running run, another profile, a seed run without a seed
        # tag, and a run with the old untagged names (domain, seed, ...) but no serlfd.kind.
        _track(tracker, recipe, "se-nu", 1, "smoke", {"score_100": [99.0]}, finish=False)
        _track(tracker, recipe, "rlfd", 5, "paper", {"score_100": [55.0]})
        seedless = _track(tracker, recipe, "rlfd", 6, "smoke", {"score_100": [77.0]})
        client.delete_tag(seedless, SEED_TAG)
        legacy = client.create_run(
            tracker.experiment_id(domain, agent),
            tags={
                "domain": domain,
                "agent": agent,
                "variant": "rlfd",
                "seed": "7",
                "profile": "smoke",
            },
        )
        client.log_metric(legacy.info.run_id, "score_100", 66.0, step=1)
        client.set_terminated(legacy.info.run_id)
    client.create_experiment("Default-ish")  # not "<domain>/<agent>": ignored
    return Store(uri, truth, results, run_ids)


@pytest.fixture(scope="module")
def histories(store):
    uri = store.uri
    return load_histories(uri, profile="smoke")


def _common_mean(truth, domain, agent, variant):
    runs = [
        h["score_100"]
        for (d, a, v, _s), h in truth.items()
        if (d, a, v) == (domain, agent, variant)
    ]
    n = min(len(r) for r in runs)
    stack = np.stack([r[:n] for r in runs])
    return np.arange(1, n + 1), stack


# --- load_histories --------------------------------------------------------------------------


def test_load_histories_returns_the_tracked_seeds(store, histories):
    uri, truth = store.uri, store.truth
    df = histories
    assert list(df.columns) == HISTORY_COLUMNS
    got = {
        tuple(k)
        for k in df[["domain", "agent", "variant", "seed"]]
        .drop_duplicates()
        .itertuples(index=False)
    }
    assert got == set(truth)  # no parent, running, other-profile or seedless run
    assert df["profile"].eq("smoke").all()
    for key, hist in truth.items():
        run = df[
            (
                df[["domain", "agent", "variant", "seed"]]
                == pd.Series(key, index=["domain", "agent", "variant", "seed"])
            ).all(axis=1)
        ]
        assert run["run_id"].unique().tolist() == [store.run_ids[key]]
        assert run["episode"].tolist() == list(range(1, len(hist["score"]) + 1))
        for metric, values in hist.items():
            np.testing.assert_allclose(run[metric].to_numpy(), values)
    everything = load_histories(uri)  # all profiles: the "paper" run appears
    assert set(everything["profile"]) == {"smoke", "paper"}
    running = load_histories(uri, profile="smoke", include_running=True)
    assert set(running["variant"]) > set(df["variant"]) and "se-nu" in set(running["variant"])
    one = load_histories(uri, experiments=["robot-push/td3"], profile="smoke")
    assert set(one["domain"]) == {"robot-push"}


def test_load_histories_errors(store, tmp_path):
    uri = store.uri
    with pytest.raises(SerlfdError, match="no experiment named 'pacman/sql'"):
        load_histories(uri, experiments=["pacman/sql"])
    with pytest.raises(SerlfdError, match="tracking store not found"):
        load_histories(tmp_path / "missing.db")
    assert load_histories(uri, profile="nope").empty
    with pytest.raises(SerlfdError, match="may not contain quotes"):
        load_histories(uri, profile="x' or tags.`serlfd.profile` != 'x")


def test_store_is_tracked_like_the_trainer(store):
    """The fixture's runs carry the tracking package's tags (so the skips above mean something)."""
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=store.uri)
    run = client.get_run(store.run_ids[("robot-push", "td3", "se", 777)])
    tags = run.data.tags
    assert tags[KIND_TAG] == KIND_SEED and tags[PROFILE_TAG] == "smoke" and tags[SEED_TAG] == "777"
    parent = client.get_run(tags[MLFLOW_PARENT_TAG])
    assert parent.data.tags[KIND_TAG] == KIND_PARENT and parent.data.metrics["score_100"] == 123.0
    assert run.info.run_name == "se-seed777-smoke" and run.info.status == "FINISHED"


# --- curves ----------------------------------------------------------------------------------


def test_plot_curves_panels_lines_and_legends(store, histories):
    truth = store.truth
    fig = plot_curves(histories)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["Robot-Push (TD3fD)", "Robot-Push-Simple (SACfD)"]
    for ax, ((domain, agent), variants) in zip(axes, LAYOUT.items(), strict=True):
        assert ax.get_xlabel() == "Episode"
        assert ax.get_ylabel() == "Score (100-episode mean)"
        order = [v for v in VARIANTS if v in variants]
        lines = ax.get_lines()
        assert [ln.get_gid() for ln in lines] == order
        assert [ln.get_label() for ln in lines] == [VARIANTS[v].label_for(agent) for v in order]
        legend = ax.get_legend()
        assert [t.get_text() for t in legend.get_texts()] == [ln.get_label() for ln in lines]
        for ln, variant in zip(lines, order, strict=True):
            assert to_rgba(ln.get_color()) == to_rgba(VARIANTS[variant].colour)
            x, stack = _common_mean(truth, domain, agent, variant)
            np.testing.assert_array_equal(ln.get_xdata(), x)
            np.testing.assert_allclose(ln.get_ydata(), stack.mean(axis=0))
            band = next(c for c in ax.collections if c.get_gid() == f"{variant}:band")
            assert 0.1 <= band.get_alpha() <= 0.3
            assert np.allclose(band.get_facecolor()[0][:3], to_rgba(VARIANTS[variant].colour)[:3])
    # the short seed cuts the Robot-Push TD3fD+SE curve to its 24 episodes
    se = next(ln for ln in axes[0].get_lines() if ln.get_gid() == "se")
    assert len(se.get_xdata()) == SHORT[4]


def test_configurations_of_one_variant_get_colours_of_their_own(histories):
    """A labelled configuration (``se-literal``) never shares its variant's colour, nor another's."""
    panel = histories[(histories.domain == "robot-push") & (histories.agent == "td3")].copy()
    literal = panel[panel.variant == "se"].copy()
    literal["variant"], literal["base_variant"] = "se-literal", "se"
    stepcost = panel[panel.variant == "rlfd"].copy()
    stepcost["variant"], stepcost["base_variant"] = "rlfd-stepcost", "rlfd"
    fig = plot_curves(pd.concat([panel.assign(base_variant=panel.variant), literal, stepcost]))
    lines = {ln.get_gid(): to_rgba(ln.get_color()) for ln in fig.axes[0].get_lines()}
    assert lines["se"] == to_rgba(VARIANTS["se"].colour)
    assert lines["rlfd"] == to_rgba(VARIANTS["rlfd"].colour)
    assert len(set(lines.values())) == len(lines) >= 4
    for label in ("se-literal", "rlfd-stepcost"):  # not a shade of a colour in use either
        others = [np.array(c[:3]) for g, c in lines.items() if g != label]
        assert min(np.linalg.norm(np.array(lines[label][:3]) - o) for o in others) >= 0.45


def _band_bounds(band, x):
    """(lower, upper) y of a fill_between band at each x."""
    verts = band.get_paths()[0].vertices
    lower, upper = np.full(len(x), np.nan), np.full(len(x), np.nan)
    for vx, vy in verts:
        i = np.searchsorted(x, vx)
        if i < len(x) and x[i] == vx:
            lower[i] = vy if np.isnan(lower[i]) else min(lower[i], vy)
            upper[i] = vy if np.isnan(upper[i]) else max(upper[i], vy)
    return lower, upper


def test_bands_are_std_or_minmax(store, histories):
    truth = store.truth
    for minmax in (False, True):
        fig = plot_curves(histories, minmax=minmax)
        for ax, ((domain, agent), variants) in zip(fig.axes, LAYOUT.items(), strict=False):
            for variant in variants:
                x, stack = _common_mean(truth, domain, agent, variant)
                band = next(c for c in ax.collections if c.get_gid() == f"{variant}:band")
                lower, upper = _band_bounds(band, x.astype(float))
                if minmax:
                    np.testing.assert_allclose(lower, stack.min(axis=0))
                    np.testing.assert_allclose(upper, stack.max(axis=0))
                else:
                    std = stack.std(axis=0, ddof=1)
                    np.testing.assert_allclose(lower, stack.mean(0) - std)
                    np.testing.assert_allclose(upper, stack.mean(0) + std)


def test_smoothing_and_save(histories, tmp_path):
    fig = plot_curves(histories, smooth=5)
    raw = plot_curves(histories)
    a = fig.axes[0].get_lines()[0].get_ydata()
    b = raw.axes[0].get_lines()[0].get_ydata()
    np.testing.assert_allclose(a, pd.Series(b).rolling(5, min_periods=1).mean())  # mean commutes
    paths = save_figure(raw, tmp_path / "figs" / "curves.smoke")
    assert [p.name for p in paths] == ["curves.smoke.png", "curves.smoke.pdf"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and paths[0].stat().st_size > 10_000
    assert paths[1].read_bytes()[:5] == b"%PDF-" and paths[1].stat().st_size > 5_000
    PREVIEW.mkdir(parents=True, exist_ok=True)
    save_figure(raw, PREVIEW / "curves_test")
    with pytest.raises(SerlfdError):
        plot_curves(histories.iloc[0:0])


# --- table -----------------------------------------------------------------------------------


def test_results_table_numbers(store, histories, tmp_path):
    truth = store.truth
    table = results_table(histories)
    expected_keys = [(d, a, v) for (d, a), vs in LAYOUT.items() for v in VARIANTS if v in vs]
    assert (
        list(zip(table["domain"], table["agent"], table["variant"], strict=True)) == expected_keys
    )
    for row in table.itertuples(index=False):
        x, stack = _common_mean(truth, row.domain, row.agent, row.variant)
        final = stack[:, -1]
        assert row.final_episode == x[-1]
        assert row.n_seeds == len(final)
        assert row.label == VARIANTS[row.variant].label_for(row.agent)
        assert row.mean == pytest.approx(final.mean())
        assert row.std == pytest.approx(final.std(ddof=1))
        s = np.sort(final)
        assert row.iqm == pytest.approx(s.mean())  # rliable's IQM trims floor(n/4): none of 3
        assert s[0] - 1e-12 <= row.iqm_low <= row.iqm <= row.iqm_high <= s[-1] + 1e-12
        assert row.iqm_low < row.iqm < row.iqm_high  # seeds differ: a real interval
        paper = paper_final_scores().get((row.domain, row.agent, row.variant), np.nan)
        assert row.paper == pytest.approx(paper, nan_ok=True)
    assert table.loc[table["variant"] == "se", "final_episode"].item() == SHORT[4]
    assert paper_final_scores()[("robot-push", "td3", "se")] == 29.0
    again = results_table(histories)  # a fixed bootstrap seed: reproducible
    pd.testing.assert_frame_equal(table, again)
    md, csv = write_table(table, tmp_path / "results")
    text = md.read_text()
    assert "TD3fD+SE" in text and "~29" in text and "Paper" in text
    back = pd.read_csv(csv)
    np.testing.assert_allclose(back["mean"], table["mean"])


# --- explanations ----------------------------------------------------------------------------


def _record(tmp_path, t=12, n=20, h=32, w=32):
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, size=(t, h, w, 3), dtype=np.uint8)
    p = np.where(rng.random((t, n)) < 0.4, 1.0, -1.0)
    u = rng.normal(0, 1, (t, n))
    names = [f"is_pred_{i}_pushedTo_yellow" for i in range(n)]
    path = save_explanation(
        tmp_path / "explain" / "episode_7.npz",
        frames,
        p,
        u,
        names,
        rewards=rng.random(t),
        domain="robot-remove-and-push",
        agent="td3",
        variant="se",
        seed=777,
        episode=7,
    )
    return path, p, u.astype(np.float32)


def test_plot_explanation_cells_and_images(tmp_path):
    path, p, u = _record(tmp_path)
    record = load_explanation(path)
    assert record.n_predicates == 20 and record.meta["episode"] == 7
    fig = plot_explanation(record, max_steps=8)
    rows = chosen_steps(12, 8)
    assert len(rows) == 8 and rows[0] == 0 and rows[-1] == 11
    image_axes = [ax for ax in fig.axes if ax.get_images()]
    assert [ax.get_gid() for ax in image_axes] == [f"frame:{r}" for r in rows]
    assert [ax.get_title() for ax in image_axes] == [f"step {r}" for r in rows]
    weights = normalised_utilities(u)
    assert weights.sum() == pytest.approx(1.0)
    for r in rows:
        ax = next(a for a in fig.axes if a.get_gid() == f"table:{r}")
        cells = ax.tables[0].get_celld()
        assert len(cells) == 2 * (20 + 1)
        assert cells[(0, 0)].get_text().get_text() == "p"
        for i in range(20):
            want = TRUE_COLOUR if p[r, i] > 0 else "white"
            assert to_rgba(cells[(i + 1, 0)].get_facecolor()) == to_rgba(want)
            np.testing.assert_allclose(
                cells[(i + 1, 1)].get_facecolor(), U_CMAP(weights[r, i] / weights.max()), atol=1e-6
            )
            assert (cells[(i + 1, 1)].get_text().get_text() == "−") == (u[r, i] < 0)
    labels = next(a for a in fig.axes if a.get_gid() == "labels").tables[0].get_celld()
    assert [labels[(i + 1, 0)].get_text().get_text() for i in range(20)] == list(
        record.predicate_names
    )
    PREVIEW.mkdir(parents=True, exist_ok=True)
    save_figure(fig, PREVIEW / "explain_test_20")


def test_plot_explanation_short_record_two_predicates(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(3, 36, 100, 3), dtype=np.uint8)
    path = save_explanation(
        tmp_path / "pac.npz",
        frames,
        np.array([[1, -1], [1, 1], [-1, -1]]),
        np.zeros((3, 2)),
        ["is_ghost_nearby", "is_eat_capsule"],
    )
    fig = plot_explanation(load_explanation(path), max_steps=8)
    assert sum(1 for ax in fig.axes if ax.get_images()) == 3  # fewer steps than max_steps
    cells = next(a for a in fig.axes if a.get_gid() == "table:1").tables[0].get_celld()
    assert to_rgba(cells[(2, 0)].get_facecolor()) == to_rgba(TRUE_COLOUR)
    assert to_rgba(cells[(1, 1)].get_facecolor()) == to_rgba("white")  # u == 0 everywhere


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda a: a.pop("u"), "u"),
        (lambda a: a.update(p=np.zeros((4, 3))), "p"),
        (lambda a: a.update(u=np.ones((4, 2))), "u"),
        (lambda a: a.update(frames=np.zeros((4, 8, 8, 3), dtype=np.float32)), "frames"),
        (lambda a: a.update(frames=np.zeros((4, 8, 8), dtype=np.uint8)), "frames"),
        (lambda a: a.update(predicate_names=np.array(["a", "b"])), "p"),
        (lambda a: a.update(rewards=np.zeros(3)), "rewards"),
        (lambda a: a.update(u=np.full((4, 3), np.nan)), "u"),
        (
            lambda a: a.update(predicate_names=np.array(["a", None, "c"], dtype=object)),
            "predicate_names",
        ),
    ],
)
def test_load_explanation_rejects_bad_records(tmp_path, change, field):
    arrays = {
        "frames": np.zeros((4, 8, 8, 3), dtype=np.uint8),
        "p": np.ones((4, 3)),
        "u": np.zeros((4, 3)),
        "predicate_names": np.array(["a", "b", "c"]),
    }
    change(arrays)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(SerlfdError) as err:
        load_explanation(path)
    assert err.value.field == field and err.value.path == str(path)
    assert str(path) in str(err.value)


def test_load_explanation_missing_or_corrupt(tmp_path):
    with pytest.raises(SerlfdError, match="not found"):
        load_explanation(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(SerlfdError, match="not a readable"):
        load_explanation(junk)


# --- the `serlfd plot curves|table|explain` commands -----------------------------------------


@pytest.fixture(scope="module")
def plot_app():
    """The three commands on a small app, registered as the real CLI will register them."""
    app = typer.Typer(pretty_exceptions_enable=False, add_completion=False)
    app.command("curves")(curves_command)
    app.command("table")(table_command)
    app.command("explain")(explain_command)
    return app


def _invoke(app, *args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def _ok(result):
    assert result.exit_code == 0, (result.output, result.exception)
    return result.stdout


def _serlfd_error(result) -> str:
    """The command failed with a one-line SerlfdError (what `serlfd` prints), no other exception."""
    assert result.exit_code != 0
    assert isinstance(result.exception, SerlfdError), repr(result.exception)
    text = str(result.exception)
    assert "\n" not in text and "Traceback" not in result.output
    return text


def _figures_runs(uri: str, profile: str) -> dict[tuple[str, str], str]:
    """(domain, agent) -> id of each experiment's figures run(s) for the profile (exactly one)."""
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    found = {}
    for domain, agent in LAYOUT:
        exp = client.get_experiment_by_name(f"{domain}/{agent}")
        runs = client.search_runs(
            [exp.experiment_id],
            filter_string=f"attributes.run_name = 'figures' and tags.`{PROFILE_TAG}` = '{profile}'",
        )
        assert len(runs) == 1, [r.info.run_id for r in runs]
        assert runs[0].data.tags[KIND_TAG] == KIND_PARENT and runs[0].info.status == "FINISHED"
        found[(domain, agent)] = runs[0].info.run_id
    return found


def _artifacts(uri: str, run_id: str, folder: str) -> dict[str, bytes]:
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    out = {}
    for info in client.list_artifacts(run_id, folder):
        local = client.download_artifacts(run_id, info.path, str(PREVIEW / "downloads" / run_id))
        out[info.path] = Path(local).read_bytes()
    return out


def _png(fig, path: Path) -> bytes:
    return save_figure(fig, path)[0].read_bytes()


def test_curves_command_files_and_figures_run(store, histories, plot_app, tmp_path):
    out = _ok(_invoke(plot_app, "curves", "--results", store.results, "--profile", "smoke"))
    stem = store.results / "figures" / "curves"
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    assert f"{png}\n{pdf}\n" in out and pdf.read_bytes()[:5] == b"%PDF-"
    # the smoke histories' figure, exactly (nothing from the parent, figures or paper runs)
    assert png.read_bytes() == _png(plot_curves(histories), tmp_path / "direct")
    runs = _figures_runs(store.uri, "smoke")
    for run_id in runs.values():
        assert f"logged figures/curves.png, figures/curves.pdf to MLflow run {run_id}" in out
        logged = _artifacts(store.uri, run_id, "figures")
        assert logged["figures/curves.png"] == png.read_bytes()
        assert logged["figures/curves.pdf"] == pdf.read_bytes()
    # again, min/max bands to another stem: the figures runs are reused
    custom = tmp_path / "figs" / "mm"
    args = ("--profile", "smoke", "--minmax", "--smooth", "3", "--out", custom)
    _ok(_invoke(plot_app, "curves", "--results", store.results, *args))
    assert custom.with_suffix(".png").read_bytes() == _png(
        plot_curves(histories, minmax=True, smooth=3), tmp_path / "direct_mm"
    )
    assert _figures_runs(store.uri, "smoke") == runs
    for run_id in runs.values():
        assert {"figures/mm.png", "figures/mm.pdf", "figures/curves.png"} <= set(
            _artifacts(store.uri, run_id, "figures")
        )
    # --no-log-to-mlflow writes the files only
    quiet = tmp_path / "quiet"
    out = _ok(
        _invoke(
            plot_app,
            "curves",
            "--results",
            store.results,
            "--profile",
            "smoke",
            "--out",
            quiet,
            "--no-log-to-mlflow",
        )
    )
    assert quiet.with_suffix(".png").is_file() and "logged" not in out
    for run_id in runs.values():
        assert "figures/quiet.png" not in _artifacts(store.uri, run_id, "figures")
    # the figures runs are parents: the histories do not change
    pd.testing.assert_frame_equal(load_histories(store.uri, profile="smoke"), histories)


def test_table_command_markdown_csv_and_figures_run(store, histories, plot_app):
    out = _ok(
        _invoke(
            plot_app,
            "table",
            "--tracking-uri",
            store.uri,
            "--results",
            store.results,
            "--profile",
            "smoke",
        )
    )
    md = store.results / "tables" / "final_scores.md"
    csv = md.with_suffix(".csv")
    assert md.read_text() in out and f"{md}\n{csv}\n" in out
    assert "| Domain |" in out and "TD3fD+SE" in out and "~29" in out
    expected = results_table(histories)
    back = pd.read_csv(csv)
    assert back["label"].tolist() == expected["label"].tolist()
    np.testing.assert_allclose(
        back[["mean", "iqm", "iqm_low", "iqm_high"]],
        expected[["mean", "iqm", "iqm_low", "iqm_high"]],
    )
    for run_id in _figures_runs(store.uri, "smoke").values():
        logged = _artifacts(store.uri, run_id, "tables")
        assert logged == {
            "tables/final_scores.md": md.read_bytes(),
            "tables/final_scores.csv": csv.read_bytes(),
        }


def test_plot_commands_bad_input(store, plot_app, tmp_path):
    empty = tmp_path / "empty"
    for command in ("curves", "table"):
        text = _serlfd_error(_invoke(plot_app, command, "--results", empty))
        assert "tracking store not found" in text and str(empty / "mlflow.db") in text
        assert not (empty / "mlflow.db").exists()  # no empty store created on the way
    text = _serlfd_error(
        _invoke(plot_app, "table", "--results", store.results, "--profile", "nope")
    )
    assert "no finished seed runs with profile 'nope'" in text
    text = _serlfd_error(
        _invoke(plot_app, "explain", "no-such-run", "--episode", "3", "--results", store.results)
    )
    assert "no tracked run matches 'no-such-run'" in text
    text = _serlfd_error(_invoke(plot_app, "explain", "x", "--episode", "3", "--results", empty))
    assert "tracking store not found" in text
    usage = _invoke(plot_app, "explain", "--episode", "3", "--results", store.results)
    assert usage.exit_code == 2 and "Missing argument" in usage.output  # the run is required


def _log_record(
    tmp_path, run_id: str, episode: int, results: Path, t: int = 10, swapped: bool = False
) -> Path:
    rng = np.random.default_rng(episode)
    path = save_explanation(
        tmp_path / str(episode) / artifact_path(episode, swapped=swapped),
        rng.integers(0, 256, size=(t, 24, 24, 3), dtype=np.uint8),
        np.where(rng.random((t, 4)) < 0.5, 1.0, -1.0),
        rng.normal(0, 1, (t, 4)),
        ["is_on_region", "is_touching", "is_far", "is_blocked"],
        rewards=rng.random(t),
        domain="robot-push",
        agent="td3",
        variant="se",
        seed=777,
        episode=episode,
    )
    MlflowTracker(results).log_artifact(path, "explain", run_id=run_id)
    return path


def test_explain_command(store, plot_app, tmp_path):
    run_id = store.run_ids[("robot-push", "td3", "se", 777)]
    local = _log_record(tmp_path, run_id, 3, store.results)
    _log_record(tmp_path, run_id, 10, store.results)
    out = _ok(
        _invoke(
            plot_app,
            "explain",
            "se-seed777-smoke",
            "--episode",
            "3",
            "--max-steps",
            "4",
            "--results",
            store.results,
        )
    )
    stem = store.results / "figures" / "explain_robot-push_td3_se_seed777_ep3"
    png, pdf = stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".pdf")
    assert f"{png}\n{pdf}\n" in out and f"to MLflow run {run_id} (se-seed777-smoke)" in out
    assert png.read_bytes() == _png(
        plot_explanation(load_explanation(local), max_steps=4), tmp_path / "direct"
    )
    logged = _artifacts(store.uri, run_id, "figures")
    assert logged[f"figures/{png.name}"] == png.read_bytes() and f"figures/{pdf.name}" in logged
    # by id prefix, another episode, own stem, not logged
    other = tmp_path / "ep10"
    out = _ok(
        _invoke(
            plot_app,
            "explain",
            run_id[:10],
            "--episode",
            "10",
            "--out",
            other,
            "--no-log-to-mlflow",
            "--results",
            store.results,
        )
    )
    assert other.with_suffix(".png").is_file() and "logged" not in out
    assert "figures/ep10.png" not in _artifacts(store.uri, run_id, "figures")
    # a missing record: the run is named and the recorded episodes listed
    text = _serlfd_error(
        _invoke(plot_app, "explain", run_id, "--episode", "5", "--results", store.results)
    )
    assert run_id in text and "explain/episode_5.npz" in text and "recorded episodes: 3, 10" in text
    bare = store.run_ids[("robot-push", "td3", "rlfd", 777)]
    text = _serlfd_error(
        _invoke(plot_app, "explain", bare, "--episode", "3", "--results", store.results)
    )
    assert bare in text and "no explain/ records" in text
    # no --episode: the last recorded one; --swapped: the closing swapped-layout record
    out = _ok(
        _invoke(plot_app, "explain", run_id, "--no-log-to-mlflow", "--results", store.results)
    )
    assert "explain_robot-push_td3_se_seed777_ep10.png" in out
    text = _serlfd_error(
        _invoke(plot_app, "explain", run_id, "--swapped", "--results", store.results)
    )
    assert "explain/swapped_" in text and "no swapped" in text
    _log_record(tmp_path, run_id, 12, store.results, swapped=True)
    out = _ok(
        _invoke(
            plot_app,
            "explain",
            run_id,
            "--swapped",
            "--no-log-to-mlflow",
            "--results",
            store.results,
        )
    )
    assert "explain_robot-push_td3_se_seed777_swapped12.png" in out
    PREVIEW.mkdir(parents=True, exist_ok=True)
    save_figure(
        plot_explanation(load_explanation(local), max_steps=4), PREVIEW / "explain_cli_test"
    )


def test_the_same_figure_saves_to_the_same_bytes(tmp_path):
    def save(stem):
        fig = Figure()
        fig.subplots().plot([1, 2, 3])
        return [p.read_bytes() for p in save_figure(fig, tmp_path / stem)]

    first = save("a")
    pdf = first[1]
    assert b"CreationDate" not in pdf
    assert save("b") == first


# --- small runs do not mislead (issue 26) ------------------------------------------------------------


def test_a_two_episode_run_does_not_stretch_its_noise_over_the_panel():
    from serlfd_cli.plots.curves import MIN_Y_SPAN

    rows = [
        ("robot-push-simple", "td3", variant, f"{variant}-{seed}", episode, score)
        for variant, base in (("rlfd", -1e-4), ("se", -2e-4))
        for seed in (1, 2)
        for episode, score in ((1, base), (2, base * seed))
    ]
    df = pd.DataFrame(
        rows, columns=["domain", "agent", "variant", "run_id", "episode", "score_100"]
    )
    (ax,) = plot_curves(df).axes[:1]
    low, high = ax.get_ylim()
    assert high - low >= MIN_Y_SPAN and low < -2e-4 and high > 0


def test_the_table_warns_where_rows_end_before_the_papers_budget():
    from serlfd_cli.plots.table import TABLE_COLUMNS, to_markdown

    row = dict.fromkeys(TABLE_COLUMNS, float("nan"))
    row.update(domain="robot-push-simple", agent="td3", variant="se", label="TD3fD+SE")
    row.update(n_seeds=1, final_episode=2, mean=0.0, iqm=0.0, iqm_low=0.0, iqm_high=0.0)
    row.update(paper=37.0)
    text = to_markdown(pd.DataFrame([row], columns=TABLE_COLUMNS))
    assert "Caveat: the row ends at episode 2, before the 3,000 episodes" in text
    assert "SPEC" not in text
    done = to_markdown(pd.DataFrame([{**row, "final_episode": 3000}], columns=TABLE_COLUMNS))
    assert "Caveat" not in done
    # every row early, one of them without a paper value: all of them are counted
    three = [row, {**row, "variant": "rlfd", "paper": float("nan")}, {**row, "variant": "se-nu"}]
    text = to_markdown(pd.DataFrame(three, columns=TABLE_COLUMNS))
    assert "Caveat: all 3 rows end at episode 2" in text
    finished = {**row, "final_episode": 3000}
    mixed = to_markdown(pd.DataFrame([*three[:2], finished], columns=TABLE_COLUMNS))
    assert "Caveat: 2 of these 3 rows end at episode 2" in mixed


def test_explain_on_a_run_without_an_se_net_blames_the_run_not_episode(store):
    """Through the real CLI: no --episode given, none blamed."""
    import subprocess

    from terminal_session import CLI

    bare = store.run_ids[("robot-push", "td3", "rlfd", 777)]
    env = {**os.environ, "MLFLOW_TRACKING_URI": ""}
    proc = subprocess.run(
        [*CLI, "plot", "explain", bare, "--results", str(store.results), "--no-log-to-mlflow"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    (line,) = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and line.startswith("error: RUN: run ")
    assert "--episode" not in line and "no explain/ records" in line


def test_six_arms_legend_fits_inside_the_figure(histories):
    """All six arms of a six-seed study, long labels included: every legend entry lies inside the
    figure (three to a row would run off both sides of one panel)."""
    panel = histories[(histories.domain == "robot-push") & (histories.agent == "td3")]
    one = panel[panel.variant == panel.variant.iloc[0]]
    arms = ["rlfd", "se", "se-rfree", "se-nu-rfree", "se-nrs-rfree", "gan-gcl"]
    fig = plot_curves(
        pd.concat([one.assign(variant=v, base_variant=v, run_id=one.run_id + v) for v in arms])
    )
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(150)  # as save_figure writes it
    canvas.draw()
    legend = fig.axes[0].get_legend()
    assert len(legend.get_texts()) == 6
    for text in legend.get_texts():
        extent = text.get_window_extent(canvas.get_renderer())
        assert fig.bbox.x0 <= extent.x0 and extent.x1 <= fig.bbox.x1, text.get_text()
