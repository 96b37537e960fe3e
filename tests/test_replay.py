"""Replay buffers: sum tree, priorities, IS weights, protected demos, n-step windows, checkpoints."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import torch

from serlfd_cli.algorithm.replay import (
    OutcomeBuffer,
    PrioritizedReplay,
    ReplayConfig,
    SumTree,
    nstep_return,
    nstep_return_torch,
)

X_DIM, N_PRED, A_DIM = 3, 2, 2


def make_replay(seed=0, **cfg) -> PrioritizedReplay:
    return PrioritizedReplay(
        ReplayConfig(**cfg),
        (X_DIM,),
        np.float32,
        N_PRED,
        (A_DIM,),
        np.float32,
        np.random.default_rng(seed),
    )


def episode(n, start=0, terminated_last=True, truncated_last=False):
    """n transitions whose reward and x[:, 0] equal their global id ``start + t``."""
    ids = np.arange(start, start + n, dtype=np.float32)
    x = np.stack([ids, ids * 2, -ids], axis=1)
    p = np.stack([np.sign(ids - 0.5), -np.ones(n, np.float32)], axis=1).astype(np.float32)
    a = np.stack([ids / 10, -ids / 10], axis=1)
    term = np.zeros(n, bool)
    trunc = np.zeros(n, bool)
    term[-1], trunc[-1] = terminated_last, truncated_last
    return dict(x=x, p=p, a=a, r=ids, x2=x + 0.5, p2=-p, terminated=term, truncated=trunc)


def add_steps(buf, ep):
    for t in range(len(ep["r"])):
        buf.add(*(ep[k][t] for k in ("x", "p", "a", "r", "x2", "p2", "terminated", "truncated")))


# ---------------------------------------------------------------------------------------------- tree


@pytest.mark.parametrize("capacity", [1, 2, 3, 5, 8, 100, 1023, 1025])
def test_sum_tree_matches_brute_force(capacity):
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    leaves = np.zeros(capacity)
    for _ in range(30):
        k = int(rng.integers(1, 2 * capacity + 1))
        idx = rng.choice(capacity, size=min(k, capacity), replace=False)
        vals = rng.integers(0, 20, size=idx.size).astype(float)  # integers: exact sums, zeros too
        tree.update(idx, vals)
        leaves[idx] = vals
        assert tree.total == leaves.sum()
        np.testing.assert_array_equal(tree.leaves, leaves)
        pos = leaves[leaves > 0]
        assert tree.min == (pos.min() if pos.size else np.inf)
        if leaves.sum() == 0:
            continue
        cums = np.cumsum(leaves)
        v = np.concatenate([rng.uniform(0, cums[-1], 200), cums[:-1], [0.0]])  # boundaries too
        v = v[v < cums[-1]]
        np.testing.assert_array_equal(
            tree.find_prefix_sum(v), np.searchsorted(cums, v, side="right")
        )
        # values at or past the total (rounding) still land on a positive leaf
        hit = tree.find_prefix_sum(np.array([cums[-1], cums[-1] * 1.01]))
        assert np.all(leaves[hit] > 0)


def test_sum_tree_float_updates_and_rebuild_are_bitwise_identical():
    rng = np.random.default_rng(1)
    tree, leaves = SumTree(777), np.zeros(777)
    for _ in range(50):
        idx = rng.integers(0, 777, 64)
        vals = rng.random(64) ** 3
        tree.update(idx, vals)
        leaves[idx] = tree.get(idx)  # repeated indices: whatever was stored
    np.testing.assert_allclose(tree.total, leaves.sum(), rtol=1e-12)
    other = SumTree(777)
    other.rebuild(leaves)
    np.testing.assert_array_equal(other._sum, tree._sum)
    np.testing.assert_array_equal(other._min, tree._min)


def test_sum_tree_rejects_bad_values():
    tree = SumTree(4)
    with pytest.raises(ValueError):
        tree.find_prefix_sum([0.0])  # empty tree
    with pytest.raises(ValueError):
        tree.update([0], [np.nan])
    with pytest.raises(IndexError):
        tree.update([4], [1.0])


# ------------------------------------------------------------------------------------- priorities


def test_sampling_frequencies_follow_priorities():
    buf = make_replay(capacity=12, alpha=0.6, eps=1e-6, eps_demo=1.0, n_step=1)
    buf.add_demos(**episode(2, start=100))  # slots 0, 1
    buf.add_episode(**episode(8))  # slots 2..9
    td = np.array([0.0, 2.0, 0.5, 1.0, 2.0, 4.0, 8.0, 0.0, 3.0, 6.0])
    buf.update_priorities(np.arange(10), td)
    raw = td + 1e-6 + 1.0 * (np.arange(10) < 2)
    expected = raw**0.6 / (raw**0.6).sum()
    counts = np.zeros(10)
    for _ in range(2000):
        counts += np.bincount(buf.sample(50).idx, minlength=12)[:10]
    n = counts.sum()
    assert n == 100_000 and counts[np.argmin(expected)] > 0
    chi2 = ((counts - n * expected) ** 2 / (n * expected)).sum()
    assert chi2 < 27.9, (chi2, counts / n, expected)  # chi-square, 9 dof, p = 0.001


def test_importance_weights_by_hand():
    buf = make_replay(capacity=8, alpha=0.5, beta=0.7, eps=0.01, eps_demo=0.5, n_step=1)
    buf.add_demos(**episode(1, start=50))
    buf.add_episode(**episode(4))
    td = np.array([1.0, -3.0, 0.2, 7.0, 0.0])  # sign is dropped
    buf.update_priorities(np.arange(5), td)
    prio = (np.abs(td) + 0.01 + 0.5 * np.array([1, 0, 0, 0, 0])) ** 0.5
    P = prio / prio.sum()
    w_all = (5 * P) ** -0.7
    seen = set()
    for _ in range(30):  # small batches: the normaliser is the largest weight of the whole buffer
        batch = buf.sample(2)
        np.testing.assert_allclose(batch.weights, w_all[batch.idx] / w_all.max(), rtol=1e-6)
        np.testing.assert_array_equal(batch.is_demo, batch.idx == 0)
        seen |= set(batch.idx.tolist())
    assert seen >= {0, 1, 3}


def test_beta_annealing_and_max_priority():
    buf = make_replay(
        capacity=8, alpha=1.0, beta=0.4, beta_final=1.0, beta_anneal_steps=10, eps=1e-6
    )
    buf.add_episode(**episode(3))
    assert buf.beta == pytest.approx(0.4)
    for _ in range(5):
        buf.sample(4)
    assert buf.beta == pytest.approx(0.7)
    for _ in range(20):
        buf.sample(4)
    assert buf.beta == pytest.approx(1.0)
    buf.update_priorities(np.array([0, 1]), torch.tensor([5.0, 0.5]))  # torch accepted
    buf.add_episode(**episode(1, start=3))  # a new transition gets the max priority so far
    assert buf.tree.get([3])[0] == pytest.approx(5.0 + 1e-6)
    with pytest.raises(ValueError):
        buf.update_priorities(np.array([0]), np.array([np.nan]))


# ------------------------------------------------------------------------------------ demo region


def test_demos_are_never_overwritten():
    buf = make_replay(capacity=50, n_step=3)
    demos = [
        episode(7, start=1000),
        episode(5, start=2000, terminated_last=False, truncated_last=True),
    ]
    for d in demos:
        buf.add_demos(**d)
    assert buf.n_demos == 12
    start = 0
    for n in [9, 31, 1, 17, 60, 44, 23]:  # 185 agent transitions through 38 agent slots (wraps 4x)
        buf.add_episode(**episode(n, start=start))
        start += n
    buf.update_priorities(np.arange(50), np.random.default_rng(0).random(50))
    assert len(buf) == 50
    for k in ("x", "p", "a", "r", "x2", "p2"):
        np.testing.assert_array_equal(
            buf.gather(k, np.arange(12)), np.concatenate([d[k] for d in demos])
        )
    np.testing.assert_array_equal(buf.is_demo, np.arange(50) < 12)
    # the agent region holds exactly the 38 newest ids, in ring order
    assert sorted(buf.r[12:].astype(int)) == list(range(start - 38, start))
    assert buf.r[buf.ptr - 1] == start - 1
    with pytest.raises(RuntimeError):
        buf.add_demos(**episode(2, start=3000))


def test_add_episode_longer_than_agent_region_keeps_newest():
    buf = make_replay(capacity=10, n_step=2)
    buf.add_demos(**episode(2, start=100))
    buf.add_episode(**episode(21))
    assert len(buf) == 10
    assert sorted(buf.r[2:].astype(int)) == list(range(13, 21))
    assert buf.r[buf.ptr - 1] == 20 and buf.episode_end[buf.ptr - 1]


# ---------------------------------------------------------------------------------- n-step windows


def window(buf, i):
    nidx, nmask, nlast, nsteps = buf.nstep_window(np.array([i]))
    return nidx[0].tolist(), nmask[0].tolist(), int(nlast[0]), int(nsteps[0])


def test_nstep_windows_stop_at_episode_ends_demo_boundary_and_write_pointer():
    buf = make_replay(capacity=20, n_step=4)
    # no terminated/truncated flag on the last steps: add_demos / add_episode mark the episode end
    buf.add_demos(**episode(3, start=100, terminated_last=False))  # slots 0..2
    buf.add_demos(**episode(2, start=200, terminated_last=False))  # slots 3..4
    buf.add_episode(**episode(3, terminated_last=False))  # slots 5..7
    add_steps(buf, episode(2, start=3, terminated_last=False))  # slots 8, 9: episode in progress
    assert buf.ptr == 10 and len(buf) == 10
    np.testing.assert_array_equal(np.flatnonzero(buf.episode_end), [2, 4, 7])
    assert not buf.terminated.any()  # the mark is not a termination: the caller still bootstraps
    assert window(buf, 0) == ([0, 1, 2, 2], [1, 1, 1, 0], 2, 3)
    assert window(buf, 2) == ([2, 2, 2, 2], [1, 0, 0, 0], 2, 1)
    assert window(buf, 3) == ([3, 4, 4, 4], [1, 1, 0, 0], 4, 2)
    assert window(buf, 5) == ([5, 6, 7, 7], [1, 1, 1, 0], 7, 3)
    assert window(buf, 7) == ([7, 7, 7, 7], [1, 0, 0, 0], 7, 1)
    assert window(buf, 8) == ([8, 9, 9, 9], [1, 1, 0, 0], 9, 2)  # write pointer at 10
    # the demo/agent boundary holds even if the last demo step were not marked as an episode end
    buf.episode_end[4] = False
    assert window(buf, 3) == ([3, 4, 4, 4], [1, 1, 0, 0], 4, 2)


def test_nstep_windows_follow_the_ring_and_stop_at_the_oldest_slot():
    buf = make_replay(capacity=10, n_step=4)
    buf.add_demos(**episode(2, start=100))  # slots 0, 1; agent ring is slots 2..9
    add_steps(
        buf, episode(11, terminated_last=False)
    )  # t0..t10, never ended; t8..t10 in slots 2..4
    assert buf.ptr == 5 and buf.r[5] == 3  # slot 5 holds the oldest kept, t3
    assert window(buf, 9) == ([9, 2, 3, 4], [1, 1, 1, 1], 4, 4)  # t7 -> t8 wraps past the demos
    assert window(buf, 8) == ([8, 9, 2, 3], [1, 1, 1, 1], 3, 4)
    assert window(buf, 3) == ([3, 4, 4, 4], [1, 1, 0, 0], 4, 2)  # t9, t10, then the pointer
    assert window(buf, 5) == ([5, 6, 7, 8], [1, 1, 1, 1], 8, 4)
    # the window rewards are consecutive ids: the same episode, in order
    nidx, nmask, _, _ = buf.nstep_window(np.array([9, 8, 5]))
    np.testing.assert_array_equal(
        buf.gather("r", nidx), [[7, 8, 9, 10], [6, 7, 8, 9], [3, 4, 5, 6]]
    )


def test_sampled_batch_is_consistent():
    buf = make_replay(seed=3, capacity=64, n_step=5)
    buf.add_demos(**episode(6, start=500))
    start = 0
    for n in [4, 9, 1, 13, 30, 20]:
        buf.add_episode(**episode(n, start=start))
        start += n
    batch = buf.sample(64)
    for k in ("x", "p", "a", "r", "x2", "p2", "terminated", "is_demo"):
        np.testing.assert_array_equal(getattr(batch, k), buf.gather(k, batch.idx))
    nidx, nmask, nlast, nsteps = buf.nstep_window(batch.idx)
    np.testing.assert_array_equal(batch.nidx, nidx)
    np.testing.assert_array_equal(batch.nmask, nmask)
    assert np.all(batch.nmask[:, 0] == 1) and np.all(batch.nidx[:, 0] == batch.idx)
    np.testing.assert_array_equal(batch.nlast, batch.nidx[np.arange(64), batch.nsteps - 1])
    # ids inside a valid window are consecutive (never crossing an episode or region)
    ids = buf.gather("r", batch.nidx)
    steps = np.diff(ids, axis=1)[batch.nmask[:, 1:] > 0]
    assert np.all(steps == 1)
    # a window shorter than n ends on an episode end or just before the write pointer
    short = batch.nsteps < 5
    assert np.all(buf.episode_end[batch.nlast[short]] | (batch.nlast[short] + 1 == buf.ptr))


def test_nstep_return_by_hand():
    r = np.array([[1.0, 2.0, 3.0], [1.0, np.nan, 5.0], [4.0, -1.0, 0.0]])
    mask = np.array([[1, 1, 1], [1, 0, 0], [1, 1, 0]], np.float32)
    ret, boot = nstep_return(r, mask, 0.5)
    np.testing.assert_allclose(ret, [1 + 1 + 0.75, 1.0, 4 - 0.5])
    np.testing.assert_allclose(boot, [0.125, 0.5, 0.25])
    ret_t, boot_t = nstep_return_torch(
        torch.tensor(r, dtype=torch.float32), torch.tensor(mask), 0.5
    )
    assert ret_t.dtype == torch.float32
    np.testing.assert_allclose(ret_t.numpy(), ret, rtol=1e-6)
    np.testing.assert_allclose(boot_t.numpy(), boot, rtol=1e-6)


# ----------------------------------------------------------------------------------- checkpoints


def test_state_dict_round_trip_gives_identical_samples():
    a = make_replay(seed=7, capacity=40, alpha=0.6, beta=0.4, beta_anneal_steps=50, n_step=3)
    a.add_demos(**episode(5, start=100))
    start = 0
    for n in [10, 12, 30]:
        a.add_episode(**episode(n, start=start))
        start += n
        b_ = a.sample(16)
        a.update_priorities(b_.idx, a.rng.random(16) * 3)
    state = pickle.loads(pickle.dumps(copy.deepcopy(a.state_dict())))
    b = make_replay(seed=999, capacity=40, alpha=0.6, beta=0.4, beta_anneal_steps=50, n_step=3)
    b.load_state_dict(state)
    b.rng.bit_generator.state = a.rng.bit_generator.state
    assert len(b) == len(a) and b.ptr == a.ptr and b.beta == a.beta
    for step in range(6):
        if step == 3:  # pointers restored: new writes land in the same slots
            for buf in (a, b):
                buf.add_episode(**episode(7, start=start))
        ba, bb = a.sample(32), b.sample(32)
        for k, v in vars(ba).items():
            np.testing.assert_array_equal(v, getattr(bb, k), err_msg=k)
        td = np.random.default_rng(step).random(32)
        a.update_priorities(ba.idx, td)
        b.update_priorities(bb.idx, td)
    assert a.max_priority == b.max_priority
    wrong = make_replay(capacity=41, n_step=3)
    with pytest.raises(ValueError):
        wrong.load_state_dict(state)


def test_shape_errors_name_the_field():
    buf = make_replay(capacity=10)
    ep = episode(3)
    ep["p"] = ep["p"][:, :1]
    with pytest.raises(ValueError, match="'p'"):
        buf.add_episode(**ep)


def test_pacman_frames_and_discrete_actions():
    buf = PrioritizedReplay(
        ReplayConfig(capacity=16, n_step=3),
        (9, 36, 100),
        np.uint8,
        2,
        (),
        np.int64,
        np.random.default_rng(0),
    )
    frames = np.random.default_rng(1).integers(0, 256, (4, 9, 36, 100), dtype=np.uint8)
    buf.add_episode(
        frames,
        np.ones((4, 2)),
        np.array([0, 1, 2, 3]),
        np.zeros(4),
        frames[::-1],
        np.ones((4, 2)),
        np.zeros(4, bool),
    )
    batch = buf.sample(8)
    assert (
        batch.x.dtype == np.uint8 and batch.x.shape == (8, 9, 36, 100) and batch.a.dtype == np.int64
    )
    np.testing.assert_array_equal(batch.x, frames[batch.idx])
    assert buf.gather("x", batch.nidx).shape == (8, 3, 9, 36, 100)


# ---------------------------------------------------------------------------------- outcome buffer


def make_outcome(capacity, seed=0):
    return OutcomeBuffer(
        capacity, (X_DIM,), np.float32, N_PRED, (A_DIM,), np.float32, np.random.default_rng(seed)
    )


def outcome_episode(n, start):
    ep = episode(n, start)
    return {k: ep[k] for k in ("x", "p", "a", "r", "x2", "p2")}


def test_outcome_buffer_wraps_and_samples_uniformly():
    buf = make_outcome(7)
    start = 0
    for n in [3, 5, 1, 11]:
        buf.add_episode(**outcome_episode(n, start))
        start += n
    assert len(buf) == 7
    assert sorted(buf.r.astype(int)) == list(range(start - 7, start))
    ids = np.concatenate([buf.sample(100).r for _ in range(700)]).astype(int)
    counts = np.bincount(ids - (start - 7), minlength=7)
    assert counts.size == 7
    chi2 = ((counts - 10_000) ** 2 / 10_000).sum()
    assert chi2 < 22.5, counts  # chi-square, 6 dof, p = 0.001
    batch = buf.sample(5)
    np.testing.assert_array_equal(batch.x, buf.x[batch.idx])


def test_empty_buffers_raise_value_error():
    with pytest.raises(ValueError, match="empty"):
        make_outcome(4).sample(2)
    with pytest.raises(ValueError, match="empty"):
        make_replay(capacity=4).sample(2)


def test_outcome_state_dict_round_trip():
    a = make_outcome(9, seed=4)
    a.add_episode(**outcome_episode(13, 0))
    b = make_outcome(9, seed=5)
    b.load_state_dict(pickle.loads(pickle.dumps(a.state_dict())))
    b.rng.bit_generator.state = a.rng.bit_generator.state
    a.add(*(v[0] for v in outcome_episode(1, 50).values()))
    b.add(*(v[0] for v in outcome_episode(1, 50).values()))
    sa, sb = a.sample(20), b.sample(20)
    for k, v in vars(sa).items():
        np.testing.assert_array_equal(v, getattr(sb, k), err_msg=k)
