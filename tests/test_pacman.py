"""Pacman: rules, seeding, frames, predicates and the scripted demonstrator."""

from __future__ import annotations

import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from serlfd_cli.envs.pacman import (
    ACTION_TO_KEY,
    DOWN,
    LEFT,
    MAX_EPISODE_STEPS,
    NOOP,
    PACMAN_KEYMAP,
    PACMAN_RGB,
    RIGHT,
    SCARED_RGB,
    SCARED_STEPS,
    SMALL_CLASSIC,
    UP,
    PacmanEnv,
    PacmanGame,
    Renderer,
    find_expert_seeds,
    pacman_expert_key,
    run_expert_episode,
)
from serlfd_cli.envs.predicates import PACMAN_PREDICATES

CAPSULE_LEFT = (3, 3)  # a dead-end pocket: its only free neighbour is (3, 4)
BESIDE_CAPSULE = (3, 4)
FAR_CORNER = (1, 18)  # 21 maze steps from the left capsule


def new_game(seed: int = 0, **kw) -> PacmanGame:
    game = PacmanGame(**kw)
    game.reset(np.random.default_rng(seed))
    return game


def play(env: PacmanEnv, seed: int, actions) -> list:
    obs, info = env.reset(seed=seed)
    out = [(obs["frames"].copy(), obs["predicates"].copy(), dict(info))]
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        out.append((obs["frames"].copy(), obs["predicates"].copy(), dict(info), r, term, trunc))
        if term or trunc:
            break
    return out


def same(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if not (np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])):
            return False
        ix, iy = x[2], y[2]
        if ix.keys() != iy.keys() or not np.array_equal(ix["predicates"], iy["predicates"]):
            return False
        if any(ix[k] != iy[k] for k in ("predicate_names", "is_success", "failure")):
            return False
        if x[3:] != y[3:]:
            return False
    return True


# --- API ---------------------------------------------------------------------------------------
def test_check_env_passes():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        check_env(PacmanEnv(render_mode="rgb_array"))
        check_env(PacmanEnv())


def test_spaces_attributes_and_reset_frames():
    env = PacmanEnv(render_mode="rgb_array")
    assert env.action_space == gym.spaces.Discrete(5)
    assert env.observation_space["frames"].shape == (9, 36, 100)
    assert env.observation_space["frames"].dtype == np.uint8
    assert env.observation_space["predicates"].shape == (2,)
    assert env.observation_space["predicates"].dtype == np.float32
    assert env.ENV_VERSION == 1
    assert env.max_episode_steps == MAX_EPISODE_STEPS == 2000
    assert env.game.max_steps == 2000
    assert env.predicate_names == PACMAN_PREDICATES
    assert env.game.layout.shape == (7, 20) == (len(SMALL_CLASSIC), len(SMALL_CLASSIC[0]))
    assert env.game.layout.capsules.sum() == 2

    obs, info = env.reset(seed=1)
    assert obs in env.observation_space
    f = obs["frames"]
    assert np.array_equal(f[0:3], f[3:6]) and np.array_equal(f[3:6], f[6:9])
    assert not f[:, 35, :].any(), "the padding row is black"
    assert set(info) == {"predicates", "predicate_names", "is_success", "failure"}
    assert info["predicates"].dtype == np.float32
    assert np.array_equal(info["predicates"], obs["predicates"])
    assert info["is_success"] is False and info["failure"] is None
    big = env.render()
    assert big.shape == (140, 400, 3) and big.dtype == np.uint8
    assert PacmanEnv().render() is None


def test_frames_show_the_game_and_stack_in_order():
    env = PacmanEnv()
    obs0, _ = env.reset(seed=2)
    obs1, *_ = env.step(LEFT)
    obs2, *_ = env.step(LEFT)
    assert np.array_equal(obs2["frames"][3:6], obs1["frames"][6:9])
    assert np.array_equal(obs2["frames"][0:3], obs0["frames"][6:9])
    assert not np.array_equal(obs2["frames"][6:9], obs1["frames"][6:9])
    newest = obs2["frames"][6:9]
    r, c = env.game.pacman
    assert (r, c) == (5, 7)
    cell = newest[:, 5 * r : 5 * r + 5, 5 * c : 5 * c + 5]
    is_yellow = (cell == np.array(PACMAN_RGB, np.uint8)[:, None, None]).all(axis=0)
    assert is_yellow.sum() >= 10
    # the dot on (5, 8) was eaten: that cell is now black
    assert not newest[:, 25:30, 40:45].any()
    # a scared ghost is drawn in the scared colour
    env.game.place(scared_timer=[5])
    frame = env._obs_renderer.draw(env.game)
    gr, gc = env.game.ghost_cells[0]
    cell = frame[:, 5 * gr : 5 * gr + 5, 5 * gc : 5 * gc + 5]
    assert (cell == np.array(SCARED_RGB, np.uint8)[:, None, None]).all(axis=0).sum() >= 8


def test_incremental_board_matches_a_full_redraw():
    env = PacmanEnv()
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    for _ in range(3):
        for _ in range(60):
            obs, _, term, trunc, _ = env.step(int(rng.integers(5)))
            if term or trunc:
                break
        fresh = Renderer(env.game.layout, 5, 1).draw(env.game)
        assert np.array_equal(obs["frames"][6:9], fresh)
        assert len(env.game.eaten_cells) > 0
        env.reset()


# --- Seeding -----------------------------------------------------------------------------------
def test_same_seed_same_actions_same_episode_even_after_another_episode():
    actions = np.random.default_rng(123).integers(0, 5, size=80)
    env = PacmanEnv()
    first = play(env, 7, actions)
    play(env, 8, actions[::-1])  # an intervening episode with another seed
    env.reset()  # and an unseeded reset
    again = play(env, 7, actions)
    assert same(first, again)
    assert same(first, play(PacmanEnv(), 7, actions))


def test_seed_changes_the_ghost():
    paths = set()
    for seed in range(8):
        env = PacmanEnv()
        env.reset(seed=seed)
        path = []
        for _ in range(8):
            env.step(NOOP)
            path.append(env.game.ghost_cells[0])
        paths.add(tuple(path))
    assert len(paths) > 1


# --- Rules -------------------------------------------------------------------------------------
def test_walls_block_and_free_cells_move():
    game = new_game()
    assert game.pacman == (5, 9)
    assert game.ghost_cells == [(1, 8)]
    walls = game.layout.walls
    for cell in game.moves:
        for action, (dr, dc) in zip(
            (UP, DOWN, LEFT, RIGHT), ((-1, 0), (1, 0), (0, -1), (0, 1)), strict=True
        ):
            game.reset(np.random.default_rng(0))
            ghost = (5, 18) if cell[1] < 10 else (5, 1)
            game.place(pacman=cell, ghosts=[ghost])
            game.step(action)
            target = (cell[0] + dr, cell[1] + dc)
            assert game.pacman == (cell if walls[target] else target), (cell, action)
    game.reset(np.random.default_rng(0))
    game.step(UP)  # (4, 9) is a wall
    assert game.pacman == (5, 9)
    game.step(NOOP)
    assert game.pacman == (5, 9)


def test_capsule_scares_for_exactly_30_steps_at_half_speed():
    game = new_game(seed=4)
    game.place(pacman=BESIDE_CAPSULE, ghosts=[FAR_CORNER])
    moved, scared = [], []
    for step in range(1, 37):  # the ghost cannot reach the pocket in time
        before = game.ghost_cells[0]
        action = LEFT if step == 3 else NOOP  # eat the capsule in step 3, then sit in the pocket
        _, term, trunc = game.step(action)
        assert not term and not trunc
        moved.append(game.ghost_cells[0] != before)
        scared.append(bool(game.predicates()[1] > 0))
    assert not game.capsules[CAPSULE_LEFT]
    t = 3
    # is_eat_capsule is +1 after steps t .. t+29 and -1 afterwards
    assert scared == [False] * (t - 1) + [True] * SCARED_STEPS + [False] * (
        36 - t + 1 - SCARED_STEPS
    )
    assert SCARED_STEPS == 30
    moved = np.array(moved)
    assert moved[: t - 1].all(), "an unscared ghost moves every step"
    scared_window = moved[t - 1 : t + SCARED_STEPS]  # steps t .. t+30
    assert scared_window.sum() == 15, "half speed: 15 moves in the 30 scared steps"
    assert not scared_window[0::2].any() and scared_window[1::2].all(), "every other step"
    assert moved[t + SCARED_STEPS :].all(), "full speed again once the fright is over"


def test_a_second_capsule_restarts_the_fright():
    game = new_game()
    game.place(pacman=BESIDE_CAPSULE, ghosts=[FAR_CORNER])
    game.step(LEFT)
    assert game.scared_timer[0] == SCARED_STEPS
    game.step(NOOP)
    game.capsules[BESIDE_CAPSULE] = True  # a hand-placed capsule
    game.step(RIGHT)
    assert game.scared_timer[0] == SCARED_STEPS


def test_eating_a_scared_ghost_succeeds_with_reward_one():
    env = PacmanEnv()
    env.reset(seed=0)
    env.game.place(pacman=(5, 10), ghosts=[(5, 11)], scared_timer=[9])
    _, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc) == (1.0, True, False)
    assert info["is_success"] is True and info["failure"] is None
    assert env.game.ghost_alive == [False]
    with pytest.raises(RuntimeError):
        env.step(NOOP)


def test_eating_the_capsule_under_a_ghost_eats_the_ghost():
    env = PacmanEnv()
    env.reset(seed=0)
    env.game.place(pacman=BESIDE_CAPSULE, ghosts=[CAPSULE_LEFT])
    _, r, term, _, info = env.step(LEFT)
    assert r == 1.0 and term and info["is_success"]


def test_a_scared_ghost_walking_into_pacman_is_eaten():
    env = PacmanEnv()
    env.reset(seed=0)
    env.game.place(pacman=BESIDE_CAPSULE, ghosts=[CAPSULE_LEFT], scared_timer=[4])
    _, r, term, _, info = env.step(
        NOOP
    )  # even timer: the ghost moves, its only move is onto Pacman
    assert r == 1.0 and term and info["is_success"]


def test_meeting_an_unscared_ghost_fails():
    env = PacmanEnv()
    env.reset(seed=0)
    env.game.place(pacman=(5, 10), ghosts=[(5, 11)])
    _, r, term, trunc, info = env.step(RIGHT)  # Pacman walks into the ghost
    assert (r, term, trunc) == (0.0, True, False)
    assert info["is_success"] is False and info["failure"] == "eaten"

    env.reset(seed=0)
    env.game.place(pacman=BESIDE_CAPSULE, ghosts=[CAPSULE_LEFT])
    env.game.capsules[CAPSULE_LEFT] = False
    _, r, term, _, info = env.step(NOOP)  # the ghost walks out of the dead end into Pacman
    assert r == 0.0 and term and info["failure"] == "eaten"


def test_swapping_cells_counts_as_meeting():
    for scared, expected in ((0, "eaten"), (2, None)):
        game = new_game()
        game.place(pacman=(5, 10), ghosts=[(5, 11)], ghost_dirs=[LEFT], scared_timer=[scared])
        game.step(RIGHT)
        assert game.done and game.failure == expected and game.success == (scared > 0)


def test_truncation_at_the_step_limit():
    env = PacmanEnv(max_episode_steps=5)
    env.reset(seed=0)  # the ghost is 11 moves away from Pacman's start
    for step in range(1, 6):
        _, r, term, trunc, info = env.step(NOOP)
        assert r == 0.0 and not term
        assert trunc == (step == 5)
    assert info["failure"] == "timeout" and info["is_success"] is False
    assert PacmanEnv().max_episode_steps == 2000


# --- Predicates --------------------------------------------------------------------------------
def test_predicates_on_hand_built_situations():
    game = new_game()
    game.place(pacman=(5, 9), ghosts=[(3, 12)])  # Manhattan 2 + 3 = 5: nearby
    assert game.predicates().tolist() == [1.0, -1.0]
    game.place(ghosts=[(3, 13)])  # Manhattan 6: not nearby
    assert game.predicates().tolist() == [-1.0, -1.0]
    game.place(ghosts=[(1, 8)], scared_timer=[3])  # Manhattan 5 and scared
    assert game.predicates().tolist() == [1.0, 1.0]
    game.ghost_alive = [False]  # an eaten ghost is neither near nor scared
    assert game.predicates().tolist() == [-1.0, -1.0]
    assert game.predicates().dtype == np.float32


# --- Expert ------------------------------------------------------------------------------------
def test_expert_succeeds_in_about_18_steps():
    env = PacmanEnv()
    eps = [run_expert_episode(env, seed) for seed in range(12)]
    assert sum(e.success for e in eps) >= 10
    lengths = [e.length for e in eps if e.success]
    assert 12 <= np.mean(lengths) <= 30
    assert all(set(e.keys) <= set(PACMAN_KEYMAP) for e in eps)
    # the key stream replays the same episode
    ep = eps[0]
    env.reset(seed=ep.seed)
    for key in ep.keys:
        _, _, term, trunc, info = env.step(PACMAN_KEYMAP[key])
    assert term and info["is_success"]


def test_expert_demo_seeds_show_the_ambiguity():
    env = PacmanEnv()
    seeds = find_expert_seeds(3, env=env, max_length=25)
    assert len(seeds) == 3 == len(set(seeds))
    for seed in seeds:
        ep = run_expert_episode(env, seed)
        assert ep.success and ep.length <= 25
        assert ep.ghost_near_at_capsule is True  # ate the capsule because the ghost was near


def test_expert_key_and_keymap():
    assert PACMAN_KEYMAP == {"w": UP, "s": DOWN, "a": LEFT, "d": RIGHT, " ": NOOP}
    assert (UP, DOWN, LEFT, RIGHT, NOOP) == (0, 1, 2, 3, 4)
    assert all(PACMAN_KEYMAP[ACTION_TO_KEY[a]] == a for a in range(5))
    env = PacmanEnv()
    env.reset(seed=0)
    assert pacman_expert_key(env) in PACMAN_KEYMAP
    env.game.place(pacman=(5, 10), ghosts=[(5, 12)], scared_timer=[9])
    assert pacman_expert_key(env) == "d", "chases a scared ghost"


# --- Registration and throughput ---------------------------------------------------------------
def test_gymnasium_make():
    envs = pytest.importorskip("serlfd_cli.envs")
    if getattr(envs, "__file__", None) is None:
        pytest.skip("serlfd_cli/envs/__init__.py not written yet")
    env = gym.make("serlfd/Pacman-v0")
    assert isinstance(env.unwrapped, PacmanEnv)
    obs, info = env.reset(seed=3)
    assert obs in env.observation_space
    env.step(NOOP)
    env.close()


def test_random_play_throughput_smoke():
    env = PacmanEnv()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    n, episodes, t0 = 0, 0, time.perf_counter()
    while n < 3000:
        obs, r, term, trunc, info = env.step(int(rng.integers(5)))
        n += 1
        assert r in (0.0, 1.0)
        if term or trunc:
            episodes += 1
            env.reset()
    assert obs["frames"].dtype == np.uint8 and obs["frames"].shape == (9, 36, 100)
    assert episodes > 0
    print(f"pacman random play: {n / (time.perf_counter() - t0):.0f} steps/s")
