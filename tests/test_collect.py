"""Keyboard collection, driven as a person would: the real `serlfd collect` process on a
pseudo-terminal (``terminal_session.PtySession``), keys typed one at a time, then the files on
disk checked. The end-to-end episodes chosen from the screen are in ``test_collect_e2e.py``."""

from __future__ import annotations

import io
import os
import signal
import stat
import subprocess
import termios

import numpy as np
import pytest
from terminal_session import CLI, PtySession

from serlfd_cli.demos.collector import (
    KEYMAP_HELP,
    QUIT,
    Collector,
    GuiKeys,
    ScriptedKeys,
    TerminalKeys,
    action_keymap,
)
from serlfd_cli.demos.format import episode_paths, load_demos, load_trajectory
from serlfd_cli.errors import SerlfdError

SESSION_KEYS = {"n", "x", "z", "Q", "h", "?"}


def step_line(t: int) -> str:
    """What the screen's header shows once step ``t`` is done ("step 3/50")."""
    return f"step {t}/"


# --- key maps -------------------------------------------------------------------------------------


def test_keymaps_match_the_help_and_spare_the_session_keys():
    robot = action_keymap("robot-push")
    assert set(robot) == set("wsadrfqe")
    for axis, (plus, minus) in enumerate(("ws", "ad", "rf", "qe")):
        unit = np.zeros(4, np.float32)
        unit[axis] = 1.0
        np.testing.assert_array_equal(robot[plus], unit)
        np.testing.assert_array_equal(robot[minus], -unit)
    pacman = action_keymap("pacman")
    assert pacman == {"w": 0, "s": 1, "a": 2, "d": 3, " ": 4}
    assert not SESSION_KEYS & (set(robot) | set(pacman))
    for key in ("w / s", "a / d", "r / f", "q / e", "space", "Q", " n ", " x ", " z "):
        assert key in KEYMAP_HELP


def test_terminal_keys_read_raw_keys_and_restore_the_terminal():
    master, slave = os.openpty()

    def hung(signum, frame):
        raise TimeoutError("read_key did not return")

    old_handler = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)  # a read that never returns fails the test instead of hanging it
    try:
        before = termios.tcgetattr(slave)
        with TerminalKeys(slave) as keys:
            assert not termios.tcgetattr(slave)[3] & termios.ICANON  # cbreak while in use
            os.write(master, b"w\x1b[A\x1bOD \x1b[Bq\x1bQ")
            assert [keys.read_key() for _ in range(7)] == ["w", "w", "a", " ", "s", "q", "Q"]
            # Ctrl-C: on a controlling tty the terminal sends SIGINT (the pty sessions below); this
            # pty controls no process, so let the byte itself through and check it quits too
            attrs = termios.tcgetattr(slave)
            attrs[3] &= ~termios.ISIG
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            os.write(master, b"\x03")
            with pytest.raises(KeyboardInterrupt):
                keys.read_key()
        assert termios.tcgetattr(slave) == before
        with pytest.raises(RuntimeError), TerminalKeys(slave):  # restored on an exception too
            raise RuntimeError
        assert termios.tcgetattr(slave) == before
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old_handler)
        os.close(master)
        os.close(slave)
    r, w = os.pipe()
    try:
        with pytest.raises(SerlfdError, match="not a terminal"), TerminalKeys(r):
            pass
    finally:
        os.close(r)
        os.close(w)


def test_gui_keys_translate_pybullet_events(monkeypatch):
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        events = iter(
            [
                {},
                {ord("w"): p.KEY_WAS_TRIGGERED},
                {p.B3G_LEFT_ARROW: p.KEY_WAS_TRIGGERED | p.KEY_IS_DOWN},
                {ord("q"): p.KEY_WAS_TRIGGERED, p.B3G_SHIFT: p.KEY_IS_DOWN},
                {ord("q"): p.KEY_IS_DOWN},  # held, not newly pressed: nothing
                {ord("e"): p.KEY_WAS_TRIGGERED},
                # what a quick tap (xdotool key) looks like under a slow GUI: the press is lost,
                # only the release is reported; a release after a seen press is no new key
                {ord("d"): p.KEY_WAS_RELEASED},
                {ord("a"): p.KEY_WAS_TRIGGERED | p.KEY_IS_DOWN},
                {ord("a"): p.KEY_WAS_RELEASED},
                # shift+q where Shift's release arrives in the same poll as q's press
                {p.B3G_SHIFT: p.KEY_WAS_TRIGGERED | p.KEY_WAS_RELEASED, ord("q"): 3},
                {ord("q"): p.KEY_WAS_RELEASED},
                {ord("r"): p.KEY_WAS_TRIGGERED | p.KEY_WAS_RELEASED},  # Shift is up again
                {27: p.KEY_WAS_TRIGGERED},  # Esc quits
            ]
        )
        monkeypatch.setattr(p, "getKeyboardEvents", lambda physicsClientId: next(events))
        keys = GuiKeys(cid, poll_s=0.0)
        got = [keys.read_key() for _ in range(9)]
        assert got == ["w", "a", "Q", "e", "d", "a", "Q", "r", "Q"]
    finally:
        p.disconnect(cid)


# --- the collector in-process (Pacman: fast and deterministic) ------------------------------------


def test_collector_undo_replays_and_session_keys(tmp_path):
    from serlfd_cli.envs import make_env

    env = make_env("pacman")
    out = io.StringIO()
    script = ["n", "a", "a", "d", "z", "z", "w", "?", "k", "n", "a", "x", "d"]
    summary = Collector(env, "pacman", ScriptedKeys(script), tmp_path, seed=3, stream=out).run()
    text = out.getvalue()
    assert "nothing to save yet" in text and "does nothing here" in text and "Session keys" in text
    assert "undone: back at step 2" in text and "undone: back at step 1" in text
    assert summary.discarded == 1 and summary.dropped_steps == 1 and summary.attempts == 3
    assert "dropped the unsaved current episode (1 steps)" in text
    (traj,) = load_demos(tmp_path)
    assert traj.meta.keys == ("a", "w") and traj.meta.seed == 3
    np.testing.assert_array_equal(traj.a, [2, 0])
    # the undone episode equals one played straight from its seed
    obs, _ = env.reset(seed=3)
    env.step(2)
    obs, *_ = env.step(0)
    np.testing.assert_array_equal(obs["frames"], traj.x2[-1])


# --- the real CLI on a pseudo-terminal ------------------------------------------------------------


def test_terminal_session_save_discard_undo_quit(tmp_path):
    out = tmp_path / "demos"
    s = PtySession(
        [
            *CLI,
            "collect",
            "--domain",
            "robot-push-simple",
            "--frontend",
            "terminal",
            "--out",
            str(out),
        ],
        tmp_path,
    )
    try:
        s.expect("Session keys")
        s.expect("episode 1 (seed 0): ready")
        s.send("w")
        s.expect(step_line(1))
        s.send("\x1b[A")  # the up arrow is w
        s.expect(step_line(2))
        s.send("a")
        s.expect(step_line(3))
        s.send("z")
        s.expect("undone: back at step 2")
        s.send("d")
        s.expect(step_line(3))
        s.send("n")
        s.expect("saved ")
        s.expect("episode 2 (seed 1): ready")
        s.send("r")
        s.expect(step_line(1))
        s.send("f")
        s.expect(step_line(2))
        s.send("x")
        s.expect("discarded the episode (2 steps)")
        s.expect("episode 3 (seed 2): ready")
        s.send("q")  # small q is a yaw move, not quit
        s.expect(step_line(1))
        s.send("Q")
        s.expect("dropped the unsaved current episode (1 steps)")
        s.expect("1 episode saved")
        assert s.wait() == 0
    finally:
        s.kill()
    files = episode_paths(out)
    assert [f.name for f in files] == ["ep_000.npz"]
    assert not [f for f in out.iterdir() if f not in files]  # no temp files left
    traj = load_trajectory(files[0], expected_domain="robot-push-simple")
    keymap = action_keymap("robot-push-simple")
    assert traj.meta.keys == ("w", "w", "d") and len(traj) == 3
    np.testing.assert_array_equal(traj.a, np.stack([keymap[k] for k in "wwd"]))
    m = traj.meta
    assert (m.seed, m.collected_by, m.colour_layout) == (0, "keyboard-terminal", "blue_on_L1")
    assert m.reset_options == {"colour_layout": "blue_on_L1"} and not m.success


def test_terminal_session_pacman_ctrl_c_keeps_saved_episodes(tmp_path):
    out = tmp_path / "pac"
    s = PtySession(
        [*CLI, "collect", "--domain", "pacman", "--out", str(out), "--seed", "5"], tmp_path
    )
    try:
        s.expect("episode 1 (seed 5): ready")
        for t, key in enumerate(["a", "\x1b[D", " "], start=1):  # left arrow = a, space = no-op
            s.send(key)
            s.expect(step_line(t))
        s.send("n")
        s.expect("saved ")
        s.expect("episode 2 (seed 6): ready")
        s.send("d")
        s.expect(step_line(1))
        s.send("\x03")  # Ctrl-C
        s.expect("dropped the unsaved current episode (1 steps)")
        assert s.wait() == 0
        assert s.terminal_lflag() & termios.ICANON and s.terminal_lflag() & termios.ECHO  # restored
    finally:
        s.kill()
    (traj,) = load_demos(out)
    assert (
        traj.meta.keys == ("a", "a", " ")
        and traj.meta.seed == 5
        and traj.meta.colour_layout is None
    )
    np.testing.assert_array_equal(traj.a, [2, 2, 4])
    assert traj.x.shape == (3, 9, 36, 100) and traj.x.dtype == np.uint8


@pytest.mark.parametrize(
    "args,pattern",
    [
        (["--domain", "robot-pull"], "unknown domain 'robot-pull'"),
        (["--domain", "pacman"], "standard input is not a terminal"),
        (["--domain", "pacman", "--frontend", "gui"], "Pacman is terminal only"),
        (["--domain", "robot-push", "--layout", "red_on_L1"], "--layout: unknown layout"),
        ([], "Missing option '--domain'"),
    ],
)
def test_collect_errors_are_one_line_exit_2(args, pattern, tmp_path):
    proc = subprocess.run(
        [*CLI, "collect", *args],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and pattern in lines[0], proc.stderr
    assert not (tmp_path / "demos").exists()


def test_scripted_keys_quit_after_max_attempts(tmp_path):
    from serlfd_cli.envs import make_env

    env = make_env("pacman")
    always_wait = ScriptedKeys(
        lambda env: " " if env.unwrapped.game.steps < 3 else "x", max_attempts=2
    )
    # "x" from the expert discards; after two attempts the script sends Q
    summary = Collector(env, "pacman", always_wait, tmp_path, verbose=False).run()
    assert summary.attempts == 3 and not summary.saved and summary.discarded == 2
    assert QUIT == "Q"


def test_rerun_view_options_are_checked_before_anything_starts(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    cases = [
        (["--view", "rerun"], "--view: no display here to open the Rerun viewer on"),
        (["--view", "movie"], "--view: unknown view 'movie'"),
        (["--rerun-url", "rerun+http://127.0.0.1:9876/proxy"], "only used with --view rerun"),
        (["--view", "rerun", "--rerun-url", "http://x"], "is not a Rerun address"),
    ]
    for args, pattern in cases:
        proc = subprocess.run(
            [*CLI, "collect", "--domain", "pacman", *args],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            cwd=tmp_path,
            env=env,
            timeout=120,
        )
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and pattern in lines[0], (args, proc.stderr)


def test_saved_episodes_are_readable_by_the_group(tmp_path):
    """An episode file gets the mode of any new file (0666 less the umask), not mkstemp's 0600."""
    from serlfd_cli.demos.format import current_umask
    from serlfd_cli.envs import make_env

    env = make_env("pacman")
    old = os.umask(0o022)
    try:
        modes = {}
        for mask in (0o022, 0o002, 0o077):
            os.umask(mask)
            assert current_umask() == mask
            out = tmp_path / f"m{mask:o}"
            Collector(env, "pacman", ScriptedKeys(["a", "n"]), out, verbose=False).run()
            (path,) = episode_paths(out)
            modes[mask] = stat.S_IMODE(path.stat().st_mode)
    finally:
        os.umask(old)
        env.close()
    assert modes == {0o022: 0o644, 0o002: 0o664, 0o077: 0o600}


def test_help_texts_speak_to_the_user():
    """No help text points at internal documents (SPEC, section numbers, the architecture page)."""
    from typer.main import get_command

    from serlfd_cli.cli import app

    root = get_command(app)
    texts = []

    def walk(cmd, path):
        texts.append((path, cmd.help or ""))
        for param in cmd.params:
            texts.append((f"{path} {param.name}", getattr(param, "help", None) or ""))
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(root, "serlfd")
    assert len(texts) > 40
    for where, text in texts:
        for word in ("SPEC", "section ", "ARCHITECTURE", "docs/"):
            assert word not in text, (where, text)
    collect = next(text for where, text in texts if where == "serlfd collect")
    assert "Record demonstrations by keyboard" in collect and "Alias" not in collect


def test_collect_never_writes_into_the_shipped_demos_without_the_flag(serlfd, tmp_path):
    from pathlib import Path

    from serlfd_cli.demos.collect import _demos_folder
    from serlfd_cli.demos.format import DEMOS_ROOT

    before = sorted(p.name for p in (DEMOS_ROOT / "robot-push").iterdir())
    out = serlfd("collect", "--domain", "robot-push", "--out", DEMOS_ROOT / "robot-push")
    assert out.returncode == 2 and "--into-shipped" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in (DEMOS_ROOT / "robot-push").iterdir()) == before
    assert _demos_folder("robot-push", None, False) == Path("my-demos") / "robot-push"
    assert _demos_folder("robot-push", None, True) == DEMOS_ROOT / "robot-push"
