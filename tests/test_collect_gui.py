"""`serlfd collect --frontend gui` on a real X display: the pybullet window opens under Xvfb, real
key presses go to it through the X server (xdotool, XTEST), and the episode they make is saved.

Also `--view rerun` opening the Rerun viewer on that display. Skipped where Xvfb or xdotool is
missing (``apt-get install xvfb xdotool``); CI has neither."""

from __future__ import annotations

import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from screen_players import header_step
from terminal_session import CLI, PtySession

from serlfd_cli.demos.collector import action_keymap
from serlfd_cli.demos.format import load_demos
from serlfd_cli.tracking.rerun import VIEWER_PORT

XVFB, XDOTOOL = shutil.which("Xvfb"), shutil.which("xdotool")
pytestmark = pytest.mark.skipif(
    not (XVFB and XDOTOOL), reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)"
)


@pytest.fixture
def display():
    """A fresh Xvfb server on a free display number (``-displayfd``), with GLX."""
    r, w = os.pipe()
    proc = subprocess.Popen(
        [XVFB, "-displayfd", str(w), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        pass_fds=(w,),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(w)
    try:
        ready, _, _ = select.select([r], [], [], 60)
        number = os.read(r, 64).decode().strip() if ready else ""
        if not number:
            pytest.fail("Xvfb did not start")
        yield f":{number}"
    finally:
        os.close(r)
        proc.terminate()
        proc.wait(timeout=20)


def xdotool_on(display: str, *args: str) -> str:
    done = subprocess.run(
        [XDOTOOL, *args],
        env=dict(os.environ, DISPLAY=display),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    return done.stdout.strip()


class Output:
    """The child's output lines, read by a thread so that waiting never blocks the child."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._thread.start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def expect(self, text: str, timeout: float = 300.0, start: int = 0) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for i in range(start, len(self.lines)):
                if text in self.lines[i]:
                    return i + 1
            time.sleep(0.05)
        raise AssertionError(f"did not see {text!r}; output:\n" + "\n".join(self.lines[-40:]))


def test_gui_window_takes_real_key_presses_and_saves_the_episode(tmp_path, display):
    env = dict(os.environ, DISPLAY=display, PYTHONUNBUFFERED="1")

    def xdotool(*args: str) -> str:
        return xdotool_on(display, *args)

    out = tmp_path / "demos"
    proc = subprocess.Popen(
        [*CLI, "collect", "--domain", "robot-push-simple", "--frontend", "gui", "--out", str(out)],
        env=env,
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output = Output(proc.stdout)
    try:
        # generous: a GUI on a software renderer is slow to start on a busy machine (~10 s idle)
        at = output.expect("episode 1 (seed 0): ready", timeout=900)
        window = ""
        deadline = time.monotonic() + 60
        while not window and time.monotonic() < deadline:
            window = xdotool("search", "--name", "Bullet").split("\n")[0]
            time.sleep(0.2)
        assert window, "no pybullet window on the display"
        xdotool("windowfocus", "--sync", window)
        typed = [("w", "w"), ("w", "w"), ("d", "d"), ("Up", "w"), ("Left", "a")]
        for step, (x_key, name) in enumerate(typed, start=1):
            xdotool("key", "--delay", "30", x_key)  # press and release through XTEST
            at = output.expect(f"step {step:3d} | key '{name}'", start=at)
        xdotool("key", "z")
        at = output.expect("undone: back at step 4", start=at)
        xdotool("key", "n")
        at = output.expect("saved ep_000.npz (4 steps", start=at)
        output.expect("episode 2 (seed 1): ready", start=at)
        xdotool("key", "shift+q")  # capital Q quits
        assert proc.wait(timeout=300) == 0
        output.expect("1 episode saved in")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    (traj,) = load_demos(out)
    assert traj.meta.keys == ("w", "w", "d", "w") and traj.meta.collected_by == "keyboard-gui"
    keymap = action_keymap("robot-push-simple")
    assert [list(a) for a in traj.a] == [list(keymap[k]) for k in "wwdw"]
    # what the GUI recorded is what training replays headless (DIRECT) from the same seed
    from serlfd_cli.envs import make_env, split_observation

    env_direct = make_env("robot-push-simple")
    try:
        obs, _ = env_direct.reset(seed=traj.meta.seed, options=traj.meta.reset_options)
        for t, action in enumerate(traj.a):
            np.testing.assert_allclose(split_observation(obs, 6)[0], traj.x[t], atol=1e-5)
            obs, *_ = env_direct.step(action)
        np.testing.assert_allclose(split_observation(obs, 6)[0], traj.x2[-1], atol=1e-5)
    finally:
        env_direct.close()


def _listening(port: int) -> bool:
    with socket.socket() as sock:
        return sock.connect_ex(("127.0.0.1", port)) == 0


def test_rerun_view_opens_the_viewer_installed_next_to_this_python(tmp_path, display):
    """`--view rerun` spawns the `rerun` viewer of this environment even where its bin/ folder is
    not on PATH (a venv that was never activated), and the viewer's window opens."""
    if _listening(VIEWER_PORT):
        pytest.skip(f"something already listens on the viewer's port {VIEWER_PORT}")
    bin_dir = os.path.dirname(sys.executable)
    path = os.pathsep.join(d for d in os.environ.get("PATH", "").split(os.pathsep) if d != bin_dir)
    s = PtySession(
        [*CLI, "collect", "--domain", "pacman", "--out", str(tmp_path / "d"), "--view", "rerun"],
        tmp_path,
        env={"DISPLAY": display, "PATH": path},
    )
    window = ""
    try:
        s.wait_screen(lambda lines: header_step(lines) == 0, what="the first frame")
        s.send("a")
        s.wait_screen(lambda lines: header_step(lines) == 1, what="step 1")
        deadline = time.monotonic() + 300  # a viewer on a software renderer is slow to start
        while not window and time.monotonic() < deadline:
            window = xdotool_on(display, "search", "--name", "Rerun").split("\n")[0]
            time.sleep(0.5)
        assert window, "no Rerun viewer window on the display"
        assert _listening(VIEWER_PORT)
        s.send("Q")
        assert s.wait() == 0
    finally:
        s.kill()
        pid = xdotool_on(display, "getwindowpid", window) if window else ""
        if pid.isdigit():  # the viewer outlives collect (it is detached)
            os.kill(int(pid), signal.SIGTERM)
