"""Run folders trust no link planted in them (issue 40): every file serlfd writes, appends to or
truncates there is opened without following a symbolic link, refused in one line that names it,
and the link's target is left as it was. Through the real CLI, as the review reproduced them."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
from terminal_session import CLI

from serlfd_cli.system.files import LinkRefused, atomic_file, open_nofollow, write_atomic


def serlfd(*args, timeout=300):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def precious(tmp_path):
    path = tmp_path / "home" / "precious"
    path.parent.mkdir()
    path.write_text("a person's file\n")
    return path


def one_line_naming(out, name: str) -> bool:
    lines = out.stderr.strip().splitlines()
    return out.returncode == 2 and len(lines) == 1 and name in lines[0] and "link" in lines[0]


def test_sync_refuses_a_linked_spool_and_lock(tmp_path, precious):
    folder = tmp_path / "F"
    folder.mkdir()
    (folder / "tracking.spool").symlink_to(precious)
    new = tmp_path / "some" / "new"
    new.parent.mkdir()
    (folder / "tracking.lock").symlink_to(new)
    out = serlfd("sync", folder, "--results", tmp_path / "r")
    assert one_line_naming(out, "tracking.lock"), out.stderr
    assert precious.read_text() == "a person's file\n" and not new.exists()
    (folder / "tracking.lock").unlink()
    out = serlfd("sync", folder, "--results", tmp_path / "r")
    assert one_line_naming(out, "tracking.spool"), out.stderr
    assert precious.read_text() == "a person's file\n"


def test_resume_refuses_a_link_where_its_files_are(tmp_path, precious, smoke_train):
    """One killed run (a finished one has nothing to resume and touches nothing), and a link
    planted at each of its files in turn: each resume is refused, naming the file."""
    from mlflow import MlflowClient

    results = tmp_path / "results"
    args = [a for a in smoke_train if a != "--no-track"]
    out = serlfd(*args, "--domain", "robot-push-simple", "--results", results)
    assert out.returncode == 0, out.stderr
    (folder,) = (results / "runs").iterdir()
    run_id = json.loads((folder / "run.json").read_text())["run_id"]
    MlflowClient(f"sqlite:///{results}/mlflow.db").set_terminated(run_id, "KILLED")
    for name in ("tracking.spool", "weights.pt", "checkpoint.pt", "run.json"):
        target, aside = folder / name, folder / f"{name}.aside"
        if target.exists():
            target.rename(aside)
        target.symlink_to(precious)
        out = serlfd(*smoke_train[:-1], "--resume", folder, "--results", results)
        assert out.returncode == 2, out.stdout + out.stderr
        errors = [line for line in out.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and name in errors[0] and "link" in errors[0], out.stderr
        assert "Traceback" not in out.stderr
        assert precious.read_text() == "a person's file\n"
        target.unlink()
        if aside.exists():
            aside.rename(target)


def test_a_planted_temporary_name_is_never_written_through(tmp_path, precious):
    folder = tmp_path / "F"
    folder.mkdir()
    for fixed in ("checkpoint.pt.tmp", ".run.json.tmp", ".run.json.123.tmp"):
        (folder / fixed).symlink_to(precious)
    write_atomic(folder / "run.json", json.dumps({"a": 1}))
    with atomic_file(folder / "checkpoint.pt") as fh:
        fh.write(b"x" * 100)
    assert precious.read_text() == "a person's file\n"
    assert json.loads((folder / "run.json").read_text()) == {"a": 1}
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp") and not p.is_symlink()]


def test_the_helpers_refuse_a_link_for_reads_that_truncate_and_for_appends(tmp_path, precious):
    link = tmp_path / "spool"
    link.symlink_to(precious)
    for mode in ("r+b", "a", "a+", "w", "rb"):
        with pytest.raises(LinkRefused, match="spool"):
            open_nofollow(link, mode)
    with pytest.raises(LinkRefused):
        write_atomic(link, b"")
    dangling = tmp_path / "lock"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(LinkRefused):
        open_nofollow(dangling, "a+")
    assert not (tmp_path / "nowhere").exists() and precious.read_text() == "a person's file\n"
    assert os.path.islink(link)
