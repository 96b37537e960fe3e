"""The three robot domains: gymnasium API, determinism, rewards, failures, covers, the expert."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from serlfd_cli.envs import predicates as P
from serlfd_cli.envs.robot_env import ROBOT_KEYMAP, RobotEnv
from serlfd_cli.envs.robot_expert import robot_expert_key
from serlfd_cli.envs.robot_tasks import ABSENT_POSE, TABLE_Y

IDS = {
    "push-simple": "serlfd/RobotPushSimple-v0",
    "push": "serlfd/RobotPush-v0",
    "remove-and-push": "serlfd/RobotRemoveAndPush-v0",
}
N_PRED = {"push-simple": 6, "push": 10, "remove-and-push": 20}
RAW = {"push-simple": 42, "push": 42, "remove-and-push": 54}
ZERO = np.zeros(4, dtype=np.float32)


@pytest.fixture(scope="module")
def envs():
    made = {task: RobotEnv(task) for task in IDS}
    yield made
    for env in made.values():
        env.close()


def _names(info):
    return {n for n, v in zip(info["predicate_names"], info["predicates"], strict=True) if v > 0}


# --- API -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", list(IDS))
def test_check_env_on_registered_ids(task):
    from serlfd_cli.envs import make_env

    env = make_env(IDS[task])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env.unwrapped, skip_render_check=True)
        u = env.unwrapped
        assert u.ENV_VERSION == 1
        assert u.max_episode_steps == 50
        assert len(u.predicate_names) == N_PRED[task]
        assert u.colour_layout in ("blue_on_L1", "yellow_on_L1")
    finally:
        env.close()


@pytest.mark.parametrize("task", list(IDS))
def test_observation_layout_and_info(envs, task):
    env = envs[task]
    obs, info = env.reset(seed=1, options={"colour_layout": "blue_on_L1"})
    assert obs.dtype == np.float32 and obs.shape == (RAW[task] + N_PRED[task],)
    assert env.observation_space.contains(obs)
    assert set(info) >= {"predicates", "predicate_names", "is_success", "failure"}
    assert info["predicates"].dtype == np.float32
    assert np.array_equal(obs[-N_PRED[task] :], info["predicates"])
    assert info["predicate_names"] == env.predicate_names
    assert info["is_success"] is False and info["failure"] is None
    # the end effector starts pointing down at the home position
    ee_pos, _ = env.robot.ee_position_yaw()
    assert np.allclose(obs[:3], ee_pos, atol=1e-6)
    assert np.allclose(obs[3:5], 0.0, atol=0.01)
    # the last four slots of the raw state: blue, yellow, L1, L2 (blue on L1 here)
    regions = obs[RAW[task] - 24 : RAW[task]].reshape(4, 6)
    assert np.allclose(regions[0], regions[2]) and np.allclose(regions[1], regions[3])
    obs, _ = env.reset(seed=1, options={"colour_layout": "yellow_on_L1"})
    regions = obs[RAW[task] - 24 : RAW[task]].reshape(4, 6)
    assert np.allclose(regions[0], regions[3]) and np.allclose(regions[1], regions[2])


def _layouts(env, seeds, **options):
    seen = set()
    for s in seeds:
        env.reset(seed=s, options=options or None)
        seen.add(env.colour_layout)
    return seen


def test_colour_layouts(envs):
    assert _layouts(envs["push-simple"], range(8)) == {"blue_on_L1"}
    for task in ("push", "remove-and-push"):
        assert _layouts(envs[task], range(12)) == {"blue_on_L1", "yellow_on_L1"}, task
        assert _layouts(envs[task], range(6), colour_layout="yellow_on_L1") == {"yellow_on_L1"}
    # the object and its side are drawn at random too (Remove-and-Push)
    kinds, sides = set(), set()
    for s in range(12):
        envs["remove-and-push"].reset(seed=s)
        kinds.add(envs["remove-and-push"].task.kind)
        sides.add(envs["remove-and-push"].task.needs_uncovering)
    assert kinds == {"block", "cylinder"} and sides == {True, False}
    with pytest.raises(ValueError):
        envs["push"].reset(seed=0, options={"colour_layout": "green_on_L1"})


def test_remove_and_push_absent_object_sentinel(envs):
    env = envs["remove-and-push"]
    # raw-state slots after the end effector: cube, cube cover, cylinder, cylinder cover
    for kind, absent_slots, absent in (("block", (2, 3), "cylinder"), ("cylinder", (0, 1), "cube")):
        obs, info = env.reset(seed=4, options={"object": kind})
        slots = obs[6:30].reshape(4, 6)
        for i in range(4):
            assert np.allclose(slots[i], ABSENT_POSE) == (i in absent_slots), (kind, i)
        assert not any(absent in n for n in _names(info))
        present = "cube" if kind == "block" else "cylinder"
        assert f"is_{present}_not_opened" in _names(info)


def test_step_after_episode_end_raises(envs):
    env = envs["push-simple"]
    env.reset(seed=0)
    for t in range(50):
        _, _, terminated, truncated, info = env.step(ZERO)
        assert not terminated
        assert truncated == (t == 49)
    assert info["failure"] == "timeout" and not info["is_success"]
    with pytest.raises(RuntimeError):
        env.step(ZERO)


# --- determinism -----------------------------------------------------------------------------------
@pytest.mark.parametrize("task", list(IDS))
def test_same_seed_same_actions_same_observations(envs, task):
    env = envs[task]

    def episode(seed, actions=None):
        obs, _ = env.reset(seed=seed)
        out, used = [obs], []
        rng = np.random.default_rng(seed)
        for t in range(20):
            if actions is not None:
                a = actions[t]
            elif t < 8:  # the expert's keys reach the objects (and take a cover)
                a = ROBOT_KEYMAP[robot_expert_key(env)]
            else:
                a = rng.uniform(-1, 1, 4).astype(np.float32)
            used.append(a)
            obs, _, terminated, truncated, _ = env.step(a)
            out.append(obs)
            if terminated or truncated:
                break
        return np.stack(out), used

    first, actions = episode(11)
    episode(12)  # a different episode in between
    again, _ = episode(11, actions)
    assert first.shape == again.shape
    assert np.array_equal(first, again)
    fresh = RobotEnv(task)
    try:
        env_backup, env = env, fresh
        replay, _ = episode(11, actions)
        env = env_backup
    finally:
        fresh.close()
    assert np.array_equal(first, replay)


# --- robot -----------------------------------------------------------------------------------------
def test_arm_respects_workspace_and_joint_limits(envs):
    env = envs["push-simple"]
    env.reset(seed=0)
    robot = env.robot
    for key in "ffffff" + "wwwwwwwwww" + "aaaaaaaaaa" + "qqqqqqqq" + "ssssssssssssssss":
        _, _, terminated, truncated, _ = env.step(ROBOT_KEYMAP[key])
        if terminated or truncated:
            env.reset(seed=0)
        q = robot.joint_positions()
        assert np.all(q >= np.array(robot.lower) - 0.02) and np.all(
            q <= np.array(robot.upper) + 0.02
        )
        pos, yaw = robot.ee_position_yaw()
        assert pos[2] >= robot.workspace_low[2] - 0.012
        assert abs(yaw - robot.home_yaw) <= robot.yaw_limit + 0.1
        # the fingertips never go into the table
        assert pos[2] - robot.fingertip_offset > -0.002


def test_action_scale(envs):
    env = envs["push-simple"]
    env.reset(seed=0)
    start, _ = env.robot.ee_position_yaw()
    env.step(ROBOT_KEYMAP["a"])
    moved, _ = env.robot.ee_position_yaw()
    dy = moved[1] - start[1]
    assert 0.6 * env.robot.ee_step < dy <= 1.05 * env.robot.ee_step
    assert abs(moved[0] - start[0]) < 0.01 and abs(moved[2] - start[2]) < 0.01


# --- rewards, success, failure ------------------------------------------------------------------------
def test_push_reward_is_signed_distance_plus_bonuses(envs):
    env = envs["push-simple"]
    env.reset(seed=0)
    task = env.task
    yellow = task.yellow_centre
    block_z = task.BLOCK_HALF[2]
    start = np.array(task.block_pose[0])
    d0 = np.hypot(*(start[:2] - yellow[:2]))
    toward = start[:2] + 0.03 * (yellow[:2] - start[:2]) / d0
    env.sim.set_pose(task.block, [*toward, block_z])
    _, r, *_ = env.step(ZERO)
    assert r == pytest.approx(3.0, abs=0.2)
    env.sim.set_pose(task.block, [*start[:2], block_z])
    _, r, *_ = env.step(ZERO)
    assert r == pytest.approx(-3.0, abs=0.2)  # moving away costs the same
    # entering the target region: +25 once
    env.sim.set_pose(task.block, [yellow[0], yellow[1], block_z])
    _, r, terminated, _, info = env.step(ZERO)
    d_in = 100 * (np.hypot(*(start[:2] - yellow[:2])))
    assert r == pytest.approx(25.0 + d_in, abs=0.5)
    assert "block_at_yellow" in _names(info) and not terminated
    env.sim.set_pose(task.block, [*start[:2], block_z])
    _, r, *_ = env.step(ZERO)
    env.sim.set_pose(task.block, [yellow[0], yellow[1], block_z])
    _, r, *_ = env.step(ZERO)
    assert r == pytest.approx(d_in, abs=0.5)  # no second +25
    # both in: +25 for the ring, +50 for success, terminated
    blue = task.blue_centre
    ring0 = np.array(task.ring_pose[0])
    env.sim.set_pose(task.ring, [blue[0], blue[1], task.RING_HALF_H])
    _, r, terminated, truncated, info = env.step(ZERO)
    d_ring = 100 * np.hypot(*(ring0[:2] - blue[:2]))
    assert r == pytest.approx(d_ring + 25.0 + 50.0, abs=0.5)
    assert terminated and not truncated and info["is_success"] and info["failure"] is None


@pytest.mark.parametrize("task", list(IDS))
def test_off_table_failure(envs, task):
    env = envs[task]
    env.reset(seed=2)
    t = env.task
    body = t.block if task != "remove-and-push" else t.objects[t.kind].body
    env.sim.set_pose(body, [0.0, TABLE_Y[1] + 0.05, 0.02])
    _, r, terminated, truncated, info = env.step(ZERO)
    assert terminated and not truncated
    assert info["failure"] == "off_table" and not info["is_success"]


def test_cover_must_come_off_for_a_left_start(envs):
    env = envs["remove-and-push"]
    opts = {"colour_layout": "blue_on_L1", "object": "block", "side": "left"}
    _, info = env.reset(seed=5, options=opts)
    assert {"is_cube_initially_on_left", "is_cube_not_opened"} <= _names(info)
    task = env.task
    obj = task.objects["block"]
    blue = task.blue_centre

    def into_blue():
        env.sim.set_pose(obj.body, [blue[0], blue[1], obj.half_height])
        if not task.cover_taken:
            env.sim.set_pose(
                obj.cover, [blue[0], blue[1], 2 * obj.half_height + obj.cover_half_thickness]
            )

    into_blue()
    _, r, terminated, _, info = env.step(ZERO)
    assert "is_cube_pushedTo_blue" in _names(info)
    assert r == 0.0 and not terminated and not info["is_success"]  # still covered

    _, info = env.reset(seed=5, options=opts)
    _, _, _, _, info = env.step(ROBOT_KEYMAP["f"])  # press down onto the cover from home
    assert "is_get_cube" in _names(info) and "is_cube_not_opened" not in _names(info)
    into_blue()
    _, r, terminated, _, info = env.step(ZERO)
    assert r == 50.0 and terminated and info["is_success"]

    # a right start needs no uncovering; a wrong colour is no success
    _, info = env.reset(seed=5, options={**opts, "side": "right"})
    assert "is_cube_initially_on_right" in _names(info)
    yellow = task.yellow_centre
    env.sim.set_pose(obj.body, [yellow[0], yellow[1], obj.half_height])
    env.sim.set_pose(
        obj.cover, [yellow[0], yellow[1], 2 * obj.half_height + obj.cover_half_thickness]
    )
    _, r, terminated, _, info = env.step(ZERO)
    assert r == 0.0 and not terminated
    into_blue()
    _, r, terminated, _, info = env.step(ZERO)
    assert r == 50.0 and terminated and info["is_success"]


def test_env_predicates_follow_the_rules(envs):
    env = envs["push"]
    env.reset(seed=3, options={"colour_layout": "yellow_on_L1"})
    task = env.task
    env.sim.set_pose(task.block, [*P.REGION_HALF_SIZE * np.array([0.5, 0.5]) + task.L1[:2], 0.02])
    _, _, _, _, info = env.step(ZERO)
    assert {"is_block_pushed", "block_at_yellow", "block_at_L1"} <= _names(info)
    assert not {"block_at_blue", "block_at_L2", "is_ring_pushed"} & _names(info)


# --- rendering -------------------------------------------------------------------------------------
def test_rgb_array_render():
    env = RobotEnv("push", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        assert np.sum((b > 150) & (r < 80)) > 30  # the blue region
        assert np.sum((r > 150) & (g > 150) & (b < 80)) > 30  # the yellow region
        assert env.render() is not None
    finally:
        env.close()
    assert RobotEnv.metadata["render_modes"] == ["rgb_array", "human"]


@pytest.mark.parametrize("task", list(IDS))
def test_light_meshes_change_the_frames_a_little_and_the_physics_not_at_all(task):
    """The decimated arm meshes (the default headless) against pybullet_data's own: the same
    observations bit for bit under the same actions, and frames within a few grey levels."""
    runs = {}
    for meshes in ("full", "light"):
        env = RobotEnv(task, render_mode="rgb_array", panda_meshes=meshes)
        try:
            obs, _ = env.reset(seed=5)
            rng = np.random.default_rng(5)
            observations, frames = [obs], [env.render()]
            for t in range(15):
                key = robot_expert_key(env) if t < 8 else None
                a = ROBOT_KEYMAP[key] if key else rng.uniform(-1, 1, 4).astype(np.float32)
                obs, _, terminated, truncated, _ = env.step(a)
                observations.append(obs)
                frames.append(env.render())
                if terminated or truncated:
                    break
            runs[meshes] = np.stack(observations), np.stack(frames).astype(int)
        finally:
            env.close()
    (obs_full, frames_full), (obs_light, frames_light) = runs["full"], runs["light"]
    assert np.array_equal(obs_full, obs_light)
    diff = np.abs(frames_full - frames_light)
    assert diff.mean() < 2.0, diff.mean()  # out of 255: the same picture
    assert diff.mean() > 0.0  # and really the other meshes
    assert (diff.max(axis=-1) > 60).mean() < 0.02  # few pixels differ visibly


def test_light_panda_urdf_names_the_decimated_meshes_and_the_original_collisions():
    import pybullet_data

    from serlfd_cli.envs.panda import LIGHT_LINKS, LIGHT_MESHES, panda_urdf

    text = Path(panda_urdf("light")).read_text()
    assert "package://" not in text
    for link in LIGHT_LINKS:
        assert str(LIGHT_MESHES / f"{link}.obj") in text
        assert (LIGHT_MESHES / f"{link}.obj").exists()
    assert f"{pybullet_data.getDataPath()}/franka_panda/meshes/collision/link1.obj" in text
    assert panda_urdf("full") == "franka_panda/panda.urdf"
    with pytest.raises(ValueError, match="meshes"):
        panda_urdf("medium")


# --- the scripted demonstrator ------------------------------------------------------------------------
BANDS = {"push-simple": (10, 30), "push": (10, 30), "remove-and-push": (3, 10)}


@pytest.mark.parametrize("task", list(IDS))
def test_expert_solves_each_domain_at_about_the_paper_length(envs, task):
    env = envs[task]
    lengths = []
    for seed in (0, 1, 2):
        env.reset(seed=seed, options={"colour_layout": "blue_on_L1"})
        steps, done = 0, False
        while not done:
            key = robot_expert_key(env)
            assert key in ROBOT_KEYMAP
            _, _, terminated, truncated, info = env.step(ROBOT_KEYMAP[key])
            steps += 1
            done = terminated or truncated
        assert info["is_success"], (task, seed, info["failure"])
        lengths.append(steps)
    lo, hi = BANDS[task]
    assert all(lo <= n <= hi for n in lengths), lengths
