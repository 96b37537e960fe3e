"""A character grid with colours, and the terminal that shows it in place.

``Canvas`` is what the board views draw on: one character per cell, each with an optional
foreground and background colour and a bold flag. It turns into plain text (``lines()``) or into
ANSI-coloured text (``paint(colour=True)``); the characters are the same either way, so a screen
without colour shows the same picture and a program (a test) can read it.

``FullScreen`` owns the terminal while collection runs: the alternate screen, a hidden cursor, and
each frame drawn from the top-left corner over the last one (no scrolling). It is only used on a
terminal that can move its cursor; ``colour_wanted`` and ``can_redraw`` decide from the stream,
``NO_COLOR`` (https://no-color.org) and the terminal's terminfo entry.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from typing import TextIO

# ANSI colour numbers; a foreground is 30 + n (90 + n bright), a background 40 + n.
COLOURS = {
    "black": 0,
    "red": 1,
    "green": 2,
    "yellow": 3,
    "blue": 4,
    "magenta": 5,
    "cyan": 6,
    "white": 7,
}
MIN_WIDTH, MIN_HEIGHT = 80, 24


@dataclass(frozen=True)
class Style:
    fg: str | None = None  # a COLOURS name, "bright-<name>" for the bright variant
    bg: str | None = None
    bold: bool = False
    dim: bool = False

    def sgr(self) -> str:
        """The SGR escape that sets this style (from the default one)."""
        codes = ["0"]
        if self.bold:
            codes.append("1")
        if self.dim:
            codes.append("2")
        if self.fg is not None:
            codes.append(str(_colour_code(self.fg, 30)))
        if self.bg is not None:
            codes.append(str(_colour_code(self.bg, 40)))
        return "\x1b[" + ";".join(codes) + "m"


PLAIN = Style()


def _colour_code(name: str, base: int) -> int:
    bright = name.startswith("bright-")
    n = COLOURS[name.removeprefix("bright-")]
    return base + n + (60 if bright else 0)


class Canvas:
    """A ``height`` x ``width`` grid of characters, each with a Style."""

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        self.chars = [[" "] * self.width for _ in range(self.height)]
        self.styles = [[PLAIN] * self.width for _ in range(self.height)]

    def put(
        self,
        row: int,
        col: int,
        text: str,
        style: Style = PLAIN,
        *,
        keep_bg: bool = False,
    ) -> None:
        """Write ``text`` from (row, col) to the right; what falls outside the canvas is cut.
        ``keep_bg`` keeps each cell's background (an object drawn over a coloured region)."""
        if not 0 <= row < self.height:
            return
        for i, ch in enumerate(text):
            c = col + i
            if 0 <= c < self.width:
                self.chars[row][c] = ch
                if keep_bg and style.bg is None:
                    old = self.styles[row][c]
                    self.styles[row][c] = Style(style.fg, old.bg, style.bold, style.dim)
                else:
                    self.styles[row][c] = style

    def blit(self, other: Canvas, row: int, col: int) -> None:
        """Copy another canvas onto this one with its top-left corner at (row, col)."""
        for r in range(other.height):
            for c in range(other.width):
                rr, cc = row + r, col + c
                if 0 <= rr < self.height and 0 <= cc < self.width:
                    self.chars[rr][cc] = other.chars[r][c]
                    self.styles[rr][cc] = other.styles[r][c]

    def char(self, row: int, col: int) -> str:
        return self.chars[row][col]

    def lines(self) -> list[str]:
        """The picture as plain text, trailing blanks removed."""
        return ["".join(row).rstrip() for row in self.chars]

    def paint(self, colour: bool, width: int | None = None) -> list[str]:
        """One string per row: plain characters, or with SGR colour escapes when ``colour``;
        rows are cut at ``width`` columns (so that nothing wraps on a narrower terminal)."""
        width = self.width if width is None else min(self.width, int(width))
        out = []
        for chars, styles in zip(self.chars, self.styles, strict=True):
            chars, styles = chars[:width], styles[:width]
            if not colour:
                out.append("".join(chars).rstrip())
                continue
            parts, current = [], PLAIN
            end = len(chars)
            while end > 0 and chars[end - 1] == " " and styles[end - 1].bg is None:
                end -= 1
            for ch, st in zip(chars[:end], styles[:end], strict=True):
                if st != current:
                    parts.append(st.sgr())
                    current = st
                parts.append(ch)
            if current != PLAIN:
                parts.append("\x1b[0m")
            out.append("".join(parts))
        return out


# --------------------------------------------------------------------------------------------------
# The terminal


def _terminfo(stream: TextIO):
    """The ``curses`` module set up for this stream's terminal, or None (no terminfo entry)."""
    term = os.environ.get("TERM", "")
    if not term or term == "dumb":
        return None
    try:
        import curses

        curses.setupterm(term, stream.fileno())
        return curses
    except Exception:  # no curses, an unknown TERM, or a stream without a file descriptor
        return None


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def can_redraw(stream: TextIO) -> bool:
    """Can this stream's terminal move its cursor (so a frame can be drawn over the last)?"""
    if not _isatty(stream):
        return False
    curses = _terminfo(stream)
    return curses is not None and bool(curses.tigetstr("cup"))


def colour_wanted(stream: TextIO) -> bool:
    """Colours only on a terminal that has at least 8, and never when NO_COLOR is set."""
    if os.environ.get("NO_COLOR"):
        return False
    if not _isatty(stream):
        return False
    curses = _terminfo(stream)
    return curses is not None and curses.tigetnum("colors") >= 8


def terminal_size(stream: TextIO) -> tuple[int, int]:
    """(columns, lines) of the stream's terminal; 80 x 24 when it cannot say."""
    try:
        size = os.get_terminal_size(stream.fileno())
        if size.columns > 0 and size.lines > 0:
            return size.columns, size.lines
    except (AttributeError, ValueError, OSError):
        pass
    size = shutil.get_terminal_size((MIN_WIDTH, MIN_HEIGHT))
    return size.columns, size.lines


class FullScreen:
    """Draws whole frames in place on a terminal: ``open()``, ``draw(canvas)`` ..., ``close()``."""

    ENTER = "\x1b[?1049h\x1b[?25l\x1b[2J"  # alternate screen, hide the cursor, clear
    LEAVE = "\x1b[0m\x1b[?25h\x1b[?1049l"  # default style, show the cursor, main screen

    def __init__(self, stream: TextIO, colour: bool):
        self.stream = stream
        self.colour = colour
        self.is_open = False
        self._size: tuple[int, int] | None = None

    def open(self) -> None:
        if not self.is_open:
            self.stream.write(self.ENTER)
            self.stream.flush()
            self.is_open = True

    def size(self) -> tuple[int, int]:
        return terminal_size(self.stream)

    def draw(self, canvas: Canvas) -> None:
        width, height = self.size()
        head = "\x1b[H"
        if self._size != (width, height):  # resized: start from a blank screen
            head = "\x1b[2J\x1b[H"
            self._size = (width, height)
        rows = canvas.paint(self.colour, width)[:height]
        # each row clears what is left of the last frame on its line; \x1b[J clears below
        body = "\x1b[K\r\n".join(rows) + "\x1b[K\x1b[J"
        self.stream.write(head + body)
        self.stream.flush()

    def close(self) -> None:
        if self.is_open:
            self.stream.write(self.LEAVE)
            self.stream.flush()
            self.is_open = False
