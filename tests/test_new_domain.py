"""A domain the package has never heard of, defined entirely here: register it, write two
demonstrations, and train, list and plot it through the CLI without touching ``serlfd_cli/``.

Point-Colour: a point on the square [-1, 1]^2 must reach the region of one colour (blue); four
regions, four predicates ``at_<colour>``. The demonstrations walk straight to blue.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import yaml

from serlfd_cli.demos.format import DemoMeta, Trajectory, load_demos, save_trajectory
from serlfd_cli.envs import DOMAINS, DomainSpec, make_env, register_domain, split_observation
from serlfd_cli.envs.registry import unregister_domain

COLOURS = ("red", "green", "blue", "yellow")
CENTRES = np.array([[-0.6, -0.6], [0.6, -0.6], [-0.6, 0.6], [0.6, 0.6]], np.float32)
GOAL = COLOURS.index("blue")
RADIUS, SPEED, STEPS = 0.3, 0.25, 12
KEYMAP = {
    "w": np.array([0.0, 1.0], np.float32),
    "s": np.array([0.0, -1.0], np.float32),
    "a": np.array([-1.0, 0.0], np.float32),
    "d": np.array([1.0, 0.0], np.float32),
}


class PointColourEnv(gym.Env):
    """Observation [x, y, p_red, p_green, p_blue, p_yellow]; action a velocity in [-1, 1]^2."""

    metadata = {"render_modes": ["rgb_array"]}
    ENV_VERSION = 1
    predicate_names = tuple(f"at_{c}" for c in COLOURS)

    def __init__(self, render_mode: str | None = None, max_episode_steps: int = STEPS):
        self.render_mode, self.max_episode_steps = render_mode, max_episode_steps
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _predicates(self) -> np.ndarray:
        inside = np.linalg.norm(CENTRES - self.pos, axis=1) < RADIUS
        return np.where(inside, 1.0, -1.0).astype(np.float32)

    def _obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self._predicates()]).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.2, 0.2, 2).astype(np.float32)
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        move = SPEED * np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        self.pos = np.clip(self.pos + move, -1.0, 1.0).astype(np.float32)
        self.steps += 1
        success = bool(self._predicates()[GOAL] > 0)
        truncated = not success and self.steps >= self.max_episode_steps
        return self._obs(), float(success), success, truncated, {"is_success": success}

    def render(self) -> np.ndarray:
        frame = np.zeros((8, 8, 3), np.uint8)
        col, row = ((self.pos + 1.0) * 3.5).astype(int)
        frame[7 - row, col] = 255
        return frame


def expert_key(env) -> str:
    """Towards blue along the axis with the larger gap."""
    gap = CENTRES[GOAL] - env.unwrapped.pos
    axis = int(np.argmax(np.abs(gap)))
    return ("d" if gap[0] > 0 else "a") if axis == 0 else ("w" if gap[1] > 0 else "s")


def probe_states(name: str) -> tuple[np.ndarray, np.ndarray]:
    env = make_env(name)
    obs = [env.reset(seed=s)[0] for s in range(4)]
    x, p = zip(*(split_observation(o, len(COLOURS)) for o in obs), strict=True)
    return np.stack(x), np.stack(p)


POINT = DomainSpec(
    name="point-colour",
    env_id="test/PointColour-v0",
    entry_point=PointColourEnv,
    predicate_names=PointColourEnv.predicate_names,
    action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
    max_episode_steps=STEPS,
    title="Point-Colour",
    keymap=KEYMAP,
    expert=expert_key,
    explanation_keys=(("at_blue", ("at_red", "at_yellow")),),
    probe_states=probe_states,
)

RECIPE = {
    "domain": "point-colour",
    "agent": "td3",
    "td3": {"hidden": [16, 16]},
    "senet": {"hidden": [16]},
    "profiles": {
        "smoke": {
            "tracking.rerun_every": 2,
            "tracking.checkpoint_every": 1,
            "train.episodes": 3,
            "train.batch_size": 8,
            "train.updates_per_step": 1,
            "train.pretrain_steps": 4,
            "train.initial_random_steps": 20,
            "replay.capacity": 500,
            "senet.success_capacity": 500,
            "senet.failure_capacity": 500,
            "senet.batch_size": 8,
        }
    },
}


@pytest.fixture
def point_domain():
    register_domain(POINT)
    yield POINT
    unregister_domain(POINT.name)


def record_demo(env, seed: int) -> Trajectory:
    obs, _ = env.reset(seed=seed)
    steps, keys = [], []
    while True:
        key = expert_key(env)
        obs2, r, terminated, truncated, info = env.step(KEYMAP[key])
        steps.append((obs, KEYMAP[key], r, obs2, terminated, truncated))
        keys.append(key)
        obs = obs2
        if terminated or truncated:
            break
    o, a, r, o2, term, trunc = (np.array(v) for v in zip(*steps, strict=True))
    meta = DemoMeta(
        domain=POINT.name,
        env_id=POINT.env_id,
        env_version=PointColourEnv.ENV_VERSION,
        predicate_names=POINT.predicate_names,
        colour_layout=None,
        seed=seed,
        collected_by="scripted-keys",
        keys=tuple(keys),
        success=bool(info["is_success"]),
    )
    return Trajectory(
        x=o[:, :2].astype(np.float32),
        p=o[:, 2:].astype(np.float32),
        a=a.astype(np.float32),
        r=r.astype(np.float32),
        x2=o2[:, :2].astype(np.float32),
        p2=o2[:, 2:].astype(np.float32),
        terminated=term.astype(bool),
        truncated=trunc.astype(bool),
        meta=meta,
    )


def test_a_domain_defined_in_a_test_trains_lists_and_plots(tmp_path, point_domain, cli):
    assert DOMAINS["point-colour"] is point_domain
    env = make_env("point-colour")
    demos = tmp_path / "demos" / "point-colour"
    for i, seed in enumerate((0, 1)):
        traj = record_demo(env, seed)
        assert traj.success
        save_trajectory(traj, demos / f"ep_{i:03d}.npz")
    assert len(load_demos(demos)) == 2
    recipe = tmp_path / "point-colour_td3.yaml"
    recipe.write_text(yaml.safe_dump(RECIPE))
    results = tmp_path / "results"

    trained = cli(
        *("train", "--domain", "point-colour", "--agent", "td3", "--profile", "smoke"),
        *("--recipe", recipe, "--demos", demos, "--results", results),
    )
    assert trained.exit_code == 0, (trained.output, trained.exception)

    listed = cli("runs", "--results", results, "--format", "csv")
    assert listed.exit_code == 0, (listed.output, listed.exception)
    row = next(line for line in listed.output.splitlines() if "point-colour" in line)
    assert ",td3," in row and ",FINISHED," in row

    out = tmp_path / "curves"
    plotted = cli("plot", "curves", "--results", results, "--out", out, "--no-log-to-mlflow")
    assert plotted.exit_code == 0, (plotted.output, plotted.exception)
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_an_agent_that_does_not_fit_the_domain_is_refused(tmp_path, point_domain):
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.recipes import load_recipe

    recipe = tmp_path / "point-colour_sql.yaml"
    recipe.write_text(yaml.safe_dump({**RECIPE, "agent": "sql", "td3": None}))
    with pytest.raises(SerlfdError, match="agent 'sql' does not fit domain 'point-colour'"):
        load_recipe(recipe, profile="smoke")
