"""Faults and bad input: nothing is lost, every error is one clear line.

Everything here goes through the real code paths (the real CLI, real training, a real SQLite store,
real ``kill -9``); nothing under test is mocked.

1. Concurrency: a 4-worker ablation writing into one fresh SQLite store loses no metric.
2. Crashes: ``kill -9`` of ``serlfd train`` at seeded random points (while the store is being
   created, mid-run, before the first checkpoint, mid-resume), each followed by recovery; and of
   ``serlfd collect`` mid-episode and mid-save. What a kill leaves, and what to do then, is:

   - killed before the run folder exists (imports, store creation): nothing to resume; the store,
     when it exists, is intact and ``serlfd train`` run again works;
   - killed after the run folder but before ``run.json``: ``--resume FOLDER`` says "not a
     resumable run folder"; run ``train`` again;
   - killed after ``run.json`` (the MLflow run exists, RUNNING) but before the first checkpoint:
     ``--resume RUN`` says "no usable checkpoint" (one line, exit 2), ``train`` again starts a new
     run, and ``ablate`` treats the cell as "start fresh" (the orphan run stays RUNNING, unused);
   - killed later: the newest (or the previous) checkpoint loads, the metric history is a gapless
     prefix 1..n with checkpoint episode e <= n <= e + 1 (episodes still in the run folder's
     tracking spool count: they are sent first), and ``--resume RUN`` completes 1..N.
3. Numerical faults: a diverging learning rate makes a real NaN; the run stops with one line naming
   the loss and the episode, exit 2, the MLflow run FAILED, the last good checkpoint usable.
4. Bad input (hypothesis, derandomized): mutated recipes, mutated demo files and random command
   lines through the real entry point ``serlfd_cli.cli.main`` in-process: never a traceback,
   exit 2, exactly one line naming the file and/or the field, nothing written.
5. Disk: a results folder that cannot be written (below a regular file; a full tmpfs in a private
   mount namespace; an MLflow store that is a folder or not SQLite) stops ``train`` and ``ablate``
   before training with one line and exit 2. (We run as root, so ``chmod`` would stop nothing.)

``scripts/soak.py`` repeats the kill/resume cycle many more times outside CI.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import re
import shutil
import signal
import socket
import sqlite3
import string
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mlflow.tracking import MlflowClient

from serlfd_cli.cli import main
from serlfd_cli.demos.format import DEMOS_ROOT, episode_paths, load_demos, load_trajectory
from serlfd_cli.envs import DOMAINS
from serlfd_cli.errors import SerlfdError, one_line
from serlfd_cli.grid.checkpoints import CHECKPOINT, PREVIOUS_CHECKPOINT, RUN_INFO, load_checkpoint
from serlfd_cli.recipes import AGENTS, PROFILES, RECIPES_DIR, load_recipe, recipe_path
from serlfd_cli.tracking import KIND_TAG, RESUMED_TAG, SEED_TAG, VARIANT_TAG, masked_uri
from serlfd_cli.variants import VARIANTS

sys.path.insert(0, str(Path(__file__).parent))
from fuzzing import examples, tried  # noqa: E402  (a few examples here, many under `make fuzz`)
from terminal_session import CLI  # noqa: E402  (the real `serlfd`, as conftest runs it)
from test_collect import PtySession, step_line  # noqa: E402  (the pty driver of the collect tests)

DOMAIN, AGENT = "robot-push-simple", "td3"
EPISODES = 8
RUN_SETS = [
    f"train.episodes={EPISODES}",
    "tracking.checkpoint_every=1",
    "tracking.log_every=1",
    "tracking.rerun_every=0",
]
ENV = {**os.environ, "MLFLOW_TRACKING_URI": "", "PYTHONUNBUFFERED": "1"}


@pytest.fixture(autouse=True)
def _isolated(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    torch.set_num_threads(1)
    yield
    torch.set_flush_denormal(False)  # training turns it on for the process; hypothesis needs it off


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A results folder whose SQLite store exists already, shared by the tests that need no fresh one
    (creating MLflow's schema takes seconds); each test checks only its own runs."""
    from serlfd_cli.tracking.mlflow import MlflowTracker

    results = tmp_path_factory.mktemp("store")
    MlflowTracker(results=results)
    return results


def sets(overrides) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


def uri(results: Path) -> str:
    return f"sqlite:///{results.resolve()}/mlflow.db"


def cli(args, capfd=None) -> tuple[int, str, str]:
    """``serlfd ARGS`` in this process through the real entry point; (exit code, stdout, stderr),
    captured by ``capfd`` (every byte on fds 1 and 2) or, without it, from sys.stdout/stderr.
    Any exception other than SystemExit escapes: that is a traceback, and fails the test."""
    if capfd is not None:
        capfd.readouterr()
    out, err = io.StringIO(), io.StringIO()
    saved = sys.argv
    sys.argv = ["serlfd", *map(str, args)]
    try:
        with contextlib.ExitStack() as stack:
            if capfd is None:
                stack.enter_context(contextlib.redirect_stdout(out))
                stack.enter_context(contextlib.redirect_stderr(err))
            try:
                main()
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = saved
    if capfd is not None:
        return (code, *capfd.readouterr())
    return code, out.getvalue(), err.getvalue()


def one_error_line(err: str) -> str:
    """The one line of a refused command (nothing else on stderr)."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def the_error_line(err: str) -> str:
    """The one error line of a command that started work (its header and progress bar before it)."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1, err
    return lines[0]


def shown(text: str) -> str:
    """How an error line shows a name or value (control characters escaped)."""
    return one_line(text)


def history(client, run_id, key="score"):
    return sorted((int(m.step), m.value) for m in client.get_metric_history(run_id, key))


def steps(client, run_id, key="score") -> list[int]:
    return [s for s, _ in history(client, run_id, key)]


def integrity_ok(db: Path) -> None:
    """SQLite's integrity check, opened as the next reader opens it. Not read-only: a kill in the
    middle of a write leaves a hot journal, which a read-only connection cannot roll back (it
    fails with "attempt to write a readonly database"), while any writer-capable open, such as
    the next serlfd command's, rolls it back first."""
    if not db.exists():
        raise AssertionError(f"{db} is missing")
    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    finally:
        con.close()


def files_under(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in root.rglob("*")
        if p.is_file()
    }


def all_finite(obj) -> bool:
    if isinstance(obj, torch.Tensor):
        return bool(torch.isfinite(obj).all()) if obj.is_floating_point() else True
    if isinstance(obj, np.ndarray):
        return bool(np.isfinite(obj).all()) if obj.dtype.kind == "f" else True
    if isinstance(obj, dict):
        return all(all_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(all_finite(v) for v in obj)
    return True


# ---------------------------------------------------------------------------------------------
# 1. Concurrency
# ---------------------------------------------------------------------------------------------


def test_four_workers_into_one_fresh_sqlite_store_lose_no_metric(tmp_path):
    from serlfd_cli.grid.ablate import ablate

    episodes = 3
    out = ablate(
        DOMAIN,
        AGENT,
        "rlfd,se",
        "11,12",
        "smoke",
        tmp_path,
        workers=4,
        overrides=(
            "tracking.rerun_every=0",
            "tracking.log_every=1",
            "tracking.checkpoint_every=1",
            f"train.episodes={episodes}",
        ),
    )
    assert len(out["ran"]) == 4
    client = MlflowClient(uri(tmp_path))
    exp = client.get_experiment_by_name(f"{DOMAIN}/{AGENT}")
    runs = [
        r for r in client.search_runs([exp.experiment_id]) if r.data.tags.get(KIND_TAG) == "seed"
    ]
    assert sorted((r.data.tags[VARIANT_TAG], r.data.tags[SEED_TAG]) for r in runs) == [
        ("rlfd", "11"),
        ("rlfd", "12"),
        ("se", "11"),
        ("se", "12"),
    ]
    every_episode = [
        "score",
        "score_100",
        "success",
        "success_rate_100",
        "length",
        "env_steps",
        "steps_per_second",
        "critic_loss",
        "actor_loss",
        "q1",
    ]
    for run in runs:
        assert run.info.status == "FINISHED"
        keys = set(run.data.metrics)
        assert set(every_episode) <= keys, keys
        for key in keys:
            got = steps(client, run.info.run_id, key)
            assert len(got) == len(set(got)) and set(got) <= set(range(1, episodes + 1)), (key, got)
        for key in every_episode:
            assert steps(client, run.info.run_id, key) == list(range(1, episodes + 1)), key
        if run.data.tags[VARIANT_TAG] == "se":  # each episode has either an SE-Net update or a skip
            se = steps(client, run.info.run_id, "se_loss") + steps(
                client, run.info.run_id, "se_skipped"
            )
            assert sorted(se) == list(range(1, episodes + 1))
    # the four runs really wrote at the same time
    spans = sorted((r.info.start_time, r.info.end_time) for r in runs)
    overlaps = sum(
        b_start < a_end for (_, a_end), (b_start, _) in zip(spans, spans[1:], strict=False)
    )
    assert overlaps >= 1, f"the runs did not write at the same time: {spans}"
    integrity_ok(tmp_path / "mlflow.db")


# ---------------------------------------------------------------------------------------------
# 2. Crashes
# ---------------------------------------------------------------------------------------------


def train_cmd(results: Path, seed: int, extra=()) -> list[str]:
    return [
        "train",
        "--domain",
        DOMAIN,
        "--agent",
        AGENT,
        "--variant",
        "se",
        "--seed",
        str(seed),
        "--profile",
        "smoke",
        "--threads",
        "1",
        "--results",
        str(results),
        *sets(RUN_SETS + list(extra)),
    ]


def run_folders(results: Path, seed: int) -> set[Path]:
    runs = results / "runs"
    return set(runs.glob(f"*_seed{seed}-*")) if runs.is_dir() else set()


def read_run_id(folder: Path) -> str | None:
    try:
        return json.loads((folder / RUN_INFO).read_text())["run_id"]
    except (OSError, ValueError, KeyError):
        return None


def kill_when(proc: subprocess.Popen, ready, delay: float, timeout: float = 240) -> bool:
    """Poll ``ready()`` until it holds, wait ``delay`` s, then SIGKILL; False if the process ended first."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            return False
        assert time.monotonic() < deadline, "the kill point never came"
        time.sleep(0.05)
    time.sleep(delay)
    if proc.poll() is not None:
        return False
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    return True


def launch(args) -> subprocess.Popen:
    return subprocess.Popen(CLI + args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)


def spooled_steps(folder: Path, key: str = "score") -> set[int]:
    """The steps of ``key`` in a run folder's tracking spool (its complete lines)."""
    from serlfd_cli.tracking.spool import SPOOL_NAME

    found: set[int] = set()
    with contextlib.suppress(OSError):
        for line in (folder / SPOOL_NAME).read_bytes().splitlines(keepends=True):
            if not line.endswith(b"\n"):
                break
            record = json.loads(line)
            if record["op"] == "metrics":
                found.update(int(step) for k, _, _, step in record["m"] if k == key)
    return found


def check_after_kill(results: Path, folder: Path | None) -> dict:
    """What a kill left, checked: an intact store, a loadable checkpoint, a gapless history."""
    state = {"folder": folder, "run_id": None, "episode": None, "logged": 0, "store": "absent"}
    db = results / "mlflow.db"
    if db.exists():  # complete, or not there at all: a half-made schema is never mlflow.db
        integrity_ok(db)
        MlflowClient(uri(results)).search_experiments()
        state["store"] = "complete"
    elif (results / ".mlflow.db.creating").exists():
        state["store"] = "half-made, aside"
    if folder is None:
        return state
    state["run_id"] = read_run_id(folder)
    if state["run_id"] is not None:
        client = MlflowClient(uri(results))
        logged = steps(client, state["run_id"])
        assert logged == list(range(1, len(logged) + 1)), f"gap or duplicate: {logged}"
        # Episodes written ahead to the run folder's spool and not yet sent count as logged:
        # `--resume` sends them first (serlfd_cli.tracking.spool).
        known = sorted(set(logged) | spooled_steps(folder))
        assert known == list(range(1, len(known) + 1)), f"gap: {logged} + spool"
        state["logged"] = len(known)
    if (folder / CHECKPOINT).exists() or (folder / PREVIOUS_CHECKPOINT).exists():
        ckpt, _ = load_checkpoint(folder)  # never corrupt: the newest or the previous one loads
        state["episode"] = int(ckpt["episode"])
        if state["run_id"] is not None:
            assert state["episode"] <= state["logged"] <= state["episode"] + 1, state
    return state


def describe(state: dict) -> str:
    if state["folder"] is None:
        return f"no run folder, the store {state['store']}"
    if state["run_id"] is None:
        return "a run folder without run.json"
    if state["episode"] is None:
        return "an MLflow run without a checkpoint"
    return f"checkpoint of episode {state['episode']}, {state['logged']} episodes logged"


def recover(
    results: Path,
    seed: int,
    extra: list[str],
    state: dict,
    capfd,
    rng: random.Random,
    kill_resume: bool,
) -> tuple[str, bool]:
    """Bring a killed run to its end as a user would; (the id of the run that finished, whether
    a resume was killed on the way)."""
    folder, run_id = state["folder"], state["run_id"]
    resume_killed = False
    if state["episode"] is not None:
        target = run_id or str(folder)
        if kill_resume:  # killed once more, mid-resume
            client = MlflowClient(uri(results))
            proc = launch(
                ["train", "--resume", target, "--results", str(results), "--threads", "1"]
            )
            resume_killed = kill_when(
                proc, lambda: RESUMED_TAG in client.get_run(run_id).data.tags, rng.uniform(0.0, 2.0)
            )
            assert resume_killed or proc.returncode == 0, proc.stderr.read().decode()[-2000:]
            state = check_after_kill(results, folder)
        code, _, err = cli(
            ["train", "--resume", target, "--results", results, "--threads", "1"], capfd
        )
        assert code == 0, err
        return run_id, resume_killed
    if folder is not None:  # a run folder without a checkpoint: a clear refusal, nothing lost
        code, _, err = cli(["train", "--resume", run_id or folder, "--results", results], capfd)
        line = one_error_line(err)
        assert code == 2 and (
            "no usable checkpoint" in line or "not a resumable run folder" in line
        ), line
        if run_id is not None:
            from serlfd_cli.grid.ablate import plan

            recipe = load_recipe(
                recipe_path(DOMAIN, AGENT), profile="smoke", overrides=RUN_SETS + extra
            )
            jobs, skipped, _ = plan(recipe, ["se"], [seed], "smoke", results, None, 1, "cpu")
            assert not skipped and [j.resume for j in jobs] == [None], (
                "the ablation starts it fresh"
            )
    before = run_folders(results, seed)
    code, _, err = cli(train_cmd(results, seed, extra), capfd)  # run it again: it works
    assert code == 0, err
    (new,) = run_folders(results, seed) - before
    return read_run_id(new), resume_killed


def kill_point(results: Path, seed: int, point: str):
    """When to kill: "store" (MLflow's schema is being made: the hidden file it is built in, or the
    store, exists), "startup" (at once), "no-checkpoint" (the MLflow run exists, the first
    checkpoint does not), "logged:K" (K episodes are logged)."""
    if point == "store":
        return lambda: (
            (results / ".mlflow.db.creating").exists() or (results / "mlflow.db").exists()
        )
    if point == "startup":
        return lambda: True

    def ready():
        for folder in run_folders(results, seed):
            run_id = read_run_id(folder)
            if run_id is None:
                return False
            if point == "no-checkpoint":
                return not (folder / CHECKPOINT).exists()
            return len(steps(MlflowClient(uri(results)), run_id)) >= int(point.split(":")[1])
        return False

    return ready


def kill_and_recover(
    results: Path,
    seed: int,
    point: str,
    delay: float,
    kill_resume: bool,
    rng: random.Random,
    capfd=None,
) -> dict:
    """One repetition: train, kill -9 at ``point`` + ``delay`` s, check what is left, recover, and
    check the finished run: steps 1..EPISODES, FINISHED, an intact store."""
    # A long pretraining widens the window between the MLflow run's creation and the first checkpoint.
    extra = ["train.pretrain_steps=300"] if point == "no-checkpoint" else []
    before = run_folders(results, seed)
    proc = launch(train_cmd(results, seed, extra))
    killed = kill_when(proc, kill_point(results, seed, point), delay)
    assert killed, f"seed {seed} ended before its kill: {proc.stderr.read().decode()[-2000:]}"
    new = run_folders(results, seed) - before
    assert len(new) <= 1
    state = check_after_kill(results, next(iter(new), None))
    run_id, resume_killed = recover(results, seed, extra, state, capfd, rng, kill_resume)
    client = MlflowClient(uri(results))
    assert steps(client, run_id) == list(range(1, EPISODES + 1)), "no gaps, no duplicates"
    assert client.get_run(run_id).info.status == "FINISHED"
    integrity_ok(results / "mlflow.db")
    return {
        "seed": seed,
        "point": point,
        "delay": round(delay, 3),
        "left": describe(state),
        "kills": 1 + resume_killed,
    }


def test_kill_minus_nine_at_random_points_then_resume(tmp_path, store, capfd, monkeypatch):
    rng = random.Random(20240)
    repetitions = [  # (results, seed, kill point, delay after it, kill the resume too)
        (tmp_path / "fresh", 31, "store", rng.uniform(0.0, 3.0), False),
        (store, 32, f"logged:{rng.randint(1, EPISODES - 2)}", rng.uniform(0.0, 0.8), True),
        (store, 33, "no-checkpoint", rng.uniform(0.0, 0.3), False),
        (store, 34, "startup", rng.uniform(0.3, 2.0), False),
    ]
    done = []
    for results, seed, point, delay, kill_resume in repetitions:
        with monkeypatch.context() as m:
            if point == "store":  # no cached empty store: the kill meets MLflow's migrations
                m.setitem(ENV, "XDG_CACHE_HOME", str(tmp_path / "empty-cache"))
            done.append(kill_and_recover(results, seed, point, delay, kill_resume, rng, capfd))
    with capfd.disabled():
        for row in done:
            print(
                f"\n  kill -9 at {row['point']} + {row['delay']} s left {row['left']}; kills {row['kills']}",
                end="",
            )
    assert sum(row["kills"] for row in done) >= 4


def kill_collect(out: Path, cwd: Path, rng: random.Random, mid_save: bool) -> str:
    """A `serlfd collect` session on a pty: save one episode, type part of a second (and, with
    ``mid_save``, press n to save it too), kill -9; then check that the saved episode is whole and
    that no partial ep_*.npz exists. Returns what the kill left."""
    s = PtySession([*CLI, "collect", "--domain", "pacman", "--out", str(out), "--seed", "5"], cwd)
    try:
        s.expect("episode 1 (seed 5): ready")
        for t, key in enumerate("aa ", start=1):
            s.send(key)
            s.expect(step_line(t))
        s.send("n")
        s.expect("saved ")
        s.expect("episode 2 (seed 6): ready")
        typed = "d" * rng.randint(1, 3)
        for key in typed:
            s.send(key, delay=rng.uniform(0.0, 0.05))
        if mid_save:
            s.send("n", delay=0)  # the second episode's save is under way
        time.sleep(rng.uniform(0.0, 0.03 if mid_save else 0.08))
        os.kill(s.pid, signal.SIGKILL)
        _, status = os.waitpid(s.pid, 0)
        s.rc = os.waitstatus_to_exitcode(status)
        assert s.rc == -signal.SIGKILL
    finally:
        s.kill()
    files = episode_paths(out)
    assert files[0].name == "ep_000.npz" and len(files) <= 2
    first = load_trajectory(files[0], expected_domain="pacman")
    assert first.meta.keys == ("a", "a", " ") and first.meta.seed == 5
    for path in files[1:]:  # never a partial episode file: a second one is whole
        assert len(load_trajectory(path).meta.keys) == len(typed)
    leftovers = [p for p in out.iterdir() if p not in files]
    assert all(p.name.startswith(".ep_") and p.name.endswith(".tmp") for p in leftovers), leftovers
    assert len(load_demos(out)) == len(files)  # a hidden temp file is ignored
    return f"{'mid-save' if mid_save else 'mid-typing'}: {len(files)} episode files, {len(leftovers)} temp files"


def test_kill_minus_nine_during_collect_keeps_saved_episodes(tmp_path, capfd):
    rng = random.Random(7)
    left = [
        kill_collect(tmp_path / f"pac{i}", tmp_path, rng, mid_save)
        for i, mid_save in enumerate((False, True))
    ]
    with capfd.disabled():
        print("".join(f"\n  collect killed {what}" for what in left), end="")


# ---------------------------------------------------------------------------------------------
# 3. Numerical faults
# ---------------------------------------------------------------------------------------------

# A learning rate of 1e30 sends the actor's weights to ~1e30 on its first step, so its actions and
# then the critic's targets overflow to inf and NaN. The actor first steps after policy_delay
# critic updates (no pretraining): a few episodes in, after good checkpoints.
DIVERGE = ["train.pretrain_steps=0", "td3.lr_actor=1e30", "td3.policy_delay=25"]


def test_nan_loss_stops_the_run_failed_with_one_line_and_a_good_checkpoint(store, capfd):
    tmp_path = store
    args = [
        "train",
        "--domain",
        DOMAIN,
        "--agent",
        AGENT,
        "--variant",
        "rlfd",
        "--seed",
        "3",
        "--profile",
        "smoke",
        "--threads",
        "1",
        "--results",
        str(tmp_path),
        *sets(RUN_SETS + DIVERGE),
    ]
    proc = subprocess.run(
        CLI + args, capture_output=True, text=True, timeout=300, env=ENV
    )  # the real CLI
    assert proc.returncode == 2, proc.stderr[-3000:]
    line = the_error_line(proc.stderr)
    m = re.fullmatch(
        r"error: field '(\w+)': \1 became (nan|inf|-inf) at episode (\d+); stopped, "
        r"last good checkpoint kept in (.+)",
        line,
    )
    assert m, line
    failed_at, run_dir = int(m.group(3)), Path(m.group(4))
    assert failed_at >= 2
    client = MlflowClient(uri(tmp_path))
    run_id = read_run_id(run_dir)
    assert client.get_run(run_id).info.status == "FAILED"
    assert steps(client, run_id) == list(range(1, failed_at))  # the bad episode is not logged
    state, path = load_checkpoint(run_dir)
    assert path.name == CHECKPOINT and state["episode"] == failed_at - 1
    assert all_finite(state["agent"]) and all_finite(state["buffers"]["replay"])
    # --resume starts from that checkpoint, and the same seed diverges at the same episode again
    code, _, err = cli(
        ["train", "--resume", run_id, "--results", tmp_path, "--threads", "1"], capfd
    )
    assert code == 2 and the_error_line(err) == line, err
    run = client.get_run(run_id)
    assert run.data.tags[RESUMED_TAG] == str(failed_at - 1) and run.info.status == "FAILED"
    assert steps(client, run_id) == list(range(1, failed_at))


def test_nan_in_pretraining_says_there_is_no_checkpoint_yet(store, capfd):
    """Diverging at once (a critic learning rate of 1e30): stopped during the pretraining, before
    the first checkpoint; the line says so and the MLflow run still ends FAILED."""
    args = [
        "train",
        "--domain",
        DOMAIN,
        "--variant",
        "rlfd",
        "--seed",
        "4",
        "--profile",
        "smoke",
        "--threads",
        "1",
        "--results",
        store,
        *sets(RUN_SETS + ["td3.lr_critic=1e30"]),
    ]
    code, _, err = cli(args, capfd)
    line = the_error_line(err)
    m = re.fullmatch(
        r"error: field '(\w+)': \1 became (nan|inf|-inf) at pretraining \(before episode 1\); "
        r"stopped, no checkpoint was written yet in (.+)",
        line,
    )
    assert code == 2 and m, line
    run_dir = Path(m.group(3))
    assert not (run_dir / CHECKPOINT).exists()
    client = MlflowClient(uri(store))
    assert client.get_run(read_run_id(run_dir)).info.status == "FAILED"


# ---------------------------------------------------------------------------------------------
# 4. Bad input (property-based)
# ---------------------------------------------------------------------------------------------

PROPERTY = settings(
    max_examples=examples(100),
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[
        HealthCheck.function_scoped_fixture,
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.data_too_large,
    ],
)
TEXT = st.text(
    alphabet=st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=12
)
VALUES = st.one_of(
    st.integers(-3, 300),
    st.floats(width=32, allow_subnormal=False),
    st.text(max_size=6),
    st.booleans(),
    st.none(),
    st.lists(st.integers(-2, 40), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)
# What an accepted recipe may cost: the budget fields are pinned so that a run takes seconds.
CAPS = [
    "train.initial_random_steps=10",
    "train.pretrain_steps=1",
    "train.updates_per_step=1",
    "train.max_episode_steps=4",
    "tracking.rerun_every=0",
    "tracking.checkpoint_every=0",
]


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    return tmp_path_factory.mktemp("bad_input")


@pytest.fixture
def in_sandbox(sandbox, monkeypatch):
    monkeypatch.chdir(sandbox)
    guarded = {"demos": DEMOS_ROOT, "recipes": RECIPES_DIR}
    before = {name: files_under(root) for name, root in guarded.items()}
    yield sandbox
    assert {name: files_under(root) for name, root in guarded.items()} == before


def leaves(data, prefix=()):
    """Every (path, value) of a YAML mapping, sections included."""
    if isinstance(data, dict):
        for key, value in data.items():
            yield prefix + (key,), value
            yield from leaves(value, prefix + (key,))


@st.composite
def mutated_recipe(draw):
    source = draw(st.sampled_from(sorted(RECIPES_DIR.glob("*.yaml"))))
    text = source.read_text()
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(
            st.sampled_from(["delete", "rename", "value", "wrong_type", "bytes", "truncate"])
        )
        try:
            data = yaml.safe_load(text) if kind not in ("bytes", "truncate") else None
        except yaml.YAMLError:
            data = None
        if kind == "truncate":
            text = text[: draw(st.integers(0, len(text)))]
        elif isinstance(data, dict) and any(True for _ in leaves(data)):
            paths = [p for p, _ in leaves(data)]
            path = draw(st.sampled_from(paths))
            parent = data
            for key in path[:-1]:
                parent = parent[key]
            old = parent[path[-1]]
            if kind == "delete":
                del parent[path[-1]]
            elif kind == "rename":
                parent[draw(TEXT.filter(lambda k, p=parent: k not in p))] = parent.pop(path[-1])
            elif kind == "value":
                parent[path[-1]] = draw(VALUES)
            else:  # a value of another type than the one there
                parent[path[-1]] = draw(VALUES.filter(lambda v, o=old: type(v) is not type(o)))
            text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
        else:  # garbage bytes (also where the text is no mapping any more)
            raw = bytearray(text.encode("utf-8", "surrogateescape"))
            at = draw(st.integers(0, len(raw)))
            raw[at:at] = draw(st.binary(min_size=1, max_size=6))
            text = raw.decode("utf-8", "surrogateescape")
    domain, agent = source.stem.split("_")
    return domain, agent, text


@pytest.mark.fuzz
@settings(PROPERTY, max_examples=examples(60))  # the accepted ones train for a few steps
@given(case=mutated_recipe())
def test_mutated_recipes_are_one_line_errors_and_write_nothing(case, in_sandbox, capfd):
    tried("recipes")
    domain, agent, text = case
    path = in_sandbox / "recipe.yaml"
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    results = in_sandbox / "results"
    shutil.rmtree(results, ignore_errors=True)
    args = [
        "train",
        "--domain",
        domain,
        "--agent",
        agent,
        "--recipe",
        path,
        "--profile",
        "smoke",
        "--seed",
        "1",
        "--threads",
        "1",
        "--episodes",
        "1",
        "--results",
        results,
        *sets(CAPS),
    ]
    try:
        loaded = load_recipe(path, profile="smoke", overrides=CAPS + ["train.episodes=1"])
        expected = None if (loaded.domain, loaded.agent) == (domain, agent) else "recipe is for"
    except SerlfdError as err:
        expected = f"error: {err.line()}"
        assert err.path or err.field
    event("accepted: trained" if expected is None else "refused")
    if (
        expected is None
    ):  # still a valid recipe: it trains (untracked, a few steps) or fails in one line
        code, _, err = cli([*args, "--no-track"], capfd)
        assert "Traceback" not in err
        assert code == 0 or (code == 2 and the_error_line(err)), err
        return
    before = files_under(in_sandbox)
    code, _, err = cli(args, capfd)
    line = one_error_line(err)
    assert code == 2
    assert line == expected or (
        expected == "recipe is for" and expected in line and str(path) in line
    ), line
    assert files_under(in_sandbox) == before and not (results / "mlflow.db").exists()


SHIPPED_DEMO = DEMOS_ROOT / DOMAIN / "ep_000.npz"


@st.composite
def mutated_demo(draw):
    raw = SHIPPED_DEMO.read_bytes()
    kind = draw(st.sampled_from(["flip", "truncate", "replace", "drop", "add", "meta"]))
    if kind == "flip":
        data = bytearray(raw)
        for at in draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=4)):
            data[at] ^= draw(st.integers(1, 255))
        return kind, bytes(data)
    if kind == "truncate":
        return kind, raw[: draw(st.integers(0, len(raw) - 1))]
    with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    names = sorted(arrays)
    if kind == "replace":
        name = draw(st.sampled_from(names))
        arrays[name] = draw(
            hnp.arrays(
                dtype=st.one_of(hnp.scalar_dtypes(), hnp.unicode_string_dtypes(max_len=8)),
                shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=20),
            )
        )
    elif kind == "drop":
        del arrays[draw(st.sampled_from(names))]
    elif kind == "add":
        arrays[draw(st.text(string.ascii_lowercase, min_size=1, max_size=5))] = np.zeros(3)
    else:
        meta = json.loads(str(arrays["meta"][()]))
        key = draw(st.sampled_from(sorted(meta)))
        meta[key] = draw(VALUES)
        arrays["meta"] = np.array(
            draw(st.sampled_from([json.dumps(meta), json.dumps(meta)[:-1], "[1, 2]"]))
        )
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return kind, buf.getvalue()


@pytest.mark.fuzz
@PROPERTY
@given(case=mutated_demo(), as_file=st.booleans())
def test_mutated_demo_files_are_one_line_errors(case, as_file, in_sandbox, capfd):
    tried("demo files")
    kind, data = case
    folder = in_sandbox / "demo_case" / DOMAIN
    shutil.rmtree(folder.parent, ignore_errors=True)
    folder.mkdir(parents=True)
    path = folder / "ep_000.npz"
    path.write_bytes(data)
    target = path if as_file else folder
    try:
        load_trajectory(path, expected_domain=None if as_file else DOMAIN)
        expected = None
    except SerlfdError as err:
        expected = f"error: {err.line()}"
        assert err.path == str(path)
    event(f"{kind}: {'valid' if expected is None else 'refused'}")
    before = files_under(folder.parent)
    code, out, err = cli(["check-demos", target], capfd)
    assert files_under(folder.parent) == before
    if expected is None:
        assert code == 0 and "1 episode of" in out, (kind, err)
        return
    assert code == 2 and one_error_line(err) == expected, (kind, err)


def bad_int(minimum: int):
    """Text that is no integer >= minimum (so the option's check must refuse it)."""

    def bad(text: str) -> bool:
        try:
            return int(text) < minimum
        except ValueError:
            return True

    return st.one_of(st.integers(-5, minimum - 1).map(str), TEXT.filter(bad))


def not_in(valid):
    return TEXT.filter(lambda s: s.strip() not in valid and s not in valid)


@pytest.fixture(scope="module")
def paths_for_options(sandbox):
    afile = sandbox / "a_file"
    afile.write_text("not a folder")
    garbage = sandbox / "garbage.yaml"
    garbage.write_bytes(b"\xff\xfe: [")
    empty = sandbox / "empty_dir"
    empty.mkdir(exist_ok=True)
    return {"file": afile, "garbage": garbage, "empty": empty}


# every name a domain goes by (its name, the short one `serlfd runs` shows, its env id): valid
DOMAIN_NAMES = {n for spec in DOMAINS.values() for n in (spec.name, spec.short_title, spec.env_id)}


def option_strategies(command: str, paths: dict) -> dict:
    """option -> (strategy of a valid value or None, strategy of a bad value, tokens naming it)."""
    under_file = st.just(str(paths["file"] / "sub"))
    common = {
        "--profile": (st.just("smoke"), not_in(PROFILES), ["profile"]),
        "--device": (
            st.just("cpu"),
            st.one_of(st.just("cuda"), not_in({"cpu"}).filter(lambda s: not s.startswith("cuda"))),
            ["--device"],
        ),
        "--results": (st.just("results"), under_file, [str(paths["file"])]),
        "--tracking-uri": (
            None,
            st.one_of(st.just("foo://bar"), under_file.map(lambda p: f"sqlite:///{p}/x.db")),
            ["tracking store", "foo://bar", str(paths["file"])],
        ),
        "--set": (
            st.just("tracking.rerun_every=0"),
            st.sampled_from(
                [
                    "train.episods=3",
                    "train.batch_size=lots",
                    "=4",
                    "noequals",
                    "train=3",
                    "replay.gamma=2",
                    "td3.hidden=[a",
                ]
            ),
            ["--set", "field '", "train", "replay", "td3"],
        ),
    }
    if command == "train":
        return {
            **common,
            "--domain": (
                st.just(DOMAIN),
                not_in(set(PROFILES) | DOMAIN_NAMES),
                ["domain"],
            ),
            "--agent": (
                st.just(AGENT),
                st.one_of(st.just("sql"), not_in(AGENTS)),
                ["agent", "recipe", "sql"],
            ),
            "--variant": (st.just("rlfd"), not_in(VARIANTS), ["variant"]),
            "--seed": (st.integers(0, 99).map(str), bad_int(0), ["--seed", "seed"]),
            "--episodes": (st.just("1"), bad_int(1), ["--episodes", "train.episodes"]),
            "--threads": (st.just("1"), bad_int(1), ["--threads"]),
            "--recipe": (
                None,
                st.sampled_from([str(paths["garbage"]), str(paths["empty"]), "missing.yaml"]),
                ["recipe", ".yaml", str(paths["empty"])],
            ),
            "--resume": (
                None,
                st.one_of(
                    TEXT.filter(lambda s: s.strip() and not Path(s).exists()),
                    st.just(str(paths["empty"])),
                ),
                ["--resume", "RUN", "run.json"],
            ),
        }
    return {
        **common,
        "--domain": (
            st.just(DOMAIN),
            not_in(DOMAIN_NAMES),
            ["domain"],
        ),
        "--agent": (st.just(AGENT), not_in(AGENTS), ["agent"]),
        "--variants": (
            st.just("rlfd"),
            st.one_of(not_in(set(VARIANTS) | {"all"}), st.just(" , ")),
            ["variant"],
        ),
        "--seeds": (
            st.just("1"),
            st.sampled_from(["1,1", "x", "-1", "", "1,,y", "2,-3"]),
            ["--seeds"],
        ),
        "--workers": (st.just("1"), bad_int(1), ["--workers"]),
        "--executor": (st.just("process"), not_in({"process", "ray"}), ["--executor"]),
    }


@st.composite
def command_line(draw, paths):
    command = draw(st.sampled_from(["train", "ablate", "check-demos"]))
    if command == "check-demos":  # paths in order: the first bad one is named
        bad = st.one_of(
            st.sampled_from([str(paths["file"]), str(paths["empty"]), str(paths["garbage"])]),
            TEXT.filter(lambda s: not Path(s).exists() and s not in DOMAIN_NAMES),
        )
        targets = draw(
            st.lists(st.one_of(bad, st.just(DOMAIN)), min_size=1, max_size=3).filter(
                lambda ts: any(t != DOMAIN for t in ts)
            )
        )
        first_bad = next(t for t in targets if t != DOMAIN)
        return [command, "--", *targets], [shown(str(Path(first_bad)))]
    options = option_strategies(command, paths)
    names = sorted(options)
    bad = set(draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True)))
    args, tokens = [command], []
    for name in names:
        good, wrong, naming = options[name]
        if name in bad:
            value = draw(wrong)
            args.append(f"{name}={value}")
            tokens += naming + [shown(value)]
        elif (
            good is not None
            and draw(st.booleans())
            or name in ("--domain", "--results", "--profile")
        ):
            args.append(f"{name}={draw(good)}")
    return args, tokens


@pytest.mark.fuzz
@PROPERTY
@given(data=st.data())
def test_random_command_lines_are_one_line_errors_and_write_nothing(
    data, in_sandbox, paths_for_options, capfd
):
    args, tokens = data.draw(command_line(paths_for_options))
    tried("command lines")
    shutil.rmtree(in_sandbox / "results", ignore_errors=True)
    before = files_under(in_sandbox)
    code, _, err = cli(args, capfd)
    line = one_error_line(err)
    assert code == 2, (args, err)
    assert any(t in line for t in tokens), (args, line)
    assert files_under(in_sandbox) == before, args
    assert not list(in_sandbox.rglob("mlflow.db")), args


# Tracking URIs. Schemes MLflow 3.18 knows as tracking stores (a scheme outside them is refused).
KNOWN_SCHEMES = {
    "",
    "file",
    "databricks",
    "databricks-uc",
    "uc",
    "http",
    "https",
    "postgresql",
    "mysql",
    "sqlite",
    "mssql",
}
# How the wrong server below answers, by the first part of the URI's path.
WRONG_ANSWERS = ("e404", "e500", "e401", "e503", "html", "list", "close", "garbage", "redirect")


class WrongServer:
    """Something on 127.0.0.1 that is not an MLflow server (another web app, a proxy in front of
    nothing, a process speaking another protocol): a real socket, answering as the URI's path
    says (``/e404``, ``/html``, ``/close``, ...)."""

    def __init__(self):
        import http.server
        import threading

        refused_port = free_tcp_port()

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.answer()

            def do_POST(self):
                self.answer()

            def answer(self):
                mode = self.path.strip("/").split("/", 1)[0]
                if mode == "close":
                    self.close_connection = True
                    self.connection.shutdown(socket.SHUT_RDWR)
                    return
                if mode == "garbage":
                    self.wfile.write(b"\x00\xffSSH-2.0-not-http\r\n\r\n")
                    self.close_connection = True
                    return
                status, body = {
                    "e404": (404, b"<html>Not Found</html>"),
                    "e500": (500, b"Internal Server Error"),
                    "e401": (401, b"login first"),
                    "e503": (503, b"down for maintenance"),
                    "html": (200, b"<html>a web app</html>"),
                    "list": (200, b"[]"),
                }.get(mode, (302, b""))
                self.send_response(status)
                if status == 302:
                    self.send_header("Location", f"http://127.0.0.1:{refused_port}/")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        class Quiet(http.server.ThreadingHTTPServer):
            def handle_error(self, request, client_address):
                pass  # a connection the handler cut on purpose

        self.httpd = Quiet(("127.0.0.1", 0), Handler)
        self.port = self.httpd.server_address[1]
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def free_tcp_port() -> int:
    """A port nothing listens on (bound, then released: the kernel does not hand it out again
    at once)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def uri_places(sandbox, paths_for_options):
    """The real things the URIs point at: closed ports, a wrong server, a good SQLite store."""
    from serlfd_cli.tracking.mlflow import MlflowTracker

    wrong = WrongServer()
    good = sandbox / "good_store"
    MlflowTracker(results=good)  # created once: a store's schema takes seconds
    yield {
        "closed": [1, 9, free_tcp_port(), free_tcp_port()],
        "wrong": wrong.port,
        "good": f"sqlite:///{good.resolve()}/mlflow.db",
        **paths_for_options,
    }
    wrong.close()


URI_COMMANDS = {
    "train": ["train", "--domain", DOMAIN, "--profile", "smoke", "--threads", "1"],
    "ablate": ["ablate", "--domain", DOMAIN, "--variants", "rlfd", "--seeds", "1"],
    "runs": ["runs"],
    "plot curves": ["plot", "curves"],
    "plot table": ["plot", "table"],
}


@st.composite
def tracking_uri(draw, places):
    """(kind, URI, commands that must refuse it, what their line names: the URI or the file)."""
    kind = draw(
        st.sampled_from(["refused", "wrong", "scheme", "database", "sqlite", "text", "good"])
    )
    every = list(URI_COMMANDS)
    if kind == "refused":
        scheme = draw(st.sampled_from(["http", "https", "HTTP"]))
        host = draw(st.sampled_from(["127.0.0.1", "localhost", "[::1]"]))
        port = draw(st.sampled_from(places["closed"]))
        path = draw(st.sampled_from(["", "/", "/mlflow", "/a%20b"]))
        uri = f"{scheme}://{host}:{port}{path}"
        return kind, uri, every, uri
    if kind == "wrong":
        mode = draw(st.sampled_from(WRONG_ANSWERS))
        uri = f"http://127.0.0.1:{places['wrong']}/{mode}"
        return kind, uri, every, uri
    if kind == "scheme":
        scheme = draw(
            st.from_regex(r"[a-z][a-z0-9+.-]{1,7}", fullmatch=True).map(
                lambda s: s if s.split("+")[0] not in KNOWN_SCHEMES else s + "0"
            )
        )
        rest = draw(st.text(string.ascii_letters + string.digits + "/._-:@", max_size=12))
        return kind, f"{scheme}://{rest}", every, f"{scheme}://{rest}"
    if kind == "database":  # a database server whose driver is not installed
        scheme = draw(st.sampled_from(["postgresql", "mysql", "mssql", "postgresql+psycopg2"]))
        port = draw(st.sampled_from(places["closed"]))
        uri = f"{scheme}://user@127.0.0.1:{port}/mlflow"
        return kind, uri, every, uri
    if kind == "sqlite":  # under a regular file, or a file that is no database
        target = draw(st.sampled_from([f"{places['file']}/sub/mlflow.db", str(places["garbage"])]))
        # A reading command finds no store under a file (nothing tracked yet: not an error).
        readers = every if target == str(places["garbage"]) else ["train", "ablate"]
        return kind, f"sqlite:///{target}", readers, target
    if kind == "text":  # what a slip of the keyboard gives: MLflow takes it for a file store
        text = draw(TEXT.filter(lambda s: s.strip() and "://" not in s))
        return kind, text, every, text.strip()
    return kind, places["good"], [], None


@pytest.mark.fuzz
@settings(PROPERTY, max_examples=examples(40))
@given(data=st.data(), via_env=st.booleans())
def test_random_tracking_uris_are_one_line_errors_and_write_nothing(
    data, via_env, in_sandbox, uri_places, capfd
):
    """Every command that opens the store (train, ablate, runs, plot), given a store it cannot
    use (nothing listening, a web server that is no MLflow server, an unknown scheme, a database
    without its driver, an SQLite path under a file or a file that is no database, a typo), by
    --tracking-uri or MLFLOW_TRACKING_URI: exit 2 and one line naming the URI (or the file),
    nothing written, not even the results folder. A good store works."""
    kind, uri, refusing, named = data.draw(tracking_uri(uri_places))
    command = data.draw(st.sampled_from(refusing or ["runs"]))
    tried("tracking URIs")
    event(f"{kind} ({command})")
    results = in_sandbox / "results"
    shutil.rmtree(results, ignore_errors=True)
    args = [*URI_COMMANDS[command], "--results", results]
    before = files_under(in_sandbox)
    saved = os.environ.get("MLFLOW_TRACKING_URI")
    if via_env:
        os.environ["MLFLOW_TRACKING_URI"] = uri
    else:
        args += ["--tracking-uri", uri]
    try:
        code, _, err = cli(args, capfd)
    finally:
        if saved is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = saved
    if not refusing:
        assert code == 0 and "Traceback" not in err, (uri, err)
        return
    line = one_error_line(err)
    assert code == 2, (uri, err)
    assert shown(masked_uri(named)) in line, (uri, line)
    assert files_under(in_sandbox) == before and not results.exists(), uri


def test_bad_input_through_real_processes(tmp_path):
    """The same refusals from real `serlfd` processes (the in-process checks above cover the many)."""
    cases = [
        (
            ["train", "--domain", DOMAIN, "--seed=-4", "--results", str(tmp_path / "r1")],
            "--seed",
        ),
        (
            ["ablate", "--domain", DOMAIN, "--executor", "dask", "--results", str(tmp_path / "r2")],
            "--executor",
        ),
    ]
    procs = [
        (
            subprocess.Popen(
                CLI + args,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=ENV,
                cwd=tmp_path,
            ),
            want,
        )
        for args, want in cases
    ]
    for proc, want in procs:
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 2 and want in one_error_line(err), err
    assert not list(tmp_path.rglob("*.db")) and not list(tmp_path.rglob("run.json"))


# ---------------------------------------------------------------------------------------------
# 5. Disk
# ---------------------------------------------------------------------------------------------

ABLATE = ["ablate", "--domain", DOMAIN, "--variants", "rlfd", "--seeds", "1", "--profile", "smoke"]
TRAIN = ["train", "--domain", DOMAIN, "--variant", "rlfd", "--profile", "smoke", "--threads", "1"]


def test_results_below_a_regular_file_stop_before_training(tmp_path, capfd):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    results = blocker / "results"
    for command in (TRAIN, ABLATE):
        code, _, err = cli([*command, "--results", results], capfd)
        line = one_error_line(err)
        assert code == 2 and str(results) in line and "cannot write the results folder" in line, (
            line
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_broken_mlflow_store_is_one_line_and_fast(tmp_path, capfd):
    as_folder = tmp_path / "folder"
    (as_folder / "mlflow.db").mkdir(parents=True)
    not_sqlite = tmp_path / "garbage"
    not_sqlite.mkdir()
    (not_sqlite / "mlflow.db").write_bytes(b"this is no database" * 10)
    for results, message in (
        (as_folder, "the MLflow store is not a file"),
        (not_sqlite, "not an SQLite database"),
    ):
        for command in (TRAIN, ABLATE):
            t0 = time.monotonic()
            code, _, err = cli([*command, "--results", results], capfd)
            line = one_error_line(err)
            assert code == 2 and message in line and str(results / "mlflow.db") in line, line
            assert time.monotonic() - t0 < 30  # MLflow alone would retry for ~100 s
            assert not (results / "runs").exists()


FULL_DISK = """
import sys
from serlfd_cli.cli import main
for argv in ({train!r}, {ablate!r}):
    sys.argv = ["serlfd", *argv]
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    print(f"exit {{code}}", flush=True)
"""


def test_full_disk_stops_before_training(tmp_path):
    """A full 64 KiB tmpfs mounted in a private user+mount namespace (no root needed, nothing
    left mounted); skipped where unprivileged namespaces are not allowed."""
    if (
        shutil.which("unshare") is None
        or subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode
    ):
        pytest.skip("no unprivileged user/mount namespaces here")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    results = mnt / "results"
    script = tmp_path / "full_disk.py"
    script.write_text(
        FULL_DISK.format(
            train=[*TRAIN, "--results", str(results)], ablate=[*ABLATE, "--results", str(results)]
        )
    )
    shell = (
        f"mount -t tmpfs -o size=64k tmpfs '{mnt}' && (dd if=/dev/zero of='{mnt}/fill' bs=4k 2>/dev/null;"
        f" true) && exec '{sys.executable}' '{script}'"
    )
    proc = subprocess.run(
        ["unshare", "-rm", "sh", "-c", shell], capture_output=True, text=True, timeout=240, env=ENV
    )
    assert proc.stdout.split() == ["exit", "2", "exit", "2"], proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in proc.stderr, proc.stderr
    for line in lines:
        assert line.startswith(
            f"error: {results}: cannot write the results folder (No space left on device)"
        ), line
    assert not list(mnt.iterdir())  # the tmpfs (and all it held) went with the namespace
