"""A small, seeded Pacman: grid logic (``PacmanGame``), a gymnasium env (``PacmanEnv``) and a
scripted demonstrator (``pacman_expert_key``).

The authors used the Berkeley CS188 game; it ships with no package, so this is a from-scratch
re-implementation of just what the paper needs (no Berkeley code is used).

Layout: ``SMALL_CLASSIC``, 20 x 7 cells including the outer walls, read off the authors' frame
(``shared/reference/original-pacman-frame.png``): two power capsules at (3, 3) and (3, 16), a
ghost house in the top middle, food dots everywhere else (the dots are for looks: eating them
gives no reward and does not end the episode).
Cells are ``(row, col)`` with row 0 at the top. Pacman starts at (5, 9) (bottom middle, as in the
layout); the one ghost starts at (1, 8) (top-left corner of the house). With ``num_ghosts=2`` a
second ghost starts at (1, 11).

Rules, one env step:
  1. Pacman moves (0 up, 1 down, 2 left, 3 right, 4 no-op; a move into a wall leaves him in
     place). He eats the dot or capsule on his new cell. A capsule scares every living ghost.
  2. Meeting check (same cell).
  3. Every living ghost that is not paused moves one cell: uniformly at random among its legal
     moves. As in the Berkeley rules a ghost never stops and may not reverse its direction unless
     that is its only move (a dead end); ``ghost_no_reverse=False`` allows any neighbour.
  4. Meeting check again: same cell, or Pacman and the ghost swapped cells.
  A meeting with a scared ghost eats the ghost; once every ghost is eaten the episode terminates
  with success and reward +1. A meeting with an unscared ghost eats Pacman: terminated, failure
  ``"eaten"``, reward 0. Otherwise the reward is 0; after ``max_episode_steps`` (2,000) steps the
  episode is truncated with failure ``"timeout"``.

Scared time: eating a capsule in step t scares the ghost for the rest of step t and for the 30
following steps t+1 ... t+30 (eating another capsule restarts the count). The predicate
``is_eat_capsule`` is therefore +1 in the observations after steps t ... t+29, i.e. exactly when
the next step finds the ghost scared. A scared ghost moves at half speed: it stands still in step
t (the fright) and then moves every other step, 15 moves in its 30 scared steps.

Randomness: the only random draws are the ghosts' moves, taken from the numpy Generator handed
to ``PacmanGame.reset``; ``PacmanEnv`` hands it ``self.np_random`` (seeded by ``reset(seed=...)``),
so a seed and an action sequence fix the episode exactly.

Observation: ``Dict(frames=uint8 (9, 36, 100), predicates=float32 (2,))``: the last three RGB
frames, oldest first, channels first; each frame is drawn at 5 px per cell (100 x 35) with one
black padding row at the bottom. On reset the first frame is repeated three times.
Rendering pastes precomputed sprites with numpy slicing; nothing is drawn by a plotting library.

Demonstrator: ``pacman_expert_key(env)`` returns the key (``PACMAN_KEYMAP``) a scripted expert
would press: BFS to the nearest capsule, wait beside it until the ghost is nearby (or step
``EXPERT_PATIENCE``), eat it, chase the scared ghost by BFS. ``find_expert_seeds`` picks seeds
whose expert episode succeeds with the capsule eaten while the ghost was near (the paper's
ambiguity) for the demo recorder.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from serlfd_cli.envs.predicates import PACMAN_PREDICATES, pacman_predicates
from serlfd_cli.envs.registry import DomainSpec, register_domain

Cell = tuple[int, int]

# --- Layout --------------------------------------------------------------------------------------
# '%' wall, '.' food dot, 'o' power capsule, ' ' empty floor, 'P' Pacman start, 'G' ghost starts
# (in the order they are used). Read off the authors' smallClassic frame.
SMALL_CLASSIC: tuple[str, ...] = (
    "%%%%%%%%%%%%%%%%%%%%",
    "%......%G  G%......%",
    "%.%%...%%  %%...%%.%",
    "%.%o.%........%.o%.%",
    "%.%%.%.%%%%%%.%.%%.%",
    "%........P.........%",
    "%%%%%%%%%%%%%%%%%%%%",
)

UP, DOWN, LEFT, RIGHT, NOOP = 0, 1, 2, 3, 4
ACTION_NAMES: tuple[str, ...] = ("up", "down", "left", "right", "noop")
DELTAS: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1), (0, 0))
REVERSE: tuple[int, ...] = (DOWN, UP, RIGHT, LEFT, NOOP)

PACMAN_KEYMAP: dict[str, int] = {"w": UP, "s": DOWN, "a": LEFT, "d": RIGHT, " ": NOOP}
ACTION_TO_KEY: dict[int, str] = {a: k for k, a in PACMAN_KEYMAP.items()}

SCARED_STEPS = 30
MAX_EPISODE_STEPS = 2000
OBS_CELL_PX = 5
OBS_PAD_ROWS = 1
RENDER_CELL_PX = 20
FRAME_STACK = 3


@dataclass(frozen=True)
class Layout:
    walls: np.ndarray  # (H, W) bool
    food: np.ndarray  # (H, W) bool, initial dots
    capsules: np.ndarray  # (H, W) bool, initial capsules
    pacman_start: Cell
    ghost_starts: tuple[Cell, ...]

    @property
    def shape(self) -> tuple[int, int]:
        return self.walls.shape  # type: ignore[return-value]

    @staticmethod
    def parse(rows: Sequence[str]) -> Layout:
        w = len(rows[0])
        if any(len(r) != w for r in rows):
            raise ValueError("layout rows must all have the same length")
        grid = np.array([list(r) for r in rows])
        unknown = set(np.unique(grid)) - set("%. oPG")
        if unknown:
            raise ValueError(f"unknown layout characters: {sorted(unknown)}")
        pac = [tuple(map(int, c)) for c in np.argwhere(grid == "P")]
        ghosts = [tuple(map(int, c)) for c in np.argwhere(grid == "G")]
        if len(pac) != 1 or not ghosts:
            raise ValueError("a layout needs exactly one 'P' and at least one 'G'")
        walls = grid == "%"
        if not (walls[0].all() and walls[-1].all() and walls[:, 0].all() and walls[:, -1].all()):
            raise ValueError("a layout must be closed by walls")
        return Layout(
            walls=walls,
            food=grid == ".",
            capsules=grid == "o",
            pacman_start=pac[0],  # type: ignore[arg-type]
            ghost_starts=tuple(ghosts),  # type: ignore[arg-type]
        )


# --- Game logic ----------------------------------------------------------------------------------
class PacmanGame:
    """Grid logic only. Call ``reset(rng)`` then ``step(action)`` until ``done``."""

    def __init__(
        self,
        layout: Sequence[str] = SMALL_CLASSIC,
        num_ghosts: int = 1,
        scared_steps: int = SCARED_STEPS,
        max_steps: int = MAX_EPISODE_STEPS,
        ghost_no_reverse: bool = True,
    ):
        self.layout = Layout.parse(layout)
        if not 1 <= num_ghosts <= len(self.layout.ghost_starts):
            raise ValueError(f"num_ghosts must be in [1, {len(self.layout.ghost_starts)}]")
        self.num_ghosts = num_ghosts
        self.scared_steps = int(scared_steps)
        self.max_steps = int(max_steps)
        self.ghost_no_reverse = ghost_no_reverse
        h, w = self.layout.shape
        walls = self.layout.walls
        # moves[cell] = ((action, next_cell), ...) for the four directions that are not walls
        self.moves: dict[Cell, tuple[tuple[int, Cell], ...]] = {}
        for r in range(h):
            for c in range(w):
                if walls[r, c]:
                    continue
                opts = []
                for a in (UP, DOWN, LEFT, RIGHT):
                    nr, nc = r + DELTAS[a][0], c + DELTAS[a][1]
                    if not walls[nr, nc]:
                        opts.append((a, (nr, nc)))
                self.moves[(r, c)] = tuple(opts)
        self.rng: np.random.Generator | None = None
        self.done = True
        self.episode_id = 0  # bumped by every reset (renderers redraw the board then)

    # state ---------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.food = self.layout.food.copy()
        self.capsules = self.layout.capsules.copy()
        self.pacman: Cell = self.layout.pacman_start
        self.pacman_dir: int = NOOP  # facing, for drawing; NOOP = not moved yet
        self.ghost_cells: list[Cell] = list(self.layout.ghost_starts[: self.num_ghosts])
        self.ghost_dirs: list[int] = [NOOP] * self.num_ghosts
        self.ghost_alive: list[bool] = [True] * self.num_ghosts
        # scared_timer > 0 at the start of a step: the ghost is scared during that step.
        self.scared_timer: list[int] = [0] * self.num_ghosts
        self.steps = 0
        self.done = False
        self.success = False
        self.failure: str | None = None
        self.eaten_cells: list[Cell] = []  # cells whose dot or capsule was eaten, in order
        self.episode_id += 1

    def place(
        self,
        pacman: Cell | None = None,
        ghosts: Iterable[Cell] | None = None,
        scared_timer: Iterable[int] | None = None,
        ghost_dirs: Iterable[int] | None = None,
    ) -> None:
        """Put the pieces on hand-chosen cells (tests and figures); resets the ghosts' headings."""
        if pacman is not None:
            self._check_free(pacman)
            self.pacman = (int(pacman[0]), int(pacman[1]))
        if ghosts is not None:
            cells = [(int(r), int(c)) for r, c in ghosts]
            if len(cells) != self.num_ghosts:
                raise ValueError(f"expected {self.num_ghosts} ghost cells")
            for cell in cells:
                self._check_free(cell)
            self.ghost_cells = cells
            self.ghost_dirs = [NOOP] * self.num_ghosts
        if ghost_dirs is not None:
            self.ghost_dirs = [int(d) for d in ghost_dirs]
        if scared_timer is not None:
            self.scared_timer = [int(t) for t in scared_timer]

    def _check_free(self, cell: Cell) -> None:
        if tuple(cell) not in self.moves:
            raise ValueError(f"cell {tuple(cell)} is a wall or outside the layout")

    def is_scared(self, i: int) -> bool:
        return self.ghost_alive[i] and self.scared_timer[i] > 0

    def predicates(self) -> np.ndarray:
        return pacman_predicates(
            self.pacman,
            self.ghost_cells,
            self.ghost_alive,
            [t > 0 for t in self.scared_timer],
        )

    # dynamics ------------------------------------------------------------------------------------
    def step(self, action: int) -> tuple[float, bool, bool]:
        """Advance one step; returns (reward, terminated, truncated)."""
        if self.done or self.rng is None:
            raise RuntimeError("the episode is over (or never started): call reset() first")
        action = int(action)
        if not 0 <= action <= NOOP:
            raise ValueError(f"action must be in 0..4, got {action}")
        self.steps += 1

        # 1. Pacman moves and eats.
        old_pac = self.pacman
        if action != NOOP:
            dr, dc = DELTAS[action]
            nxt = (old_pac[0] + dr, old_pac[1] + dc)
            if not self.layout.walls[nxt]:
                self.pacman = nxt
            self.pacman_dir = action
        pac = self.pacman
        if self.food[pac]:
            self.food[pac] = False
            self.eaten_cells.append(pac)
        if self.capsules[pac]:
            self.capsules[pac] = False
            self.eaten_cells.append(pac)
            for i in range(self.num_ghosts):
                if self.ghost_alive[i]:
                    # +1: the rest of this step, then scared_steps full steps.
                    self.scared_timer[i] = self.scared_steps + 1

        # 2. Meeting on Pacman's new cell.
        for i in range(self.num_ghosts):
            if self.ghost_alive[i] and self.ghost_cells[i] == pac:
                self._meet(i)
        # 3. Ghosts move; 4. meeting on the same cell or by swapping cells.
        if not self.done:
            for i in range(self.num_ghosts):
                if not self.ghost_alive[i]:
                    continue
                old_g = self.ghost_cells[i]
                t = self.scared_timer[i]
                if t > 0 and t % 2 == 1:
                    continue  # a scared ghost moves at half speed (stands still on odd timers)
                a, new_g = self._ghost_move(old_g, self.ghost_dirs[i])
                self.ghost_cells[i], self.ghost_dirs[i] = new_g, a
                # (a swap, old_g == pac, was already met in step 2; kept for clarity)
                if new_g == pac or (new_g == old_pac and old_g == pac):
                    self._meet(i)
                    if self.done and not self.success:
                        break

        for i in range(self.num_ghosts):
            if self.scared_timer[i] > 0:
                self.scared_timer[i] -= 1
        reward = 0.0
        if self.done:
            reward = 1.0 if self.success else 0.0
            return reward, True, False
        if self.steps >= self.max_steps:
            self.done = True
            self.failure = "timeout"
            return reward, False, True
        return reward, False, False

    def _ghost_move(self, cell: Cell, heading: int) -> tuple[int, Cell]:
        opts = self.moves[cell]
        if self.ghost_no_reverse and heading != NOOP and len(opts) > 1:
            back = REVERSE[heading]
            opts = tuple(o for o in opts if o[0] != back)
        assert self.rng is not None
        return opts[int(self.rng.integers(len(opts)))] if len(opts) > 1 else opts[0]

    def _meet(self, i: int) -> None:
        if self.done:
            return
        if self.scared_timer[i] > 0:
            self.ghost_alive[i] = False
            self.scared_timer[i] = 0
            if not any(self.ghost_alive):
                self.done = True
                self.success = True
        else:
            self.done = True
            self.failure = "eaten"

    # path finding (used by the expert) -----------------------------------------------------------
    def bfs(
        self, start: Cell, blocked: frozenset[Cell] | set[Cell] = frozenset()
    ) -> dict[Cell, int]:
        """Maze distances from ``start`` to every reachable free cell avoiding ``blocked``."""
        dist = {start: 0}
        queue = deque([start])
        while queue:
            cell = queue.popleft()
            d = dist[cell] + 1
            for _, nxt in self.moves[cell]:
                if nxt not in dist and nxt not in blocked:
                    dist[nxt] = d
                    queue.append(nxt)
        return dist


# --- Rendering -----------------------------------------------------------------------------------
WALL_RGB = (0, 0, 255)
FOOD_RGB = (255, 255, 255)
CAPSULE_RGB = (255, 255, 255)
PACMAN_RGB = (255, 255, 61)
GHOST_RGB = ((249, 104, 17), (229, 0, 0))
SCARED_RGB = (225, 225, 255)
EYE_RGB = (255, 255, 255)
PUPIL_RGB = (0, 0, 160)
SCARED_FACE_RGB = (255, 80, 80)


def _grid(p: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates (u right, v down) in [0, 1] for a p x p cell."""
    t = (np.arange(p) + 0.5) / p
    return np.meshgrid(t, t)


def _disc(p: int, cu: float, cv: float, r: float) -> np.ndarray:
    u, v = _grid(p)
    return (u - cu) ** 2 + (v - cv) ** 2 <= r * r + 1e-9


def _sprite(
    p: int, layers: list[tuple[np.ndarray, tuple[int, int, int]]]
) -> tuple[np.ndarray, np.ndarray]:
    """Compose (mask, colour) layers into a channels-first patch and its opacity mask."""
    rgb = np.zeros((3, p, p), np.uint8)
    mask = np.zeros((p, p), bool)
    for m, colour in layers:
        rgb[:, m] = np.array(colour, np.uint8)[:, None]
        mask |= m
    return rgb, mask


def _pacman_mask(p: int, facing: int) -> np.ndarray:
    body = _disc(p, 0.5, 0.5, 0.45)
    if facing == NOOP:
        return body
    u, v = _grid(p)
    du, dv = u - 0.5, v - 0.5
    fv, fu = DELTAS[facing]
    along = du * fu + dv * fv
    across = np.abs(du * fv - dv * fu)
    mouth = (along > 0.05) & (across <= along * np.tan(np.radians(32)))
    return body & ~mouth


def _ghost_masks(p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u, v = _grid(p)
    dome = _disc(p, 0.5, 0.5, 0.45) & (v <= 0.5)
    skirt = (np.abs(u - 0.5) <= 0.45) & (v > 0.5) & (v <= 0.95)
    feet = (v > 0.8) & ((np.floor(u * 5).astype(int) % 2) == 1)
    body = (dome | skirt) & ~feet
    eyes = _disc(p, 0.31, 0.36, 0.11) | _disc(p, 0.69, 0.36, 0.11)
    pupils = (
        (_disc(p, 0.33, 0.38, 0.05) | _disc(p, 0.71, 0.38, 0.05))
        if p >= 10
        else np.zeros_like(eyes)
    )
    return body, eyes & body, pupils & eyes


class Renderer:
    """Draws a ``PacmanGame`` as a channels-first uint8 image at ``cell_px`` pixels per cell."""

    def __init__(self, layout: Layout, cell_px: int, pad_rows: int = 0):
        p = self.p = int(cell_px)
        h, w = layout.shape
        self.layout = layout
        self.base = np.zeros((3, h * p + pad_rows, w * p), np.uint8)
        u, v = _grid(p)
        wall = (u <= 0.8) & (v <= 0.8)  # blue tiles with a black seam, like the authors' frame
        for r, c in np.argwhere(layout.walls):
            self._paste(self.base, (int(r), int(c)), *_sprite(p, [(wall, WALL_RGB)]))
        s = max(1, round(0.15 * p))
        lo = (p - s) // 2
        food = np.zeros((p, p), bool)
        food[lo : lo + s, lo : lo + s] = True
        self.food_sprite = _sprite(p, [(food, FOOD_RGB)])
        self.capsule_sprite = _sprite(p, [(_disc(p, 0.5, 0.5, 0.3), CAPSULE_RGB)])
        self.pacman_sprites = [_sprite(p, [(_pacman_mask(p, f), PACMAN_RGB)]) for f in range(5)]
        body, eyes, pupils = _ghost_masks(p)
        self.ghost_sprites = [
            _sprite(p, [(body, col), (eyes, EYE_RGB), (pupils, PUPIL_RGB)]) for col in GHOST_RGB
        ]
        self.scared_sprite = _sprite(p, [(body, SCARED_RGB), (eyes, SCARED_FACE_RGB)])
        self._drawn_episode, self._drawn_eaten = -1, 0
        self.board = self.base.copy()

    def _paste(self, img: np.ndarray, cell: Cell, rgb: np.ndarray, mask: np.ndarray) -> None:
        p = self.p
        y, x = cell[0] * p, cell[1] * p
        np.copyto(img[:, y : y + p, x : x + p], rgb, where=mask)

    def _clear(self, cell: Cell) -> None:
        p = self.p
        y, x = cell[0] * p, cell[1] * p
        self.board[:, y : y + p, x : x + p] = self.base[:, y : y + p, x : x + p]

    def _sync_board(self, game: PacmanGame) -> None:
        """Keep the static board (walls, dots, capsules) in step with the game, incrementally:
        redrawn in full on a new episode, otherwise only the cells eaten since the last draw are
        cleared (dots or capsules edited by hand show from the next reset on)."""
        if game.episode_id != self._drawn_episode:
            self.board = self.base.copy()
            for r, c in np.argwhere(game.food):
                self._paste(self.board, (int(r), int(c)), *self.food_sprite)
            for r, c in np.argwhere(game.capsules):
                self._paste(self.board, (int(r), int(c)), *self.capsule_sprite)
            self._drawn_episode, self._drawn_eaten = game.episode_id, 0
        while self._drawn_eaten < len(game.eaten_cells):
            self._clear(game.eaten_cells[self._drawn_eaten])
            self._drawn_eaten += 1

    def draw(self, game: PacmanGame) -> np.ndarray:
        self._sync_board(game)
        img = self.board.copy()
        self._paste(img, game.pacman, *self.pacman_sprites[game.pacman_dir])
        for i in range(game.num_ghosts):
            if game.ghost_alive[i]:
                sprite = (
                    self.scared_sprite if game.scared_timer[i] > 0 else self.ghost_sprites[i % 2]
                )
                self._paste(img, game.ghost_cells[i], *sprite)
        return img


# --- Gymnasium env -------------------------------------------------------------------------------
class PacmanEnv(gym.Env):
    """Pacman on smallClassic with one random ghost; see the module docstring for the rules."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    ENV_VERSION = 1

    def __init__(
        self,
        render_mode: str | None = None,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        num_ghosts: int = 1,
        ghost_no_reverse: bool = True,
        render_cell_px: int = RENDER_CELL_PX,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.max_episode_steps = int(max_episode_steps)
        self.game = PacmanGame(
            num_ghosts=num_ghosts,
            max_steps=self.max_episode_steps,
            ghost_no_reverse=ghost_no_reverse,
        )
        self.predicate_names: tuple[str, ...] = PACMAN_PREDICATES
        self._obs_renderer = Renderer(self.game.layout, OBS_CELL_PX, OBS_PAD_ROWS)
        self._big_renderer: Renderer | None = None
        self._render_cell_px = int(render_cell_px)
        _, fh, fw = self._obs_renderer.base.shape
        self.frame_shape = (3, fh, fw)
        self.observation_space = spaces.Dict(
            {
                "frames": spaces.Box(0, 255, (3 * FRAME_STACK, fh, fw), np.uint8),
                "predicates": spaces.Box(-1.0, 1.0, (len(PACMAN_PREDICATES),), np.float32),
            }
        )
        self.action_space = spaces.Discrete(5)
        self._frames: deque[np.ndarray] = deque(maxlen=FRAME_STACK)

    def _observe(self) -> tuple[dict, dict]:
        p = self.game.predicates()
        obs = {"frames": np.concatenate(self._frames, axis=0), "predicates": p}
        info = {
            "predicates": p.copy(),
            "predicate_names": self.predicate_names,
            "is_success": bool(self.game.success),
            "failure": self.game.failure,
        }
        return obs, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.game.reset(self.np_random)
        frame = self._obs_renderer.draw(self.game)
        self._frames.clear()
        for _ in range(FRAME_STACK):
            self._frames.append(frame)
        return self._observe()

    def step(self, action):
        reward, terminated, truncated = self.game.step(int(action))
        self._frames.append(self._obs_renderer.draw(self.game))
        obs, info = self._observe()
        return obs, float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._big_renderer is None:
            self._big_renderer = Renderer(self.game.layout, self._render_cell_px)
        return np.ascontiguousarray(self._big_renderer.draw(self.game).transpose(1, 2, 0))


# --- Scripted demonstrator -----------------------------------------------------------------------
# The expert waits beside a capsule for the ghost until this step, then eats it anyway. With 15
# it succeeds on every seed we tried; the ghost is nearby at the eating moment in about 60% of
# the episodes, and those episodes (the ambiguous ones the demos want) last about 17 steps.
EXPERT_PATIENCE = 15


def _first_step(game: PacmanGame, goal_dist: dict[Cell, int], blocked: set[Cell]) -> int | None:
    """The move from Pacman's cell that goes down the gradient of ``goal_dist``."""
    here = goal_dist.get(game.pacman)
    best, best_d = None, here
    for a, nxt in game.moves[game.pacman]:
        d = goal_dist.get(nxt)
        if nxt not in blocked and d is not None and (best_d is None or d < best_d):
            best, best_d = a, d
    return best


def _bfs_to(game: PacmanGame, goals: Iterable[Cell], blocked: set[Cell]) -> dict[Cell, int]:
    """Maze distance to the nearest of ``goals`` for every cell (multi-source BFS)."""
    dist: dict[Cell, int] = {}
    queue: deque[Cell] = deque()
    for g in goals:
        dist[g] = 0
        queue.append(g)
    while queue:
        cell = queue.popleft()
        for _, nxt in game.moves[cell]:
            if nxt not in dist and nxt not in blocked:
                dist[nxt] = dist[cell] + 1
                queue.append(nxt)
    return dist


def pacman_expert_action(game: PacmanGame, patience: int = EXPERT_PATIENCE) -> int:
    """The demonstrator's policy (an action index). See ``pacman_expert_key``."""
    pac = game.pacman
    alive = [i for i in range(game.num_ghosts) if game.ghost_alive[i]]
    scared = [i for i in alive if game.scared_timer[i] > 0]
    hunters = [i for i in alive if game.scared_timer[i] == 0]
    # Danger: an unscared ghost's cell and every cell it can step to next.
    danger: set[Cell] = set()
    for i in hunters:
        g = game.ghost_cells[i]
        danger.add(g)
        danger.update(nxt for _, nxt in game.moves[g])
    capsule_cells = {(int(r), int(c)) for r, c in np.argwhere(game.capsules)}
    blocked = danger - capsule_cells  # stepping onto a capsule makes every ghost scared first

    # Chase: BFS towards the nearest scared ghost that can still be reached in time.
    if scared:
        from_pac = game.bfs(pac, blocked)
        reachable = [
            game.ghost_cells[i]
            for i in scared
            if from_pac.get(game.ghost_cells[i], 10**9) <= game.scared_timer[i]
        ]
        if reachable:
            a = _first_step(game, _bfs_to(game, reachable, blocked), blocked)
            if a is not None:
                return a

    # Capsule: walk to the nearest one; wait beside it until the ghost comes near, then eat.
    if capsule_cells:
        to_caps = _bfs_to(game, capsule_cells, blocked)
        d = to_caps.get(pac)
        if d is not None:
            ghost_near = game.predicates()[0] > 0
            if d == 1 and not ghost_near and game.steps < patience and pac not in danger:
                return NOOP
            a = _first_step(game, to_caps, blocked)
            if a is not None:
                return a

    # Flee: the safe move (no-op included) that keeps Pacman farthest from the unscared ghosts.
    if not hunters:
        return NOOP
    from_ghosts = _bfs_to(game, [game.ghost_cells[i] for i in hunters], set())
    options = [(NOOP, pac)] + list(game.moves[pac])
    safe = [o for o in options if o[1] not in danger] or options
    return max(safe, key=lambda o: from_ghosts.get(o[1], 0))[0]


def pacman_expert_key(env: gym.Env, patience: int = EXPERT_PATIENCE) -> str:
    """The scripted demonstrator, as the key it would press (see ``PACMAN_KEYMAP``).

    It walks (BFS, keeping off the cells an unscared ghost can reach next) to the nearest capsule
    and stops beside it; it eats the capsule hastily as soon as the ghost is nearby
    (``is_ghost_nearby``), or at step ``patience`` at the latest, then chases the scared ghost by
    BFS and eats it. This reproduces the paper's demo ambiguity: in the demos the capsule is eaten
    exactly when the ghost is near.
    """
    game: PacmanGame = env.unwrapped.game  # type: ignore[attr-defined]
    return ACTION_TO_KEY[pacman_expert_action(game, patience)]


@dataclass
class ExpertEpisode:
    seed: int
    success: bool
    length: int
    failure: str | None
    keys: str
    capsule_step: int | None  # the step in which the first capsule was eaten
    ghost_near_at_capsule: bool | None  # is_ghost_nearby just before that step


def run_expert_episode(env: gym.Env, seed: int, patience: int = EXPERT_PATIENCE) -> ExpertEpisode:
    """Play one episode with the scripted demonstrator from ``reset(seed=seed)``."""
    _, info = env.reset(seed=seed)
    keys: list[str] = []
    capsule_step, near = None, None
    while True:
        before = info["predicates"]
        key = pacman_expert_key(env, patience)
        keys.append(key)
        _, _, terminated, truncated, info = env.step(PACMAN_KEYMAP[key])
        if capsule_step is None and info["predicates"][1] > 0 and before[1] < 0:
            capsule_step, near = len(keys), bool(before[0] > 0)
        if terminated or truncated:
            break
    return ExpertEpisode(
        seed,
        bool(info["is_success"]),
        len(keys),
        info["failure"],
        "".join(keys),
        capsule_step,
        near,
    )


def find_expert_seeds(
    n: int,
    start: int = 0,
    max_tries: int = 1000,
    env: gym.Env | None = None,
    require_ghost_nearby: bool = True,
    max_length: int | None = None,
    patience: int = EXPERT_PATIENCE,
) -> list[int]:
    """The first ``n`` seeds from ``start`` on which the demonstrator succeeds, for the demo
    recorder. ``require_ghost_nearby`` keeps only episodes in which the capsule was eaten while
    the ghost was nearby (the paper's ambiguity); ``max_length`` drops longer successes."""
    env = env if env is not None else PacmanEnv()
    seeds: list[int] = []
    for seed in range(start, start + max_tries):
        ep = run_expert_episode(env, seed, patience)
        if not ep.success or (require_ghost_nearby and not ep.ghost_near_at_capsule):
            continue
        if max_length is not None and ep.length > max_length:
            continue
        seeds.append(seed)
        if len(seeds) == n:
            return seeds
    raise RuntimeError(
        f"only {len(seeds)} of {n} expert demos found in seeds {start}..{start + max_tries - 1}"
    )


def capsule_eaten_with_ghost_near(collector) -> bool:
    """Which scripted Pacman episodes become demonstrations: a success in which the capsule was
    eaten while the ghost was near (the paper's Sec. 4.2: the demonstrator eats it hastily because the ghost
    happens to be near). An episode where the expert ran out of patience and ate it with the
    ghost far away is skipped like a failure."""
    if not collector.success:
        return False
    p = np.stack(collector.ps)  # p[0] at reset, p[t] after step t
    eaten = np.flatnonzero(p[:, 1] > 0)  # is_eat_capsule
    return eaten.size > 0 and eaten[0] > 0 and bool(p[eaten[0] - 1, 0] > 0)  # ghost near before


register_domain(
    DomainSpec(
        name="pacman",
        env_id="serlfd/Pacman-v0",
        entry_point="serlfd_cli.envs.pacman:PacmanEnv",  # a name: Minari stores env specs
        predicate_names=PACMAN_PREDICATES,
        action_space=spaces.Discrete(len(ACTION_NAMES)),
        max_episode_steps=MAX_EPISODE_STEPS,
        title="Pacman",
        state_shape=(3 * FRAME_STACK, 36, 100),
        state_dtype="uint8",
        keymap=PACMAN_KEYMAP,
        expert=pacman_expert_key,
        demo_filter=capsule_eaten_with_ghost_near,
        score_digits=2,  # an episode scores 0 or 1
        paper_panels={"sql": None},  # Fig. 3's last panel; the paper gives no table row
        paper_demos=5,
    )
)
