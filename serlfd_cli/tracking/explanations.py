"""The explanation record (schema version 1): one tracked episode's frames, p and u as a file.

One ``.npz`` file per tracked episode, written by the trainer as the MLflow artifact
``explain/episode_<K>.npz`` (``artifact_path(K)``; write it with ``save_explanation``). Arrays
(``T`` = steps recorded, ``N`` = predicates; loaded with ``allow_pickle=False``, so no object
arrays):

=================  ===============  =========  ====================================================
field              shape            dtype      meaning
=================  ===============  =========  ====================================================
``frames``         (T, H, W, 3)     uint8      RGB frame seen at each step (T >= 1)
``p``              (T, N)           numeric    predicate values c_i(s_t), each -1 or +1
``u``              (T, N)           float      SE-Net utilities u_t = SE-Net(s_t), finite, any sign
``predicate_names`` (N,)            str (U)    the domain's predicate names, in column order
``rewards``        (T,)             float      optional: environment reward at each step
``steps``          (T,)             int        optional: the env step of each row (default 0..T-1;
                                               lets the trainer record a subsampled trajectory)
``schema_version`` ()               int        optional: 1
``domain``, ``agent``, ``variant``  () str    optional metadata, shown in the figure title
``seed``, ``episode`` ()            int        optional metadata, shown in the figure title
=================  ===============  =========  ====================================================

Other fields are ignored (room to grow). ``load_explanation`` raises ``SerlfdError`` naming the
file and the field for anything else.

The record is data, not a figure: the run's ``ExplanationObserver`` writes it with
``save_explanation`` (no matplotlib in a training worker), ``serlfd plot explain``
(``plots.explain``) reads it with ``load_explanation`` and draws it.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from serlfd_cli.errors import SerlfdError
from serlfd_cli.system.files import atomic_file

SCHEMA_VERSION = 1
ARTIFACT_DIR = "explain"
_META_STR = ("domain", "agent", "variant", "layout")
_META_INT = ("seed", "episode")


def artifact_path(episode: int, swapped: bool = False) -> str:
    """The artifact path the trainer logs a record under: ``explain/episode_<K>.npz``, or
    ``explain/swapped_<K>.npz`` for the greedy episode in the demonstrations' unseen colour
    layout that ends a run of K episodes."""
    return f"{ARTIFACT_DIR}/{'swapped' if swapped else 'episode'}_{int(episode)}.npz"


@dataclass(frozen=True)
class ExplanationRecord:
    """One tracked trajectory's self-explanations (see the module docstring for the fields)."""

    frames: np.ndarray  # (T, H, W, 3) uint8
    p: np.ndarray  # (T, N) float32 in {-1, +1}
    u: np.ndarray  # (T, N) float64
    predicate_names: tuple[str, ...]
    rewards: np.ndarray | None = None  # (T,)
    steps: np.ndarray | None = None  # (T,) int; None means 0..T-1
    meta: dict[str, str | int] = field(default_factory=dict)
    path: str | None = None

    @property
    def n_steps(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_predicates(self) -> int:
        return len(self.predicate_names)

    @property
    def step_numbers(self) -> np.ndarray:
        return np.arange(self.n_steps) if self.steps is None else self.steps


def _validate(arrays: dict[str, np.ndarray], path: str | None) -> ExplanationRecord:
    def fail(name: str, message: str) -> SerlfdError:
        return SerlfdError(message, path=path, field=name)

    for name in ("frames", "p", "u", "predicate_names"):
        if name not in arrays:
            raise fail(name, "missing (an explanation record needs frames, p, u, predicate_names)")
    frames = arrays["frames"]
    if frames.dtype != np.uint8:
        raise fail("frames", f"dtype {frames.dtype} != uint8")
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise fail("frames", f"shape {frames.shape} is not (T, H, W, 3)")
    t = frames.shape[0]
    if t < 1 or frames.shape[1] < 1 or frames.shape[2] < 1:
        raise fail("frames", f"shape {frames.shape} is empty")

    names = arrays["predicate_names"]
    if names.dtype.kind == "S":
        names = names.astype(str)
    if names.dtype.kind != "U" or names.ndim != 1 or names.size < 1:
        raise fail(
            "predicate_names",
            f"must be a non-empty 1-D string array, got {names.dtype} {names.shape}",
        )
    n = names.size

    p = arrays["p"]
    if p.dtype.kind not in "biuf" or p.shape != (t, n):
        raise fail("p", f"shape {p.shape} dtype {p.dtype}; expected numeric ({t}, {n}) (T, N)")
    bad = ~np.isin(p, (-1, 1))
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise fail("p", f"values must be -1 or +1; p{list(where)} = {p[where]!r}")

    u = arrays["u"]
    if u.dtype.kind not in "iuf" or u.shape != (t, n):
        raise fail("u", f"shape {u.shape} dtype {u.dtype}; expected numeric ({t}, {n}) (T, N)")
    if not np.isfinite(u).all():
        raise fail("u", "contains NaN or infinite values")

    rewards = arrays.get("rewards")
    if rewards is not None:
        if rewards.dtype.kind not in "biuf" or rewards.shape != (t,):
            raise fail(
                "rewards", f"shape {rewards.shape} dtype {rewards.dtype}; expected numeric ({t},)"
            )
        rewards = rewards.astype(np.float64)
    steps = arrays.get("steps")
    if steps is not None:
        if steps.dtype.kind not in "iu" or steps.shape != (t,):
            raise fail("steps", f"shape {steps.shape} dtype {steps.dtype}; expected integer ({t},)")
        steps = steps.astype(np.int64)
    version = arrays.get("schema_version")
    if version is not None and (version.shape != () or int(version) > SCHEMA_VERSION):
        raise fail(
            "schema_version", f"{version!r} is not supported (this version reads {SCHEMA_VERSION})"
        )

    meta: dict[str, str | int] = {}
    for key in _META_STR + _META_INT:
        value = arrays.get(key)
        if value is None:
            continue
        if value.shape != ():
            raise fail(key, f"must be a scalar, got shape {value.shape}")
        if key in _META_INT:
            if value.dtype.kind not in "iu":
                raise fail(key, f"must be an integer, got {value.dtype}")
            meta[key] = int(value)
        else:
            if value.dtype.kind not in "US":
                raise fail(key, f"must be a string, got {value.dtype}")
            meta[key] = str(value.astype(str))
    return ExplanationRecord(
        frames=frames,
        p=p.astype(np.float32),
        u=u.astype(np.float64),
        predicate_names=tuple(str(s) for s in names),
        rewards=rewards,
        steps=steps,
        meta=meta,
        path=path,
    )


def load_explanation(path: Path | str) -> ExplanationRecord:
    """Read and validate an explanation record (``.npz``, schema in the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise SerlfdError("explanation record not found", path=path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {}
            for key in npz.files:
                try:
                    arrays[key] = npz[key]
                except ValueError as err:  # object arrays need pickle: refused
                    raise SerlfdError(
                        f"cannot be read without pickle ({err})", path=path, field=key
                    ) from None
    except SerlfdError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise SerlfdError(f"not a readable .npz explanation record ({err})", path=path) from None
    return _validate(arrays, str(path))


def save_explanation(
    path: Path | str,
    frames: np.ndarray,
    p: np.ndarray,
    u: np.ndarray,
    predicate_names: tuple[str, ...] | list[str] | np.ndarray,
    rewards: np.ndarray | None = None,
    steps: np.ndarray | None = None,
    **meta: str | int,
) -> Path:
    """Validate and write an explanation record (compressed ``.npz``, written to a temporary name
    and renamed into place). ``meta`` takes domain, agent, variant (str), seed, episode (int)."""
    path = Path(path)
    unknown = set(meta) - set(_META_STR + _META_INT)
    if unknown:
        raise SerlfdError(f"unknown metadata {sorted(unknown)}", path=path, field="meta")
    arrays: dict[str, np.ndarray] = {
        "schema_version": np.asarray(SCHEMA_VERSION, dtype=np.int64),
        "frames": np.asarray(frames),
        "p": np.asarray(p, dtype=np.float32),
        "u": np.asarray(u, dtype=np.float32),
        "predicate_names": np.asarray([str(s) for s in predicate_names], dtype=str),
    }
    if rewards is not None:
        arrays["rewards"] = np.asarray(rewards, dtype=np.float32)
    if steps is not None:
        arrays["steps"] = np.asarray(steps, dtype=np.int64)
    for key, value in meta.items():
        arrays[key] = np.asarray(value, dtype=np.int64 if key in _META_INT else str)
    _validate(arrays, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, fsync=False) as fh:
        np.savez_compressed(fh, **arrays)
    return path
