"""What the collection views draw: the robot map and its numbers, the Pacman maze, the whole
80 x 24 screen, colour and its absence, and the in-place terminal writer."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from serlfd_cli.demos.collector import KEYMAP_HELP, Collector, ScriptedKeys
from serlfd_cli.demos.views import View
from serlfd_cli.demos.views.canvas import Canvas, FullScreen, Style, can_redraw, colour_wanted
from serlfd_cli.demos.views.pacman_board import draw_maze, ghost_lines
from serlfd_cli.demos.views.robot_map import (
    MapGrid,
    draw_map,
    panel_lines,
    scene_from_observation,
    signed,
)
from serlfd_cli.demos.views.screen import ScreenView, render_frame
from serlfd_cli.envs import make_env, split_observation
from serlfd_cli.envs.pacman import PacmanGame

PUSH_SIMPLE_N = 6


def push_observation(
    ee=(-0.16, 0.0, 0.07),
    block=(0.0, -0.1, 0.02),
    ring=(0.0, 0.1, 0.015),
    blue_on_l1=True,
    p=None,
) -> tuple[np.ndarray, np.ndarray]:
    """A hand-made Push-Simple observation (raw state slots of robot_tasks' docstring)."""
    l1, l2 = (0.10, 0.10, 0.0006), (0.10, -0.10, 0.0006)
    blue, yellow = (l1, l2) if blue_on_l1 else (l2, l1)
    slots = [ee, block, ring, blue, yellow, l1, l2]
    x = np.concatenate([[*pos, 0.0, 0.0, 0.0] for pos in slots]).astype(np.float32)
    p = -np.ones(PUSH_SIMPLE_N, np.float32) if p is None else np.asarray(p, np.float32)
    return x, p


def cells_of(canvas: Canvas, ch: str) -> list[tuple[int, int]]:
    return [
        (r - 1, c - 1)
        for r, line in enumerate(canvas.lines())
        for c, x in enumerate(line)
        if x == ch
    ]


# --- canvas and terminal ---------------------------------------------------------------------------


def test_canvas_paints_the_same_characters_with_and_without_colour():
    c = Canvas(10, 2)
    c.put(0, 0, "ab", Style(fg="red", bold=True))
    c.put(0, 8, "xyz", Style(bg="blue"))  # cut at the edge
    c.put(1, 1, "q")
    assert c.lines() == ["ab      xy", " q"]
    plain = c.paint(colour=False)
    assert plain == c.lines() and "\x1b" not in "".join(plain)
    coloured = c.paint(colour=True)
    assert coloured[0].startswith("\x1b[0;1;31mab\x1b[0m") and "\x1b[0;44mxy" in coloured[0]
    assert coloured[1] == " q"
    assert c.paint(colour=False, width=4) == ["ab", " q"]


def test_colour_and_redraw_follow_the_terminal(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setenv("TERM", "dumb")
    assert not can_redraw(Tty()) and not colour_wanted(Tty())
    assert not can_redraw(io.StringIO())  # not a terminal: one line per step
    monkeypatch.setenv("TERM", "xterm")
    monkeypatch.delenv("NO_COLOR", raising=False)
    # a StringIO has no file descriptor for terminfo: no colours, no redraw
    assert not colour_wanted(Tty())


def test_full_screen_draws_in_place_and_restores():
    out = io.StringIO()
    screen = FullScreen(out, colour=False)
    screen.size = lambda: (80, 24)
    screen.open()
    c = Canvas(80, 30)  # taller than the terminal: cut, nothing scrolls
    c.put(0, 0, "first")
    screen.draw(c)
    screen.draw(c)
    screen.close()
    text = out.getvalue()
    assert text.startswith("\x1b[?1049h") and text.endswith("\x1b[?1049l")
    frames = text.split("\x1b[H")
    assert len(frames) == 3 and frames[2].count("\r\n") == 23  # 24 rows, no newline after the last
    assert text.count("\x1b[2J") == 2  # on entering, and once for the first frame


# --- robot map -------------------------------------------------------------------------------------


def test_map_puts_regions_objects_and_gripper_where_the_numbers_are():
    x, p = push_observation(block=(0.125, -0.10, 0.02), ring=(-0.075, 0.1125, 0.015))
    scene = scene_from_observation("robot-push-simple", x, p)
    m = draw_map(scene)
    g = MapGrid(1)
    assert (m.width, m.height) == (34, 18)
    lines = m.lines()
    assert "far edge" in lines[0] and "robot" in lines[-1]
    assert all(line[0] in "+|" and line[33] in "+|" for line in lines)
    # L1 (blue) spans x 0.05..0.15: map rows 5 and 6 (lines 6, 7); y 0.05..0.15: columns 10..13
    assert lines[6][11:15] == "L1bb" and lines[7][11:15] == "bbbb"
    assert lines[5][11:15].strip() == "" and lines[8][11:15].strip() == ""
    # L2 (yellow), y -0.05..-0.15: columns 18..21; the block (x 0.10..0.15, y -0.075..-0.125)
    # covers map row 5, columns 19 and 20, over the region's label
    assert lines[6][19:23] == "L##y" and lines[7][19:23] == "yyyy"
    assert (
        sorted(cells_of(m, "#"))
        == [(5, 19), (5, 20)]
        == [g.cell(0.125, -0.09), g.cell(0.125, -0.11)]
    )
    ring = cells_of(m, "O")
    assert g.cell(-0.075, 0.1125) in ring and {c for _, c in ring} == {10, 11, 12}  # 8 cm wide
    # the raised gripper at home
    assert cells_of(m, "x") == [g.cell(-0.16, 0.0)] == [(11, 16)]


def test_gripper_is_low_only_below_every_object_top():
    top_ring = 0.015 + 0.015
    for ee_z, glyph in ((0.0112 + top_ring - 0.001, "X"), (0.0112 + top_ring + 0.001, "x")):
        x, p = push_observation(ee=(0.0, 0.0, ee_z))
        scene = scene_from_observation("robot-push-simple", x, p)
        assert len(cells_of(draw_map(scene), glyph)) == 1, ee_z
    x, p = push_observation(ee=(0.0, 0.0, 0.02))
    text = "\n".join(t for t, _ in panel_lines(scene_from_observation("robot-push-simple", x, p)))
    assert "gripper X  x +0.000  y +0.000  z 0.020" in text and "fingertips 0.9 cm" in text


def test_panel_tells_how_far_each_object_has_to_go_and_when_it_is_in():
    x, p = push_observation(block=(0.02, -0.13, 0.02), blue_on_l1=False)
    p[5] = 1.0  # ring_at_blue
    scene = scene_from_observation("robot-push-simple", x, p)
    assert scene.layout == "yellow_on_L1"
    text = "\n".join(t for t, _ in panel_lines(scene))
    # the block goes to yellow, which is L1 in this layout
    assert "block #  x +0.020  y -0.130  -> yellow L1" in text
    assert f"to go dx +0.080 dy +0.230  {math.hypot(0.08, 0.23):.3f} m" in text
    assert "ring O  x +0.000  y +0.100  -> blue L2" in text
    assert "0.000 m  IN" not in text and "m  IN" in text  # the ring, by its predicate
    assert "regions  L1 yellow  L2 blue" in text
    x, p = push_observation(block=(0.5, -0.1, -0.3))
    text = "\n".join(t for t, _ in panel_lines(scene_from_observation("robot-push-simple", x, p)))
    assert "OFF THE TABLE" in text


def test_a_new_robot_domain_gets_the_map_registered_for_it():
    """The map reads a domain's predicates from the domain registry and its scene kind from the
    top view registered for it, never from its name."""
    from dataclasses import replace

    from serlfd_cli.demos.views import TOP_VIEWS, register_top_view
    from serlfd_cli.demos.views.robot_map import PUSH_VIEW, legend
    from serlfd_cli.envs import DOMAINS, register_domain
    from serlfd_cli.envs.registry import unregister_domain

    spec = DOMAINS["robot-push-simple"]
    register_domain(replace(spec, name="robot-push-copy", env_id="test/RobotPushCopy-v0"))
    try:
        with pytest.raises(ValueError, match="no top-down map"):
            legend("robot-push-copy")  # a domain's spec names no view
        register_top_view("robot-push-copy", PUSH_VIEW)
        x, p = push_observation()
        p[5] = 1.0  # ring_at_blue
        scene = scene_from_observation("robot-push-copy", x, p)
        assert [o.name for o in scene.objects] == ["block", "ring"]
        assert scene.true_predicates == [spec.predicate_names[5]]
        assert legend("robot-push-copy") == PUSH_VIEW.legend
    finally:
        unregister_domain("robot-push-copy")
        TOP_VIEWS.pop("robot-push-copy", None)
    with pytest.raises(ValueError, match="no top-down map"):
        scene_from_observation("pacman", x, p)


def test_remove_and_push_shows_the_present_object_and_its_cover():
    env = make_env("robot-remove-and-push")
    try:
        for kind, side in (("block", "left"), ("cylinder", "right")):
            obs, _ = env.reset(
                seed=1, options={"object": kind, "side": side, "colour_layout": "blue_on_L1"}
            )
            x, p = split_observation(obs, 20)
            scene = scene_from_observation("robot-remove-and-push", x, p)
            (obj,) = scene.objects
            name = "cube" if kind == "block" else "cylinder"
            assert obj.name == name and obj.cover == "on"
            truth = env.unwrapped.object_positions()[kind]
            np.testing.assert_allclose(obj.position, truth, atol=1e-6)
            assert scene.uncover_first == (side == "left")
            m = draw_map(scene)
            drawn = cells_of(m, obj.glyph) + cells_of(m, "=")
            text = "\n".join(t for t, _ in panel_lines(scene))
            g = MapGrid(1)
            if g.cell(*truth[:2]) == g.cell(*scene.ee[:2]) and len(g.footprint(obj)) == 1:
                assert not drawn and "(under the gripper)" in text  # the start: right under it
            else:
                assert g.cell(*truth[:2]) in drawn and "(under the gripper)" not in text
            # the lid on the object's centre wherever the object shows around it
            assert len(cells_of(m, "=")) == (len(drawn) > 1)
            for _ in range(2):  # the gripper moves away (raised, it passes over the object)
                obs, *_ = env.step(np.array([1.0, 0.0, 0.0, 0.0], np.float32))
            away = scene_from_observation("robot-remove-and-push", *split_observation(obs, 20))
            assert g.cell(*away.objects[0].position[:2]) in cells_of(
                draw_map(away), obj.glyph
            ) + cells_of(draw_map(away), "=")
            assert "(under the gripper)" not in "\n".join(t for t, _ in panel_lines(away))
            assert ("take it off first" in text) == (side == "left")
            assert f"-> {'blue' if name == 'cube' else 'yellow'}" in text
    finally:
        env.close()


def test_scene_read_from_the_observation_matches_the_simulator():
    env = make_env("robot-push")
    try:
        obs, _ = env.reset(seed=4, options={"colour_layout": "yellow_on_L1"})
        for _ in range(3):
            obs, *_ = env.step(np.array([1.0, 0.0, -1.0, 0.0], np.float32))
        u = env.unwrapped
        x, p = split_observation(obs, len(u.predicate_names))
        scene = scene_from_observation(
            "robot-push", x, p, fingertip_offset=u.robot.fingertip_offset
        )
        truth = u.object_positions()
        for obj in scene.objects:
            np.testing.assert_allclose(obj.position, truth[obj.name], atol=1e-6)
        ee, yaw = u.robot.ee_position_yaw()
        np.testing.assert_allclose(scene.ee, ee, atol=1e-6)
        assert scene.layout == "yellow_on_L1" == u.colour_layout
        assert math.isclose(scene.tip_z, ee[2] - u.robot.fingertip_offset, abs_tol=1e-6)
    finally:
        env.close()


def test_signed_never_shows_minus_zero():
    assert (
        signed(-0.0001) == "+0.000" and signed(-0.0006) == "-0.001" and signed(0.25, 2) == "+0.25"
    )


# --- Pacman ----------------------------------------------------------------------------------------


def test_maze_shows_walls_food_capsules_pacman_and_the_ghost():
    game = PacmanGame()
    game.reset(np.random.default_rng(0))
    game.place(pacman=(5, 3), ghosts=[(3, 10)])
    m = draw_maze(game)
    lines = m.lines()
    assert (m.width, m.height) == (40, 7)
    assert lines[0] == "#" * 40 and lines[6] == "#" * 40
    assert lines[5][6] == "C" and lines[3][20] == "G"
    assert lines[3][6] == "O" and lines[3][32] == "O"  # the two capsules at (3, 3) and (3, 16)
    assert lines[1][2] == "." and lines[1][14:16] == "##"
    assert ghost_lines(game)[0][0].startswith("ghost: hunting")
    game.place(scared_timer=[12])
    assert draw_maze(game).lines()[3][20] == "g"
    assert ghost_lines(game)[0][0] == "ghost: SCARED for 12 more moves: eat it!"
    game.ghost_alive = [False]
    assert "G" not in "".join(draw_maze(game).lines()) and ghost_lines(game)[0][0] == "ghost: eaten"


# --- the whole screen ------------------------------------------------------------------------------


class Frames(View):
    def __init__(self, width=80, height=24):
        self.size = (width, height)
        self.frames: list[list[str]] = []
        self.messages: list[tuple[str, str]] = []

    def message(self, text, kind="info"):
        if kind not in ("step", "help"):
            self.messages.append((text, kind))

    def update(self, collector, event):
        self.frames.append(render_frame(collector, *self.size, messages=self.messages).lines())


@pytest.mark.parametrize(
    "domain", ["robot-push-simple", "robot-push", "robot-remove-and-push", "pacman"]
)
def test_every_frame_fits_80_by_24(domain, tmp_path):
    env = make_env(domain)
    frames = Frames()
    keys = ["f", "w", "a", "z", "k", "n"] if domain != "pacman" else ["a", "a", "w", "z", "k", "n"]
    try:
        Collector(env, domain, ScriptedKeys(keys), tmp_path, views=[frames]).run()
    finally:
        env.close()
    assert len(frames.frames) >= len(keys)
    for frame in frames.frames:
        assert len(frame) == 24 and all(len(line) <= 80 for line in frame)
        assert frame[0].split()[0] == domain and "h keys  Q quit" in frame[-1]
    steps = [int(f[0].split("step ")[1].split("/")[0]) for f in frames.frames]
    assert steps == [0, 1, 2, 3, 2, 2, 0]  # z went back a step; n started the next episode
    text = "\n".join("\n".join(f) for f in frames.frames)
    assert (
        "undone: back at step 2" in text
        and "does nothing here" in text
        and "saved ep_000.npz" in text
    )


def test_a_big_terminal_gets_the_finer_map(tmp_path):
    env = make_env("robot-push-simple")
    frames = Frames(120, 40)
    try:
        Collector(env, "robot-push-simple", ScriptedKeys([]), tmp_path, views=[frames]).run()
    finally:
        env.close()
    frame = frames.frames[0]
    assert len(frame) == 40 and frame[1].startswith("+") and frame[1].index("+", 1) == 65


def test_screen_view_shows_the_help_then_the_board_and_keeps_saves_on_close(tmp_path):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    view = ScreenView(out, colour=True, help_text=KEYMAP_HELP.replace("\b\n", ""))
    view.screen.size = lambda: (80, 24)
    env = make_env("pacman")
    try:
        Collector(env, "pacman", ScriptedKeys(["a", "h", "a", "n"]), tmp_path, views=[view]).run()
    finally:
        env.close()
    text = out.getvalue()
    frames = text.split("\x1b[H")[1:]
    assert len(frames) == view.frames_drawn == 5  # reset, a, h, a, the next episode after n
    assert "Session keys" in frames[2] and "Session keys" not in frames[3]
    # the episode's first message (with its predicates) goes once a move makes it out of date
    assert "episode 1 (seed 0): ready" in frames[0] and "ready" not in frames[1]
    assert "episode 2 (seed 1): ready" in frames[4]
    assert "\x1b[0;1;93mC" in frames[1]  # colour: Pacman in bright yellow
    after = text.rsplit("\x1b[?1049l", 1)[1]  # printed on the normal screen after the session
    assert after.startswith("saved ep_000.npz (2 steps") and "1 episode saved in" in after


# --- nothing cut at 80 x 24 (issue 26) --------------------------------------------------------------


def test_a_long_panel_line_continues_on_the_next_row_and_the_help_is_whole(tmp_path):
    env = make_env("robot-remove-and-push")
    try:
        collector = Collector(env, "robot-remove-and-push", ScriptedKeys([]), tmp_path, views=[])
        collector._new_episode()
        collector.rewards = [10.0, 119.3]  # a score the panel's old line had no room for
        frame = render_frame(collector, 80, 24).lines()
        help_frame = render_frame(collector, 80, 24, help_text=KEYMAP_HELP.replace("\b\n", ""))
    finally:
        env.close()
    text = "\n".join(frame)
    assert all(len(line) <= 80 for line in frame)
    assert "score +129.300" in text and "last step's reward +119.300" in text
    helped = help_frame.lines()
    assert any(line.endswith("here and in the pybullet window.") for line in helped)
    assert helped[-1].startswith("w/s a/d move")


def test_a_terminal_below_80_by_24_gets_a_frame_of_its_size_that_says_so(tmp_path):
    from serlfd_cli.demos.views.screen import too_small_frame

    env = make_env("pacman")
    try:
        collector = Collector(env, "pacman", ScriptedKeys([]), tmp_path, views=[])
        collector._new_episode()
        for width, height in ((79, 24), (80, 23), (40, 10)):
            frame = too_small_frame(collector, width, height, [("saved ep_000.npz", "saved")])
            lines = frame.lines()
            assert len(lines) == height and all(len(line) <= width for line in lines)
            assert lines[0] == f"terminal too small: {width} x {height}"
            assert "80 x 24" in " ".join(lines) and "Q quits" in " ".join(lines)
    finally:
        env.close()
