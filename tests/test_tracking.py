"""Tracking: MLflow runs in a real SQLite store, Rerun recordings read back, the runs table.

One SQLite store is shared by the module (creating MLflow's schema costs a few seconds);
each test checks only the runs it made.
"""

from __future__ import annotations

import math
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mlflow import MlflowClient

import serlfd_cli
from serlfd_cli.errors import SerlfdError
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.tracking import (
    AGENT_TAG,
    DOMAIN_TAG,
    GIT_COMMIT_TAG,
    KIND_TAG,
    MLFLOW_PARENT_TAG,
    PROFILE_TAG,
    RERUN_PATH_TAG,
    SEED_TAG,
    VARIANT_TAG,
    VERSION_TAG,
)
from serlfd_cli.tracking.mlflow import (
    MAX_PARAM_VAL_LENGTH,
    MlflowTracker,
    _param_value,
    find_run,
    resolve_tracking_uri,
    with_retry,
)
from serlfd_cli.tracking.rerun import RerunRecorder, open_viewer, read_recording
from serlfd_cli.tracking.runs import runs_command, runs_table, view_command

DOMAIN, AGENT = "robot-push-simple", "td3"
PREDICATES = ("is_on_region", "is_touching", "is_far")


@pytest.fixture(scope="module")
def recipe():
    return load_recipe(recipe_path(DOMAIN, AGENT), profile="smoke")


@pytest.fixture(autouse=True)
def _no_env_uri(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp_:
        mp_.delenv("MLFLOW_TRACKING_URI", raising=False)
        root = tmp_path_factory.mktemp("results")
        MlflowTracker(root)  # creates the schema once for the module
    return root


@pytest.fixture(scope="module")
def uri(results):
    return f"sqlite:///{results.resolve() / 'mlflow.db'}"


def fake_metrics(episode: int) -> dict[str, float]:
    """What Trainer.train_episode returns, made up: deterministic in the episode."""
    score = -10.0 + 0.3 * episode + math.sin(episode)
    success = float(episode % 3 == 0)
    window = range(max(1, episode - 99), episode + 1)
    return {
        "score": score,
        "score_100": float(np.mean([-10.0 + 0.3 * e + math.sin(e) for e in window])),
        "success": success,
        "success_rate_100": float(np.mean([float(e % 3 == 0) for e in window])),
        "length": 50.0,
        "env_steps": 50.0 * episode,
        "critic_loss": 1.0 / episode,
        "se_loss": 0.5 / episode,
    }


def fake_training(tracker: MlflowTracker, first: int, last: int, log_every: int) -> int:
    """The trainer's loop without RL: returns how many times metrics were sent."""
    flushes = 0
    for episode in range(first, last + 1):
        tracker.log_episode(episode, fake_metrics(episode))
        if episode % log_every == 0:
            flushes += tracker.flush() > 0
    flushes += tracker.flush() > 0
    return flushes


def expected_commit() -> str:
    root = Path(serlfd_cli.__file__).resolve().parents[1]
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ---------------------------------------------------------------------------------------------
# MLflow
# ---------------------------------------------------------------------------------------------


def test_resolve_tracking_uri(tmp_path, monkeypatch):
    default = resolve_tracking_uri(tmp_path / "res", None)
    assert default == f"sqlite:///{(tmp_path / 'res').resolve()}/mlflow.db"
    assert default.startswith("sqlite:////")  # absolute path
    assert (
        resolve_tracking_uri(tmp_path, "http://mlflow.example:5000") == "http://mlflow.example:5000"
    )
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://env.example:5000")
    assert resolve_tracking_uri(tmp_path, None) == "http://env.example:5000"
    assert resolve_tracking_uri(tmp_path, "sqlite:////x/y.db") == "sqlite:////x/y.db"


def test_fake_training_loop_is_tracked(results, uri, recipe, monkeypatch):
    tracker = MlflowTracker(results)
    assert tracker.tracking_uri == uri
    calls = []
    real_log_batch = tracker.client.log_batch

    def counting_log_batch(run_id, metrics=(), params=(), tags=(), synchronous=None):
        calls.append((len(metrics), len(params), len(tags)))
        return real_log_batch(
            run_id, metrics=metrics, params=params, tags=tags, synchronous=synchronous
        )

    monkeypatch.setattr(tracker.client, "log_batch", counting_log_batch)
    run_id = tracker.start(recipe, "se", 11, "smoke")
    tracker.log_episode(1, {"score": 1.0})
    assert tracker.pending == 1  # buffered, not sent
    tracker._buffer.clear()
    episodes = 25
    flushes = fake_training(tracker, 1, episodes, log_every=10)
    tracker.set_terminated("FINISHED")

    metric_batches = [c for c in calls if c[0]]
    assert flushes == 3 and len(metric_batches) == 3  # episodes 1-10, 11-20, 21-25: batched
    assert sum(c[0] for c in metric_batches) == episodes * len(fake_metrics(1))

    client = MlflowClient(uri)
    history = client.get_metric_history(run_id, "score")
    assert sorted(m.step for m in history) == list(range(1, episodes + 1))  # one value per episode
    by_step = {m.step: m.value for m in history}
    assert by_step == pytest.approx({e: fake_metrics(e)["score"] for e in range(1, episodes + 1)})
    assert all(m.timestamp > 1_600_000_000_000 for m in history)  # milliseconds

    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert set(run.data.metrics) == set(fake_metrics(1))
    params = recipe.flat_params()
    assert run.data.params == {k: _param_value(v) for k, v in params.items()}
    assert run.data.params["train.episodes"] == str(recipe.train.episodes)
    tags = run.data.tags
    assert tags[DOMAIN_TAG] == DOMAIN and tags[AGENT_TAG] == AGENT
    assert tags[VARIANT_TAG] == "se" and tags[SEED_TAG] == "11" and tags[PROFILE_TAG] == "smoke"
    assert tags[VERSION_TAG] == serlfd_cli.__version__
    assert tags[GIT_COMMIT_TAG] == expected_commit()
    assert tags["mlflow.source.git.commit"] == expected_commit()
    assert tags[KIND_TAG] == "seed"
    assert MLFLOW_PARENT_TAG not in tags

    exp = client.get_experiment(run.info.experiment_id)
    assert exp.name == f"{DOMAIN}/{AGENT}"
    assert (
        exp.artifact_location == (results.resolve() / "mlartifacts" / f"{DOMAIN}_{AGENT}").as_uri()
    )
    assert "recipe.yaml" in [f.path for f in client.list_artifacts(run_id)]
    local = Path(client.download_artifacts(run_id, "recipe.yaml", str(results / "dl")))
    assert load_recipe(local, profile="paper") == recipe  # the fully resolved recipe, reloadable


def test_nested_run_and_find_run(results, uri, recipe):
    tracker = MlflowTracker(results)
    parent = tracker.start_parent(DOMAIN, AGENT, "smoke", "ablation-test")
    child = tracker.start(recipe, "se-nu", 5, "smoke", parent_run_id=parent, run_name="child-run")
    fake_training(tracker, 1, 3, log_every=10)
    tracker.set_terminated("FINISHED")
    tracker.set_terminated("FINISHED", run_id=parent)
    client = MlflowClient(uri)
    run = client.get_run(child)
    assert run.data.tags[MLFLOW_PARENT_TAG] == parent
    assert run.info.run_name == "child-run"
    assert client.get_run(parent).data.tags[KIND_TAG] == "parent"
    found = find_run(client, f"{DOMAIN}/{AGENT}", DOMAIN, AGENT, "se-nu", 5, "smoke")
    assert found is not None and found.info.run_id == child
    assert find_run(client, f"{DOMAIN}/{AGENT}", DOMAIN, AGENT, "se-nu", 6, "smoke") is None
    assert find_run(client, "no-such/experiment", DOMAIN, AGENT, "se-nu", 5, "smoke") is None
    with pytest.raises(SerlfdError, match="no MLflow run"):
        tracker.start(recipe, "se", 1, "smoke", parent_run_id="0" * 32)


def test_resume_continues_the_same_run(results, uri, recipe):
    first = MlflowTracker(results)
    run_id = first.start(recipe, "rlfd", 21, "smoke")
    fake_training(first, 1, 7, log_every=5)
    first.set_terminated("KILLED")

    second = MlflowTracker(results)
    assert second.resume(run_id) == 7
    client = MlflowClient(uri)
    assert client.get_run(run_id).info.status == "RUNNING"
    fake_training(second, 8, 12, log_every=5)
    second.set_terminated("FINISHED")
    history = client.get_metric_history(run_id, "score")
    assert sorted(m.step for m in history) == list(range(1, 13))
    assert client.get_run(run_id).info.status == "FINISHED"
    with pytest.raises(SerlfdError, match="no MLflow run"):
        MlflowTracker(results).resume("f" * 32)


def test_env_var_is_honoured(tmp_path, uri, recipe, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    other = tmp_path / "other-results"
    tracker = MlflowTracker(other)
    assert tracker.tracking_uri == uri
    run_id = tracker.start(recipe, "gan-gcl", 3, "smoke")
    tracker.set_terminated("FINISHED")
    assert MlflowClient(uri).get_run(run_id).data.tags[SEED_TAG] == "3"
    assert not (other / "mlflow.db").exists()
    explicit = MlflowTracker(other, tracking_uri=uri)  # the argument wins over both
    assert explicit.tracking_uri == uri


def test_non_finite_metrics_and_bad_input(results, uri, recipe):
    tracker = MlflowTracker(results)
    run_id = tracker.start(recipe, "se-nrs", 9, "smoke")
    tracker.log_episode(1, {"critic_loss": float("nan"), "q": float("inf")})
    tracker.flush()
    with pytest.raises(SerlfdError, match="not a number"):
        tracker.log_episode(2, {"score": "high"})
    with pytest.raises(SerlfdError, match="not a valid MLflow key"):
        tracker.log_episode(2, {"bad key!": 1.0})
    with pytest.raises(SerlfdError, match="unknown run status"):
        tracker.set_terminated("DONE")
    tracker.set_terminated("FAILED")
    client = MlflowClient(uri)
    assert math.isnan(client.get_metric_history(run_id, "critic_loss")[0].value)  # NaN kept
    assert client.get_metric_history(run_id, "q")[0].value == pytest.approx(1.7976931348623157e308)
    assert client.get_run(run_id).info.status == "FAILED"
    assert len(_param_value("x" * 10_000)) == MAX_PARAM_VAL_LENGTH


def test_context_manager_marks_failed(results, uri, recipe):
    with pytest.raises(RuntimeError):
        with MlflowTracker(results) as tracker:
            run_id = tracker.start(recipe, "se", 31, "smoke")
            tracker.log_episode(1, fake_metrics(1))
            raise RuntimeError("boom")
    client = MlflowClient(uri)
    assert client.get_run(run_id).info.status == "FAILED"
    assert len(client.get_metric_history(run_id, "score")) == 1  # flushed before ending


def test_retry_on_database_locked():
    attempts = []

    def flaky():
        attempts.append(1)
        if len(attempts) < 3:
            raise sqlite3.OperationalError("database is locked")
        return "ok"

    assert with_retry(flaky, base_delay=0.0) == "ok" and len(attempts) == 3

    def broken():
        attempts.append(1)
        raise ValueError("no such table")

    attempts.clear()
    with pytest.raises(ValueError):
        with_retry(broken, base_delay=0.0)
    assert len(attempts) == 1  # other errors are not retried


WORKER = """
import json, sys
from serlfd_cli.tracking.mlflow import MlflowTracker

class Frozen:  # the resolved recipe as data: the worker need not import torch
    def __init__(self, d):
        self.domain, self.agent, self._params, self._dump = d["domain"], d["agent"], d["params"], d["dump"]
    def flat_params(self):
        return self._params
    def model_dump(self, mode="json"):
        return self._dump

db_uri, seed, recipe = sys.argv[1], int(sys.argv[2]), Frozen(json.loads(sys.argv[3]))
tracker = MlflowTracker("unused", tracking_uri=db_uri)
run_id = tracker.start(recipe, "se", seed, "smoke")
for episode in range(1, 31):
    tracker.log_episode(episode, {"score": float(episode), "loss": 1.0 / episode})
    if episode % 2 == 0:
        tracker.flush()
tracker.set_terminated("FINISHED")
print(run_id)
"""


def test_worker_processes_share_one_fresh_sqlite_file(tmp_path, recipe):
    """Several processes open one new SQLite file at once: schema created once, no lost rows."""
    import json
    import os
    import sys

    db_uri = f"sqlite:///{tmp_path / 'shared' / 'mlflow.db'}"
    frozen = json.dumps(
        {
            "domain": recipe.domain,
            "agent": recipe.agent,
            "params": recipe.flat_params(),
            "dump": recipe.model_dump(mode="json"),
        }
    )
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, db_uri, str(seed), frozen],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for seed in (1, 2)
    ]
    outputs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err[-2000:] for _, err in outputs]
    run_ids = [out.strip().splitlines()[-1] for out, _ in outputs]
    client = MlflowClient(db_uri)
    for run_id in run_ids:
        assert sorted(m.step for m in client.get_metric_history(run_id, "score")) == list(
            range(1, 31)
        )
    assert len(client.search_experiments()) == 2  # Default + the one domain/agent, created once


# ---------------------------------------------------------------------------------------------
# Rerun
# ---------------------------------------------------------------------------------------------


def test_rerun_recording_reads_back(tmp_path):
    path = tmp_path / "run" / "episodes.rrd"
    rng = np.random.default_rng(0)
    logged = 0
    with RerunRecorder(path, "serlfd/robot-push-simple/td3", PREDICATES) as rec:
        for episode in (10, 20):
            for step in range(6):
                frame = rng.integers(0, 255, (32, 48, 3), dtype=np.uint8)
                p = rng.choice([-1.0, 1.0], len(PREDICATES))
                u = rng.normal(size=len(PREDICATES))
                rec.log_step(episode, step, frame, p, u, reward=-1.0, shaped_reward=-0.3)
                logged += 1
        # A <s,p> variant: no utilities, no shaping; Pacman-style stacked channels-first frames.
        rec.log_step(
            30, 0, rng.integers(0, 255, (9, 36, 100), dtype=np.uint8), np.ones(3), None, 0.0, None
        )
        with pytest.raises(SerlfdError, match="2 values for 3 predicates"):
            rec.log_step(30, 1, None, np.ones(2), None, 0.0, None)
    assert path.is_file()
    contents = read_recording(path)
    expected = {"camera", "utilities/bar", "reward/env", "reward/shaped"}
    expected |= {f"predicates/{n}" for n in PREDICATES} | {f"utilities/{n}" for n in PREDICATES}
    assert set(contents.entity_paths) == expected
    for entity in ["camera", "reward/env", *(f"predicates/{n}" for n in PREDICATES)]:
        assert contents.rows[entity] == logged + 1, entity
    for entity in ["utilities/bar", "reward/shaped", *(f"utilities/{n}" for n in PREDICATES)]:
        assert contents.rows[entity] == logged, entity
    assert {"episode", "step"} <= contents.timelines
    assert contents.application_id == "serlfd-robot-push-simple-td3"


def test_two_recordings_in_one_process_do_not_mix(tmp_path):
    a = RerunRecorder(tmp_path / "a.rrd", "serlfd", ("x",))
    b = RerunRecorder(tmp_path / "b.rrd", "serlfd", ("y", "z"))
    for step in range(4):
        a.log_step(1, step, None, np.ones(1), None, 1.0, None)
        if step % 2 == 0:
            b.log_step(1, step, None, np.ones(2), np.zeros(2), 1.0, 0.5)
    a.close()
    b.close()
    ca, cb = read_recording(tmp_path / "a.rrd"), read_recording(tmp_path / "b.rrd")
    assert ca.rows == {"predicates/x": 4, "reward/env": 4}
    assert set(cb.entity_paths) == {
        "predicates/y",
        "predicates/z",
        "utilities/bar",
        "utilities/y",
        "utilities/z",
        "reward/env",
        "reward/shaped",
    }
    assert all(n == 2 for n in cb.rows.values())
    assert ca.recording_id != cb.recording_id


def test_open_viewer_without_display(tmp_path, monkeypatch):
    path = tmp_path / "v.rrd"
    with RerunRecorder(path, "serlfd", ("x",)) as rec:
        rec.log_step(1, 0, None, np.ones(1), None, 0.0, None)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    message = open_viewer(path)
    assert f"rerun {path.resolve()}" in message
    with pytest.raises(SerlfdError, match="not found"):
        open_viewer(tmp_path / "missing.rrd")
    with pytest.raises(SerlfdError, match="not found"):
        read_recording(tmp_path / "missing.rrd")


# ---------------------------------------------------------------------------------------------
# runs table, `serlfd runs`, `serlfd view`
# ---------------------------------------------------------------------------------------------


def test_runs_table_and_commands(results, uri, recipe, capsys, monkeypatch):
    tracker = MlflowTracker(results)
    parent = tracker.start_parent(DOMAIN, AGENT, "smoke", "table-group")
    done = tracker.start(recipe, "table-a", 1, "smoke", parent_run_id=parent)
    fake_training(tracker, 1, 25, log_every=10)
    rrd = results / "runs" / "table-a.rrd"
    with RerunRecorder(rrd, "serlfd", ("x",)) as rec:
        rec.log_step(1, 0, None, np.ones(1), None, 0.0, None)
    tracker.set_tag(RERUN_PATH_TAG, str(rrd))
    tracker.set_terminated("FINISHED")
    partial = tracker.start(recipe, "table-b", 2, "smoke")
    fake_training(tracker, 1, 4, log_every=10)
    tracker.set_terminated("KILLED")

    df = runs_table(uri)
    assert parent not in set(df["run_id"])
    rows = df.set_index("run_id").loc[[done, partial]]
    assert list(rows["variant"]) == ["table-a", "table-b"]
    assert list(rows["seed"]) == [1, 2]
    assert list(rows["episodes"]) == [25, 4]
    assert list(rows["status"]) == ["FINISHED", "KILLED"]
    assert rows.loc[done, "score_100"] == pytest.approx(fake_metrics(25)["score_100"])
    assert rows.loc[done, "success_rate_100"] == pytest.approx(fake_metrics(25)["success_rate_100"])
    assert rows.loc[partial, "score_100"] == pytest.approx(fake_metrics(4)["score_100"])
    assert (
        set(rows["domain"]) == {DOMAIN}
        and set(rows["agent"]) == {AGENT}
        and set(rows["profile"]) == {"smoke"}
    )
    assert rows.loc[done, "parent_run_id"] == parent
    assert str(rows.loc[done, "start_time"].tz) == "UTC"
    assert parent in set(runs_table(uri, include_parents=True)["run_id"])

    monkeypatch.setenv("COLUMNS", "250")
    runs_command(tracking_uri=uri, results=results, variant="table-a", wide=True)
    out = capsys.readouterr().out
    assert done in out and partial not in out and "FINISHED" in out

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    view_command(done[:12], tracking_uri=uri, results=results)  # a unique id prefix
    out = capsys.readouterr().out
    assert f"rerun {rrd.resolve()}" in out
    with pytest.raises(SerlfdError, match="no Rerun recording"):
        view_command(partial, tracking_uri=uri, results=results)
    with pytest.raises(SerlfdError, match="no tracked run matches"):
        view_command("zzzz-not-a-run", tracking_uri=uri, results=results)


def test_runs_command_on_an_empty_results_folder(tmp_path, capsys):
    runs_command(tracking_uri=None, results=tmp_path / "nothing")
    assert "no runs tracked yet" in capsys.readouterr().out
    assert not (tmp_path / "nothing" / "mlflow.db").exists()


def test_a_store_creation_stopped_by_a_lock_halfway_starts_again_from_nothing(
    tmp_path, monkeypatch
):
    """A try that SQLite's lock stopped in the middle of MLflow's migrations leaves tables behind;
    the retry must not find them ("table ... already exists", seen on a loaded CI machine)."""
    import sqlite3

    import serlfd_cli.tracking.mlflow as tm

    real, calls = tm.MlflowClient, []

    def flaky(tracking_uri):
        calls.append(tracking_uri)
        if len(calls) == 1:  # half a schema, then the lock
            path = tracking_uri.removeprefix("sqlite:///")
            with sqlite3.connect(path) as con:
                con.execute("CREATE TABLE experiments (id INTEGER)")
            raise sqlite3.OperationalError("database is locked")
        return real(tracking_uri=tracking_uri)

    monkeypatch.setattr(tm, "MlflowClient", flaky)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the migrations, not a copy
    db = tmp_path / "mlflow.db"
    tm._create_sqlite_store(db)
    assert len(calls) == 2 and db.exists()
    monkeypatch.setattr(tm, "MlflowClient", real)
    assert tm.open_client(f"sqlite:///{db}").search_experiments()


def _contents(db: Path) -> tuple[list, dict]:
    """A store's schema and every table's rows, the Default experiment's place and times left out
    (MLflow sets them from the working folder and the clock). A table's lines are compared as a
    set: MLflow's migrations write the CHECK constraints of ``runs`` in an order that follows
    Python's string hashing, which differs between processes."""
    import sqlite3

    con = sqlite3.connect(db)
    try:
        schema = sorted(
            (kind, name, tuple(sorted(line.strip(" ,") for line in (sql or "").splitlines())))
            for kind, name, sql in con.execute("SELECT type, name, sql FROM sqlite_master")
        )
        tables = [t for (t,) in con.execute("SELECT name FROM sqlite_master WHERE type='table'")]
        rows = {t: sorted(con.execute(f'SELECT * FROM "{t}"').fetchall(), key=str) for t in tables}
    finally:
        con.close()
    rows["experiments"] = [(e[0], e[1], e[3], e[6]) for e in rows["experiments"]]
    return schema, rows


def test_a_new_store_from_the_cached_empty_one_equals_a_migrated_one(tmp_path, monkeypatch):
    """The first store is made by MLflow's migrations and kept less its Default experiment; the
    next is a copy, to which MLflow adds the Default experiment itself. Both hold the same."""
    import serlfd_cli.tracking.mlflow as tm

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    migrated, copied = tmp_path / "a" / "mlflow.db", tmp_path / "b" / "mlflow.db"
    tm.open_client(tm.sqlite_uri(migrated))
    template = tm._empty_store_template()
    assert template is not None and template.parent == tmp_path / "cache" / "serlfd"
    assert template.read_bytes().startswith(tm.SQLITE_HEADER)
    tm.open_client(tm.sqlite_uri(copied))
    assert _contents(migrated) == _contents(copied)
    (default,) = [e for e in tm.MlflowClient(tm.sqlite_uri(copied)).search_experiments()]
    assert default.name == "Default" and default.artifact_location == str(tmp_path / "mlruns" / "0")
    # a cached file that is not an SQLite store is not copied: the migrations run again
    template.write_bytes(b"not a store")
    third = tmp_path / "c" / "mlflow.db"
    tm.open_client(tm.sqlite_uri(third))
    assert _contents(third) == _contents(migrated)
    assert template.read_bytes().startswith(tm.SQLITE_HEADER), "and the cache is made again"


def test_the_viewer_command_names_the_rerun_that_runs_here(tmp_path, monkeypatch):
    """`rerun` only in the venv (not on PATH): the command printed is the one that works."""
    import shutil

    from serlfd_cli.tracking.rerun import viewer_command

    venv_bin = tmp_path / "venv" / "bin"
    venv_bin.mkdir(parents=True)
    (venv_bin / "rerun").write_text("#!/bin/sh\n")
    (venv_bin / "rerun").chmod(0o755)
    monkeypatch.setattr("sys.executable", str(venv_bin / "python"))
    monkeypatch.setattr(shutil, "which", lambda name: None)
    path = tmp_path / "v.rrd"
    assert viewer_command(path) == f"{venv_bin / 'rerun'} {path.resolve()}"
    monkeypatch.setattr(shutil, "which", lambda name: "/usr/bin/rerun")
    assert viewer_command(path) == f"rerun {path.resolve()}"
