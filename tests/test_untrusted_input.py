"""Files and stores from someone else (issue 28): no write outside the target, no secret printed
or stored, no deletion of a person's work.

Each test first makes the hole (a crafted Minari dataset, run folder, tracking URI, label, demo
folder) and then shows the refusal: one line, exit 2, nothing written where it must not be.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import shlex
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from terminal_session import CLI  # the real `serlfd`, as conftest runs it

from serlfd_cli.cli import main
from serlfd_cli.demos.format import (
    DEMOS_ROOT,
    EpisodeExists,
    episode_paths,
    load_demos,
    load_trajectory,
    save_next_episode,
    save_trajectory,
)
from serlfd_cli.errors import SerlfdError
from serlfd_cli.tracking import mask_secrets, masked_uri, without_masked_password
from serlfd_cli.tracking.spool import LOCK_NAME, SENT_NAME, SPOOL_NAME, Spool, abandoned

ROOT = Path(__file__).resolve().parents[1]
SECRET = "S3cretPW"
DOMAIN = "robot-push-simple"


@pytest.fixture(autouse=True)
def private_homes(tmp_path, monkeypatch):
    """This user's config (the spool seal's key) and cache (the robot model) in tmp."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "")


def cli(args, capfd) -> tuple[int, str, str]:
    """``serlfd ARGS`` in this process through the real entry point: (exit code, out, err)."""
    capfd.readouterr()
    saved = sys.argv
    sys.argv = ["serlfd", *map(str, args)]
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = saved
    return (code, *capfd.readouterr())


def error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.strip().splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, err
    return lines[0]


def files_under(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*")} if folder.exists() else set()


# ---------------------------------------------------------------------------------------------
# 1. import-demos writes outside --out
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The shipped robot-push-simple demos as a Minari dataset (exported once)."""
    pytest.importorskip("minari")
    from serlfd_cli.demos.minari import export_minari

    root = tmp_path_factory.mktemp("minari")
    return export_minari(DOMAIN, root / "datasets")


def crafted_copy(exported, where: Path, file_name: str) -> Path:
    """A copy of the exported dataset whose episode 0 names ``file_name`` as its file."""
    import shutil

    from serlfd_cli.demos.minari import FILE_ATTR, open_dataset

    folder = where / "crafted"
    shutil.copytree(exported.path, folder)
    open_dataset(str(folder)).storage.update_episode_metadata(
        [{FILE_ATTR: file_name}], episode_indices=[0]
    )
    return folder


@pytest.mark.parametrize(
    "file_name",
    ["../escaped_0.npz", "ABSOLUTE", "sub/ep_000.npz", "..", "ep_000.npz\n", "ep_000.npz/"],
)
def test_import_demos_refuses_a_file_name_that_leaves_out(exported, tmp_path, capfd, file_name):
    work = tmp_path / "work"
    work.mkdir()
    if file_name == "ABSOLUTE":
        file_name = str(tmp_path / "absolute_0.npz")
    dataset = crafted_copy(exported, tmp_path, file_name)
    out = work / "out"
    before = files_under(tmp_path)
    code, _, err = cli(["import-demos", dataset, "--out", out], capfd)
    line = error_line(err)
    assert code == 2 and "serlfd_file" in line and "episode 0" in line, line
    assert files_under(tmp_path) == before, "nothing written, in --out or anywhere else"
    assert not (work / "escaped_0.npz").exists() and not (tmp_path / "absolute_0.npz").exists()


def test_import_demos_still_imports_the_names_serlfd_exported(exported, tmp_path, capfd):
    out = tmp_path / "out dir; x"
    code, stdout, err = cli(["import-demos", exported.path, "--out", out], capfd)
    assert code == 0, err
    assert [p.name for p in episode_paths(out)] == [
        p.name for p in episode_paths(DEMOS_ROOT / DOMAIN)
    ]
    assert f"--demos {shlex.quote(str(out))}" in stdout  # the hint is safe to paste


def test_export_demos_refuses_a_name_that_leaves_out(tmp_path, capfd):
    pytest.importorskip("minari")
    out = tmp_path / "work" / "datasets"
    for name in ("../../escaped-v0", "serlfd/../../escaped-v0", "./x/demos-v0"):
        code, _, err = cli(["export-demos", DOMAIN, "--out", out, "--name", name], capfd)
        assert code == 2 and "--name" in error_line(err), err
    assert files_under(tmp_path) == set()


# ---------------------------------------------------------------------------------------------
# 2. passwords in tracking URIs
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "shown"),
    [
        ("http://alice:S3cretPW@127.0.0.1:9", "http://alice:***@127.0.0.1:9"),
        ("postgresql://alice:S3cretPW@db:5432/mlflow", "postgresql://alice:***@db:5432/mlflow"),
        ("postgresql://alice:S3c/retPW@db/mlflow", "postgresql://alice:***@db/mlflow"),
        ("https://alice:S3c@retPW@host/x", "https://alice:***@host/x"),
        (
            "error: API request to http://u:S3cretPW@h:5000/api failed",
            "error: API request to http://u:***@h:5000/api failed",
        ),
        ("mysql://h/db?user=a&password=S3cretPW", "mysql://h/db?user=a&password=***"),
        ("http://127.0.0.1:5000", "http://127.0.0.1:5000"),
        ("sqlite:////tmp/a:b/mlflow.db", "sqlite:////tmp/a:b/mlflow.db"),
        ("http://alice@host", "http://alice@host"),
    ],
)
def test_mask_secrets(text, shown):
    assert mask_secrets(text) == shown
    assert SECRET not in mask_secrets(text)
    assert mask_secrets(mask_secrets(text)) == mask_secrets(text)


def test_a_masked_uri_read_back_carries_no_placeholder_password():
    assert (
        without_masked_password(masked_uri("http://alice:pw@host:5000")) == "http://alice@host:5000"
    )
    assert without_masked_password("http://host:5000") == "http://host:5000"


@pytest.mark.parametrize(
    "uri", [f"http://alice:{SECRET}@127.0.0.1:9", f"postgresql://alice:{SECRET}@127.0.0.1:9/db"]
)
@pytest.mark.parametrize("command", [["runs"], ["sync", "some-run-id"]])
def test_an_unreachable_store_is_named_without_its_password(tmp_path, capfd, uri, command):
    code, out, err = cli([*command, "--tracking-uri", uri, "--results", tmp_path / "r"], capfd)
    assert code == 2, err
    line = error_line(err)
    assert SECRET not in out + err and "alice:***@127.0.0.1:9" in line, line


def test_train_refuses_an_unreachable_store_without_its_password(tmp_path, capfd):
    uri = f"http://alice:{SECRET}@127.0.0.1:9"
    args = ["train", "--domain", DOMAIN, "--profile", "smoke", "--tracking-uri", uri]
    code, out, err = cli([*args, "--results", tmp_path / "r"], capfd)
    assert code == 2 and SECRET not in out + err and "alice:***@" in error_line(err), err


def test_mlflow_log_lines_are_masked():
    """MLflow logs the URL of a request that failed: a grid's run logs keep such lines. The
    record is masked where it is made, whichever handler prints it."""
    import serlfd_cli.tracking.mlflow  # noqa: F401 - installs the masking

    for name in ("mlflow.utils.rest_utils", "urllib3.connectionpool"):
        record = logging.getLogger(name).makeRecord(
            name, logging.WARNING, __file__, 1, "API request to %s failed",
            (f"http://alice:{SECRET}@h:5000/api",), None,
        )  # fmt: skip
        assert record.getMessage() == "API request to http://alice:***@h:5000/api failed"
    other = logging.getLogger("someone.else").makeRecord(
        "someone.else", logging.INFO, __file__, 1, "%s", ("http://a:b@c",), None
    )
    assert other.getMessage() == "http://a:b@c", "other loggers' records are left alone"


def test_the_resume_command_of_an_interrupted_grid_holds_no_password(tmp_path, monkeypatch):
    import serlfd_cli.grid.ablate as ablate_mod
    from serlfd_cli.grid.signals import GridInterrupted

    def interrupted(jobs, workers, executor, ray_address, on_done=None, command=None):
        raise GridInterrupted("SIGINT", [], [], jobs, [], command)

    monkeypatch.setattr(ablate_mod, "execute", interrupted)
    command = shlex.join(["serlfd", "ablate", "--tracking-uri", f"http://alice:{SECRET}@h:1"])
    with pytest.raises(GridInterrupted) as stop:
        ablate_mod.ablate(
            DOMAIN, "td3", "rlfd", "1", "smoke", tmp_path / "results", command=command
        )
    assert SECRET not in stop.value.line()
    assert "resume with: serlfd ablate --tracking-uri http://alice:***@h:1" in stop.value.line()


class Server:
    """An MLflow tracking server in this process (Flask on a thread: seconds, not a minute)."""

    def __init__(self, root: Path):
        from werkzeug.serving import make_server

        self.root = root
        env = {
            "_MLFLOW_SERVER_FILE_STORE": f"sqlite:///{root / 'server.db'}",
            "_MLFLOW_SERVER_ARTIFACT_ROOT": "mlflow-artifacts:/",
            "_MLFLOW_SERVER_ARTIFACT_DESTINATION": str(root / "artifacts"),
            "_MLFLOW_SERVER_SERVE_ARTIFACTS": "true",
        }
        self._saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        logging.getLogger("werkzeug").setLevel(logging.ERROR)
        from mlflow.server import app

        self.http = make_server("127.0.0.1", 0, app, threaded=True)
        threading.Thread(target=self.http.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.http.server_port}"
        self.uri = f"http://alice:{SECRET}@127.0.0.1:{self.http.server_port}"

    def close(self) -> None:
        self.http.shutdown()
        for key, value in self._saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("server"))
    yield srv
    srv.close()


def no_secret_in_files(*folders: Path) -> None:
    for folder in folders:
        for path in folder.rglob("*"):
            if path.is_file():
                assert SECRET.encode() not in path.read_bytes(), path


def test_a_run_whose_uri_holds_a_password_prints_and_stores_none(tmp_path, server):
    """The whole run through the real CLI: every line it prints, every file of its run folder and
    of the store's server, its tags and params."""
    from mlflow import MlflowClient

    from serlfd_cli.tracking import RUN_DIR_TAG

    results = tmp_path / "results"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    args = ["train", "--domain", DOMAIN, "--variant", "se", "--profile", "smoke", "--threads", "1"]
    args += ["--tracking-uri", server.uri, "--results", str(results)]
    proc = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert SECRET not in proc.stdout + proc.stderr
    assert f"MLflow http://alice:***@127.0.0.1:{server.http.server_port}" in proc.stderr
    no_secret_in_files(results, server.root, tmp_path / "config")
    (run_dir,) = list((results / "runs").iterdir())
    sent = run_dir / SENT_NAME
    assert stat.S_IMODE(sent.stat().st_mode) & 0o077 == 0, "tracking.sent is the user's alone"
    assert json.loads(sent.read_text())["uri"] == masked_uri(server.uri)
    client = MlflowClient(server.url)
    (run,) = [r for e in client.search_experiments() for r in client.search_runs([e.experiment_id])]
    assert run.data.tags[RUN_DIR_TAG] == str(run_dir.resolve())
    for key, value in {**run.data.tags, **run.data.params}.items():
        assert SECRET not in value, key


def test_the_spool_writer_names_a_store_that_stops_answering_without_its_password(
    tmp_path, server, capfd
):
    """The writer's lines (a grid's run logs hold them) and the end-of-run hint."""
    from mlflow import MlflowClient

    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.tracking.mlflow import MlflowTracker

    recipe = load_recipe(recipe_path(DOMAIN, "td3"), profile="smoke")
    tracker = MlflowTracker(tmp_path / "results", server.uri)
    run_dir = tmp_path / "run dir; echo x"
    tracker.start(recipe, "rlfd", 1, "smoke", spool_dir=run_dir)
    # the store stops answering: a dead port, with the same password
    tracker.client = MlflowClient(f"http://alice:{SECRET}@127.0.0.1:9")
    tracker.log_episode(1, {"score": 1.0})
    tracker.flush()
    tracker.set_terminated("FINISHED")
    out, err = capfd.readouterr()
    assert "does not answer" in err and "could not be sent" in err, err
    assert SECRET not in out + err
    assert f"serlfd sync {shlex.quote(str(run_dir))}" in err
    no_secret_in_files(run_dir)


# ---------------------------------------------------------------------------------------------
# 3. `serlfd sync FOLDER` trusts the folder
# ---------------------------------------------------------------------------------------------


def crafted_folder(folder: Path, uri: str | None, run_id: str, records: list[dict]) -> Path:
    """A run folder as someone else could write it: any URI and run in tracking.sent, any
    records in the spool."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SENT_NAME).write_text(json.dumps({"seq": 0, "uri": uri, "run_id": run_id}))
    lines = [json.dumps({"seq": i, **r}) + "\n" for i, r in enumerate(records, start=1)]
    (folder / SPOOL_NAME).write_text("".join(lines))
    return folder


def test_sync_refuses_the_store_a_crafted_folder_names(tmp_path, capfd):
    elsewhere = tmp_path / "theirs"
    uri = f"sqlite:///{elsewhere / 'mlflow.db'}"
    metric = {"op": "metrics", "run": "abc", "m": [["score", 1.0, 1, 1]]}
    folder = crafted_folder(tmp_path / "run", uri, "abc", [metric])
    code, _, err = cli(["sync", folder, "--results", tmp_path / "r"], capfd)
    line = error_line(err)
    assert code == 2 and "--tracking-uri" in line and "did not write it" in line, line
    assert not elsewhere.exists(), "nothing sent to (or created in) the folder's store"
    assert Spool(folder).unsent(), "the records stay"


def test_sync_asks_on_a_terminal_and_sends_nothing_without_a_yes(tmp_path, capfd, monkeypatch):
    import typer

    elsewhere = tmp_path / "theirs"
    folder = crafted_folder(
        tmp_path / "run",
        f"sqlite:///{elsewhere / 'mlflow.db'}",
        "abc",
        [{"op": "tags", "run": "abc", "t": []}],
    )
    asked = []
    monkeypatch.setattr(sys.stdin, "isatty", lambda: True, raising=False)
    monkeypatch.setattr(typer, "confirm", lambda text, **kw: asked.append(text) or False)
    code, _, err = cli(["sync", folder, "--results", tmp_path / "r"], capfd)
    assert code == 2 and "nothing sent" in error_line(err), err
    assert asked and "theirs" in asked[0] and not elsewhere.exists()


def test_sync_trusts_only_a_seal_this_user_made_for_this_folder(tmp_path, monkeypatch):
    folder = tmp_path / "mine"
    Spool(folder, uri=f"http://alice:{SECRET}@host:5000", run_id="r1").close()
    spool = Spool(folder)
    assert spool.sealed and spool.uri == "http://alice:***@host:5000" and spool.run_id == "r1"
    spool.close()
    assert SECRET not in (folder / SENT_NAME).read_text()
    copy = tmp_path / "copy"  # the same tracking.sent in another folder: not sealed for it
    copy.mkdir()
    (copy / SENT_NAME).write_text((folder / SENT_NAME).read_text())
    other = Spool(copy)
    assert not other.sealed
    other.close()
    # another user (another key) does not trust it either
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "someone-else"))
    again = Spool(folder)
    assert not again.sealed
    again.close()


def test_sync_sends_only_the_runs_records_and_files_inside_its_folder(tmp_path, capfd):
    from mlflow import MlflowClient

    from serlfd_cli.tracking.mlflow import MlflowTracker

    results = tmp_path / "results"
    tracker = MlflowTracker(results)
    run_id = tracker.client.create_run(tracker.experiment_id(DOMAIN, "td3")).info.run_id
    victim = tracker.client.create_run(tracker.experiment_id(DOMAIN, "td3")).info.run_id
    secret = tmp_path / "home" / "id_rsa"
    secret.parent.mkdir()
    secret.write_text("private key")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "inside.txt").write_text("a file of the run")
    (folder / "link.txt").symlink_to(secret)
    (folder / "linked").mkdir()
    (folder / "linked" / "key").symlink_to(secret)
    records = [
        {"op": "artifact", "run": run_id, "path": str(secret), "dest": None},
        {"op": "artifact", "run": run_id, "path": str(folder / "link.txt"), "dest": None},
        {"op": "artifact", "run": run_id, "path": str(folder / "linked"), "dest": None},
        {"op": "artifact", "run": run_id, "path": str(folder / "inside.txt"), "dest": "../../x"},
        {"op": "metrics", "run": victim, "m": [["score", 9.0, 1, 1]]},
        {"op": "artifact", "run": run_id, "path": 7, "dest": None},  # malformed: not retried
        {"op": "artifact", "run": run_id, "path": str(folder / "inside.txt"), "dest": "ok"},
    ]
    crafted_folder(folder, None, run_id, records)
    code, _, err = cli(["sync", folder, "--tracking-uri", tracker.tracking_uri], capfd)
    assert code == 0, err
    assert err.count("the store refused a record") == 6, err
    client = MlflowClient(tracker.tracking_uri)
    assert [a.path for a in client.list_artifacts(run_id)] == ["ok"]
    assert [a.path for a in client.list_artifacts(run_id, "ok")] == ["ok/inside.txt"]
    assert client.get_metric_history(victim, "score") == []
    rejected = (folder / "tracking.rejected").read_text().splitlines()
    assert len(rejected) == 6
    assert not list((results / "mlartifacts").rglob("id_rsa")) and not list(
        (results / "mlartifacts").rglob("key")
    )


# ---------------------------------------------------------------------------------------------
# 4. a guessable temp file for the robot model
# ---------------------------------------------------------------------------------------------


def test_no_fixed_temp_path_in_the_package():
    """No string the code uses names /tmp, and no code asks for the shared temp folder
    (docstrings may show a command line with one)."""
    import ast

    for path in (ROOT / "serlfd_cli").rglob("*.py"):
        tree = ast.parse(path.read_text())
        docstrings = {
            id(node.body[0].value)
            for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and node.body
            and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert id(node) in docstrings or "/tmp" not in node.value, (path, node.lineno)
            if isinstance(node, (ast.Attribute, ast.Name)):
                name = node.attr if isinstance(node, ast.Attribute) else node.id
                assert name not in ("gettempdir", "gettempdirb"), (path, node.lineno)


def test_the_light_robot_model_is_built_in_a_private_folder_and_checked(tmp_path, monkeypatch):
    from serlfd_cli.envs.panda import panda_urdf

    path = Path(panda_urdf("light"))
    assert path.parent == tmp_path / "cache" / "serlfd"
    assert stat.S_IMODE(path.parent.stat().st_mode) & 0o077 == 0
    good = path.read_text()
    path.write_text("<robot name='planted'/>")  # a file that is not the model is made again
    assert Path(panda_urdf("light")).read_text() == good
    target = tmp_path / "target.urdf"  # a link put in its place: replaced, never written through
    target.write_text("someone's file")
    path.unlink()
    path.symlink_to(target)
    assert Path(panda_urdf("light")) == path and not path.is_symlink()
    assert path.read_text() == good and target.read_text() == "someone's file"
    # a cache folder others may write to is not used: a folder of this process's alone
    shared = tmp_path / "shared"
    (shared / "serlfd").mkdir(parents=True)
    (shared / "serlfd").chmod(0o777)
    monkeypatch.setenv("XDG_CACHE_HOME", str(shared))
    import serlfd_cli.envs.user_cache as user_cache

    monkeypatch.setattr(user_cache, "_private_fallback", [])
    own = Path(panda_urdf("light"))
    assert own.parent != shared / "serlfd" and own.read_text() == good
    assert stat.S_IMODE(own.parent.stat().st_mode) == 0o700
    assert not list((shared / "serlfd").iterdir())


# ---------------------------------------------------------------------------------------------
# 5. --label escapes the results folder
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "label", ["x/../../../escaped/here", "../x", "/abs", "Se", "a b", "-x", "a;b"]
)
def test_train_refuses_a_label_that_is_not_a_slug(tmp_path, capfd, label):
    results = tmp_path / "work" / "results"
    args = ["train", "--domain", DOMAIN, "--profile", "smoke", "--no-track", "--label", label]
    code, _, err = cli([*args, "--results", results], capfd)
    assert code == 2 and "--label" in error_line(err), err
    assert files_under(tmp_path) == set(), "nothing written"


@pytest.mark.parametrize("label", ["../x", "{variant}/../../x", "x/{variant}"])
def test_ablate_refuses_a_label_that_is_not_a_slug(tmp_path, capfd, label):
    results = tmp_path / "work" / "results"
    args = ["ablate", "--domain", DOMAIN, "--variants", "rlfd", "--seeds", "1"]
    code, _, err = cli([*args, "--profile", "smoke", "--label", label, "--results", results], capfd)
    assert code == 2 and "--label" in error_line(err), err
    assert files_under(tmp_path) == set(), "nothing written"


def test_the_labels_in_use_stay_valid():
    from serlfd_cli.grid.runner import check_label

    for label in (
        "rlfd", "se", "se-rfree", "se-frozen", "rlfd-stepcost", "se-nu-rfree", "se-q1e-6",
        "se-logq-floor", "search-r0-lq0-norm", None,
    ):  # fmt: skip
        check_label(label)
    check_label("{variant}-stepcost", template=True)
    with pytest.raises(SerlfdError, match="--label"):
        check_label("{variant}-stepcost")  # the placeholder only in ablate's template


# ---------------------------------------------------------------------------------------------
# 6. deletion of a person's work
# ---------------------------------------------------------------------------------------------


def person_episode(seed: int = 0):
    """A shipped episode as a person would have recorded it with `serlfd collect`."""
    traj = load_trajectory(episode_paths(DEMOS_ROOT / DOMAIN)[0])
    meta = dataclasses.replace(traj.meta, collected_by="keyboard-terminal", seed=seed)
    return dataclasses.replace(traj, meta=meta)


def record_demos():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import record_demos
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    return record_demos


@pytest.mark.parametrize("what", ["a person's episode", "another file"])
def test_make_demos_refuses_a_folder_with_files_it_did_not_write(tmp_path, what):
    import shutil

    root = tmp_path / "demos"
    shutil.copytree(DEMOS_ROOT / DOMAIN, root / DOMAIN)  # the shipped ones: its own
    if what == "a person's episode":
        save_next_episode(person_episode(), root / DOMAIN)  # where `serlfd collect` saves
    else:
        (root / DOMAIN / "notes.txt").write_text("my notes")
    before = {p.name: p.read_bytes() for p in (root / DOMAIN).iterdir()}
    with pytest.raises(SystemExit, match="did not write") as refused:
        record_demos().record(DOMAIN, root)
    assert str(root / DOMAIN) in str(refused.value)
    assert {p.name: p.read_bytes() for p in (root / DOMAIN).iterdir()} == before
    assert sorted(p.name for p in root.iterdir()) == [DOMAIN], "nothing recorded or moved"


def test_make_demos_may_replace_its_own_files():
    assert record_demos().foreign(DEMOS_ROOT / DOMAIN, DOMAIN) == []


def test_a_second_resume_from_one_checkpoint_gets_a_new_recording_segment(tmp_path):
    from types import SimpleNamespace

    from serlfd_cli.envs import domain_spec
    from serlfd_cli.tracking.observers import RerunObserver

    first = tmp_path / "recording.from000004.rrd"
    first.write_bytes(b"the episodes the first resume logged")
    trainer = SimpleNamespace(
        episode=4,
        recipe=SimpleNamespace(domain=DOMAIN),
        predicate_names=domain_spec(DOMAIN).predicate_names,
    )
    observer = RerunObserver(trainer, tmp_path)
    observer.close("FINISHED")
    assert first.read_bytes() == b"the episodes the first resume logged"
    assert observer.recorder.path == (tmp_path / "recording.from000004.2.rrd").resolve()
    assert observer.recorder.path.stat().st_size > 0
    third = RerunObserver(trainer, tmp_path)
    third.close("FINISHED")
    assert third.recorder.path.name == "recording.from000004.3.rrd"


def test_abandoned_proves_a_run_is_this_users_and_dead(tmp_path, monkeypatch):
    genuine = tmp_path / "genuine"
    Spool(genuine, uri="sqlite:///x.db", run_id="r1").close()
    with abandoned(genuine, "r1") as dead:
        assert dead
    with abandoned(genuine, "r2") as dead:
        assert not dead, "the folder is another run's"
    with abandoned(tmp_path / "elsewhere", "r1") as dead:
        assert not dead, "no folder here: on another machine, or still being made"
    assert not (tmp_path / "elsewhere").exists(), "nothing created"
    alive = Spool(genuine)  # a process that trains it holds the lock
    try:
        with abandoned(genuine, "r1") as dead:
            assert not dead
    finally:
        alive.close()
    setting_up = tmp_path / "setting-up"  # the folder exists, its spool not yet
    setting_up.mkdir()
    with abandoned(setting_up, "r1") as dead:
        assert not dead
    assert sorted(p.name for p in setting_up.iterdir()) == []
    theirs = crafted_folder(tmp_path / "theirs", "sqlite:///x.db", "r1", [])
    (theirs / LOCK_NAME).touch()
    with abandoned(theirs, "r1") as dead:
        assert not dead, "no seal of this user's"


def test_ablate_deletes_only_the_empty_runs_it_proves_are_its_own_and_dead(tmp_path):
    from serlfd_cli.grid.ablate import plan
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.tracking import (
        AGENT_TAG,
        DOMAIN_TAG,
        KIND_SEED,
        KIND_TAG,
        LABEL_TAG,
        PROFILE_TAG,
        RECIPE_DIGEST_TAG,
        RUN_DIR_TAG,
        SEED_TAG,
        VARIANT_TAG,
    )
    from serlfd_cli.tracking.mlflow import MlflowTracker
    from serlfd_cli.variants import for_variant, get_variant

    results = tmp_path / "results"
    recipe = load_recipe(recipe_path(DOMAIN, "td3"), profile="smoke")
    digest = for_variant(recipe, get_variant("rlfd"), "rlfd").digest()
    tracker = MlflowTracker(results)
    exp = tracker.experiment_id(DOMAIN, "td3")

    def empty_run(seed: int, folder: Path) -> str:
        tags = {
            KIND_TAG: KIND_SEED, DOMAIN_TAG: DOMAIN, AGENT_TAG: "td3", VARIANT_TAG: "rlfd",
            LABEL_TAG: "rlfd", SEED_TAG: str(seed), PROFILE_TAG: "smoke",
            RECIPE_DIGEST_TAG: digest, RUN_DIR_TAG: str(folder),
        }  # fmt: skip
        return tracker.client.create_run(exp, tags=tags).info.run_id

    dead_dir, alive_dir = tmp_path / "dead", tmp_path / "alive"
    dead = empty_run(1, dead_dir)
    Spool(dead_dir, uri=tracker.tracking_uri, run_id=dead).close()  # killed before a checkpoint
    alive = empty_run(2, alive_dir)
    held = Spool(alive_dir, uri=tracker.tracking_uri, run_id=alive)  # still setting up
    remote = empty_run(3, tmp_path / "on-another-machine")
    theirs_dir = tmp_path / "theirs"
    theirs = empty_run(4, theirs_dir)
    crafted_folder(theirs_dir, tracker.tracking_uri, theirs, [])
    (theirs_dir / LOCK_NAME).touch()
    try:
        plan(recipe, ["rlfd"], [1, 2, 3, 4], "smoke", results, None, 1, "cpu")
    finally:
        held.close()
    stage = {
        r: tracker.client.get_run(r).info.lifecycle_stage for r in (dead, alive, remote, theirs)
    }
    assert stage == {dead: "deleted", alive: "active", remote: "active", theirs: "active"}


# ---------------------------------------------------------------------------------------------
# 7. smaller holes
# ---------------------------------------------------------------------------------------------


def test_two_sessions_saving_one_name_never_overwrite_each_other(tmp_path, monkeypatch):
    """The other session saves ep_000 while this one writes it: this save is refused (not a
    replace), and the next save takes ep_001."""
    import serlfd_cli.demos.format as demos_mod

    folder = tmp_path / DOMAIN
    folder.mkdir()
    mine, theirs = person_episode(seed=1), person_episode(seed=2)
    real = demos_mod.np.savez_compressed
    raced = []

    def slow_write(fh, **arrays):
        if not raced:
            raced.append(True)
            save_trajectory(theirs, folder / "ep_000.npz")  # the other session, meanwhile
        real(fh, **arrays)

    monkeypatch.setattr(demos_mod.np, "savez_compressed", slow_write)
    with pytest.raises(EpisodeExists):
        save_trajectory(mine, folder / "ep_000.npz")
    assert load_trajectory(folder / "ep_000.npz").meta.seed == 2, "theirs is kept"
    raced.clear()
    monkeypatch.setattr(demos_mod, "next_episode_path", lambda f: Path(f) / "ep_000.npz")
    with pytest.raises(SerlfdError, match="free episode name"):
        save_next_episode(mine, folder, attempts=3)
    monkeypatch.undo()
    assert save_next_episode(mine, folder).name == "ep_001.npz"
    assert [t.meta.seed for t in load_demos(folder)] == [2, 1]
    assert sorted(p.name for p in folder.iterdir()) == ["ep_000.npz", "ep_001.npz"]


def test_concurrent_saves_into_one_folder_take_distinct_names(tmp_path):
    folder = tmp_path / DOMAIN
    folder.mkdir()
    trajs = [person_episode(seed=s) for s in range(8)]
    errors = []

    def save(traj):
        try:
            save_next_episode(traj, folder)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=save, args=(t,)) for t in trajs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert sorted(t.meta.seed for t in load_demos(folder)) == list(range(8))


def test_a_question_mark_in_results_does_not_move_the_store(tmp_path):
    from serlfd_cli.tracking.mlflow import MlflowTracker, sqlite_path

    results = tmp_path / "a?b%25c"  # (a literal "%25" too: not read as "%")
    tracker = MlflowTracker(results)
    assert sqlite_path(tracker.tracking_uri) == results.resolve() / "mlflow.db"
    assert (results / "mlflow.db").is_file()
    # (besides this user's config and cache, which this file's fixture keeps in tmp_path)
    elsewhere = {p.name for p in tmp_path.iterdir()} - {"config", "cache"}
    assert elsewhere == {"a?b%25c"}, "no store elsewhere"


def test_an_empty_store_file_is_refused(tmp_path, capfd):
    results = tmp_path / "results"
    results.mkdir()
    (results / "mlflow.db").write_bytes(b"")
    code, _, err = cli(["runs", "--results", results], capfd)
    line = error_line(err)
    assert code == 2 and "empty file" in line and str(results / "mlflow.db") in line, line
    assert (results / "mlflow.db").read_bytes() == b""


def test_screenshots_pipe_the_window_without_a_shell(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import screenshots
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    assert "shell=True" not in (ROOT / "scripts" / "screenshots.py").read_text()
    calls = []

    class Grab:
        stdout = io.BytesIO()
        returncode = 0

        def __init__(self, args, **kw):
            calls.append(args)

        def wait(self, timeout=None):
            return 0

    def run(args, **kw):
        assert "shell" not in kw
        calls.append(args)

    monkeypatch.setattr(screenshots.subprocess, "Popen", Grab)
    monkeypatch.setattr(screenshots.subprocess, "run", run)
    path = tmp_path / "shots; touch pwned" / "x.png"
    screenshots.window_png("0x2a", path)
    assert calls == [["xwd", "-silent", "-id", "0x2a"], ["convert", "xwd:-", f"png:{path}"]]


def test_printed_hints_are_quoted(tmp_path):
    from serlfd_cli.demos.minari import Exported, Imported, describe_export, describe_import

    out = tmp_path / "my demos; rm -rf x"
    text = describe_import(Imported("d/x-v0", DOMAIN, [], 0, 0), out)
    assert f"--demos {shlex.quote(str(out))}" in text
    root = tmp_path / "data sets"
    text = describe_export(Exported("serlfd/x/demos-v0", root / "x", root, 1, 1))
    hint = text.splitlines()[-1].removeprefix("load it: ")
    assert shlex.split(hint)[0] == f"MINARI_DATASETS_PATH={root}"
    assert shlex.split(hint)[1:3] == ["python", "-c"]


def test_make_demos_keeps_every_earlier_folder_and_a_persons_episode_in_old(tmp_path):
    import shutil

    root = tmp_path / "demos"
    shutil.copytree(DEMOS_ROOT / DOMAIN, root / DOMAIN)
    old = root / f".{DOMAIN}.old"  # where an earlier make demos said it "kept" the demos
    save_next_episode(person_episode(), old)
    before = {p.name: p.read_bytes() for p in old.iterdir()}
    shipped = {p.name: p.read_bytes() for p in (root / DOMAIN).iterdir()}
    record_demos().record(DOMAIN, root)
    assert {p.name: p.read_bytes() for p in old.iterdir()} == before  # untouched
    (kept,) = [p for p in root.iterdir() if p.name.startswith(f".{DOMAIN}.old-")]
    assert {p.name: p.read_bytes() for p in kept.iterdir()} == shipped  # the replaced folder
    assert sorted(p.name for p in (root / DOMAIN).iterdir()) == sorted(shipped)
