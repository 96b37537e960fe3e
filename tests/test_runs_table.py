"""`serlfd runs`: readable at 80 columns, sorted, --wide, and csv / json / markdown for scripts."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import pytest

from serlfd_cli.errors import SerlfdError
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.tracking.mlflow import MlflowTracker
from serlfd_cli.tracking.runs import COLUMNS, SHORT_ID, runs_command, runs_table

ROOT = Path(__file__).resolve().parents[1]
# (domain, agent, variant, label, seed, episodes, status): made in a scrambled order
RUNS = [
    ("robot-remove-and-push", "td3", "gan-gcl", None, 777, 3, "FINISHED"),
    ("pacman", "sql", "se", None, 92, 2, "RUNNING"),
    ("robot-push-simple", "td3", "se", "se-frozen", 450, 1, "KILLED"),
    ("robot-push-simple", "td3", "rlfd", None, 777, 4, "FINISHED"),
    ("robot-push-simple", "td3", "rlfd", None, 92, 4, "FAILED"),
    ("robot-remove-and-push", "td3", "gan-gcl", None, 92, 0, "RUNNING"),  # no metric yet
    ("robot-push-simple", "td3", "se", None, 777, 2, "FINISHED"),
    ("robot-push-simple", "td3", "rlfd", None, 450, 4, "FINISHED"),
]


@pytest.fixture(autouse=True)
def _no_env_uri(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A real SQLite store with RUNS in it: (results folder, uri, run ids in RUNS order)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        results = tmp_path_factory.mktemp("runs-store")
        tracker = MlflowTracker(results)
        ids = []
        for domain, agent, variant, label, seed, episodes, status in RUNS:
            recipe = load_recipe(recipe_path(domain, agent), profile="smoke")
            run_id = tracker.start(recipe, variant, seed, "smoke", label=label)
            for episode in range(1, episodes + 1):
                tracker.log_episode(
                    episode,
                    {
                        "score": -100.0 - 10 * episode,
                        "score_100": -100.0 - 5.0 * episode - seed / 1000,
                        "success_rate_100": episode / 4,
                    },
                )
            tracker.flush()
            if status != "RUNNING":
                tracker.set_terminated(status)
            ids.append(run_id)
    return results, f"sqlite:///{results.resolve() / 'mlflow.db'}", ids


def _expected_order() -> list[int]:
    def key(i):
        domain, agent, variant, label, seed, *_ = RUNS[i]
        return (domain, agent, variant, label or variant, seed)

    return sorted(range(len(RUNS)), key=key)


def test_rows_are_sorted_by_domain_agent_variant_seed(store):
    _, uri, ids = store
    df = runs_table(uri)
    assert list(df["run_id"]) == [ids[i] for i in _expected_order()]
    # seeds sort as numbers, not as text ("450" < "777" < "92")
    simple_rlfd = df[(df.domain == "robot-push-simple") & (df.label == "rlfd")]
    assert list(simple_rlfd["seed"]) == [92, 450, 777]


def test_table_fits_80_columns_and_cuts_nothing(store, capsys, monkeypatch):
    results, uri, ids = store
    monkeypatch.setenv("COLUMNS", "80")
    runs_command(tracking_uri=uri, results=results)
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 80, "\n" + out
    assert "…" not in out
    header = next(line for line in lines if line.startswith("domain"))
    assert header.split() == [
        "domain",
        "agent",
        "variant",
        "seed",
        "ep",
        "score",
        "succ",
        "status",
        "profile",
        "run",
    ]
    rows = [line.split() for line in lines[lines.index(header) + 1 :] if line.strip()]
    assert len(rows) == len(RUNS)
    order = _expected_order()
    for cells, i in zip(rows, order, strict=True):
        domain, agent, variant, label, seed, episodes, status = RUNS[i]
        short = {"robot-push-simple": "push-simple", "robot-remove-and-push": "remove-push"}
        assert cells[0] == short.get(domain, domain)
        assert cells[1:5] == [agent, label or variant, str(seed), str(episodes)]
        assert cells[7] == status and cells[8] == "smoke"
        assert cells[9] == ids[i][:SHORT_ID]
        if episodes:
            assert cells[5] == f"{-100.0 - 5.0 * episodes - seed / 1000:.2f}"
            assert cells[6] == f"{100 * episodes / 4:.0f}%"
        else:
            assert cells[5:7] == ["-", "-"]


def test_wider_terminal_gets_two_spaces_between_columns(store, capsys, monkeypatch):
    results, uri, _ = store
    monkeypatch.setenv("COLUMNS", "120")
    runs_command(tracking_uri=uri, results=results)
    out = capsys.readouterr().out
    assert "domain       agent  variant" in out  # 2 spaces after the widest domain cell
    assert max(len(line) for line in out.splitlines()) <= 120


def test_wide_shows_full_names_ids_and_labels(store, capsys, monkeypatch):
    results, uri, ids = store
    monkeypatch.setenv("COLUMNS", "80")  # --wide is allowed to be wider than the terminal
    runs_command(tracking_uri=uri, results=results, wide=True)
    out = capsys.readouterr().out
    assert "…" not in out
    for run_id in ids:
        assert run_id in out
    assert "robot-remove-and-push" in out and "se-frozen" in out
    frozen = next(line for line in out.splitlines() if "se-frozen" in line)
    assert frozen.split()[2:4] == ["se", "se-frozen"]  # variant and label side by side


def test_csv_has_every_column_and_row(store, capsys):
    results, uri, ids = store
    runs_command(tracking_uri=uri, results=results, fmt="csv")
    captured = capsys.readouterr()
    rows = list(csv.DictReader(io.StringIO(captured.out)))
    assert list(rows[0]) == COLUMNS
    assert [r["run_id"] for r in rows] == [ids[i] for i in _expected_order()]
    by_id = {r["run_id"]: r for r in rows}
    first = by_id[ids[3]]  # robot-push-simple rlfd 777, 4 episodes
    assert float(first["score_100"]) == pytest.approx(-100.0 - 20.0 - 0.777)
    assert float(first["success_rate_100"]) == 1.0 and first["episodes"] == "4"
    assert by_id[ids[5]]["score_100"] == ""  # no metric yet: empty, not "nan"
    datetime.fromisoformat(first["start_time"])
    assert captured.err == ""


def test_json_is_typed_and_complete(store, capsys):
    results, uri, ids = store
    runs_command(tracking_uri=uri, results=results, fmt="json")
    records = json.loads(capsys.readouterr().out)
    assert [r["run_id"] for r in records] == [ids[i] for i in _expected_order()]
    assert all(list(r) == COLUMNS for r in records)
    by_id = {r["run_id"]: r for r in records}
    assert by_id[ids[0]]["seed"] == 777 and by_id[ids[0]]["episodes"] == 3
    assert by_id[ids[5]]["score_100"] is None and by_id[ids[5]]["episodes"] == 0
    assert by_id[ids[2]]["label"] == "se-frozen" and by_id[ids[2]]["variant"] == "se"
    assert datetime.fromisoformat(by_id[ids[0]]["start_time"]).tzinfo is not None


def test_markdown_is_a_pipe_table(store, capsys):
    results, uri, ids = store
    runs_command(tracking_uri=uri, results=results, fmt="markdown", agent="sql")
    lines = capsys.readouterr().out.splitlines()
    assert (
        lines[0]
        == "| domain | agent | variant | seed | ep | score | succ | status | profile | run |"
    )
    assert lines[1] == "|---|---|---|---:|---:|---:|---:|---|---|---|"
    assert lines[2].startswith("| pacman | sql | se | 92 | 2 |") and ids[1][:SHORT_ID] in lines[2]
    assert len(lines) == 3


def test_filters_take_short_and_full_domain_names(store, capsys):
    results, uri, ids = store
    for name in ("remove-push", "robot-remove-and-push", "serlfd/RobotRemoveAndPush-v0"):
        runs_command(tracking_uri=uri, results=results, fmt="json", domain=name)
        assert {r["run_id"] for r in json.loads(capsys.readouterr().out)} == {ids[0], ids[5]}
    runs_command(tracking_uri=uri, results=results, fmt="json", variant="se")  # variant or label
    assert {r["run_id"] for r in json.loads(capsys.readouterr().out)} == {ids[1], ids[2], ids[6]}
    runs_command(tracking_uri=uri, results=results, fmt="json", variant="se-frozen")
    assert [r["run_id"] for r in json.loads(capsys.readouterr().out)] == [ids[2]]
    runs_command(tracking_uri=uri, results=results, fmt="json", profile="quick")
    captured = capsys.readouterr()
    assert json.loads(captured.out) == [] and "no tracked runs match" in captured.err
    with pytest.raises(SerlfdError, match="unknown domain"):
        runs_command(tracking_uri=uri, results=results, domain="push-hard")
    with pytest.raises(SerlfdError, match="unknown format"):
        runs_command(tracking_uri=uri, results=results, fmt="xml")


def test_machine_formats_on_a_missing_store_print_empty_data(tmp_path, capsys):
    runs_command(results=tmp_path / "none", fmt="json")
    captured = capsys.readouterr()
    assert json.loads(captured.out) == [] and "no runs tracked yet" in captured.err
    runs_command(results=tmp_path / "none", fmt="csv")
    assert capsys.readouterr().out.strip() == ",".join(COLUMNS)
    assert not (tmp_path / "none").exists()


def test_cli_wires_the_options(store):
    results, _, ids = store
    serlfd = Path(sys.executable).parent / "serlfd"
    proc = subprocess.run(
        [str(serlfd), "runs", "--results", str(results), "--format", "json", "--agent", "sql"],
        capture_output=True,
        text=True,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "HOME": str(results)},
    )
    assert proc.returncode == 0, proc.stderr
    assert [r["run_id"] for r in json.loads(proc.stdout)] == [ids[1]]
    bad = subprocess.run(
        [str(serlfd), "runs", "--results", str(results), "--format", "xml"],
        capture_output=True,
        text=True,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "HOME": str(results)},
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--format" in bad.stderr
