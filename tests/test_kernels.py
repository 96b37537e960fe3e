"""The replay's compiled loops (``algorithm/kernels.py``) give the same bits as the numpy forms they
replaced: the sum tree's update and descent level by level for the whole batch, and the n-step
windows one step at a time. The numpy forms below are those forms, kept here as the reference."""

from __future__ import annotations

import numpy as np
import pytest

from serlfd_cli.algorithm import kernels
from serlfd_cli.algorithm.replay import PrioritizedReplay, ReplayConfig, SumTree


def numpy_set(sums, mins, nodes, values, depth):
    pos = nodes.copy()
    sums[pos] = values
    mins[pos] = np.where(values > 0, values, np.inf)
    for _ in range(depth):
        pos >>= 1
        left = pos << 1
        sums[pos] = sums[left] + sums[left + 1]
        mins[pos] = np.minimum(mins[left], mins[left + 1])


def numpy_descend(sums, values, depth):
    v = np.array(values, dtype=np.float64)
    node = np.ones(v.shape, dtype=np.int64)
    for _ in range(depth):
        left = node << 1
        left_sum = sums[left]
        go_right = (v >= left_sum) & (sums[left + 1] > 0.0)
        v -= left_sum * go_right
        node = left + go_right
    return node


def numpy_windows(idx, ends, n, n_demos, cap, ptr):
    B = idx.shape[0]
    nidx, nmask = np.empty((B, n), np.int64), np.zeros((B, n), np.float32)
    nidx[:, 0], nmask[:, 0] = idx, 1.0
    demo, cur, valid = idx < n_demos, idx.copy(), np.ones(B, bool)
    for k in range(1, n):
        nxt = cur + 1
        nxt[nxt == cap] = n_demos
        valid &= ~ends[cur] & np.where(demo, nxt < n_demos, nxt != ptr)
        cur = np.where(valid, nxt, cur)
        nidx[:, k], nmask[:, k] = cur, valid
    return nidx, nmask, cur


@pytest.mark.parametrize("capacity", [1, 3, 1000, 200_000])
def test_tree_updates_and_descents_are_the_numpy_level_by_level_bits(capacity):
    rng = np.random.default_rng(capacity)
    ours, ref = SumTree(capacity), SumTree(capacity)
    start = rng.random(capacity) ** 3 * (rng.random(capacity) > 0.1)
    ours.rebuild(start)
    ref.rebuild(start)
    for step in range(300):
        nodes = rng.integers(0, capacity, 64) + ours.n_leaves
        nodes[:5] = nodes[5:10]  # repeated leaves: the last value wins in both
        values = rng.random(64) ** 2 * (rng.random(64) > 0.05)  # zeros too
        kernels.set_leaves(ours._sum, ours._min, nodes, values, ours.depth)
        numpy_set(ref._sum, ref._min, nodes, values, ref.depth)
        assert np.array_equal(ours._sum, ref._sum) and np.array_equal(ours._min, ref._min), step
        if ref.total <= 0:
            continue
        v = (np.arange(64) + rng.random(64)) * (ref.total / 64)  # stratified, as sample() draws
        v[-3:] = [ref.total, ref.total * (1 + 1e-15), np.nextafter(ref.total, 0)]  # the edge
        got = kernels.descend(ours._sum, v, ours.depth, np.empty(64, np.int64))
        assert np.array_equal(got, numpy_descend(ref._sum, v, ref.depth)), step
        assert np.all(ours._sum[got] > 0)  # never an empty leaf, even at the total


def test_a_single_leaf_update_is_the_same_walk():
    tree, ref = SumTree(777), SumTree(777)
    rng = np.random.default_rng(7)
    for i in range(500):
        node = np.array([rng.integers(0, 777) + tree.n_leaves])
        value = np.array([rng.random() if i % 9 else 0.0])
        kernels.set_leaves(tree._sum, tree._min, node, value, tree.depth)
        numpy_set(ref._sum, ref._min, node, value, ref.depth)
    assert np.array_equal(tree._sum, ref._sum) and np.array_equal(tree._min, ref._min)


@pytest.mark.parametrize("n_step", [1, 3, 5])
def test_nstep_windows_are_the_numpy_windows(n_step):
    """Demos at the front, an agent ring that has wrapped, episode ends, the write pointer."""
    rng = np.random.default_rng(n_step)
    buf = PrioritizedReplay(
        ReplayConfig(capacity=60, n_step=n_step), (2,), np.float32, 1, (1,), np.float32, rng
    )
    for length in (4, 7):
        z = np.zeros((length, 2), np.float32)
        buf.add_demos(z, z[:, :1], z[:, :1], np.zeros(length), z, z[:, :1], np.zeros(length, bool))
    for length in (9, 13, 6, 11, 17, 8, 12):  # 76 agent steps through a 49-slot ring: it wraps
        z = np.zeros((length, 2), np.float32)
        ends = rng.random(length) < 0.2
        buf.add_episode(z, z[:, :1], z[:, :1], np.zeros(length), z, z[:, :1], ends)
    idx = np.arange(len(buf), dtype=np.int64)
    nidx, nmask, last, nsteps = buf.nstep_window(idx)
    ref = numpy_windows(idx, buf._arrays["episode_end"], n_step, buf.n_demos, 60, buf.ptr)
    assert n_step == 1 or 0 < nmask.mean() < 1  # windows cut short, and whole ones
    assert np.array_equal(nidx, ref[0]) and np.array_equal(nmask, ref[1])
    assert np.array_equal(last, ref[2]) and np.array_equal(nsteps, ref[1].sum(1).astype(np.int64))
