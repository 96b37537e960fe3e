"""Frame observations stored once: a pool of image planes that every row's ``x`` and ``x2`` index.

A stacked-frame observation (Pacman's ``x`` is the last three RGB frames, ``(9, 36, 100)`` uint8)
shares most of its planes with its neighbours: ``x2`` of step t is ``x`` of step t + 1, and ``x``
of step t + 1 repeats two of the frames of ``x`` of step t. Stored whole, each new frame is kept
about six times. Here each distinct plane (one ``(36, 100)`` channel) is kept once in a pool, and a
row holds the pool indices of its channels, as the frame-stacking replays of DQN do (Mnih et al.
2015, the "frame history" of their replay memory). The planes are found by their content
(a BLAKE2b digest, confirmed byte for byte), so nothing here knows how a domain stacks its
frames, and a row read back is bit for bit the row that was written.

``FrameField`` stands where a buffer's ``x`` or ``x2`` array stood: ``field[idx]`` for any index
(an int, a slice, an array of any shape) gives ``(*idx_shape, C, H, W)``, as ``array[idx]`` did.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import torch

__all__ = ["FramePool", "FrameField", "is_frame_shape"]


def is_frame_shape(shape: tuple[int, ...], dtype: Any) -> bool:
    """Observations kept as planes: uint8 images, channels first (``(C, H, W)``)."""
    return len(shape) == 3 and np.dtype(dtype) == np.uint8


def _digest(plane: np.ndarray) -> bytes:
    return hashlib.blake2b(plane.tobytes(), digest_size=16).digest()


class FramePool:
    """The distinct planes of one buffer, each with the number of row channels that use it.

    ``rows`` rows of ``fields`` (``("x", "x2")``) of ``(C, H, W)`` each. The pool has room for
    every channel of every row to differ (``rows * len(fields) * C`` planes); like the buffers'
    arrays, it is allocated with ``np.zeros`` and only the planes written are committed, which are
    the distinct ones (a freed plane is reused first).
    """

    def __init__(self, rows: int, shape: tuple[int, ...], fields: tuple[str, ...] = ("x", "x2")):
        self.shape = tuple(int(d) for d in shape)
        channels, *plane = self.shape
        self.fields = tuple(fields)
        self.planes = np.zeros((rows * len(self.fields) * channels, *plane), dtype=np.uint8)
        self.uses = np.zeros(self.planes.shape[0], dtype=np.int64)
        self.index = {f: np.zeros((rows, channels), dtype=np.int32) for f in self.fields}
        self._by_digest: dict[bytes, int] = {}
        self._digest_of: dict[int, bytes] = {}
        self._free: list[int] = []
        self.high = 0  # planes [0, high) have been written at least once

    # -- planes -----------------------------------------------------------------------------------
    def _intern(self, plane: np.ndarray) -> int:
        key = _digest(plane)
        i = self._by_digest.get(key)
        if i is not None and np.array_equal(self.planes[i], plane):
            self.uses[i] += 1
            return i
        i = self._free.pop() if self._free else self._grow()
        self.planes[i] = plane
        self.uses[i] = 1
        if key not in self._by_digest:  # a digest clash keeps the first plane findable
            self._by_digest[key] = i
            self._digest_of[i] = key
        return i

    def _grow(self) -> int:
        self.high += 1
        return self.high - 1

    def _release(self, i: int) -> None:
        self.uses[i] -= 1
        if self.uses[i] == 0:
            key = self._digest_of.pop(i, None)
            if key is not None:
                del self._by_digest[key]
            self._free.append(i)

    # -- rows -------------------------------------------------------------------------------------
    def write(self, slots: np.ndarray, values: dict[str, np.ndarray], live: np.ndarray) -> None:
        """Rows ``slots`` of each field get ``values[field]`` (``(n, C, H, W)``), in order; a
        slot whose ``live`` flag is set held a row before, whose planes are let go first."""
        for k, slot in enumerate(np.asarray(slots, dtype=np.int64)):
            for field in self.fields:
                old = self.index[field][slot].copy() if live[k] else ()
                self.index[field][slot] = [self._intern(c) for c in values[field][k]]
                for i in old:
                    self._release(int(i))

    def field(self, name: str) -> FrameField:
        return FrameField(self, name)

    def nbytes(self) -> int:
        """Bytes the written planes and the row indices take."""
        index = sum(a.nbytes for a in self.index.values())
        return self.high * self.planes[0].nbytes + self.uses[: self.high].nbytes + index

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self, rows: int) -> dict[str, Any]:
        """The written planes and the first ``rows`` rows' indices, as tensors sharing memory."""
        return {
            "planes": torch.from_numpy(self.planes[: self.high]),
            **{f"index_{f}": torch.from_numpy(self.index[f][:rows]) for f in self.fields},
        }

    def load_state_dict(self, state: dict[str, Any], rows: int) -> None:
        planes = np.asarray(state["planes"])
        if planes.ndim != 3 or planes.shape[1:] != self.planes.shape[1:]:
            raise ValueError(f"frame pool state: planes of shape {planes.shape}")
        if planes.shape[0] > self.planes.shape[0]:
            raise ValueError(f"frame pool state: {planes.shape[0]} planes, room for fewer")
        for f in self.fields:
            index = np.asarray(state[f"index_{f}"])
            if index.shape != (rows, self.shape[0]) or index.dtype != np.int32:
                raise ValueError(f"frame pool state: index_{f} is {index.dtype} {index.shape}")
            if index.size and (index.min() < 0 or index.max() >= planes.shape[0]):
                raise ValueError(f"frame pool state: index_{f} points outside its planes")
        self.high = planes.shape[0]
        self.planes[: self.high] = planes
        self.uses[:] = 0
        for f in self.fields:
            self.index[f][:rows] = np.asarray(state[f"index_{f}"])
            np.add.at(self.uses, self.index[f][:rows].reshape(-1), 1)
        self._rebuild_lookup()

    def load_rows(self, values: dict[str, np.ndarray]) -> None:
        """Rows ``0 .. n`` from whole arrays (a checkpoint written before planes were shared)."""
        n = values[self.fields[0]].shape[0]
        self.high, self.uses[:] = 0, 0
        self._by_digest, self._digest_of, self._free = {}, {}, []
        self.write(np.arange(n), values, np.zeros(n, dtype=bool))

    def _rebuild_lookup(self) -> None:
        self._by_digest, self._digest_of = {}, {}
        self._free = [i for i in range(self.high - 1, -1, -1) if self.uses[i] == 0]
        for i in range(self.high):
            if self.uses[i] > 0:
                key = _digest(self.planes[i])
                if key not in self._by_digest:
                    self._by_digest[key] = i
                    self._digest_of[i] = key


class FrameField:
    """One field (``x`` or ``x2``) of a ``FramePool``, read like the array it replaces."""

    def __init__(self, pool: FramePool, name: str):
        self.pool, self.name = pool, name
        self.dtype = np.dtype(np.uint8)

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.pool.index[self.name].shape[0], *self.pool.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, idx: Any) -> np.ndarray:
        return self.pool.planes[self.pool.index[self.name][idx]]

    def __setitem__(self, idx: Any, value: Any) -> None:
        raise TypeError(f"rows of '{self.name}' are written through their buffer, not in place")
