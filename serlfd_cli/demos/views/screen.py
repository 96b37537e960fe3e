"""The terminal screen of ``serlfd collect``: the scene redrawn in place after every key.

Layout (80 x 24 at least; a larger terminal gets a larger robot map)::

    row 0        header: domain, episode and seed, step, score, episode outcome
    rows 1..     the board: the Pacman maze or the robot table map, each with its numbers
    3 rows       the last messages (saved, undone, episode over ...)
    last row     the keys

Nothing is cut: a panel line too long for its column continues on the next row. A smaller
terminal gets a frame of its own size that says so (``too_small_frame``), the keys still work.

``render_frame(collector, width, height, ...)`` builds the frame as a Canvas (no terminal needed,
so tests read it as text); ``ScreenView`` shows it on a terminal with ``FullScreen``.
"""

from __future__ import annotations

import textwrap
from typing import Any, TextIO

from serlfd_cli.demos.format import is_robot
from serlfd_cli.demos.views import View
from serlfd_cli.demos.views.canvas import MIN_HEIGHT, MIN_WIDTH, Canvas, FullScreen, Style
from serlfd_cli.demos.views.pacman_board import LEGEND, dots_line, draw_maze, ghost_lines
from serlfd_cli.demos.views.robot_map import (
    draw_map,
    legend,
    panel_lines,
    scene_from_observation,
    signed,
)

S_HEADER = Style(fg="black", bg="white")
S_OK = Style(fg="bright-green", bold=True)
S_BAD = Style(fg="bright-red", bold=True)
S_DIM = Style(dim=True)
S_TRUE = Style(fg="bright-green", bold=True)
MESSAGE_ROWS = 3
ROBOT_KEYS = "w/s a/d move  r/f up/down  q/e turn | n save  x discard  z undo  h keys  Q quit"
PACMAN_KEYS = "w/s/a/d move  space wait | n save  x discard  z undo  h keys  Q quit"
BIG_MAP = (120, 40)  # a terminal at least this large gets the map at twice the resolution


def _outcome(collector: Any) -> tuple[str, Style] | None:
    if not collector.episode_over:
        return None
    if collector.success:
        return "SUCCESS", S_OK
    reason = collector.info.get("failure") or "failure"
    return f"FAILED: {reason}", S_BAD


def _header(collector: Any, width: int) -> Canvas:
    c = Canvas(width, 1)
    env = collector.env.unwrapped
    limit = getattr(env, "max_episode_steps", None)
    step = f"step {collector.steps}" + (f"/{limit}" if limit else "")
    text = (
        f" {collector.domain}  episode {collector.attempts} (seed {collector.seed})  {step}"
        f"  score {signed(collector.score, 2)}  "
    )
    c.put(0, 0, text.ljust(width), S_HEADER)
    outcome = _outcome(collector)
    if outcome is not None:  # over the end of the header where both do not fit
        c.put(0, min(len(text), width - len(outcome[0]) - 2), " " + outcome[0] + " ", outcome[1])
    return c


def _changed_predicates(collector: Any) -> list[tuple[str, Style]]:
    """The true predicates (``*``: became true on the last step) and those that just became false."""
    p = collector.ps[-1]
    before = collector.ps[-2] if len(collector.ps) > 1 else None
    out = []
    for i, name in enumerate(collector.predicate_names):
        changed = before is not None and before[i] != p[i]
        if p[i] > 0:
            out.append((f"{name}{'*' if changed else ''}", S_TRUE))
        elif changed:
            out.append((f"{name} (now false)", S_DIM))
    return out


def _robot_board(collector: Any, width: int, height: int) -> Canvas:
    env = collector.env.unwrapped
    # twice the resolution where the larger map (66 x 34), its legend and the numbers fit
    scale = 2 if width >= BIG_MAP[0] and height >= 2 * 16 + 3 else 1
    robot = getattr(env, "robot", None)
    offset = getattr(robot, "fingertip_offset", None)
    kwargs = {} if offset is None else {"fingertip_offset": float(offset)}
    scene = scene_from_observation(collector.domain, collector.xs[-1], collector.ps[-1], **kwargs)
    board = Canvas(width, height)
    m = draw_map(scene, scale)
    board.blit(m, 0, 0)
    board.put(m.height, 0, legend(collector.domain), S_DIM)
    col = m.width + 1
    pw = width - col
    lines = panel_lines(scene, scale)
    last = collector.rewards[-1] if collector.rewards else 0.0
    lines.append((f"last step's reward {signed(last)}  score {signed(collector.score)}", Style()))
    preds = _changed_predicates(collector)
    lines.append(("true: " + ("" if preds else "(none)"), Style(bold=True)))
    for text, style in preds:
        lines.append(("  " + text, style))
    rows = [(piece, style) for text, style in lines for piece in _fitted(text, pw)]
    for i, (text, style) in enumerate(rows[: m.height]):
        board.put(i, col, text, style)
    return board


def _fitted(text: str, width: int) -> list[str]:
    """``text`` in lines of at most ``width``: a longer one continues on the next, indented
    two more than it (a number never cut off at the edge)."""
    if len(text) <= width or width < 8:
        return [text[: max(width, 0)]]
    indent = " " * (len(text) - len(text.lstrip()) + 2)
    return textwrap.wrap(
        text, width, initial_indent="", subsequent_indent=indent, drop_whitespace=True
    ) or [""]


def _pacman_board(collector: Any, width: int, height: int) -> Canvas:
    game = collector.env.unwrapped.game
    board = Canvas(width, height)
    maze = draw_maze(game)
    board.blit(maze, 1, 0)
    col = maze.width + 3
    board.put(1, col, "legend", Style(bold=True))
    for i, (glyph, what, style) in enumerate(LEGEND):
        board.put(2 + i, col, glyph, style)
        board.put(2 + i, col + 2, what)
    row = maze.height + 2
    for text, style in ghost_lines(game):
        board.put(row, 0, text, style)
        row += 1
    p = collector.ps[-1]
    parts = []
    for name, v in zip(collector.predicate_names, p, strict=True):
        parts.append((f"{name} {'TRUE' if v > 0 else 'false'}", S_TRUE if v > 0 else Style()))
    c = 0
    for text, style in parts:
        board.put(row, c, text, style)
        c += len(text) + 4
    row += 1
    board.put(row, 0, dots_line(game))
    row += 1
    last = collector.rewards[-1] if collector.rewards else 0.0
    board.put(row, 0, f"last step reward {last:+.0f}   (eating the ghost: +1, the episode's goal)")
    return board


def _help_board(width: int, height: int, help_text: str) -> Canvas:
    board = Canvas(width, height)
    rows = [piece for line in help_text.splitlines() for piece in _fitted(line, width)]
    for i, line in enumerate(rows[: height - 1]):
        board.put(i, 0, line)
    board.put(height - 1, 0, "(any key: back to the board)", S_DIM)
    return board


def too_small_frame(
    collector: Any, width: int, height: int, messages: list[tuple[str, str]] | None = None
) -> Canvas:
    """The frame for a terminal below 80 x 24: what is wrong and what to do, the step, the last
    message and the keys, each wrapped to the width, as much as fits."""
    frame = Canvas(max(width, 1), max(height, 1))
    limit = getattr(collector.env.unwrapped, "max_episode_steps", None)
    step = f"step {collector.steps}" + (f"/{limit}" if limit else "")
    lines: list[tuple[str, Style]] = [
        (f"terminal too small: {width} x {height}", S_BAD),
        (
            f"serlfd collect needs at least {MIN_WIDTH} x {MIN_HEIGHT}: make the window larger.",
            Style(),
        ),
        (f"{collector.domain}  episode {collector.attempts}  {step}", S_HEADER),
    ]
    if messages:
        lines.append((messages[-1][0], Style()))
    lines.append(("the keys still work: n saves, x discards, z undoes, Q quits", S_DIM))
    rows = [(piece, style) for text, style in lines for piece in textwrap.wrap(text, max(width, 1))]
    for i, (text, style) in enumerate(rows[:height]):
        frame.put(i, 0, text, style)
    return frame


def render_frame(
    collector: Any,
    width: int = MIN_WIDTH,
    height: int = MIN_HEIGHT,
    *,
    messages: list[tuple[str, str]] | None = None,
    help_text: str | None = None,
) -> Canvas:
    """The whole screen for the collector's current state (at least 80 x 24)."""
    width, height = max(width, MIN_WIDTH), max(height, MIN_HEIGHT)
    frame = Canvas(width, height)
    frame.blit(_header(collector, width), 0, 0)
    board_h = height - 2 - MESSAGE_ROWS
    if help_text is not None:
        board = _help_board(width, board_h, help_text)
    elif is_robot(collector.domain):
        board = _robot_board(collector, width, board_h)
    else:
        board = _pacman_board(collector, width, board_h)
    frame.blit(board, 1, 0)
    shown: list[tuple[str, Style]] = []
    for text, kind in (messages or [])[-MESSAGE_ROWS:]:
        style = S_OK if kind == "saved" else S_BAD if kind == "warn" else Style()
        if kind == "over":
            style = S_OK if collector.success else S_BAD
        for piece in textwrap.wrap(text, width) or [""]:
            shown.append((piece, style))
    for i, (text, style) in enumerate(shown[-MESSAGE_ROWS:]):
        frame.put(height - 1 - MESSAGE_ROWS + i, 0, text, style)
    keys = ROBOT_KEYS if is_robot(collector.domain) else PACMAN_KEYS
    frame.put(height - 1, 0, keys, S_DIM)
    return frame


class ScreenView(View):
    """The scene redrawn in place on a terminal; on close, the saved episodes stay printed."""

    KEEP_ON_CLOSE = ("saved", "warn", "end")

    def __init__(self, stream: TextIO, colour: bool, help_text: str = ""):
        self.screen = FullScreen(stream, colour)
        self.stream = stream
        self.help_text = help_text
        self.messages: list[tuple[str, str]] = []
        self.history: list[tuple[str, str]] = []
        self.show_help = False
        self.frames_drawn = 0

    def open(self, collector: Any) -> None:
        self.screen.open()

    def message(self, text: str, kind: str = "info") -> None:
        if kind == "help":
            self.show_help = True
            return
        self.history.append((text, kind))
        if kind != "step":  # the screen itself shows every step
            self.messages.append((text, kind))
            del self.messages[:-MESSAGE_ROWS]

    def update(self, collector: Any, event: str) -> None:
        if event not in ("help", "resize"):
            self.show_help = False
        if event == "step":  # "ready" and its predicates are out of date once the episode moves
            self.messages = [m for m in self.messages if m[1] != "ready"]
        if not collector.xs:
            return
        width, height = self.screen.size()
        if width < MIN_WIDTH or height < MIN_HEIGHT:  # the board would be cut: say so instead
            self.screen.draw(too_small_frame(collector, width, height, self.messages))
            self.frames_drawn += 1
            return
        frame = render_frame(
            collector,
            width,
            height,
            messages=self.messages,
            help_text=self.help_text if self.show_help else None,
        )
        self.screen.draw(frame)
        self.frames_drawn += 1

    def close(self, collector: Any) -> None:
        was_open = self.screen.is_open
        self.screen.close()
        if was_open:
            for text, kind in self.history:
                if kind in self.KEEP_ON_CLOSE:
                    self.stream.write(text + "\n")
            self.stream.flush()
