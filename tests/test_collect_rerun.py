"""`serlfd collect --view rerun`: every state streamed live over gRPC to a Rerun viewer.

No display is needed: the viewer's place is taken by the `rerun` binary as a headless gRPC
server that saves what it receives (``rerun --save``), which is then read back."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from terminal_session import CLI, PtySession

from serlfd_cli.demos.views.rerun_view import RerunView, camera_frame, status_text
from serlfd_cli.tracking.rerun import read_recordings, rerun_binary


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_listening(port: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"rerun exited with {proc.returncode}")
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError("the rerun server did not start listening")


def _stop(proc: subprocess.Popen) -> None:
    """Ctrl-C to the server's whole process group (the wrapper and the binary), then kill."""
    for sig, wait in ((signal.SIGINT, 20), (signal.SIGKILL, 20)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _wait_for_states(rrd: Path, states: int, timeout: float = 120.0) -> list:
    """The recordings in the server's file once it holds ``states`` status rows in all (the
    server writes what it receives as it comes, after the collector has already exited)."""
    deadline = time.monotonic() + timeout
    seen: list = []
    while time.monotonic() < deadline:
        try:
            seen = read_recordings(rrd)
        except Exception:  # not written yet, or a chunk still being written
            seen = []
        if sum(r.rows.get("status", 0) for r in seen) >= states:
            return seen
        time.sleep(0.2)
    raise AssertionError(f"the server saved {[(r.name, r.rows) for r in seen]}")


def _binary() -> str:
    sibling = Path(sys.executable).with_name("rerun")
    found = str(sibling) if sibling.is_file() else rerun_binary()
    if found is None:
        pytest.skip("no rerun binary")
    return found


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # what a gRPC server saves
def test_collect_streams_each_state_to_a_live_viewer(tmp_path):
    port = _free_port()
    rrd = tmp_path / "live.rrd"
    server = subprocess.Popen(
        [_binary(), "--bind", "127.0.0.1", "--port", str(port), "--save", str(rrd)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
        start_new_session=True,  # `rerun` is a Python wrapper around the binary: stop both
    )
    try:
        _wait_listening(port, server)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        s = PtySession(
            [
                *CLI,
                "collect",
                "--domain",
                "robot-push-simple",
                "--out",
                str(tmp_path / "d"),
                "--view",
                "rerun",
                "--rerun-url",
                url,
            ],
            tmp_path,
        )
        try:
            s.expect("episode 1 (seed 0): ready")
            for key, step in (("f", 1), ("w", 2), ("w", 3), ("z", 2), ("w", 3)):
                s.send(key)
                s.wait_screen(lambda lines, n=step: f"step {n}/50" in lines[0])
            s.send("n")
            s.expect("episode 2 (seed 1): ready")
            s.send("a")
            s.wait_screen(lambda lines: "step 1/50" in lines[0])
            s.send("Q")
            assert s.wait() == 0
        finally:
            s.kill()
        recordings = _wait_for_states(rrd, 4 + 4 + 2)
    finally:
        _stop(server)
    recordings = sorted(recordings, key=lambda r: r.name or "")  # file order is not arrival
    names = [r.name for r in recordings]
    assert names == ["episode 1 (seed 0)", "episode 1 (seed 0) after undo 1", "episode 2 (seed 1)"]
    # states per recording: reset + f, w, w | reset + f, w replayed, then w | reset + a
    for contents, states in zip(recordings, (4, 4, 2), strict=True):
        rows = contents.rows
        assert rows["camera"] == states and rows["status"] == states
        assert rows["reward/score"] == states and rows["reward/env"] == states - 1
        for name in ("is_block_pushed", "ring_at_blue"):
            assert rows[f"predicates/{name}"] == states
        assert "step" in contents.timelines
        assert contents.application_id == "serlfd-collect"


class FakeLive:
    def __init__(self):
        self.calls = []

    def start_recording(self, name):
        self.calls.append(("start", name))

    def log_state(self, step, frame, p, reward, score, status):
        self.calls.append(("state", step, None if frame is None else frame.shape, reward, status))

    def flush(self):
        pass

    def close(self):
        self.calls.append(("close",))


def test_rerun_view_logs_frames_rewards_and_replays_an_undo(tmp_path):
    from serlfd_cli.demos.collector import Collector, ScriptedKeys
    from serlfd_cli.envs import make_env

    live = FakeLive()
    env = make_env("pacman")
    try:
        Collector(
            env,
            "pacman",
            ScriptedKeys(["a", "a", "z", "d"]),
            tmp_path,
            views=[RerunView(live=live)],
        ).run()
    finally:
        env.close()
    starts = [c[1] for c in live.calls if c[0] == "start"]
    assert starts == ["episode 1 (seed 0)", "episode 1 (seed 0) after undo 1"]
    states = [c for c in live.calls if c[0] == "state"]
    assert [c[1] for c in states] == [0, 1, 2, 0, 1, 2]  # reset, a, a | undo: 0, 1 again, d
    assert all(c[2] == (140, 400, 3) for c in states)  # 20 px per cell of the 20 x 7 maze
    assert states[0][3] is None and states[1][3] == 0.0
    assert "last key `d`" in states[-1][4] and "step 2" in states[-1][4]
    assert live.calls[-1] == ("close",)


def test_robot_camera_frame_is_the_view_from_above(tmp_path):
    from serlfd_cli.envs import make_env

    env = make_env("robot-push-simple")
    try:
        env.reset(seed=0)
        frame = camera_frame(env)
    finally:
        env.close()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    # blue region (L1, the robot's left) on the left half, yellow (L2) on the right half
    blue = (frame[..., 2] > 180) & (frame[..., 0] < 80) & (frame[..., 1] < 140)
    yellow = (frame[..., 0] > 200) & (frame[..., 1] > 180) & (frame[..., 2] < 80)
    assert blue.sum() > 100 and yellow.sum() > 100
    assert np.argwhere(blue)[:, 1].mean() < 160 < np.argwhere(yellow)[:, 1].mean()


def test_status_text_names_the_true_predicates():
    class C:
        domain, attempts, seed, steps = "pacman", 2, 7, 1
        ep_keys, rewards = [" "], [0.0]
        predicate_names = ("is_ghost_nearby", "is_eat_capsule")
        ps = [np.array([-1.0, -1.0]), np.array([1.0, -1.0])]
        episode_over, success, info = False, False, {}

    text = status_text(C())
    assert "episode 2 (seed 7), step 1" in text and "last key `space`" in text
    assert "true: `is_ghost_nearby`" in text
