"""A full disk (issue 40), on a small tmpfs: a training stops with one line that names the file it
could not write and the space it needed, keeps its last good checkpoint, and once space is freed
resumes to the very numbers of a run that never stopped."""

from __future__ import annotations

import subprocess

import pytest
from terminal_session import CLI

from serlfd_cli.grid.checkpoints import load_checkpoint

ARGS = ["train", "--domain", "robot-push-simple", "--profile", "smoke", "--threads", "1"]
ARGS += ["--no-track", "--seed", "4", "--set", "train.episodes=6"]
ARGS += ["--set", "tracking.checkpoint_every=1", "--set", "tracking.rerun_every=0"]


def serlfd(*args):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=600)


@pytest.fixture
def small_disk(tmp_path):
    """A 20 MiB tmpfs (a smoke checkpoint is about 8.5 MiB: two and a temporary one don't fit)."""
    mount = tmp_path / "small"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=20M", "tmpfs", str(mount)])
    if made.returncode != 0:
        pytest.skip("needs root to mount a tmpfs")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_a_full_disk_stops_a_run_in_one_line_and_it_resumes_bit_identically(tmp_path, small_disk):
    out = serlfd(*ARGS, "--results", small_disk / "results")
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in out.stderr, out.stderr
    assert out.stderr.strip().endswith(errors[0].split("error: ")[-1][-40:])  # the last word
    assert "no space left" in errors[0] and "checkpoint.pt" in errors[0] and "needed" in errors[0]
    (run_dir,) = (small_disk / "results" / "runs").iterdir()
    kept, _ = load_checkpoint(run_dir)  # the last good checkpoint is whole
    assert 0 < kept["episode"] < 6

    subprocess.run(["mount", "-o", "remount,size=200M", str(small_disk)], check=True)
    out = serlfd("train", "--resume", run_dir, "--no-track", "--threads", "1")
    assert out.returncode == 0, out.stderr
    resumed, _ = load_checkpoint(run_dir)

    out = serlfd(*ARGS, "--results", tmp_path / "big")
    assert out.returncode == 0, out.stderr
    (whole_dir,) = (tmp_path / "big" / "runs").iterdir()
    whole, _ = load_checkpoint(whole_dir)
    assert resumed["episode"] == whole["episode"] == 6
    assert resumed["scores"] == whole["scores"] and resumed["env_steps"] == whole["env_steps"]


def test_a_full_disk_stops_study_run_in_one_line_and_the_ledger_entry_resumes_bit_identically(
    tmp_path, small_disk
):
    from serlfd_cli.studies.run import warn_if_short_of_disk
    from serlfd_cli.studies.schema import load_study, study_path

    study = ["study", "run", "smoke", "--arms", "se-rfree", "--seeds", "777", "--workers", "1"]
    results = small_disk / "results"
    out = serlfd(*study, "--results", results)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in out.stderr, out.stderr
    line = errors[0]
    assert line.startswith("error: 1 of 1 runs failed: se-rfree seed 777: "), line
    assert "checkpoint.pt: no space left" in line and "MiB needed" in line, line
    assert line.count("no space left") == 1, line  # the worker's error crossed whole
    assert not (results / "smoke" / "ledger").exists() or not any(
        (results / "smoke" / "ledger").iterdir()
    )
    (run_dir,) = (results / "runs").iterdir()
    kept, _ = load_checkpoint(run_dir)
    assert kept["episode"] >= 1

    said: list[str] = []  # the next run is warned of before it starts
    cells = [c for c in load_study(study_path("smoke")).cells if c.arm == "se-rfree"]
    warn_if_short_of_disk(results, cells[:1], say=said.append)
    assert said and said[0].startswith("warning: ") and "serlfd prune" in said[0]

    subprocess.run(["mount", "-o", "remount,size=200M", str(small_disk)], check=True)
    out = serlfd(*study, "--results", results)
    assert out.returncode == 0, out.stderr
    out = serlfd(*study, "--results", tmp_path / "big")
    assert out.returncode == 0, out.stderr
    name = "robot-push-simple__td3__se-rfree__seed777.csv.gz"
    resumed = (results / "smoke" / "ledger" / name).read_bytes()
    assert resumed == (tmp_path / "big" / "smoke" / "ledger" / name).read_bytes()


def test_a_spool_that_cannot_be_written_ends_its_writer_and_nothing_waits_for_it(tmp_path):
    """The store took a record, but the spool could not mark it sent (its disk is full): the
    writer's thread ends saying so, and ``close`` returns at once (it hung before: a grid's
    run that failed on a full disk never ended)."""
    import errno
    import time

    from serlfd_cli.tracking.spool import Spool, Writer

    said: list[str] = []
    spool = Spool(tmp_path, uri="sqlite:///x.db", run_id="r1")
    writer = Writer(spool, lambda record: None, uri="sqlite:///x.db", say=said.append)

    def full(seq):
        raise OSError(errno.ENOSPC, "No space left on device")

    spool.ack = full
    writer.submit([{"op": "metrics", "run": "r1", "metrics": []}])
    t0 = time.monotonic()
    left = writer.close(timeout=None)
    assert time.monotonic() - t0 < 10
    assert len(left) == 1 and writer.broken is not None
    assert any("could not be written" in line and "serlfd sync" in line for line in said)
