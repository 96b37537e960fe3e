"""Pacman's frames stored once (``algorithm/frames.py``): every sample, window and checkpoint of a
buffer that shares its planes is bit for bit that of a buffer that keeps each row whole."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from serlfd_cli.algorithm.frames import FramePool
from serlfd_cli.algorithm.replay import OutcomeBuffer, PrioritizedReplay, ReplayConfig
from serlfd_cli.envs import make_env, split_observation

SHAPE = (9, 36, 100)


def pacman_episodes(n_episodes: int, seed: int = 0, max_steps: int = 40) -> list[dict]:
    """Real Pacman episodes of a uniformly random policy (frames, predicates, actions, rewards)."""
    env = make_env("pacman")
    rng = np.random.default_rng(seed)
    episodes = []
    for e in range(n_episodes):
        obs, _ = env.reset(seed=seed + e)
        x, p = split_observation(obs, 2)
        rows = {k: [] for k in ("x", "p", "a", "r", "x2", "p2", "terminated", "truncated")}
        for t in range(max_steps):
            a = int(rng.integers(env.action_space.n))
            obs, r, term, trunc, _ = env.step(a)
            x2, p2 = split_observation(obs, 2)
            trunc = trunc or t == max_steps - 1
            for k, v in zip(rows, (x, p, a, r, x2, p2, term, trunc), strict=True):
                rows[k].append(v)
            x, p = x2, p2
            if term or trunc:
                break
        episodes.append({k: np.asarray(v) for k, v in rows.items()})
    env.close()
    return episodes


@pytest.fixture(scope="module")
def episodes():
    return pacman_episodes(14)


def replay_pair(capacity: int):
    def make(share):
        return PrioritizedReplay(
            ReplayConfig(capacity=capacity, n_step=3),
            SHAPE,
            np.uint8,
            2,
            (),
            np.int64,
            rng=np.random.default_rng(5),
            share_frames=share,
        )

    return make(True), make(False)


def fill(buf, episodes, demos: int = 2) -> None:
    for ep in episodes[:demos]:
        buf.add_demos(**ep)
    for ep in episodes[demos:]:
        buf.add_episode(**ep)


def assert_same_batch(a, b) -> None:
    for name in vars(a):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_shared_planes_sample_the_same_rows_bit_for_bit_as_whole_rows(episodes):
    shared, whole = replay_pair(capacity=200)  # the agent ring wraps several times
    fill(shared, episodes)
    fill(whole, episodes)
    assert shared.ptr == whole.ptr and len(shared) == len(whole) == 200
    for _ in range(20):
        a, b = shared.sample(32), whole.sample(32)
        assert_same_batch(a, b)
        for field in ("x", "x2"):
            np.testing.assert_array_equal(shared.gather(field, a.nidx), whole.gather(field, b.nidx))
        td = np.random.default_rng(len(a.idx)).random(32)
        shared.update_priorities(a.idx, td)
        whole.update_priorities(b.idx, td)
    n = len(whole)
    np.testing.assert_array_equal(shared.x[:n], whole.x[:n])
    np.testing.assert_array_equal(shared.x2[:n], whole.x2[:n])


def test_each_frame_is_kept_about_once_and_freed_planes_are_reused(episodes):
    shared, whole = replay_pair(capacity=400)
    fill(shared, episodes)
    fill(whole, episodes)
    pool = shared._rows_store.pool
    rows = len(shared)
    # a new frame per step (three planes) against six whole frames (eighteen planes) per row
    assert pool.high < 0.25 * 18 * rows
    assert shared.memory_bytes() < 0.25 * whole.memory_bytes()
    assert (pool.uses[: pool.high] >= 0).all()
    live = np.concatenate([pool.index[f][:rows].reshape(-1) for f in pool.fields])
    np.testing.assert_array_equal(np.bincount(live, minlength=pool.high), pool.uses[: pool.high])
    high = pool.high
    for ep in episodes[2:]:  # the ring turns again: old rows' planes are freed, then reused
        shared.add_episode(**ep)
    assert pool.high < high * 1.5


def test_a_checkpoint_of_shared_planes_is_smaller_and_resumes_the_same_samples(episodes, tmp_path):
    shared, whole = replay_pair(capacity=300)
    fill(shared, episodes)
    fill(whole, episodes)
    torch.save(shared.state_dict(), tmp_path / "shared.pt")
    torch.save(whole.state_dict(), tmp_path / "whole.pt")
    small, big = (tmp_path / "shared.pt").stat().st_size, (tmp_path / "whole.pt").stat().st_size
    assert small < big / 4
    for path in ("shared.pt", "whole.pt"):  # either layout loads into a buffer that shares planes
        again, _ = replay_pair(capacity=300)
        again.load_state_dict(torch.load(tmp_path / path, weights_only=True))
        again.rng = np.random.default_rng(9)
        whole.rng = np.random.default_rng(9)
        for _ in range(5):
            assert_same_batch(again.sample(16), whole.sample(16))
        whole.beta_step -= 5
    _, plain = replay_pair(capacity=300)
    with pytest.raises(ValueError, match="planes"):
        plain.load_state_dict(torch.load(tmp_path / "shared.pt", weights_only=True))


def test_outcome_buffers_share_planes_too(episodes):
    def make(share):
        return OutcomeBuffer(
            150, SHAPE, np.uint8, 2, (), np.int64, rng=np.random.default_rng(3), share_frames=share
        )

    shared, whole = make(True), make(False)
    for ep in episodes:
        step = {k: ep[k] for k in ("x", "p", "a", "r", "x2", "p2")}
        shared.add_episode(**step)
        whole.add_episode(**step)
    assert_same_batch(shared.sample(40), whole.sample(40))
    assert_same_batch(shared.newest(30), whole.newest(30))
    again = make(True)
    again.load_state_dict(shared.state_dict())
    again.rng = np.random.default_rng(4)
    whole.rng = np.random.default_rng(4)
    assert_same_batch(again.sample(40), whole.sample(40))
    assert shared.memory_bytes() < whole.memory_bytes() / 4


def test_a_crafted_frame_state_is_refused():
    pool = FramePool(4, (3, 2, 2))
    good = {
        "planes": torch.zeros((2, 2, 2), dtype=torch.uint8),
        "index_x": torch.zeros((1, 3), dtype=torch.int32),
        "index_x2": torch.ones((1, 3), dtype=torch.int32),
    }
    pool.load_state_dict(good, rows=1)
    assert pool.uses[:2].tolist() == [3, 3]
    for key, bad in (
        ("index_x", torch.full((1, 3), 7, dtype=torch.int32)),
        ("index_x2", torch.full((1, 3), -1, dtype=torch.int32)),
        ("index_x", torch.zeros((1, 3), dtype=torch.int64)),
        ("planes", torch.zeros((2, 3, 3), dtype=torch.uint8)),
        ("planes", torch.zeros((99, 2, 2), dtype=torch.uint8)),
    ):
        with pytest.raises(ValueError, match="frame pool state"):
            FramePool(4, (3, 2, 2)).load_state_dict({**good, key: bad}, rows=1)


def test_a_pacman_run_resumed_from_a_checkpoint_of_shared_planes_steps_on_exactly():
    from conftest import resumed_beside

    uninterrupted, resumed = resumed_beside("pacman", "sql", "se", 3, stop_at=4)
    assert uninterrupted.replay._rows_store.pool is not None
    for _ in range(3):
        a, b = uninterrupted.train_episode()[0], resumed.train_episode()[0]
        assert {k: a[k] for k in ("score", "critic_loss", "se_loss")} == {
            k: b[k] for k in ("score", "critic_loss", "se_loss")
        }
