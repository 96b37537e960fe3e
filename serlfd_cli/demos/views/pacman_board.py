"""The Pacman maze drawn in the terminal: two columns per cell, so the 20 x 7 maze is 40 x 7.

Glyphs (the same with or without colour): ``#`` wall, ``.`` food dot, ``O`` power capsule, ``C``
Pacman, ``G`` the ghost hunting, ``g`` the ghost scared (Pacman can eat it). With two ghosts the
second is ``H`` / ``h``.
"""

from __future__ import annotations

from serlfd_cli.demos.views.canvas import Canvas, Style
from serlfd_cli.envs.pacman import PacmanGame

CELL_W = 2
S_WALL = Style(fg="blue", bg="blue")
S_FOOD = Style(fg="white")
S_CAPSULE = Style(fg="bright-white", bold=True)
S_PACMAN = Style(fg="bright-yellow", bold=True)
S_GHOST = Style(fg="bright-red", bold=True)
S_SCARED = Style(fg="bright-cyan", bold=True)
S_TRUE = Style(fg="bright-green", bold=True)
S_WARN = Style(fg="bright-red", bold=True)
GHOST_GLYPHS = ("G", "H")
LEGEND = (
    ("C", "Pacman", S_PACMAN),
    ("G", "ghost", S_GHOST),
    ("g", "ghost, scared", S_SCARED),
    ("O", "capsule", S_CAPSULE),
    (".", "food dot", S_FOOD),
    ("#", "wall", S_WALL),
)


def draw_maze(game: PacmanGame) -> Canvas:
    """The maze as it is now: 7 rows, 40 columns."""
    h, w = game.layout.shape
    canvas = Canvas(w * CELL_W, h)
    for r in range(h):
        for c in range(w):
            col = c * CELL_W
            if game.layout.walls[r, c]:
                canvas.put(r, col, "#" * CELL_W, S_WALL)
            elif game.capsules[r, c]:
                canvas.put(r, col, "O", S_CAPSULE)
            elif game.food[r, c]:
                canvas.put(r, col, ".", S_FOOD)
    for i in range(game.num_ghosts):
        if game.ghost_alive[i]:
            glyph = GHOST_GLYPHS[i % len(GHOST_GLYPHS)]
            scared = game.scared_timer[i] > 0
            r, c = game.ghost_cells[i]
            canvas.put(
                r, c * CELL_W, glyph.lower() if scared else glyph, S_SCARED if scared else S_GHOST
            )
    r, c = game.pacman
    canvas.put(r, c * CELL_W, "C", S_PACMAN)
    return canvas


def ghost_lines(game: PacmanGame) -> list[tuple[str, Style]]:
    """One line per ghost: hunting, scared (with the moves it stays scared), or eaten."""
    out = []
    for i in range(game.num_ghosts):
        name = "ghost" if game.num_ghosts == 1 else f"ghost {GHOST_GLYPHS[i]}"
        if not game.ghost_alive[i]:
            out.append((f"{name}: eaten", S_TRUE))
        elif game.scared_timer[i] > 0:
            t = game.scared_timer[i]
            out.append(
                (f"{name}: SCARED for {t} more move{'s' if t != 1 else ''}: eat it!", S_SCARED)
            )
        else:
            out.append((f"{name}: hunting: keep away, or eat a capsule O first", S_GHOST))
    return out


def dots_line(game: PacmanGame) -> str:
    total = int(game.layout.food.sum())
    left = int(game.food.sum())
    caps = int(game.capsules.sum())
    return f"dots eaten {total - left} of {total}   capsules left {caps}"
