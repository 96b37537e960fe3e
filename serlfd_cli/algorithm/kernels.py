"""The replay's inner loops, compiled: the sum tree's descent and update, and the n-step windows.

Each is a loop over the batch that numpy could only run one tree level (or one window step) at a
time, paying a dozen small array operations a level: 18 levels for a 200,000-slot tree made a
64-row descent or update cost about 100 us, a sixth of the time the agent's batch took to build.
Compiled with numba (``nogil``, no ``fastmath``), the same float64 additions and comparisons run
in the same order on the same values, so the results are identical bit for bit
(``tests/test_kernels.py`` checks them against the level-by-level numpy forms), and a 64-row
call takes 5 to 16 us.

The trees are the heap layout of ``replay.SumTree``: node 1 is the root, node ``i`` has children
``2i`` and ``2i + 1``.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def descend(sums: np.ndarray, values: np.ndarray, depth: int, out: np.ndarray) -> np.ndarray:
    """For each value, the heap node of the leaf whose prefix-sum interval holds it.

    At each level go right when the value is at least the left child's sum and the right child's
    sum is positive (so rounding at the total never lands on an empty subtree), subtracting the
    left sum on the way. All values descend together, one level at a time: the loads of a level
    are independent, so their cache misses overlap.
    """
    v = values.copy()
    out[:] = 1
    for _ in range(depth):
        for i in range(v.shape[0]):
            left = out[i] << 1
            left_sum = sums[left]
            if v[i] >= left_sum and sums[left + 1] > 0.0:
                v[i] -= left_sum
                out[i] = left + 1
            else:
                out[i] = left
    return out


@numba.njit(cache=True, nogil=True)
def set_leaves(
    sums: np.ndarray, mins: np.ndarray, nodes: np.ndarray, values: np.ndarray, depth: int
) -> None:
    """Set the leaves at heap ``nodes`` to ``values`` (the last of repeated nodes wins), then
    recompute their ancestors from their two children, one level at a time for all of them:
    ``sum = left + right``, ``min = min(left, right)``, the min tree holding ``inf`` for a leaf of 0.
    """
    for i in range(nodes.shape[0]):
        value = values[i]
        sums[nodes[i]] = value
        mins[nodes[i]] = value if value > 0.0 else np.inf
    pos = nodes.copy()
    for _ in range(depth):
        for i in range(pos.shape[0]):
            node = pos[i] >> 1
            pos[i] = node
            left = node << 1
            sums[node] = sums[left] + sums[left + 1]
            a, b = mins[left], mins[left + 1]
            mins[node] = a if a < b else b


@numba.njit(cache=True, nogil=True)
def nstep_windows(
    idx: np.ndarray,
    episode_end: np.ndarray,
    n: int,
    n_demos: int,
    capacity: int,
    ptr: int,
    nidx: np.ndarray,
    nmask: np.ndarray,
) -> np.ndarray:
    """Fill ``nidx`` / ``nmask`` (B, n) with the n-step windows starting at ``idx``; return the
    last valid slot of each window.

    Step k + 1 follows step k while step k did not end its episode and the next slot is in the
    same region: below ``n_demos`` for a demo; for an agent slot its ring successor (``capacity``
    wraps to ``n_demos``), which must not be the write pointer ``ptr``. Past a window's end the
    columns repeat its last slot with mask 0.
    """
    last = np.empty(idx.shape[0], dtype=np.int64)
    for i in range(idx.shape[0]):
        cur = idx[i]
        demo = cur < n_demos
        valid = True
        nidx[i, 0] = cur
        nmask[i, 0] = 1.0
        for k in range(1, n):
            if valid:
                nxt = cur + 1
                if nxt == capacity:
                    nxt = n_demos
                if episode_end[cur] or not ((nxt < n_demos) if demo else (nxt != ptr)):
                    valid = False
                else:
                    cur = nxt
            nidx[i, k] = cur
            nmask[i, k] = 1.0 if valid else 0.0
        last[i] = cur
    return last
