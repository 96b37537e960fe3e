"""Live progress of a grid: the workers' progress files, the parent's table and log lines."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rich.console import Console

from serlfd_cli.grid.ablate import Job, ablate
from serlfd_cli.grid.progress import (
    PROGRESS_DIR,
    WRITE_INTERVAL,
    GridProgress,
    ProgressFile,
    duration,
    failure_reported,
    progress_file_name,
    read_progress,
    write_interval,
)

SERLFD = Path(sys.executable).parent / "serlfd"


class Clock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def metrics(episode: int) -> dict[str, float]:
    return {
        "score_100": -1.0 + episode,
        "success_rate_100": episode / 100,
        "steps_per_second": 40.0,
    }


def job(variant: str, seed: int, episodes: int = 10, label: str | None = None) -> Job:
    return Job(
        recipe={"train": {"episodes": episodes}},
        variant=variant,
        seed=seed,
        profile="smoke",
        results="unused",
        tracking_uri=None,
        parent_run_id="parent",
        resume=None,
        device="cpu",
        threads=1,
        label=label,
    )


# --- the worker's file ----------------------------------------------------------------------
def test_progress_file_is_written_atomically_and_throttled(tmp_path):
    clock = Clock()
    path = tmp_path / "p" / "rlfd_seed1.json"
    pf = ProgressFile(path, total=5, interval=1.0, clock=clock)
    assert read_progress(path)["state"] == "setup" and read_progress(path)["total"] == 5
    clock.t += 10  # setup: demos, pretraining, random steps
    pf.episode(1, metrics(1))  # the first episode is always written
    first = read_progress(path)
    assert (first["state"], first["episode"], first["first_episode"]) == ("training", 1, 1)
    assert first["first_time"] == clock.t and first["score_100"] == 0.0
    clock.t += 0.3
    pf.episode(2, metrics(2))  # within the interval: not written
    assert read_progress(path)["episode"] == 1
    clock.t += 0.8
    pf.episode(3, metrics(3))
    assert read_progress(path)["episode"] == 3
    clock.t += 0.1
    pf.episode(5, metrics(5))  # the last episode is always written
    assert read_progress(path)["episode"] == 5
    pf.finish({"episodes": 5, "score_100": 4.0, "success_rate_100": 0.05, "wall_seconds": 2.0})
    done = read_progress(path)
    assert done["state"] == "done" and done["score_100"] == 4.0
    assert sorted(p.name for p in path.parent.iterdir()) == ["rlfd_seed1.json"]  # no temp left


def test_progress_file_never_fails_the_run(tmp_path):
    (tmp_path / "blocked").write_text("a file where the folder should be")
    pf = ProgressFile(tmp_path / "blocked" / "x.json", total=3)
    pf.episode(1, {"score_100": float("nan")})
    pf.finish({"episodes": 1})
    assert read_progress(tmp_path / "blocked" / "x.json") is None


def test_a_failing_run_says_so(tmp_path):
    pf = ProgressFile(tmp_path / "x.json", total=3)
    with pytest.raises(ValueError, match="bad"), failure_reported(pf):
        raise ValueError("bad\nrecipe")
    record = read_progress(tmp_path / "x.json")
    assert record["state"] == "failed" and record["error"].startswith("ValueError: bad")
    assert "\n" not in record["error"]  # one line
    with pytest.raises(KeyError), failure_reported(None):
        raise KeyError("no reporter: still raised")


def test_a_stopped_grid_shows_its_runs_stopped_not_failed(tmp_path):
    """Ctrl-C or SIGTERM stops a grid's runs at their checkpoints (serlfd_cli.grid.signals): the
    summary says stopped, and the runs resume."""
    clock = Clock()
    grid, placed, _, out = _grid(tmp_path, clock)
    a = ProgressFile(placed[0].progress_path, 10, interval=0, clock=clock)
    a.episode(3, metrics(3))
    with pytest.raises(KeyboardInterrupt), failure_reported(a):
        raise KeyboardInterrupt
    assert read_progress(placed[0].progress_path)["state"] == "stopped"
    grid.end()
    text = out.getvalue()
    assert "push/td3: 0 done, 0 failed, 1 stopped, 1 skipped" in text, text
    rows = [line.split() for line in text.splitlines() if line.startswith("rlfd")]
    assert ["rlfd", "777", "3", "2.00", "3.0%", "0s", "stopped"] in rows, rows


def test_worker_output_goes_to_the_runs_log(tmp_path):
    """Python prints, C-level writes and child processes all land in the log, then it ends."""
    progress = tmp_path / "rlfd_seed1.json"
    code = textwrap.dedent(
        f"""
        import os, subprocess, sys
        from serlfd_cli.grid.progress import worker_output
        with worker_output({str(progress)!r}):
            print("python stdout")
            print("python stderr", file=sys.stderr)
            os.write(1, b"c-level stdout\\n")
            subprocess.run(["echo", "child process"])
        print("back on the terminal")
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "back on the terminal\n" and proc.stderr == ""
    log = progress.with_suffix(".log").read_text()
    for text in ("python stdout", "python stderr", "c-level stdout", "child process"):
        assert text in log


def test_file_names_and_durations():
    assert progress_file_name("se-frozen", 92) == "se-frozen_seed92.json"
    assert progress_file_name("a/b c", 1) == "a_b_c_seed1.json"
    assert [duration(s) for s in (None, -1, 42, 250, 3725)] == ["?", "?", "42s", "4m10s", "1h02m"]


# --- the parent's view ----------------------------------------------------------------------
def _grid(tmp_path, clock, *, live=False, every=None, width=100):
    out = io.StringIO()
    console = Console(file=out, width=width, force_terminal=live, color_system=None)
    grid = GridProgress(
        console, title="push/td3", live=live, every=every, refresh=3600, clock=clock
    )
    jobs = [job("rlfd", 777), job("rlfd", 92), job("se", 777, label="se-frozen")]
    placed, on_done = grid.begin(
        jobs, [("se", 92, "f" * 32)], results=tmp_path, parent_run_id="p1", workers=2
    )
    return grid, placed, on_done, out


def test_begin_gives_every_job_a_fresh_progress_file(tmp_path):
    folder = tmp_path / PROGRESS_DIR / "p1"
    folder.mkdir(parents=True)
    (folder / "rlfd_seed777.json").write_text(json.dumps({"state": "done", "episode": 10}))
    grid, placed, _, _ = _grid(tmp_path, Clock())
    try:
        assert [j.progress_path for j in placed] == [
            str(folder / "rlfd_seed777.json"),
            str(folder / "rlfd_seed92.json"),
            str(folder / "se-frozen_seed777.json"),
        ]
        assert not (folder / "rlfd_seed777.json").exists()  # stale: removed
        assert [j.variant for j in placed] == ["rlfd", "rlfd", "se"]  # nothing else changed
    finally:
        grid.end()


def test_log_lines_every_n_episodes_and_a_summary(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_LOGGING_LEVEL", raising=False)
    clock = Clock()
    grid, placed, on_done, out = _grid(tmp_path, clock, every=4)
    assert os.environ["MLFLOW_LOGGING_LEVEL"] == "WARNING"  # no INFO chatter while it runs
    a = ProgressFile(placed[0].progress_path, 10, interval=0, clock=clock)
    b = ProgressFile(placed[1].progress_path, 10, interval=0, clock=clock)
    grid.log_tick()
    text = out.getvalue()
    assert "rlfd seed 777: started (10 episodes)" in text and "rlfd seed 92: started" in text
    assert "se-frozen seed 777" not in text  # still queued
    assert "se seed 92: skipped, already finished" in text

    clock.t += 5
    a.episode(1, metrics(1))
    clock.t += 2
    for episode in (2, 3):
        a.episode(episode, metrics(episode))
        clock.t += 2
    grid.log_tick()
    assert not re.search(r"episode \d+/", out.getvalue())  # no 4-episode mark yet
    a.episode(4, metrics(4))  # 2 s per episode since the first: 6 more take 12 s
    grid.log_tick()
    lines = [line for line in out.getvalue().splitlines() if "episode 4/10" in line]
    assert len(lines) == 1, out.getvalue()
    assert re.search(
        r"rlfd seed 777: episode 4/10, score100 3\.00, success 4\.0%, 40\.0 steps/s", lines[0]
    )
    assert "ETA 12s" in lines[0] and "grid 0/3 done" in lines[0]
    grid.log_tick()
    assert out.getvalue().count("episode 4/10") == 1  # once per mark

    clock.t += 12
    a.episode(10, metrics(10))
    a.finish({"episodes": 10, "score_100": 9.0, "success_rate_100": 0.1, "wall_seconds": 18.0})
    grid.log_tick()
    assert "episode 10/10" not in out.getvalue()  # the done line tells it
    on_done(placed[0], {"episodes": 10, "score_100": 9.0, "success_rate_100": 0.1}, None)
    assert "rlfd seed 777: done, 10 episodes in 23s, score100 9.00, success 10.0% (grid 1/3" in (
        out.getvalue()
    )
    b.fail(RuntimeError("nan loss"))
    on_done(placed[1], None, RuntimeError("nan loss"))
    assert "failed rlfd seed 92: nan loss" in out.getvalue()

    grid.end()
    assert "MLFLOW_LOGGING_LEVEL" not in os.environ  # put back
    summary = out.getvalue().split("push/td3: 1 done")[1]
    rows = [line.split() for line in summary.splitlines()[2:] if line.strip()]
    assert rows == [
        ["rlfd", "92", "0", "-", "-", "23s", "failed"],
        ["rlfd", "777", "10", "9.00", "10.0%", "23s", "done"],
        ["se", "92", "0", "-", "-", "-", "skipped"],
        ["se-frozen", "777", "0", "-", "-", "-", "queued"],
    ]


def test_live_table_fits_80_columns(tmp_path):
    clock = Clock()
    grid, placed, on_done, out = _grid(tmp_path, clock, live=True, width=80)
    grid._display.stop()  # drawn by hand below, not by the refresh thread
    grid._display = None
    a = ProgressFile(placed[0].progress_path, 10, interval=0, clock=clock)
    ProgressFile(placed[1].progress_path, 10, interval=0, clock=clock)  # still in setup
    clock.t += 4
    a.episode(1, metrics(1))
    clock.t += 6
    a.episode(4, metrics(4))
    console = Console(width=80, record=True, file=io.StringIO(), color_system=None)
    console.print(grid.render())
    text = console.export_text()
    assert max(len(line) for line in text.splitlines()) <= 80 and "…" not in text
    lines = text.splitlines()
    assert lines[0].startswith("push/td3: 0/3 done, 2 running, 1 queued, 1 skipped;")
    assert "ETA" in lines[0] and "?" not in lines[0]
    assert lines[1].split() == [
        "variant",
        "seed",
        "episode",
        "score100",
        "success",
        "steps/s",
        "ETA",
    ]
    assert lines[2].split() == ["rlfd", "777", "4/10", "3.00", "4.0%", "40.0", "12s"]
    assert lines[3].split() == ["rlfd", "92", "setup", "-", "-", "-", "?"]
    assert len([line for line in lines if line.strip()]) == 4  # queued and skipped runs: no row
    grid.end()


def test_grid_eta_spreads_the_remaining_work_over_the_workers(tmp_path):
    clock = Clock(0.0)
    grid, placed, _, _ = _grid(tmp_path, clock)
    try:
        assert grid.grid_eta() is None  # no pace yet
        a = ProgressFile(placed[0].progress_path, 10, interval=0, clock=clock)
        clock.t = 10.0  # setup took 10 s
        a.episode(1, metrics(1))
        clock.t = 14.0
        a.episode(3, metrics(3))  # 2 s per episode
        grid.poll()
        # rlfd 777: 7 episodes x 2 s; rlfd 92 and se-frozen 777: 10 s setup + 10 x 2 s each
        assert grid.grid_eta() == pytest.approx((14 + 30 + 30) / 2)
    finally:
        grid.end()


# --- a real grid ------------------------------------------------------------------------------
GRID = dict(
    domain="robot-push-simple",
    agent="td3",
    variants="rlfd",
    seeds="1,2",
    profile="smoke",
    overrides=("tracking.rerun_every=0", "train.episodes=6"),
)


@pytest.mark.slow
def test_a_real_grid_reports_episodes_and_keeps_the_chatter_in_logs(tmp_path, capfd, monkeypatch):
    monkeypatch.setenv("SERLFD_PROGRESS_INTERVAL", "0")  # every episode: a fast machine ends in 1 s
    out = io.StringIO()
    grid = GridProgress(
        Console(file=out, width=120, color_system=None), live=False, every=2, refresh=0.05
    )
    result = ablate(**GRID, results=tmp_path, workers=2, progress=grid)
    assert len(result["ran"]) == 2
    text = out.getvalue()
    for seed in (1, 2):
        assert f"rlfd seed {seed}: started (6 episodes)" in text
        assert re.search(rf"rlfd seed {seed}: episode [2-5]/6, score100 ", text), text
        assert f"rlfd seed {seed}: done, 6 episodes" in text
    assert "0 failed, 0 skipped" in text
    captured = capfd.readouterr()
    assert "pybullet build time" not in captured.out + captured.err
    folder = tmp_path / PROGRESS_DIR / result["parent_run_id"]
    for seed in (1, 2):
        assert read_progress(folder / f"rlfd_seed{seed}.json")["state"] == "done"
        assert (folder / f"rlfd_seed{seed}.log").is_file()  # pybullet's banner: not even there


@pytest.mark.slow
def test_cli_ablate_outside_a_terminal(tmp_path):
    env = {**os.environ, "MLFLOW_TRACKING_URI": "", "COLUMNS": "80"}
    env.pop("MLFLOW_LOGGING_LEVEL", None)
    args = [str(SERLFD), "ablate", "--domain", "robot-push-simple", "--variants", "rlfd"]
    args += ["--seeds", "5", "--profile", "smoke", "--results", str(tmp_path), "--workers", "1"]
    args += ["--set", "tracking.rerun_every=0", "--progress-every", "1"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    err = proc.stderr
    assert "rlfd seed 5: done, 2 episodes" in err
    assert "robot-push-simple/td3: 1 done, 0 failed, 0 skipped" in err
    summary = err.split("robot-push-simple/td3: 1 done")[1].splitlines()
    assert summary[1].split() == [
        "variant",
        "seed",
        "episodes",
        "score100",
        "success",
        "time",
        "status",
    ]
    assert summary[2].split()[:3] == ["rlfd", "5", "2"] and summary[2].split()[-1] == "done"
    for chatter in ("pybullet build time", "INFO mlflow", "alembic"):
        assert chatter not in proc.stdout + err, chatter
    again = subprocess.run(args, capture_output=True, text=True, timeout=600, env=env)
    assert again.returncode == 0 and "rlfd seed 5: skipped, already finished" in again.stderr
    assert re.search(r"rlfd\s+5\s+2\s+\S+\s+\S+\s+\S+\s+skipped", again.stderr), again.stderr


def test_one_reporter_can_show_two_grids(tmp_path):
    clock = Clock()
    grid, placed, on_done, out = _grid(tmp_path, clock)
    grid.end()
    again, _ = grid.begin([job("rlfd", 5)], [], results=tmp_path, parent_run_id="p2", workers=1)
    assert [r.seed for r in grid.rows] == [5] and grid._thread.is_alive()
    assert os.environ["MLFLOW_LOGGING_LEVEL"] == "WARNING"
    grid.end()
    assert out.getvalue().count("push/td3: 0 done") == 2


def test_the_write_interval_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv("SERLFD_PROGRESS_INTERVAL", raising=False)
    assert write_interval() == WRITE_INTERVAL
    monkeypatch.setenv("SERLFD_PROGRESS_INTERVAL", "0")
    assert write_interval() == 0.0
    monkeypatch.setenv("SERLFD_PROGRESS_INTERVAL", "2.5")
    assert write_interval() == 2.5
    monkeypatch.setenv("SERLFD_PROGRESS_INTERVAL", "soon")
    assert write_interval() == WRITE_INTERVAL


# --- serlfd train's own bar ------------------------------------------------------------------


@pytest.mark.parametrize("total, width", [(3000, 80), (6000, 80), (2, 80), (3000, 64), (3000, 50)])
def test_the_train_bar_is_one_uncut_line(total, width):
    """Every budget fits one 80-column line with the elapsed time and the ETA whole; a narrower
    terminal drops steps/s, then the success rate, never the clocks."""
    from rich.progress import Progress

    from serlfd_cli.grid.progress import clock, train_bar_columns

    console = Console(width=width, record=True, file=io.StringIO(), color_system=None)
    bar = Progress(*train_bar_columns(width, total), console=console, expand=True)
    task = bar.add_task("train", total=total, score=-123.45, success=1.0, sps=1234.5)
    bar.update(task, completed=total - 1)
    console.print(bar.make_tasks_table(bar.tasks))  # one frame, drawn by hand
    (text,) = [t for t in console.export_text().splitlines() if t.strip()]
    assert len(text) <= width and "…" not in text, text
    assert re.search(r" \d+:\d\d:\d\d ETA (\d+:\d\d:\d\d|-:--:--)$", text), text
    assert text.startswith(f"ep {total - 1}/{total} ") and "score -123.45" in text
    assert ("steps/s" in text) == (width >= 78) and ("success 100%" in text) == (width >= 64)
    assert clock(31 * 3600 + 62) == "31:01:02" and clock(None) == "-:--:--"
