"""Players that choose keys from what the collection screen shows, as a person would.

They read the text of the screen (a terminal emulator's display), never the simulator: the robot
player reads the top-down map (where the regions are, how big the objects look) and the numbers
beside it (the gripper's position, each object's position and goal); the Pacman player reads the
maze. Used by the end-to-end tests on a pseudo-terminal (``test_collect_e2e.py``).
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass

# the map's geometry, as ``serlfd collect`` documents it: at 80 x 24 one row is 5 cm of x from
# x = +0.40 (the top border, the far edge), one column 2.5 cm of y from y = +0.40 (left)
MAP_TOP_X, MAP_LEFT_Y, ROW_M, COL_M = 0.40, 0.40, 0.05, 0.025
STEP_M = 0.06  # how far one key moves the gripper (Push-Simple / Push)
FINGER_HALF = (
    0.011,
    0.025,
)  # half extents of the closed fingers along x and y (gripper not turned)
NUM = r"([+-]?\d+\.\d+)"


class ScreenError(AssertionError):
    pass


def header_step(lines: list[str]) -> int | None:
    m = re.search(r"step (\d+)(?:/\d+)?", lines[0]) if lines else None
    return int(m.group(1)) if m else None


# --------------------------------------------------------------------------------------------------
# The robot table


@dataclass
class SeenObject:
    name: str
    glyph: str
    x: float
    y: float
    goal: str  # blue | yellow
    goal_loc: str  # L1 | L2
    to_go: tuple[float, float]
    inside: bool
    cells: list[tuple[int, int]]  # map cells drawn with its glyph

    @property
    def half(self) -> tuple[float, float]:
        """Half its size along x and y, as the map draws it (cells it covers)."""
        rows = {r for r, _ in self.cells}
        cols = {c for _, c in self.cells}
        return 0.5 * len(rows) * ROW_M, 0.5 * len(cols) * COL_M


@dataclass
class RobotView:
    ee: tuple[float, float, float]
    low: bool
    objects: list[SeenObject]
    regions: dict[str, tuple[float, float]]  # "blue"/"yellow" -> centre read off the map
    region_cells: dict[str, int]
    step: int


def _map_box(lines: list[str]) -> tuple[int, int, int, int]:
    """(first row, last row, first col, last col) of the map's inside, from its border."""
    top = next(i for i, line in enumerate(lines) if "far edge" in line and line.startswith("+"))
    bottom = next(i for i in range(top + 1, len(lines)) if lines[i].startswith("+"))
    right = lines[top].index("+", 1)
    return top + 1, bottom - 1, 1, right - 1


def read_robot_screen(lines: list[str]) -> RobotView:
    """Parse a robot collection screen (80 x 24) into what a person sees."""
    r0, r1, c0, c1 = _map_box(lines)
    grid = [lines[r][c0 : c1 + 1].ljust(c1 - c0 + 1) for r in range(r0, r1 + 1)]
    panel = "\n".join(line[c1 + 3 :] for line in lines[r0 - 1 : r1 + 2])
    m = re.search(rf"gripper ([Xx])  x {NUM}  y {NUM}  z {NUM}", panel)
    if not m:
        raise ScreenError("no gripper line on the screen:\n" + "\n".join(lines))
    low = m.group(1) == "X"
    ee = (float(m.group(2)), float(m.group(3)), float(m.group(4)))
    regions, counts = {}, {}
    for colour, letter in (("blue", "b"), ("yellow", "y")):
        cells = [(r, c) for r, row in enumerate(grid) for c, ch in enumerate(row) if ch == letter]
        # the region's label (L1 / L2) takes its first two cells: add them back
        for r, row in enumerate(grid):
            for c in range(len(row) - 1):
                if (
                    row[c] == "L"
                    and row[c + 1] in "12"
                    and c + 2 < len(row)
                    and row[c + 2] == letter
                ):
                    cells += [(r, c), (r, c + 1)]
        if not cells:
            raise ScreenError(f"no {colour} region on the map")
        rows = [r for r, _ in cells]
        cols = [c for _, c in cells]
        counts[colour] = len(cells)
        regions[colour] = (
            MAP_TOP_X - (0.5 * (min(rows) + max(rows)) + 0.5) * ROW_M,
            MAP_LEFT_Y - (0.5 * (min(cols) + max(cols)) + 0.5) * COL_M,
        )
    objects = []
    for om in re.finditer(
        rf"(block|ring|cube|cylinder) (\S)  x {NUM}  y {NUM}  -> (blue|yellow) (L1|L2)\n"
        rf"  (?:to go dx {NUM} dy {NUM}  \S+ m(  IN)?|OFF THE TABLE)",
        panel,
    ):
        glyph = om.group(2)
        cells = [(r, c) for r, row in enumerate(grid) for c, ch in enumerate(row) if ch == glyph]
        to_go = (float(om.group(7) or "nan"), float(om.group(8) or "nan"))
        objects.append(
            SeenObject(
                om.group(1),
                glyph,
                float(om.group(3)),
                float(om.group(4)),
                om.group(5),
                om.group(6),
                to_go,
                bool(om.group(9)),
                cells,
            )
        )
    if not objects:
        raise ScreenError("no objects in the panel:\n" + "\n".join(lines))
    return RobotView(ee, low, objects, regions, counts, header_step(lines) or 0)


def _key(axis: int, sign: float) -> str:
    return ("w" if sign > 0 else "s") if axis == 0 else ("a" if sign > 0 else "d")


def robot_key(view: RobotView) -> str:
    """The next key: push each object that is not yet in its region straight towards the
    region's centre, one axis at a time, from behind; travel with the gripper raised."""
    todo = [o for o in view.objects if not o.inside]
    if not todo:
        return "r"
    ee = view.ee
    # the object nearest to the gripper first
    o = min(todo, key=lambda o: (o.x - ee[0]) ** 2 + (o.y - ee[1]) ** 2)
    gx, gy = view.regions[o.goal]  # read off the map
    err = (gx - o.x, gy - o.y)
    k = 0 if abs(err[0]) >= abs(err[1]) else 1
    if abs(err[k]) < 0.02:
        k = 1 - k
    lat = 1 - k
    sign = 1.0 if err[k] > 0 else -1.0
    pos = (o.x, o.y)
    reach = o.half[k] + FINGER_HALF[k] + 0.005  # the gripper's centre at contact, behind the object
    behind = sign * (pos[k] - ee[k])
    aligned = abs(ee[lat] - pos[lat]) <= 0.03
    if view.low and aligned and reach - 0.02 <= behind <= reach + STEP_M + 0.02:
        return _key(k, sign)
    goal = [0.0, 0.0]
    goal[k] = pos[k] - sign * (reach + 0.5 * STEP_M)
    goal[lat] = pos[lat]
    off = (goal[0] - ee[0], goal[1] - ee[1])
    if abs(off[0]) <= 0.5 * STEP_M and abs(off[1]) <= 0.5 * STEP_M:
        return "f" if not view.low else _key(k, sign)
    if view.low:
        return "r"  # travel raised, over the objects
    j = 0 if abs(off[0]) / 0.5 >= abs(off[1]) / 0.5 else 1
    if abs(off[j]) <= 0.5 * STEP_M:
        j = 1 - j
    return _key(j, off[j])


# --------------------------------------------------------------------------------------------------
# Pacman


@dataclass
class PacmanView:
    walls: set[tuple[int, int]]
    pacman: tuple[int, int]
    ghost: tuple[int, int] | None
    scared: bool
    capsules: set[tuple[int, int]]
    step: int


def read_pacman_screen(lines: list[str], cell_w: int = 2) -> PacmanView:
    """Parse the maze (two columns per cell) from a Pacman collection screen."""
    top = next(i for i, line in enumerate(lines) if line.startswith("#" * 20))
    rows = []
    for line in lines[top:]:
        if not line.startswith("#"):
            break
        rows.append(line[:40])
    walls, capsules = set(), set()
    pacman = ghost = None
    scared = False
    for r, row in enumerate(rows):
        for c in range(len(row) // cell_w):
            ch = row[c * cell_w]
            if ch == "#":
                walls.add((r, c))
            elif ch == "O":
                capsules.add((r, c))
            elif ch == "C":
                pacman = (r, c)
            elif ch in "Gg":
                ghost, scared = (r, c), ch == "g"
    if pacman is None:
        raise ScreenError("no Pacman on the screen:\n" + "\n".join(lines))
    return PacmanView(walls, pacman, ghost, scared, capsules, header_step(lines) or 0)


MOVES = {"w": (-1, 0), "s": (1, 0), "a": (0, -1), "d": (0, 1)}


def _bfs(view: PacmanView, start, blocked) -> dict[tuple[int, int], tuple[int, str]]:
    """Distance and first key from ``start`` to every reachable cell, avoiding ``blocked``."""
    seen = {start: (0, "")}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        d, first = seen[cell]
        for key, (dr, dc) in MOVES.items():
            nxt = (cell[0] + dr, cell[1] + dc)
            if nxt in view.walls or nxt in seen or nxt in blocked:
                continue
            seen[nxt] = (d + 1, first or key)
            queue.append(nxt)
    return seen


def pacman_key(view: PacmanView) -> str:
    """Chase a scared ghost; otherwise walk to the nearest capsule keeping off the cells the
    ghost can reach next; with no safe way there, step away from the ghost (or wait)."""
    near_ghost: set[tuple[int, int]] = set()
    if view.ghost is not None and not view.scared:
        g = view.ghost
        near_ghost = {g} | {
            (g[0] + dr, g[1] + dc)
            for dr, dc in MOVES.values()
            if (g[0] + dr, g[1] + dc) not in view.walls
        }
    if view.ghost is not None and view.scared:
        paths = _bfs(view, view.pacman, set())
        if view.ghost in paths:
            return paths[view.ghost][1] or " "
    blocked = near_ghost - view.capsules  # eating a capsule scares the ghost first
    paths = _bfs(view, view.pacman, blocked)
    reachable = [c for c in view.capsules if c in paths]
    if reachable:
        target = min(reachable, key=lambda c: paths[c][0])
        return paths[target][1]
    if view.ghost is None:
        return " "
    g = view.ghost
    best, best_d = " ", abs(view.pacman[0] - g[0]) + abs(view.pacman[1] - g[1])
    for key, (dr, dc) in MOVES.items():
        nxt = (view.pacman[0] + dr, view.pacman[1] + dc)
        if nxt in view.walls or nxt in near_ghost:
            continue
        d = abs(nxt[0] - g[0]) + abs(nxt[1] - g[1])
        if d > best_d:
            best, best_d = key, d
    return best
