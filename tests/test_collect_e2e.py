"""A person's path through `serlfd collect`: the real process on an 80 x 24 pseudo-terminal, each key
chosen from what the screen shows (the drawn map or maze and the numbers beside it, read back
through a terminal emulator; never the simulator), the episode saved, the session quit, and
`serlfd check-demos` counting the episode as a success."""

from __future__ import annotations

import os
import stat
import subprocess
import time
from pathlib import Path

import numpy as np
from screen_players import (
    COL_M,
    MAP_LEFT_Y,
    MAP_TOP_X,
    ROW_M,
    header_step,
    pacman_key,
    read_pacman_screen,
    read_robot_screen,
    robot_key,
)
from terminal_session import CLI, PtySession

from serlfd_cli.demos.format import current_umask, load_demos

MAX_ATTEMPTS = 3


def _over(lines: list[str]) -> str | None:
    words = lines[0].split() if lines else []
    if "SUCCESS" in words:
        return "success"
    if "FAILED:" in words:
        return "failure"
    return None


def _map_cell(x: float, y: float) -> tuple[int, int]:
    """The map cell (inside the border) that the documented geometry puts (x, y) in."""
    return int(np.floor((MAP_TOP_X - x) / ROW_M)), int(np.floor((MAP_LEFT_Y - y) / COL_M))


def _check_map_agrees_with_numbers(view) -> None:
    """Every object is drawn where its numbers say (unless the gripper is drawn over it)."""
    ee_cell = _map_cell(view.ee[0], view.ee[1])
    for o in view.objects:
        cell = _map_cell(o.x, o.y)
        assert cell in o.cells or cell == ee_cell, (o.name, cell, o.cells)


def _play(session: PtySession, choose, read, *, check=None, limit: int = 2000) -> tuple[int, str]:
    """Play episodes from the screen until one succeeds (at most MAX_ATTEMPTS); returns the
    number of move keys of the successful episode and its keys."""
    for attempt in range(1, MAX_ATTEMPTS + 1):
        lines = session.wait_screen(
            lambda s, a=attempt: header_step(s) == 0 and f"episode {a} " in s[0],
            what=f"episode {attempt} ready",
        )
        keys = []
        while _over(lines) is None and len(keys) < limit:
            view = read(lines)
            if check is not None:
                check(view)
            key = choose(view)
            keys.append(key)
            session.send(key, delay=0)
            n = len(keys)
            lines = session.wait_screen(lambda s, n=n: header_step(s) == n, what=f"step {n}")
        if _over(lines) == "success":
            return len(keys), "".join(keys)
        session.send("x")  # a failure: discard it and try the next seed
    raise AssertionError(f"no success in {MAX_ATTEMPTS} episodes")


def _save_and_quit(session: PtySession) -> None:
    session.send("n")
    session.wait_screen(lambda s: any(line.startswith("saved ") for line in s), what="saved")
    session.send("Q")
    session.expect("1 episode saved in")
    assert session.wait() == 0


def _check_demos(folder: Path, cwd: Path) -> str:
    proc = subprocess.run(
        [*CLI, "check-demos", str(folder)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_a_push_simple_success_recorded_from_the_terminal_map(tmp_path, record_property):
    out = tmp_path / "demos"
    start = time.monotonic()
    s = PtySession([*CLI, "collect", "--domain", "robot-push-simple", "--out", str(out)], tmp_path)
    try:
        moves, keys = _play(
            s, robot_key, read_robot_screen, check=_check_map_agrees_with_numbers, limit=50
        )
        last = s.display()
        assert "SUCCESS" in last[0]
        assert any("episode over after" in line and "SUCCESS" in line for line in last)
        _save_and_quit(s)
    finally:
        s.kill()
    record_property("push_simple_moves", moves)
    record_property("push_simple_keys_typed", s.keys_sent)
    print(
        f"\nrobot-push-simple: a success in {moves} move keys ({keys}); {s.keys_sent} keys typed "
        f"in all (with n and Q); {time.monotonic() - start:.1f} s"
    )
    report = _check_demos(out, tmp_path)
    assert "1 episode of robot-push-simple" in report and "1 successful" in report, report
    (traj,) = load_demos(out)
    assert "".join(traj.meta.keys) == keys and traj.meta.collected_by == "keyboard-terminal"
    assert traj.meta.success and len(traj) == moves
    (path,) = out.glob("ep_*.npz")
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~current_umask()


def test_a_pacman_episode_that_eats_the_capsule(tmp_path, record_property):
    out = tmp_path / "pac"
    start = time.monotonic()
    s = PtySession([*CLI, "collect", "--domain", "pacman", "--out", str(out)], tmp_path)
    scared_seen = []

    def check(view) -> None:
        scared_seen.append(view.scared)

    try:
        moves, keys = _play(s, pacman_key, read_pacman_screen, check=check)
        assert "ghost: eaten" in "\n".join(s.display())
        _save_and_quit(s)
    finally:
        s.kill()
    record_property("pacman_moves", moves)
    print(
        f"\npacman: a success in {moves} move keys ({keys!r}); {s.keys_sent} keys typed in all "
        f"(with n and Q); {time.monotonic() - start:.1f} s"
    )
    assert any(scared_seen), "the screen never showed the ghost scared"
    report = _check_demos(out, tmp_path)
    assert "1 episode of pacman" in report and "1 successful" in report, report
    (traj,) = load_demos(out)
    eaten = np.flatnonzero(traj.p2[:, 1] > 0)  # is_eat_capsule after a step
    assert eaten.size > 0, "the capsule was never eaten"
    assert traj.meta.success and "".join(traj.meta.keys) == keys


def test_the_screen_fits_80x24_and_redraws_in_place(tmp_path):
    """No line of any frame is wider than the terminal, nothing scrolls, and colour goes away
    with NO_COLOR while the characters stay the same."""
    frames = {}
    for colour in (True, False):
        env = {} if colour else {"NO_COLOR": "1"}
        s = PtySession(
            [*CLI, "collect", "--domain", "pacman", "--out", str(tmp_path / "x")], tmp_path, env=env
        )
        try:
            first = s.wait_screen(lambda lines: header_step(lines) == 0)
            start = len(s.buf)
            s.send("a")
            frames[colour] = s.wait_screen(lambda lines: header_step(lines) == 1)
            drawn = s.buf[start:]
            s.send("Q")
            assert s.wait() == 0
        finally:
            s.kill()
        assert first[0].split()[0] == "pacman" and len(first) == 24
        assert b"\x1b[H" in drawn and b"\x1b[2J" not in drawn  # drawn over the last frame
        has_colour = b"\x1b[0;1;93m" in drawn  # Pacman in bright yellow
        assert has_colour == colour
        assert all(len(line) <= 80 for line in frames[colour])
    assert frames[True] == frames[False]
    assert any("C" in line and "#" in line for line in frames[True])


def test_terminal_without_cursor_moves_gets_lines(tmp_path):
    s = PtySession(
        [*CLI, "collect", "--domain", "pacman", "--out", str(tmp_path / "x")],
        tmp_path,
        env={"TERM": "dumb"},
    )
    try:
        s.expect("one line per step instead")
        s.expect("episode 1 (seed 0): ready")
        s.send("a")
        s.expect("step   1 | key 'a'")
        s.send("Q")
        assert s.wait() == 0
    finally:
        s.kill()
    assert b"\x1b[?1049h" not in s.buf
    assert os.path.isdir(tmp_path) and not (tmp_path / "x").exists()
