"""Replay buffers: D_RL (prioritized, n-step windows, protected demos) and D_success / D_failure.

``PrioritizedReplay`` is proportional prioritized experience replay (Schaul et al. 2016, "Prioritized
Experience Replay", section 3.3 and appendix B.2.1: a sum tree over p_i^alpha, stratified sampling
of one value per equal segment of the total, importance weights (N P(i))^-beta divided by the largest
possible weight). Demos follow DDPGfD / the authors' buffer: they sit in a protected region at the
front, are never overwritten, and get a priority bonus ``eps_demo``.

Only environment rewards are stored. The trainer recomputes shaped rewards from the stored ``x, p,
x2, p2`` of each step of the n-step window (``ReplayBatch.nidx``) with the current SE-Net.

Layout of the ``capacity`` slots::

    [0, n_demos)          demos, in the order given, never overwritten
    [n_demos, capacity)   agent ring; ``ptr`` is the next slot to write (the oldest once full)

Every random draw comes from the ``rng`` given to the constructor (one per run, see ``seeding.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from serlfd_cli.demos.transitions import STEP_FIELDS

from . import kernels
from .frames import FramePool, is_frame_shape

__all__ = [
    "SumTree",
    "ReplayConfig",
    "ReplayBatch",
    "PrioritizedReplay",
    "OutcomeBatch",
    "OutcomeBuffer",
    "nstep_return",
    "nstep_return_torch",
]


# --------------------------------------------------------------------------------------------------
# Sum tree
# --------------------------------------------------------------------------------------------------


class SumTree:
    """A vectorized sum tree (plus a min tree) over ``capacity`` non-negative leaf values.

    Stored as a binary heap in flat float64 arrays: node 1 is the root, node ``i`` has children
    ``2i`` and ``2i+1``, and the leaves are ``n_leaves .. 2*n_leaves-1`` with ``n_leaves`` the next
    power of two >= ``capacity`` (the padding leaves stay 0). Batch updates and batch prefix-sum
    searches are the compiled loops of ``kernels.py``. The min tree holds the smallest *positive*
    leaf (``inf`` when none), which gives the largest importance weight.
    """

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"SumTree capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.depth = max(0, int(np.ceil(np.log2(self.capacity))))
        self.n_leaves = 1 << self.depth
        self._sum = np.zeros(2 * self.n_leaves, dtype=np.float64)
        self._min = np.full(2 * self.n_leaves, np.inf, dtype=np.float64)

    # -- reads ------------------------------------------------------------------------------------
    @property
    def total(self) -> float:
        return float(self._sum[1])

    @property
    def min(self) -> float:
        """Smallest positive leaf value (``inf`` if every leaf is 0)."""
        return float(self._min[1])

    @property
    def leaves(self) -> np.ndarray:
        """A read-only view of the ``capacity`` leaf values."""
        view = self._sum[self.n_leaves : self.n_leaves + self.capacity]
        view.flags.writeable = False
        return view

    def get(self, idx: np.ndarray) -> np.ndarray:
        return self._sum[np.asarray(idx, dtype=np.int64) + self.n_leaves]

    # -- writes -----------------------------------------------------------------------------------
    def update(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``idx`` to ``values`` (broadcast), then refresh their ancestors level by level.

        With repeated indices the last value wins (numpy assignment semantics); the ancestors are
        recomputed from their children, so the tree stays consistent either way.
        """
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            return
        values = np.broadcast_to(np.asarray(values, dtype=np.float64), idx.shape)
        if idx.min() < 0 or idx.max() >= self.capacity:
            raise IndexError(f"SumTree index out of range [0, {self.capacity})")
        if not np.isfinite(values).all() or (values < 0).any():
            raise ValueError("SumTree values must be finite and >= 0")
        self._set(idx, values)

    def _set(self, idx: np.ndarray, values: np.ndarray) -> None:
        """``update`` without the checks, for callers that made them (int64 ``idx``, float64 values)."""
        kernels.set_leaves(self._sum, self._min, idx + self.n_leaves, values, self.depth)

    def rebuild(self, values: np.ndarray) -> None:
        """Set all ``capacity`` leaves at once and rebuild every level (used by checkpoints)."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape != (self.capacity,):
            raise ValueError(f"SumTree.rebuild expects {self.capacity} values, got {values.shape}")
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError("SumTree values must be finite and >= 0")
        n = self.n_leaves
        self._sum[:] = 0.0
        self._min[:] = np.inf
        self._sum[n : n + self.capacity] = values
        self._min[n : n + self.capacity] = np.where(values > 0, values, np.inf)
        lo = n
        while lo > 1:  # one level per pass; the same pairwise sums as ``update`` computes
            parents = np.arange(lo >> 1, lo)
            self._sum[parents] = self._sum[2 * parents] + self._sum[2 * parents + 1]
            self._min[parents] = np.minimum(self._min[2 * parents], self._min[2 * parents + 1])
            lo >>= 1

    # -- search -----------------------------------------------------------------------------------
    def find_prefix_sum(self, values: np.ndarray) -> np.ndarray:
        """For each ``v`` in ``values`` (expected in [0, total)), the leaf ``i`` with
        ``cumsum[i-1] <= v < cumsum[i]``, i.e. ``searchsorted(cumsum(leaves), v, side="right")``.

        All queries descend together, one level per step. The descent never enters a subtree whose
        sum is 0, so a value at or past the total (rounding) still lands on a positive leaf.
        """
        if self._sum[1] <= 0.0:
            raise ValueError("SumTree.find_prefix_sum on a tree whose total is 0")
        v = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
        nodes = kernels.descend(self._sum, v, self.depth, np.empty(v.shape, dtype=np.int64))
        return nodes - self.n_leaves


# --------------------------------------------------------------------------------------------------
# Config and batches
# --------------------------------------------------------------------------------------------------


class ReplayConfig(BaseModel):
    """Prioritized replay D_RL (the paper's hyperparameter table and the authors' code)."""

    model_config = ConfigDict(extra="forbid")

    capacity: int = Field(
        200_000, ge=1, description="Total slots of D_RL, demos included (paper: 200,000)."
    )
    alpha: float = Field(
        0.3,
        ge=0.0,
        description="Priority exponent: P(i) ~ p_i^alpha; 0 is uniform (paper 0.3; SAC 0.6, SQL 0.4).",
    )
    beta: float = Field(
        1.0,
        ge=0.0,
        description="Importance-sampling exponent at the first sample (paper 1.0; SAC 0.4, SQL 0.6).",
    )
    beta_final: float = Field(
        1.0,
        ge=0.0,
        description="Importance-sampling exponent reached after beta_anneal_steps samples (SAC: 1.0).",
    )
    beta_anneal_steps: int = Field(
        0,
        ge=0,
        description="Number of sample() calls over which beta goes linearly to beta_final; 0 keeps beta fixed.",
    )
    eps: float = Field(
        1e-6,
        gt=0.0,
        description="Added to every |TD| priority so no transition gets probability 0 (paper 1e-6).",
    )
    eps_demo: float = Field(
        1.0,
        ge=0.0,
        description="Extra priority added to demo transitions (authors' epsilon_demo: 1.0).",
    )
    n_step: int = Field(
        5, ge=1, description="Length of the n-step return window (TD3/SAC 5, SQL 3)."
    )
    gamma: float = Field(
        0.99,
        ge=0.0,
        le=1.0,
        description="The discount, declared once: of the n-step return and of the agent's 1-step "
        "and n-step TD targets (AgentBatch.gamma_1, gamma_n).",
    )


@dataclass
class ReplayBatch:
    """A prioritized sample of B transitions and their n-step windows (all numpy arrays).

    ``x .. terminated`` are the transitions at ``idx``. The window: ``nidx[:, k]`` is the buffer
    index of step k after ``idx`` (column 0 is ``idx``), ``nmask[:, k]`` is 1 while step k belongs
    to the same episode and is already written; masked-out columns repeat ``nlast`` so any gather
    stays in range. Bootstrap from ``x2[nlast], p2[nlast]`` and ``terminated[nlast]`` with discount
    ``gamma ** nsteps``.
    """

    idx: np.ndarray  # (B,) int64
    weights: np.ndarray  # (B,) float32, importance weights, max possible weight = 1
    is_demo: np.ndarray  # (B,) bool
    x: np.ndarray
    p: np.ndarray
    a: np.ndarray
    r: np.ndarray  # (B,) float32, environment reward only
    x2: np.ndarray
    p2: np.ndarray
    terminated: np.ndarray  # (B,) bool
    nidx: np.ndarray  # (B, n) int64
    nmask: np.ndarray  # (B, n) float32
    nlast: np.ndarray  # (B,) int64
    nsteps: np.ndarray  # (B,) int64, in [1, n]

    def __len__(self) -> int:
        return int(self.idx.shape[0])


@dataclass
class OutcomeBatch:
    """A uniform sample from an ``OutcomeBuffer`` (D_success or D_failure)."""

    idx: np.ndarray
    x: np.ndarray
    p: np.ndarray
    a: np.ndarray
    r: np.ndarray
    x2: np.ndarray
    p2: np.ndarray
    terminated: np.ndarray | None = None  # the optional fields (``EXTRA_SPECS``) a buffer keeps
    log_q: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.idx.shape[0])


# --------------------------------------------------------------------------------------------------
# Shared storage helpers
# --------------------------------------------------------------------------------------------------


def _specs(x_shape, x_dtype, n_predicates, action_shape, action_dtype) -> dict[str, tuple]:
    x_shape, action_shape = tuple(int(d) for d in x_shape), tuple(int(d) for d in action_shape)
    return {
        "x": (x_shape, np.dtype(x_dtype)),
        "p": ((int(n_predicates),), np.dtype(np.float32)),
        "a": (action_shape, np.dtype(action_dtype)),
        "r": ((), np.dtype(np.float32)),
        "x2": (x_shape, np.dtype(x_dtype)),
        "p2": ((int(n_predicates),), np.dtype(np.float32)),
    }


# Per-row fields a buffer keeps only when asked (SA-GAN-GCL's): whether the transition ended the
# episode, and the log-density of the stored action under the policy that sampled it.
EXTRA_SPECS: dict[str, tuple] = {
    "terminated": ((), np.dtype(bool)),
    "log_q": ((), np.dtype(np.float32)),
}


def _allocate(capacity: int, specs: dict[str, tuple]) -> dict[str, np.ndarray]:
    # np.zeros maps fresh zero pages: memory is only committed as slots are written.
    return {k: np.zeros((capacity, *shape), dtype=dt) for k, (shape, dt) in specs.items()}


class _Rows:
    """A buffer's per-row arrays by field; frame observations' ``x`` and ``x2`` share their
    planes in a ``FramePool`` (``frames.py``) and read like arrays all the same."""

    def __init__(self, capacity: int, specs: dict[str, tuple], share_frames: bool):
        shared = share_frames and is_frame_shape(*specs["x"])
        self.pool = FramePool(capacity, specs["x"][0]) if shared else None
        whole = {k: v for k, v in specs.items() if not (shared and k in ("x", "x2"))}
        self.arrays: dict[str, Any] = _allocate(capacity, whole)
        if self.pool is not None:
            self.arrays.update(x=self.pool.field("x"), x2=self.pool.field("x2"))

    def write(self, slots: np.ndarray, rows: dict[str, np.ndarray], live: np.ndarray) -> None:
        """``rows`` into ``slots``; ``live`` marks the slots that held a row before."""
        for name, value in rows.items():
            if self.pool is None or name not in self.pool.fields:
                self.arrays[name][slots] = value
        if self.pool is not None:
            self.pool.write(slots, rows, live)

    def nbytes(self) -> int:
        """Bytes reserved by the whole arrays, plus what the frame planes hold now."""
        whole = sum(a.nbytes for a in self.arrays.values() if isinstance(a, np.ndarray))
        return whole + (0 if self.pool is None else self.pool.nbytes())

    def state_dict(self, n: int) -> dict[str, Any]:
        arrays = {k: _shared(v[:n]) for k, v in self.arrays.items() if isinstance(v, np.ndarray)}
        if self.pool is not None:
            arrays["frames"] = self.pool.state_dict(n)
        return arrays

    def load_state_dict(self, arrays: dict[str, Any], n: int, what: str) -> None:
        """Rows ``0 .. n`` from a ``state_dict``'s arrays, in either layout of the frames."""
        if self.pool is None and "frames" in arrays:
            raise ValueError(f"{what} state_dict: frames in planes, this buffer keeps them whole")
        for k, arr in self.arrays.items():
            if not isinstance(arr, np.ndarray):
                continue
            src = np.asarray(arrays[k])
            if src.shape != (n, *arr.shape[1:]):
                raise ValueError(f"{what} state_dict: array '{k}' has shape {src.shape}")
            arr[:n] = src  # rows >= n are never read (priority 0, windows stop at ptr)
        if self.pool is None:
            return
        if "frames" in arrays:
            self.pool.load_state_dict(arrays["frames"], n)
            return
        whole = {k: np.asarray(arrays[k]) for k in self.pool.fields}  # an older checkpoint
        for k, src in whole.items():
            if src.shape != (n, *self.pool.shape):
                raise ValueError(f"{what} state_dict: array '{k}' has shape {src.shape}")
        self.pool.load_rows(whole)


def _as_rows(name: str, value: Any, shape: tuple, dtype: np.dtype, n: int | None) -> np.ndarray:
    """``value`` as an (n, *shape) array of ``dtype``; ``n=None`` infers n from the leading axis."""
    arr = np.asarray(value)
    if n is None:
        n = arr.shape[0] if arr.ndim > 0 else -1
    if arr.shape == (n, *shape):
        return arr.astype(dtype, copy=False)
    if shape == () and arr.shape == (n, 1):  # (n, 1) rewards / flags
        return arr.reshape(n).astype(dtype, copy=False)
    raise ValueError(f"field '{name}': shape {arr.shape} != expected {(n, *shape)}")


def _spec_list(specs: dict[str, tuple]) -> list:
    """Field specs as plain lists, so the check survives pickle, JSON or YAML round trips."""
    return [[k, list(shape), dt.str] for k, (shape, dt) in specs.items()]


def _shared(arr: np.ndarray) -> torch.Tensor:
    """A CPU tensor on the same memory as ``arr`` (a contiguous row slice of a buffer array).

    ``state_dict`` hands these out instead of numpy views: ``torch.save`` writes a tensor's
    storage straight into the checkpoint, while a numpy array is pickled, which for a full
    200,000-row buffer made several transient copies (peak memory 0.7 -> 2.3 GiB while saving).
    ``load_state_dict`` takes either (``np.asarray`` of a CPU tensor is a view).
    """
    return torch.from_numpy(np.ascontiguousarray(arr))


def _check_state(state: dict, key: str, expected: Any) -> None:
    got = state.get(key)
    if got != expected:
        raise ValueError(f"replay state_dict: '{key}' is {got!r}, this buffer has {expected!r}")


# --------------------------------------------------------------------------------------------------
# D_RL
# --------------------------------------------------------------------------------------------------


class PrioritizedReplay:
    """D_RL: proportional prioritized replay with protected demos and n-step windows.

    Arrays (public, read them freely, write only through the methods): ``x, p, a, r, x2, p2``
    (one row per slot), ``terminated``, ``episode_end`` (terminated or truncated) and ``is_demo``.
    """

    FIELDS = (*STEP_FIELDS, "terminated", "episode_end", "is_demo")

    def __init__(
        self,
        config: ReplayConfig,
        x_shape: tuple[int, ...],
        x_dtype: Any,
        n_predicates: int,
        action_shape: tuple[int, ...],
        action_dtype: Any,
        rng: np.random.Generator,
        keep_log_q: bool = False,
        *,
        share_frames: bool = True,
    ):
        if not isinstance(rng, np.random.Generator):
            raise TypeError("PrioritizedReplay needs an explicit np.random.Generator (RunRNG.np)")
        self.config = config
        self.capacity = config.capacity
        self.rng = rng
        self._specs = _specs(x_shape, x_dtype, n_predicates, action_shape, action_dtype)
        self._specs.update(
            terminated=((), np.dtype(bool)),
            episode_end=((), np.dtype(bool)),
            is_demo=((), np.dtype(bool)),
        )
        if keep_log_q:  # the behaviour policy's log q of each agent row; NaN for a demonstration
            self._specs["log_q"] = EXTRA_SPECS["log_q"]
        self._rows_store = _Rows(self.capacity, self._specs, share_frames)
        self._arrays = self._rows_store.arrays
        for k, v in self._arrays.items():
            setattr(self, k, v)
        self.tree = SumTree(self.capacity)
        self.n_demos = 0
        self._agent_size = 0  # written agent slots
        self._agent_ptr = 0  # next agent slot, relative to n_demos
        self.max_priority = 1.0  # largest raw priority (|td| + eps + bonus) seen, before ^alpha
        self.beta_step = 0  # sample() calls so far

    # -- sizes ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.n_demos + self._agent_size

    @property
    def agent_capacity(self) -> int:
        return self.capacity - self.n_demos

    @property
    def ptr(self) -> int:
        """Absolute index of the next agent slot to write (the oldest agent slot once full)."""
        return self.n_demos + self._agent_ptr

    @property
    def beta(self) -> float:
        c = self.config
        if c.beta_anneal_steps <= 0:
            return c.beta
        frac = min(1.0, self.beta_step / c.beta_anneal_steps)
        return c.beta + frac * (c.beta_final - c.beta)

    def gather(self, name: str, idx: np.ndarray) -> np.ndarray:
        """``array[name][idx]`` for any index shape, e.g. ``gather("x", batch.nidx)`` -> (B, n, ...)."""
        try:
            arr = self._arrays[name]
        except KeyError:
            raise KeyError(f"unknown replay field {name!r}; one of {self.FIELDS}") from None
        return arr[idx]

    def memory_bytes(self) -> int:
        """Bytes reserved by the arrays and the trees (committed lazily as slots fill); frames
        count the distinct planes they hold now (``frames.py``)."""
        return self._rows_store.nbytes() + self.tree._sum.nbytes + self.tree._min.nbytes

    # -- writes -----------------------------------------------------------------------------------
    def _rows(self, x, p, a, r, x2, p2, terminated, truncated, log_q=None) -> dict[str, np.ndarray]:
        sp = self._specs
        if log_q is not None and "log_q" not in sp:
            raise ValueError("this replay keeps no log q (build it with keep_log_q)")
        xs = _as_rows("x", x, *sp["x"], None)
        n = xs.shape[0]
        rows = {"x": xs}
        for name, value in (("p", p), ("a", a), ("r", r), ("x2", x2), ("p2", p2)):
            rows[name] = _as_rows(name, value, *sp[name], n)
        term = _as_rows("terminated", terminated, (), np.dtype(bool), n)
        trunc = (
            np.zeros(n, dtype=bool)
            if truncated is None
            else _as_rows("truncated", truncated, (), np.dtype(bool), n)
        )
        rows["terminated"] = term
        rows["episode_end"] = term | trunc
        if "log_q" in sp:
            rows["log_q"] = (
                np.full(n, np.nan, np.float32)
                if log_q is None
                else _as_rows("log_q", log_q, *sp["log_q"], n)
            )
        return rows

    def _write(self, slots: np.ndarray, rows: dict[str, np.ndarray], demo: bool) -> None:
        live = slots < self.n_demos + (0 if demo else self._agent_size)
        self._rows_store.write(slots, rows, live)
        self._arrays["is_demo"][slots] = demo
        self.tree.update(slots, self.max_priority**self.config.alpha)

    def add_demos(self, x, p, a, r, x2, p2, terminated, truncated=None) -> None:
        """Append one demo trajectory (arrays with a leading time axis) to the protected region.

        Call once per trajectory, before any agent transition. The last step is marked as an
        episode end so n-step windows never run from one demo into the next.
        """
        if self._agent_size > 0:
            raise RuntimeError("add_demos must be called before any agent transition is added")
        rows = self._rows(x, p, a, r, x2, p2, terminated, truncated)
        n = rows["x"].shape[0]
        if n == 0:
            return
        if self.n_demos + n >= self.capacity:
            raise ValueError(
                f"demos ({self.n_demos + n} transitions) must leave room in a replay of capacity {self.capacity}"
            )
        rows["episode_end"][-1] = True
        self._write(np.arange(self.n_demos, self.n_demos + n), rows, demo=True)
        self.n_demos += n

    def add_episode(self, x, p, a, r, x2, p2, terminated, truncated=None, log_q=None) -> None:
        """Add the transitions of one episode at once (vectorized); the last one ends the episode.

        If the episode is longer than the agent region only its last ``agent_capacity`` steps are
        kept. ``log_q``: the behaviour log-densities, for a replay that keeps them (else NaN).
        """
        rows = self._rows(x, p, a, r, x2, p2, terminated, truncated, log_q)
        if rows["x"].shape[0] == 0:
            return
        rows["episode_end"][-1] = True
        self._add_rows(rows)

    def add(self, x, p, a, r, x2, p2, terminated, truncated) -> None:
        """Add one agent transition; it gets the current max priority."""
        rows = self._rows(
            np.asarray(x)[None],
            np.asarray(p)[None],
            np.asarray(a)[None],
            np.asarray(r).reshape(1),
            np.asarray(x2)[None],
            np.asarray(p2)[None],
            np.asarray(terminated).reshape(1),
            np.asarray(truncated).reshape(1),
        )
        self._add_rows(rows)

    def _add_rows(self, rows: dict[str, np.ndarray]) -> None:
        cap = self.agent_capacity
        n = rows["x"].shape[0]
        if n > cap:  # only the newest ``cap`` survive; skip writing the rest (no repeated slots)
            skip = n - cap
            rows = {k: v[skip:] for k, v in rows.items()}
            self._agent_ptr = (self._agent_ptr + skip) % cap
            n = cap
        slots = self.n_demos + (self._agent_ptr + np.arange(n)) % cap
        self._write(slots, rows, demo=False)
        self._agent_ptr = (self._agent_ptr + n) % cap
        self._agent_size = min(cap, self._agent_size + n)

    # -- priorities -------------------------------------------------------------------------------
    def update_priorities(self, idx: np.ndarray, td_priorities: Any) -> None:
        """Store ``(|td| + eps + eps_demo * is_demo) ** alpha`` for the sampled ``idx``.

        ``td_priorities`` may be a numpy array or a torch tensor (any device).
        """
        if isinstance(td_priorities, torch.Tensor):
            td_priorities = td_priorities.detach().to("cpu", torch.float64).numpy()
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        prio = np.abs(np.asarray(td_priorities, dtype=np.float64).reshape(-1))
        if prio.shape != idx.shape:
            raise ValueError(
                f"update_priorities: {prio.shape[0]} priorities for {idx.shape[0]} indices"
            )
        if not np.isfinite(prio).all():
            raise ValueError("update_priorities: priorities must be finite (NaN or inf TD error?)")
        if idx.size == 0:
            return
        if idx.min() < 0 or idx.max() >= len(self):
            raise IndexError(f"update_priorities: index out of range [0, {len(self)})")
        raw = prio + self.config.eps + self.config.eps_demo * self._arrays["is_demo"][idx]
        self.max_priority = max(self.max_priority, float(raw.max(initial=0.0)))
        self.tree._set(idx, raw**self.config.alpha)  # finite, >= 0 and in range: checked above

    # -- sampling ---------------------------------------------------------------------------------
    def sample(self, batch_size: int) -> ReplayBatch:
        """Draw ``batch_size`` transitions with probability p_i^alpha / sum_j p_j^alpha.

        Stratified as in Schaul et al. (2016): the total is cut into ``batch_size`` equal segments
        and one value is drawn uniformly in each. Each call advances the beta schedule by one.
        """
        if len(self) == 0:
            raise ValueError("cannot sample from an empty PrioritizedReplay")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        tree = self.tree
        total = tree.total
        seg = total / batch_size
        values = (np.arange(batch_size) + self.rng.random(batch_size)) * seg
        idx = tree.find_prefix_sum(values)

        # w_i = (N P(i))^-beta / max_j (N P(j))^-beta = (p_min / p_i)^beta
        beta = self.beta
        self.beta_step += 1
        weights = (tree.min / tree.get(idx)) ** beta

        nidx, nmask, nlast, nsteps = self.nstep_window(idx)
        A = self._arrays
        return ReplayBatch(
            idx=idx,
            weights=weights.astype(np.float32),
            is_demo=A["is_demo"][idx],
            x=A["x"][idx],
            p=A["p"][idx],
            a=A["a"][idx],
            r=A["r"][idx],
            x2=A["x2"][idx],
            p2=A["p2"][idx],
            terminated=A["terminated"][idx],
            nidx=nidx,
            nmask=nmask,
            nlast=nlast,
            nsteps=nsteps,
        )

    def nstep_window(
        self, idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The n-step windows starting at ``idx``: ``(nidx, nmask, nlast, nsteps)``.

        Step k+1 is valid when step k was valid and did not end its episode, and the next slot is
        in the same region: below ``n_demos`` for demos; for agent slots, the ring successor, which
        must not be the write pointer (no stepping past the newest transition into older data).
        """
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        n = self.config.n_step
        B = idx.shape[0]
        nidx = np.empty((B, n), dtype=np.int64)
        nmask = np.empty((B, n), dtype=np.float32)
        ends = self._arrays["episode_end"]
        cur = kernels.nstep_windows(
            idx, ends, n, self.n_demos, self.capacity, self.ptr, nidx, nmask
        )
        nsteps = nmask.sum(axis=1).astype(np.int64)
        return nidx, nmask, cur, nsteps

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: written rows, priorities, pointers, max priority, beta step.

        Array entries are CPU tensors sharing the buffer's memory (see ``_shared``): serialize
        them before the next write.
        """
        n = len(self)
        leaves = self.tree._sum[self.tree.n_leaves : self.tree.n_leaves + n]  # writable view
        return {
            "kind": "PrioritizedReplay",
            "config": self.config.model_dump(),
            "specs": _spec_list(self._specs),
            "n_demos": self.n_demos,
            "agent_size": self._agent_size,
            "agent_ptr": self._agent_ptr,
            "max_priority": self.max_priority,
            "beta_step": self.beta_step,
            "priorities": _shared(leaves),
            "arrays": self._rows_store.state_dict(n),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _check_state(state, "kind", "PrioritizedReplay")
        _check_state(state, "specs", _spec_list(self._specs))
        # stored priorities are p^alpha and the layout depends on capacity; other fields may change
        for key in ("capacity", "alpha"):
            got, have = state["config"].get(key), getattr(self.config, key)
            if got != have:
                raise ValueError(
                    f"replay state_dict: config '{key}' is {got!r}, this buffer has {have!r}"
                )
        n = int(state["n_demos"]) + int(state["agent_size"])
        if n > self.capacity:
            raise ValueError(f"replay state_dict holds {n} rows, capacity is {self.capacity}")
        self._rows_store.load_state_dict(state["arrays"], n, "replay")
        leaves = np.zeros(self.capacity, dtype=np.float64)
        leaves[:n] = np.asarray(state["priorities"], dtype=np.float64)
        self.tree.rebuild(leaves)
        self.n_demos = int(state["n_demos"])
        self._agent_size = int(state["agent_size"])
        self._agent_ptr = int(state["agent_ptr"])
        self.max_priority = float(state["max_priority"])
        self.beta_step = int(state["beta_step"])


# --------------------------------------------------------------------------------------------------
# n-step returns
# --------------------------------------------------------------------------------------------------


def nstep_return(
    r_window: np.ndarray, nmask: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(sum_k gamma^k r_k over valid steps, gamma ** nsteps)`` for (B, n) rewards and a prefix mask.

    Masked steps are ignored even if they hold NaN or inf.
    """
    r_window = np.asarray(r_window)
    mask = np.asarray(nmask) > 0
    disc = float(gamma) ** np.arange(r_window.shape[1], dtype=np.float64)
    ret = (np.where(mask, r_window, 0.0) * disc).sum(axis=1)
    dtype = r_window.dtype if np.issubdtype(r_window.dtype, np.floating) else np.float64
    return ret.astype(dtype), (float(gamma) ** mask.sum(axis=1)).astype(dtype)


def nstep_return_torch(
    r_window: torch.Tensor, nmask: torch.Tensor, gamma: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch twin of ``nstep_return`` on ``r_window``'s device and dtype (differentiable in r)."""
    mask = nmask > 0
    n = r_window.shape[1]
    disc = float(gamma) ** torch.arange(n, device=r_window.device, dtype=r_window.dtype)
    ret = (
        torch.where(mask, r_window, torch.zeros((), dtype=r_window.dtype, device=r_window.device))
        * disc
    ).sum(dim=1)
    boot = float(gamma) ** mask.sum(dim=1).to(r_window.dtype)
    return ret, boot


# --------------------------------------------------------------------------------------------------
# D_success / D_failure
# --------------------------------------------------------------------------------------------------


class OutcomeBuffer:
    """A plain ring buffer of (x, p, a, r, x2, p2) with uniform sampling (D_success / D_failure).

    ``extra`` names fields of ``EXTRA_SPECS`` it keeps as well (SA-GAN-GCL's buffers); then
    ``add_episode`` needs exactly those."""

    FIELDS = STEP_FIELDS

    def __init__(
        self,
        capacity: int,
        x_shape: tuple[int, ...],
        x_dtype: Any,
        n_predicates: int,
        action_shape: tuple[int, ...],
        action_dtype: Any,
        rng: np.random.Generator,
        extra: Sequence[str] = (),
        *,
        share_frames: bool = True,
    ):
        if capacity < 1:
            raise ValueError(f"OutcomeBuffer capacity must be >= 1, got {capacity}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError("OutcomeBuffer needs an explicit np.random.Generator (RunRNG.np)")
        self.capacity = int(capacity)
        self.rng = rng
        self._specs = _specs(x_shape, x_dtype, n_predicates, action_shape, action_dtype)
        self.extra = tuple(extra)
        self._specs.update({k: EXTRA_SPECS[k] for k in self.extra})
        self.FIELDS = STEP_FIELDS + self.extra
        self._rows_store = _Rows(self.capacity, self._specs, share_frames)
        self._arrays = self._rows_store.arrays
        for k, v in self._arrays.items():
            setattr(self, k, v)
        self._size = 0
        self._ptr = 0

    def __len__(self) -> int:
        return self._size

    def memory_bytes(self) -> int:
        """As ``PrioritizedReplay.memory_bytes``."""
        return self._rows_store.nbytes()

    def add_episode(self, x, p, a, r, x2, p2, **extra) -> None:
        """Add the transitions of one episode (leading time axis); keeps the newest on overflow."""
        if set(extra) != set(self.extra):
            raise ValueError(
                f"this OutcomeBuffer takes the extra fields {self.extra}, got {tuple(extra)}"
            )
        xs = _as_rows("x", x, *self._specs["x"], None)
        n = xs.shape[0]
        rows = {"x": xs}
        for name, value in (("p", p), ("a", a), ("r", r), ("x2", x2), ("p2", p2), *extra.items()):
            rows[name] = _as_rows(name, value, *self._specs[name], n)
        if n == 0:
            return
        if n > self.capacity:
            skip = n - self.capacity
            rows = {k: v[skip:] for k, v in rows.items()}
            self._ptr = (self._ptr + skip) % self.capacity
            n = self.capacity
        slots = (self._ptr + np.arange(n)) % self.capacity
        self._rows_store.write(slots, rows, slots < self._size)
        self._ptr = (self._ptr + n) % self.capacity
        self._size = min(self.capacity, self._size + n)

    def add(self, x, p, a, r, x2, p2) -> None:
        self.add_episode(
            np.asarray(x)[None],
            np.asarray(p)[None],
            np.asarray(a)[None],
            np.asarray(r).reshape(1),
            np.asarray(x2)[None],
            np.asarray(p2)[None],
        )

    def sample(self, batch_size: int) -> OutcomeBatch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty OutcomeBuffer (check len() first)")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        idx = self.rng.integers(0, self._size, size=batch_size)
        A = self._arrays
        return OutcomeBatch(idx=idx, **{k: A[k][idx] for k in self.FIELDS})

    def newest(self, n: int) -> OutcomeBatch:
        """The ``n`` most recently added transitions (all of them when fewer), oldest first; no
        random draw, so evaluating on them leaves the run's generator alone."""
        n = min(int(n), self._size)
        idx = (self._ptr - n + np.arange(n)) % self.capacity
        A = self._arrays
        return OutcomeBatch(idx=idx, **{k: A[k][idx] for k in self.FIELDS})

    def state_dict(self) -> dict[str, Any]:
        """Rows, size and pointer; array entries are tensors sharing the buffer's memory
        (``_shared``), serialize them before the next write."""
        return {
            "kind": "OutcomeBuffer",
            "capacity": self.capacity,
            "specs": _spec_list(self._specs),
            "size": self._size,
            "ptr": self._ptr,
            "arrays": self._rows_store.state_dict(self._size),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _check_state(state, "kind", "OutcomeBuffer")
        _check_state(state, "capacity", self.capacity)
        _check_state(state, "specs", _spec_list(self._specs))
        n = int(state["size"])
        self._rows_store.load_state_dict(state["arrays"], n, "outcome")
        self._size = n
        self._ptr = int(state["ptr"])
