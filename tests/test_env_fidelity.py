"""The authors' settings as env options (issue 29): off by default, each one reaches the env, the
authors' reward pays what their code pays, and the waypoint pusher of scripts/env_fidelity.py."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from serlfd_cli.envs import make_env
from serlfd_cli.envs.fidelity import AUTHORS_FACTORS, FACTORS, authors_task_options
from serlfd_cli.envs.robot_tasks import TABLE_X

ROOT = Path(__file__).resolve().parents[1]


def _rollout(env, seed=3, steps=6):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(steps):
        obs, r, *_ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        out += [obs, np.float32(r)]
    return out


def test_default_options_change_nothing():
    """Options at their default values give the same trajectory, bit for bit, as no options."""
    plain = make_env("robot-push")
    same = make_env(
        "robot-push",
        task_options={
            "REWARD_MODE": "signed",
            "START_JITTER": 0.015,
            "TABLE_X": TABLE_X,
            "OBJECT_MASS": 0.1,
            "substeps": 20,
        },
    )
    try:
        for a, b in zip(_rollout(plain), _rollout(same), strict=True):
            assert np.array_equal(a, b)
    finally:
        plain.close()
        same.close()


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="unknown task option"):
        make_env("robot-push", task_options={"start_jitter": 0.0})
    with pytest.raises(ValueError, match="REWARD_MODE"):
        make_env("robot-push", task_options={"REWARD_MODE": "dense"})
    with pytest.raises(ValueError, match="authors' settings exist"):
        authors_task_options("remove-and-push")
    with pytest.raises(ValueError, match="unknown factor"):
        authors_task_options("push", ["friction"])
    assert authors_task_options("robot-push", ["reward"]) == {"REWARD_MODE": "authors"}
    assert set(authors_task_options("push")) == {k for f in FACTORS for k in AUTHORS_FACTORS[f]}


@pytest.fixture(scope="module")
def authors_env():
    env = make_env("robot-push-simple", task_options=authors_task_options("push-simple"))
    yield env
    env.close()


def test_every_factor_reaches_the_env(authors_env):
    u = authors_env.unwrapped
    authors_env.reset(seed=0)
    task, robot = u.task, u.robot
    assert u.sim.substeps == 240 and robot.ee_step == 0.2  # control
    assert robot.workspace_high[2] == 0.03  # table_height
    pos = task.object_positions()  # start: fixed, 0.20 m from the regions' centres
    assert np.allclose(pos["block"][:2], (-0.10, -0.10)) and np.allclose(
        pos["ring"][:2], (-0.1, 0.1)
    )
    assert task.REWARD_MODE == "authors"  # reward
    assert task.off_table((0.19, 0.0, 0.05)) and not task.off_table((0.17, 0.0, 0.05))  # table edge
    mass, friction = pb.getDynamicsInfo(task.block, -1, physicsClientId=u.sim.cid)[:2]
    aabb = np.array(pb.getAABB(task.block, physicsClientId=u.sim.cid))
    assert (mass, friction) == (pytest.approx(0.2), pytest.approx(0.5))  # objects
    assert np.allclose(aabb[1] - aabb[0], (0.08, 0.08, 0.10), atol=0.005)
    assert pb.getDynamicsInfo(task.table, -1, physicsClientId=u.sim.cid)[1] == pytest.approx(0.5)


def test_authors_reward(authors_env):
    """pushing_env_fetch.py:582-603: pay 100 x each new low of the summed distance, 25 when more
    objects are in than ever before, 50 (alone) on success; never negative."""
    u = authors_env.unwrapped
    authors_env.reset(seed=0)
    task = u.task
    t = task.targets()

    def place(block_x, ring_x):
        z_b, z_r = task.BLOCK_HALF[2], task.RING_HALF_H
        task.sim.set_pose(task.block, [block_x, t["block"][1], z_b])
        task.sim.set_pose(task.ring, [ring_x, t["ring"][1], z_r])
        task.observe()
        return task.evaluate()

    x0 = -0.10
    assert place(x0 + 0.05, x0)[0] == pytest.approx(5.0)  # block 5 cm closer: a new low
    assert place(x0, x0)[0] == 0.0  # back again: no penalty
    assert place(x0 + 0.03, x0)[0] == 0.0  # closer, but not below the low
    assert place(x0 + 0.05, x0 + 0.02)[0] == pytest.approx(2.0)  # the ring: 2 cm below the low
    reward, success, _ = place(0.10, x0 + 0.02)  # the block enters its region
    assert (reward, success) == (25.0, False)
    # the 25 did not move the low (0.33): this step pays the block's last 15 cm and the ring's 3
    assert place(0.10, x0 + 0.05)[0] == pytest.approx(18.0)
    reward, success, failure = place(0.10, 0.10)
    assert (reward, success, failure) == (50.0, True, None)


def _load_script():
    spec = importlib.util.spec_from_file_location("env_fidelity", ROOT / "scripts/env_fidelity.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["env_fidelity"] = module
    spec.loader.exec_module(module)
    return module


def test_waypoint_pusher_on_a_point_world():
    """The pusher's logic, on a world where the gripper moves exactly as asked and an object moves
    with it when the gripper would enter it along the push axis."""
    ef = _load_script()

    class Points(ef.PushWorld):
        max_step, gap = 0.06, 0.02

        def __init__(self):
            self.ee = np.array([-0.16, 0.0])
            self.obj = {"ring": np.array([-0.06, 0.10]), "block": np.array([-0.06, -0.10])}
            self.goal = {"ring": np.array([0.10, 0.10]), "block": np.array([0.10, -0.10])}
            self.moves = 0

        def ee_xy(self):
            return self.ee.copy()

        def objects(self):
            return [("ring", 0.04), ("block", 0.025)]

        def obj_xy(self, name):
            return self.obj[name].copy()

        def target_xy(self, name):
            return self.goal[name]

        def move(self, dxy):
            prev, self.ee = self.ee, self.ee + dxy
            for name, half in self.objects():
                o = self.obj[name]  # pushed along +x by a gripper coming from behind it
                if abs(o[1] - self.ee[1]) < half and prev[0] < o[0] < self.ee[0] + half + self.gap:
                    o[0] = self.ee[0] + half + self.gap
            self.moves += 1
            return self.moves >= 50

    world = Points()
    ef.waypoint_push(world)
    for name in ("ring", "block"):
        assert np.all(np.abs(world.obj[name] - world.goal[name]) < 0.03), name


# --- train.env_options: the recipe field that trains on them ----------------------------------------


def test_env_options_field_is_checked_and_leaves_the_digest_alone():
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.recipes import load_recipe, recipe_path

    path = recipe_path("robot-push-simple", "td3")
    plain = load_recipe(path, profile="quick")
    assert load_recipe(path, profile="quick", overrides=["train.env_options=[]"]).digest() == (
        plain.digest()
    )
    chosen = load_recipe(path, profile="quick", overrides=["train.env_options=[reward]"])
    assert chosen.train.env_options == ("reward",) and chosen.digest() != plain.digest()
    with pytest.raises(SerlfdError, match="unknown env option 'rewards'"):
        load_recipe(path, overrides=["train.env_options=[rewards]"])
    with pytest.raises(SerlfdError, match="robot-push-simple and robot-push"):
        load_recipe(
            recipe_path("robot-remove-and-push", "td3"), overrides=["train.env_options=[reward]"]
        )


def test_training_on_the_authors_reward_relabels_the_demonstrations(tmp_path):
    """With the reward alone the demonstrations replay step for step and are paid the authors'
    reward (50 on success, not 127 in all); with the control factor they no longer succeed and the
    run is refused before it trains, naming the field."""
    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    path, rlfd = recipe_path("robot-push-simple", "td3"), get_variant("rlfd")
    sets = ["tracking.rerun_every=0"]
    ours = Trainer(load_recipe(path, profile="smoke", overrides=sets), rlfd, 1)
    recipe = load_recipe(path, profile="smoke", overrides=[*sets, "train.env_options=[reward]"])
    theirs = Trainer(recipe, rlfd, 1)
    assert len(theirs.demos) == len(ours.demos)
    for mine, relabelled in zip(ours.demos, theirs.demos, strict=True):
        np.testing.assert_array_equal(relabelled.x, mine.x)
        np.testing.assert_array_equal(relabelled.a, mine.a)
        assert relabelled.r[-1] == 50.0 and mine.r.sum() > 120 > relabelled.r.sum() > 90
    assert theirs.env.unwrapped.task.REWARD_MODE == "authors"  # the training env has it too
    assert ours.env.unwrapped.task.REWARD_MODE == "signed"
    with pytest.raises(SerlfdError) as err:
        control = load_recipe(
            path, profile="smoke", overrides=[*sets, "train.env_options=[control]"]
        )
        Trainer(control, rlfd, 1)
    assert err.value.field == "train.env_options" and "does not succeed" in err.value.message
