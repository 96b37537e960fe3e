"""The robot table seen from above, drawn in the terminal, with the numbers a person steers by.

The map is drawn from the observation alone (the raw state and the predicates the agent sees),
never from the simulator's internals: what a person steers by is what the demonstration stores.

Orientation: as in the pybullet window, you look down on the table from behind the robot. Up the
map is +x (away from the robot, key ``w``), left is +y (the robot's left, key ``a``). At 80 x 24
one row is 5 cm of x and one column 2.5 cm of y (a terminal cell is about twice as tall as it is
wide, so the map is not stretched); ``scale=2`` halves both (for a terminal of 120 x 40 or more).
The map shows x and y from -0.40 m to +0.40 m: the table's far edge and its two sides are the
map's border (beyond them an object falls); the table goes on 0.3 m towards the robot's base.

Glyphs (the same with or without colour):
    b / y   the blue / yellow region (L1 and L2 labelled in their corner)
    #       the block (Push) or the cube (Remove-and-Push)     O   the ring
    C       the cylinder                                       =   a cover (on its object: its centre,
                                                                   where the object shows around it)
    X       the gripper, low: its fingertips are below the top of every object (it pushes them)
    x       the gripper, raised: it passes over at least the lowest object
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from serlfd_cli.demos.views import register_top_view, top_view_of
from serlfd_cli.demos.views.canvas import Canvas, Style
from serlfd_cli.envs import domain_spec
from serlfd_cli.envs.robot_tasks import TABLE_X, TABLE_Y, PushSimpleTask, RemoveAndPushTask

MAP_X = (0.40, -0.40)  # top row to bottom row
MAP_Y = (0.40, -0.40)  # left column to right column
ROW_M, COL_M = 0.05, 0.025  # metres per row / column at scale 1
ABSENT_Z = -0.5  # an absent object's slot holds z = -1
OFF_TABLE_Z = -0.02
FOOTPRINT_SHARE = 0.3  # an object is drawn in the cells it covers by at least this share
FINGERTIP_OFFSET = 0.0112  # grasp target to fingertips (the env measures it: PandaRobot)

# raw-state slots (6 floats each: xyz, Euler xyz) in the order of robot_tasks' docstring
PUSH_SLOTS = ("ee", "block", "ring", "blue", "yellow", "L1", "L2")
REMOVE_SLOTS = (
    "ee",
    "cube",
    "cube_cover",
    "cylinder",
    "cylinder_cover",
    "blue",
    "yellow",
    "L1",
    "L2",
)

S_BLUE = Style(fg="bright-white", bg="blue")
S_YELLOW = Style(fg="black", bg="yellow")
S_BORDER = Style(fg="white", dim=True)
S_EE = Style(fg="bright-magenta", bold=True)
S_COVER = Style(fg="bright-white", bold=True, bg="black")
S_IN = Style(fg="bright-green", bold=True)
S_WARN = Style(fg="bright-red", bold=True)
S_LABEL = Style(bold=True)
OBJECT_STYLE = {
    "block": Style(fg="bright-red", bold=True),
    "cube": Style(fg="bright-red", bold=True),
    "ring": Style(fg="bright-green", bold=True),
    "cylinder": Style(fg="yellow", bold=True),  # orange in the simulator: the nearest ANSI colour
}
GLYPH = {"block": "#", "cube": "#", "ring": "O", "cylinder": "C"}


@dataclass
class MapObject:
    name: str
    position: np.ndarray  # xyz of its centre
    yaw: float
    half: float  # half side (square) or radius (round)
    round: bool
    top: float  # z of its top face (with a resting cover on it)
    goal: str  # "blue" | "yellow"
    goal_centre: np.ndarray
    in_goal: bool  # its goal predicate holds
    cover: str | None = None  # None: no cover; "on" | "held" | "off"
    cover_position: np.ndarray | None = None

    @property
    def glyph(self) -> str:
        return GLYPH[self.name]

    @property
    def to_go(self) -> np.ndarray:
        """(dx, dy) from the object's centre to its goal region's centre."""
        return self.goal_centre[:2] - self.position[:2]

    @property
    def off_table(self) -> bool:
        x, y, z = self.position
        return not (TABLE_X[0] <= x <= TABLE_X[1] and TABLE_Y[0] <= y <= TABLE_Y[1]) or (
            z < OFF_TABLE_Z
        )


@dataclass
class RobotScene:
    domain: str
    ee: np.ndarray
    yaw: float
    tip_z: float
    regions: dict[str, tuple[np.ndarray, str]]  # "L1"/"L2" -> (centre, colour)
    objects: list[MapObject]
    true_predicates: list[str] = field(default_factory=list)
    uncover_first: bool = False  # Remove-and-Push: the object started on the left

    @property
    def low(self) -> bool:
        """The fingertips are below the top of every object: moving sideways pushes them."""
        tops = [o.top for o in self.objects]
        return bool(tops) and self.tip_z < min(tops)

    @property
    def layout(self) -> str:
        return "blue_on_L1" if self.regions["L1"][1] == "blue" else "yellow_on_L1"


def _slots(x: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape[0] != 6 * len(names):
        raise ValueError(f"raw state has {x.shape[0]} values, expected {6 * len(names)}")
    return {name: x[6 * i : 6 * i + 6] for i, name in enumerate(names)}


def _regions(s: dict[str, np.ndarray]) -> dict[str, tuple[np.ndarray, str]]:
    out = {}
    for loc in ("L1", "L2"):
        centre = s[loc][:3]
        colour = "blue" if np.allclose(centre, s["blue"][:3]) else "yellow"
        out[loc] = (centre, colour)
    return out


# The objects of a scene, from its raw-state slots, its true predicates and the regions' centres;
# and whether an object must be uncovered first (Remove-and-Push: it started on the left).
ObjectReader = Callable[
    [dict[str, np.ndarray], dict[str, bool], dict[str, np.ndarray]], tuple[list[MapObject], bool]
]


@dataclass(frozen=True)
class TopView:
    """How one kind of robot scene is read and labelled; each domain's is registered for it
    (``register_top_view``: this module registers the paper's three robot domains' below).

    Attributes:
        slots: the raw state's 6-float slots, in order (``robot_tasks``' docstring).
        objects: reads the scene's objects (``ObjectReader``).
        legend: the line under the map.
    """

    slots: tuple[str, ...]
    objects: ObjectReader
    legend: str


def _push_objects(s, truth, centre) -> tuple[list[MapObject], bool]:
    t = PushSimpleTask
    b, r = s["block"], s["ring"]
    objects = [
        MapObject(
            "block",
            b[:3].copy(),
            float(b[5]),
            t.BLOCK_HALF[0],
            False,
            float(b[2] + t.BLOCK_HALF[2]),
            "yellow",
            centre["yellow"],
            truth["block_at_yellow"],
        ),
        MapObject(
            "ring",
            r[:3].copy(),
            float(r[5]),
            t.RING_OUTER,
            True,
            float(r[2] + t.RING_HALF_H),
            "blue",
            centre["blue"],
            truth["ring_at_blue"],
        ),
    ]
    return objects, False


def _remove_and_push_objects(s, truth, centre) -> tuple[list[MapObject], bool]:
    t = RemoveAndPushTask
    objects, uncover_first = [], False
    for name, goal in (("cube", "blue"), ("cylinder", "yellow")):
        pose, cover = s[name], s[f"{name}_cover"]
        if pose[2] < ABSENT_Z:
            continue
        if truth[f"is_get_{name}"]:
            state = "held"
        elif truth[f"is_{name}_not_opened"]:
            state = "on"
        else:
            state = "off"
        lid = 2 * t.COVER_HALF_T if state == "on" else 0.0
        objects.append(
            MapObject(
                name,
                pose[:3].copy(),
                float(pose[5]),
                t.BLOCK_HALF_W if name == "cube" else t.CYL_RADIUS,
                name == "cylinder",
                float(pose[2] + t.HALF_H + lid),
                goal,
                centre[goal],
                truth[f"is_{name}_pushedTo_{goal}"],
                cover=state,
                cover_position=cover[:3].copy(),
            )
        )
        uncover_first = truth[f"is_{name}_initially_on_left"]
    return objects, uncover_first


PUSH_VIEW = TopView(
    PUSH_SLOTS, _push_objects, "# block  O ring  X gripper low (x: raised)  b/y blue/yellow region"
)
REMOVE_AND_PUSH_VIEW = TopView(
    REMOVE_SLOTS,
    _remove_and_push_objects,
    "# cube  C cylinder  = cover  X gripper low (x: raised)  b/y blue/yellow",
)


for _domain, _view in (
    ("robot-push-simple", PUSH_VIEW),
    ("robot-push", PUSH_VIEW),
    ("robot-remove-and-push", REMOVE_AND_PUSH_VIEW),
):
    register_top_view(_domain, _view)


def top_view(domain: str) -> TopView:
    """The ``TopView`` registered for a domain (any of its names); ValueError for a domain
    without one."""
    view = top_view_of(domain_spec(domain).name)
    if view is None:
        raise ValueError(f"domain {domain!r} has no top-down map (register_top_view)")
    return view


def scene_from_observation(
    domain: str,
    x: np.ndarray,
    p: np.ndarray,
    *,
    fingertip_offset: float = FINGERTIP_OFFSET,
) -> RobotScene:
    """What the map shows, from a robot observation's raw state ``x`` and predicates ``p``."""
    names = domain_spec(domain).predicate_names
    view = top_view(domain)
    truth = {n: bool(v > 0) for n, v in zip(names, np.asarray(p).reshape(-1), strict=True)}
    s = _slots(x, view.slots)
    ee = s["ee"][:3].copy()
    scene = RobotScene(
        domain=domain,
        ee=ee,
        yaw=float(s["ee"][5]),
        tip_z=float(ee[2] - fingertip_offset),
        regions=_regions(s),
        objects=[],
        true_predicates=[n for n in names if truth[n]],
    )
    centre = {"blue": s["blue"][:3], "yellow": s["yellow"][:3]}
    scene.objects, scene.uncover_first = view.objects(s, truth, centre)
    return scene


# --------------------------------------------------------------------------------------------------
# Drawing


class MapGrid:
    """Cells of the map: row r, column c (0 at the top left) <-> table coordinates (x, y)."""

    def __init__(self, scale: int = 1):
        self.scale = int(scale)
        self.row_m = ROW_M / self.scale
        self.col_m = COL_M / self.scale
        self.rows = round((MAP_X[0] - MAP_X[1]) / self.row_m)
        self.cols = round((MAP_Y[0] - MAP_Y[1]) / self.col_m)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """The cell holding (x, y); outside the map it is clipped to the nearest edge cell."""
        r = math.floor((MAP_X[0] - x) / self.row_m)
        c = math.floor((MAP_Y[0] - y) / self.col_m)
        return min(max(r, 0), self.rows - 1), min(max(c, 0), self.cols - 1)

    def centre(self, r: int, c: int) -> tuple[float, float]:
        return MAP_X[0] - (r + 0.5) * self.row_m, MAP_Y[0] - (c + 0.5) * self.col_m

    def footprint(self, obj: MapObject) -> list[tuple[int, int]]:
        """Cells that the object covers by at least ``FOOTPRINT_SHARE`` of their area (sampled on
        a 5 x 5 grid), and always the cell of its centre."""
        x, y = float(obj.position[0]), float(obj.position[1])
        cells = {self.cell(x, y)}
        reach = obj.half * 1.5  # a square's corner reaches half * sqrt(2)
        r0, c0 = self.cell(x + reach, y + reach)
        r1, c1 = self.cell(x - reach, y - reach)
        cos, sin = math.cos(obj.yaw), math.sin(obj.yaw)
        t = (np.arange(5) + 0.5) / 5
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                px = MAP_X[0] - (r + t[:, None]) * self.row_m - x
                py = MAP_Y[0] - (c + t[None, :]) * self.col_m - y
                if obj.round:
                    inside = px * px + py * py <= obj.half * obj.half
                else:
                    u, v = cos * px + sin * py, -sin * px + cos * py
                    inside = (np.abs(u) <= obj.half) & (np.abs(v) <= obj.half)
                if inside.mean() >= FOOTPRINT_SHARE:
                    cells.add((r, c))
        return sorted(cells)


def draw_map(scene: RobotScene, scale: int = 1) -> Canvas:
    """The bordered top-down map: (rows + 2) x (cols + 2) characters."""
    g = MapGrid(scale)
    canvas = Canvas(g.cols + 2, g.rows + 2)
    # border: the far edge on top, the sides left and right, the robot's side at the bottom
    canvas.put(0, 0, "+" + "-" * g.cols + "+", S_BORDER)
    canvas.put(g.rows + 1, 0, "+" + "-" * g.cols + "+", S_BORDER)
    for r in range(1, g.rows + 1):
        canvas.put(r, 0, "|", S_BORDER)
        canvas.put(r, g.cols + 1, "|", S_BORDER)
    for text, row in ((" far edge ", 0), (" robot ", g.rows + 1)):
        canvas.put(row, 1 + (g.cols - len(text)) // 2, text, S_BORDER)

    def put(r: int, c: int, ch: str, style: Style, keep_bg: bool = True) -> None:
        canvas.put(r + 1, c + 1, ch, style, keep_bg=keep_bg)

    for loc, (centre, colour) in scene.regions.items():
        style = S_BLUE if colour == "blue" else S_YELLOW
        half = 0.05 + 1e-6
        cells = [
            (r, c)
            for r in range(g.rows)
            for c in range(g.cols)
            if abs(g.centre(r, c)[0] - centre[0]) <= half
            and abs(g.centre(r, c)[1] - centre[1]) <= half
        ]
        for r, c in cells:
            put(r, c, colour[0], style, keep_bg=False)
        if cells:
            r, c = cells[0]
            put(r, c, loc[0], style, keep_bg=False)
            put(r, c + 1, loc[1], style, keep_bg=False)
    for obj in scene.objects:
        style = OBJECT_STYLE[obj.name]
        cells = g.footprint(obj)
        for r, c in cells:
            put(r, c, obj.glyph, style)
        if obj.cover == "on" and len(cells) > 1:  # the lid on its centre, the object around it
            put(*g.cell(*obj.position[:2]), "=", S_COVER)
        elif obj.cover == "off" and obj.cover_position is not None:
            if obj.cover_position[2] > OFF_TABLE_Z:
                put(*g.cell(*obj.cover_position[:2]), "=", S_COVER)
    put(*g.cell(*scene.ee[:2]), "X" if scene.low else "x", S_EE)
    return canvas


def signed(v: float, digits: int = 3) -> str:
    """``v`` with its sign and ``digits`` decimals; what rounds to zero is +0 (never "-0.000")."""
    v = float(v)
    if round(v, digits) == 0:
        v = 0.0
    return f"{v:+.{digits}f}"


def panel_lines(scene: RobotScene, scale: int = 1) -> list[tuple[str, Style]]:
    """The numbers beside the map (drawn at ``scale``), one (text, style) per line."""
    ee = scene.ee
    g = MapGrid(scale)
    ee_cell = g.cell(*ee[:2])
    tips_cm = 100.0 * scene.tip_z
    lines: list[tuple[str, Style]] = [
        (
            f"gripper {'X' if scene.low else 'x'}  x {signed(ee[0])}  y {signed(ee[1])}  z {ee[2]:.3f}",
            S_EE,
        ),
        (
            f"  {'low' if scene.low else 'raised'}: fingertips {tips_cm:.1f} cm over the table",
            Style(),
        ),
        (f"  turned {round(math.degrees(scene.yaw)):+d} deg", Style()),
    ]
    for obj in scene.objects:
        loc = next(k for k, (_, colour) in scene.regions.items() if colour == obj.goal)
        hidden = set(g.footprint(obj)) <= {ee_cell}  # the gripper's glyph is drawn over it
        lines.append(
            (
                f"{obj.name} {obj.glyph}  x {signed(obj.position[0])}  y {signed(obj.position[1])}"
                f"  -> {obj.goal} {loc}" + ("  (under the gripper)" if hidden else ""),
                OBJECT_STYLE[obj.name],
            )
        )
        dx, dy = obj.to_go
        if obj.off_table:
            lines.append(("  OFF THE TABLE", S_WARN))
        else:
            state = "  IN" if obj.in_goal else ""
            lines.append(
                (
                    f"  to go dx {signed(dx)} dy {signed(dy)}  {math.hypot(dx, dy):.3f} m{state}",
                    S_IN if obj.in_goal else Style(),
                )
            )
        if obj.cover is not None:
            where = {
                "on": "on it" + (": take it off first" if scene.uncover_first else ""),
                "held": "held by the gripper",
                "off": "off",
            }[obj.cover]
            lines.append((f"  cover = {where}", S_COVER if obj.cover == "on" else Style()))
    l1, l2 = scene.regions["L1"][1], scene.regions["L2"][1]
    lines.append((f"regions  L1 {l1}  L2 {l2}", S_LABEL))
    return lines


def legend(domain: str) -> str:
    return top_view(domain).legend
