"""Demonstration format v1: one episode per ``.npz`` file, validated when built and when loaded.

Layout on disk: ``demos/<domain>/ep_NNN.npz`` (``NNN`` from 000), written by
``np.savez_compressed`` through a temporary file in the same folder, ``fsync`` and ``os.replace``,
so an interrupted write never leaves a half-written episode behind. The check that the name is free
and the rename are one step under an exclusive ``flock`` on the folder, so two sessions saving into
one folder never both take one name (:func:`save_next_episode` then takes the next one). The file gets the mode any new
file gets (0666 less the umask: 0644 usually), so a lab can share its demonstrations.

Arrays of one episode of ``T >= 1`` steps (``N`` predicates)::

    x           (T, *x_shape)    raw state s_t: float32 vector (robots) or uint8 (9, 36, 100) frames (Pacman)
    p           (T, N) float32   predicate values of s_t, each -1 or +1
    a           (T, 4) float32   robot action [dx, dy, dz, dyaw] in [-1, 1]  |  (T,) int64 Pacman action 0..4
    r           (T,) float32     environment reward of step t (no shaping)
    x2, p2      like x, p        next state s_{t+1} and its predicates (x2[t] == x[t+1], p2[t] == p[t+1])
    terminated  (T,) bool        only the last step may be True
    truncated   (T,) bool        only the last step may be True
    frames      (T+1, H, W, 3) uint8, optional: rendered images of s_0 .. s_T
    meta        0-d unicode array holding a JSON object (below)

``meta`` keys: ``format_version`` (1), ``domain`` (short name, e.g. ``robot-push``), ``env_id``,
``env_version``, ``predicate_names`` (must equal the env's vocabulary), ``colour_layout``
(``blue_on_L1`` | ``yellow_on_L1`` for robots, ``null`` for Pacman), ``seed`` (the reset seed),
``reset_options`` (the ``options`` passed to ``reset``, or ``null``), ``collected_by``
(``keyboard-terminal`` | ``keyboard-gui`` | ``scripted-keys`` | ``minari``: imported from a Minari
dataset that serlfd did not write), ``keys`` (one action key per step, arrow keys stored as their
w/a/s/d equivalents; ``?`` for an imported action that no key gives), ``success`` (bool),
``created`` (ISO 8601 time) and ``serlfd_version``.

Replaying: ``env.reset(seed=meta.seed, options=meta.reset_options)`` then ``env.step(a[t])`` for each
``t`` reproduces ``x``, ``p`` and ``r`` (the environments are deterministic given the seed).

Every problem is reported as a :class:`~serlfd_cli.errors.SerlfdError` naming the file and the field.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import re
import tempfile
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from serlfd_cli import __version__
from serlfd_cli.demos.transitions import TRANSITION_FIELDS
from serlfd_cli.envs import split_observation
from serlfd_cli.envs.registry import DOMAINS, DomainSpec
from serlfd_cli.errors import SerlfdError

FORMAT_VERSION = 1
COLLECTED_BY: tuple[str, ...] = ("keyboard-terminal", "keyboard-gui", "scripted-keys", "minari")
DEMOS_ROOT = Path(__file__).resolve().parents[2] / "demos"
EPISODE_GLOB = "ep_*.npz"
_EPISODE_RE = re.compile(r"^ep_(\d+)\.npz$")
_EPISODE_NAME = re.compile(r"ep_[0-9]+\.npz")  # a plain episode file name, nothing else


class EpisodeExists(SerlfdError):
    """The episode file is there already (another session may have just saved it)."""


def check_episode_name(name: str, *, path: str | Path | None = None, field: str | None = None):
    """``name`` when it is a plain episode file name (``ep_NNN.npz``: no folder, no ``..``, no
    other character), as a name read from a file someone else wrote must be before it becomes a
    path; else SerlfdError naming ``path`` and ``field``."""
    if not isinstance(name, str) or not _EPISODE_NAME.fullmatch(name):
        raise SerlfdError(
            f"{name!r} is not a plain episode file name (ep_NNN.npz)", path=path, field=field
        )
    return name


ARRAY_FIELDS: tuple[str, ...] = TRANSITION_FIELDS
OPTIONAL_ARRAY_FIELDS: tuple[str, ...] = ("frames",)
META_KEYS: tuple[str, ...] = (
    "format_version",
    "domain",
    "env_id",
    "env_version",
    "predicate_names",
    "colour_layout",
    "seed",
    "reset_options",
    "collected_by",
    "keys",
    "success",
    "created",
    "serlfd_version",
)


def is_robot(domain: str) -> bool:
    """Vector actions and colour layouts (the robot domains), as opposed to Pacman's keys."""
    return not DOMAINS[domain].discrete


def _check_actions(a: np.ndarray, spec: DomainSpec) -> None:
    space = spec.action_space
    if spec.discrete:
        if ((a < space.start) | (a >= space.start + space.n)).any():
            last = space.start + space.n - 1
            raise _bad("a", f"{spec.name} actions must be integers in {space.start}..{last}")
    elif (a < space.low).any() or (a > space.high).any():
        raise _bad("a", f"{spec.name} actions must lie in [{space.low.min()}, {space.high.max()}]")


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def _bad(field_name: str, message: str) -> SerlfdError:
    return SerlfdError(message, field=field_name)


@dataclass(frozen=True)
class DemoMeta:
    """The JSON ``meta`` record of one episode (see the module docstring)."""

    domain: str
    env_id: str
    env_version: int
    predicate_names: tuple[str, ...]
    colour_layout: str | None
    seed: int
    collected_by: str
    keys: tuple[str, ...]
    success: bool
    reset_options: dict[str, Any] | None = None
    created: str = field(default_factory=now_iso)
    serlfd_version: str = __version__
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        def want(name: str, ok: bool, message: str) -> None:
            if not ok:
                raise _bad(f"meta.{name}", message)

        want(
            "format_version",
            self.format_version == FORMAT_VERSION and type(self.format_version) is int,
            f"unknown format version {self.format_version!r} (this serlfd reads version {FORMAT_VERSION})",
        )
        want(
            "domain",
            self.domain in DOMAINS,
            f"unknown domain {self.domain!r} (known: {', '.join(DOMAINS)})",
        )
        want(
            "env_id",
            isinstance(self.env_id, str) and bool(self.env_id),
            "must be a non-empty string",
        )
        want(
            "env_version",
            isinstance(self.env_version, int) and not isinstance(self.env_version, bool),
            f"must be an integer, got {self.env_version!r}",
        )
        object.__setattr__(self, "predicate_names", tuple(self.predicate_names))
        spec = DOMAINS[self.domain]
        expected = spec.predicate_names
        want(
            "predicate_names",
            self.predicate_names == expected,
            f"{list(self.predicate_names)} do not match the {self.domain} env's {list(expected)}",
        )
        if spec.colour_layouts:
            want(
                "colour_layout",
                self.colour_layout in spec.colour_layouts,
                f"{self.colour_layout!r} is not one of {', '.join(spec.colour_layouts)}",
            )
        else:
            want("colour_layout", self.colour_layout is None, f"must be null for {self.domain}")
        want(
            "seed",
            isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
            f"must be a non-negative integer, got {self.seed!r}",
        )
        want(
            "reset_options",
            self.reset_options is None or isinstance(self.reset_options, dict),
            "must be an object or null",
        )
        want(
            "collected_by",
            self.collected_by in COLLECTED_BY,
            f"{self.collected_by!r} is not one of {', '.join(COLLECTED_BY)}",
        )
        object.__setattr__(self, "keys", tuple(self.keys))
        want("keys", all(isinstance(k, str) and k for k in self.keys), "must be non-empty strings")
        want(
            "success",
            isinstance(self.success, bool),
            f"must be true or false, got {self.success!r}",
        )
        want("created", isinstance(self.created, str), "must be an ISO time string")
        want("serlfd_version", isinstance(self.serlfd_version, str), "must be a string")

    def to_json(self) -> str:
        record = {f.name: getattr(self, f.name) for f in fields(self)}
        record["predicate_names"] = list(self.predicate_names)
        record["keys"] = list(self.keys)
        return json.dumps(record, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> DemoMeta:
        try:
            record = json.loads(text)
        except json.JSONDecodeError as err:
            raise _bad("meta", f"not valid JSON ({err.msg} at char {err.pos})") from None
        if not isinstance(record, dict):
            raise _bad("meta", "must be a JSON object")
        # The version decides how to read the rest, so it is checked first.
        if "format_version" not in record:
            raise _bad("meta.format_version", "missing")
        if record["format_version"] != FORMAT_VERSION:
            raise _bad(
                "meta.format_version",
                f"unknown format version {record['format_version']!r} "
                f"(this serlfd reads version {FORMAT_VERSION})",
            )
        missing = [k for k in META_KEYS if k not in record]
        if missing:
            raise _bad(f"meta.{missing[0]}", "missing")
        unknown = sorted(set(record) - set(META_KEYS))
        if unknown:
            raise _bad(f"meta.{unknown[0]}", "unknown key")
        return cls(**record)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One demonstration episode; shapes, dtypes and values are checked when it is built."""

    x: np.ndarray
    p: np.ndarray
    a: np.ndarray
    r: np.ndarray
    x2: np.ndarray
    p2: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    meta: DemoMeta
    frames: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.meta, DemoMeta):
            raise _bad("meta", f"must be a DemoMeta, got {type(self.meta).__name__}")
        for name in ARRAY_FIELDS + OPTIONAL_ARRAY_FIELDS:
            value = getattr(self, name)
            if value is None and name in OPTIONAL_ARRAY_FIELDS:
                continue
            if not isinstance(value, np.ndarray):
                raise _bad(name, f"must be a numpy array, got {type(value).__name__}")
        spec = DOMAINS[self.meta.domain]
        if self.x.ndim < 2:
            raise _bad("x", f"shape {self.x.shape}: expected (T, *state_shape)")
        T = self.x.shape[0]
        if T < 1:
            raise _bad("x", "empty episode: T must be >= 1")

        def shape(name: str, expected: tuple[int, ...]) -> None:
            got = getattr(self, name).shape
            if got != expected:
                raise _bad(name, f"shape {got} != expected {expected}")

        def dtype(name: str, expected: type) -> None:
            got = getattr(self, name).dtype
            if got != np.dtype(expected):
                raise _bad(name, f"dtype {got} != expected {np.dtype(expected)}")

        n_pred = len(self.meta.predicate_names)
        if spec.state_shape is None:
            if self.x.ndim != 2:
                raise _bad(
                    "x", f"shape {self.x.shape}: a {spec.name} state is a vector, expected (T, D)"
                )
        else:
            shape("x", (T, *spec.state_shape))
        dtype("x", np.dtype(spec.state_dtype))
        shape("a", (T, *spec.action_space.shape))
        dtype("a", np.int64 if spec.discrete else spec.action_space.dtype)
        shape("x2", self.x.shape)
        dtype("x2", self.x.dtype)
        for name in ("p", "p2"):
            shape(name, (T, n_pred))
            dtype(name, np.float32)
        shape("r", (T,))
        dtype("r", np.float32)
        for name in ("terminated", "truncated"):
            shape(name, (T,))
            dtype(name, np.bool_)
            if getattr(self, name)[:-1].any():
                step = int(np.flatnonzero(getattr(self, name)[:-1])[0])
                raise _bad(
                    name, f"step {step} of {T} is {name}: only the last step may end the episode"
                )
        if self.frames is not None:
            if self.frames.ndim != 4 or self.frames.shape[0] != T + 1 or self.frames.shape[3] != 3:
                raise _bad("frames", f"shape {self.frames.shape} != expected ({T + 1}, H, W, 3)")
            dtype("frames", np.uint8)

        for name in ("x", "x2", "a", "r", "p", "p2"):
            arr = getattr(self, name)
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
                raise _bad(name, f"non-finite value {arr[idx]} at index {idx}")
        for name in ("p", "p2"):
            arr = getattr(self, name)
            bad = ~np.isin(arr, (-1.0, 1.0))
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                raise _bad(name, f"predicate value {arr[idx]} at index {idx} is not -1 or +1")
        _check_actions(self.a, spec)
        # One contiguous episode: each next state is the following step's state.
        if T > 1:
            for now, nxt in (("x", "x2"), ("p", "p2")):
                jump = np.flatnonzero(
                    (getattr(self, nxt)[:-1] != getattr(self, now)[1:])
                    .reshape(T - 1, -1)
                    .any(axis=1)
                )
                if jump.size:
                    raise _bad(
                        nxt, f"{nxt}[{jump[0]}] != {now}[{jump[0] + 1}]: not one contiguous episode"
                    )
        if len(self.meta.keys) != T:
            raise _bad("meta.keys", f"{len(self.meta.keys)} keys for {T} steps")
        if self.meta.success and not self.terminated[-1]:
            raise _bad("meta.success", "a successful episode must end with terminated=True")

    def __len__(self) -> int:
        return int(self.x.shape[0])

    @property
    def domain(self) -> str:
        return self.meta.domain

    @property
    def success(self) -> bool:
        return self.meta.success

    @property
    def episode_return(self) -> float:
        return float(self.r.sum())

    def arrays(self) -> dict[str, np.ndarray]:
        out = {name: getattr(self, name) for name in ARRAY_FIELDS}
        if self.frames is not None:
            out["frames"] = self.frames
        return out


FILE_MODE = 0o666  # what open() asks for; the umask takes its bits away


def current_umask() -> int:
    """The process's umask, read without changing it where Linux shows it (/proc), else by the
    usual set-and-restore."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _folder_locked(folder: Path):
    """An exclusive ``flock`` on the folder itself (no lock file among the episodes) while the
    block runs; where the file system has no such lock, the block runs without it."""
    try:
        import fcntl

        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except (ImportError, OSError):
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass  # (no flock here: the rename below still never leaves a partial file)
        yield
    finally:
        os.close(fd)  # releases the flock


def save_trajectory(traj: Trajectory, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``traj`` to ``path`` atomically: temp file in the same folder, fsync, ``os.replace``.

    Without ``overwrite`` the name is taken exclusively: the check that it is free and the rename
    run under the folder's lock, so of two sessions saving one name only one succeeds; the other
    gets :class:`EpisodeExists` (and its temp file is removed)."""
    if not isinstance(traj, Trajectory):
        raise SerlfdError(f"expected a Trajectory, got {type(traj).__name__}", path=path)
    path = Path(path)
    if path.suffix != ".npz":
        raise SerlfdError("a demonstration file must end in .npz", path=path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise EpisodeExists("already exists (refusing to overwrite a saved episode)", path=path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = Path(tmp_name)
    try:
        # mkstemp makes the file private (0600); a saved episode is a file like any other,
        # readable by the group and the lab (0644 under the usual umask 022)
        os.fchmod(fd, FILE_MODE & ~current_umask())
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(traj.meta.to_json()), **traj.arrays())
            fh.flush()
            os.fsync(fh.fileno())
        with _folder_locked(path.parent):
            if (path.exists() or path.is_symlink()) and not overwrite:
                raise EpisodeExists(
                    "already exists (refusing to overwrite a saved episode)", path=path
                )
            os.replace(tmp, path)
    except BaseException:
        # Ctrl-C, a full disk or a crash before the rename: the target is untouched, the temp removed.
        tmp.unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass  # some file systems cannot fsync a folder; the rename itself is still atomic
    return path


def load_trajectory(path: str | Path, expected_domain: str | None = None) -> Trajectory:
    """Read and validate one episode file; any problem is a SerlfdError naming the file and field."""
    path = Path(path)
    if not path.is_file():
        raise SerlfdError("no such demonstration file", path=path)
    try:
        with path.open("rb") as fh:
            head = fh.read(4)
    except OSError as err:
        raise SerlfdError(f"cannot read it ({err.strerror or err})", path=path) from None
    if head not in (b"PK\x03\x04", b"PK\x05\x06"):  # numpy would try it as a pickle
        raise SerlfdError(
            "not an .npz file: it is not a zip archive of arrays (another file renamed .npz?)",
            path=path,
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            names = set(data.files)
            loaded = {
                name: data[name] for name in names
            }  # reads every member: truncation shows here
    except Exception as err:  # BadZipFile, EOFError, zlib.error, ValueError...: a damaged file
        raise SerlfdError(
            f"not a readable .npz file (truncated or corrupt: {type(err).__name__}: {err})",
            path=path,
        ) from None
    try:
        if "meta" not in loaded:
            raise _bad("meta", "missing array")
        meta_arr = loaded.pop("meta")
        if meta_arr.shape != () or meta_arr.dtype.kind != "U":
            raise _bad(
                "meta",
                f"must be a JSON string, got {meta_arr.dtype} array of shape {meta_arr.shape}",
            )
        meta = DemoMeta.from_json(str(meta_arr[()]))
        if expected_domain is not None and meta.domain != expected_domain:
            raise _bad("meta.domain", f"domain {meta.domain!r} != expected {expected_domain!r}")
        for name in ARRAY_FIELDS:
            if name not in loaded:
                raise _bad(name, "missing array")
        unknown = sorted(set(loaded) - set(ARRAY_FIELDS) - set(OPTIONAL_ARRAY_FIELDS))
        if unknown:
            raise _bad(unknown[0], "unknown array")
        return Trajectory(meta=meta, **loaded)
    except SerlfdError as err:
        raise SerlfdError(err.message, path=path, field=err.field) from None
    except TypeError as err:
        raise SerlfdError(f"bad meta record: {err}", path=path, field="meta") from None


def episode_paths(folder: str | Path) -> list[Path]:
    """The episode files of a folder in episode order (temp files and other names ignored)."""
    folder = Path(folder)
    found = [p for p in folder.glob(EPISODE_GLOB) if _EPISODE_RE.match(p.name)]
    return sorted(found, key=lambda p: int(_EPISODE_RE.match(p.name).group(1)))


def next_episode_path(folder: str | Path) -> Path:
    """``folder/ep_NNN.npz`` with NNN one past the highest existing episode (000 for an empty folder)."""
    folder = Path(folder)
    existing = episode_paths(folder) if folder.is_dir() else []
    n = 1 + max((int(_EPISODE_RE.match(p.name).group(1)) for p in existing), default=-1)
    return folder / f"ep_{n:03d}.npz"


def save_next_episode(traj: Trajectory, folder: str | Path, attempts: int = 100) -> Path:
    """Save ``traj`` as the folder's next ``ep_NNN.npz``; when another session takes that name
    first, the one after it (never over a saved episode)."""
    for _ in range(attempts):
        try:
            return save_trajectory(traj, next_episode_path(folder))
        except EpisodeExists:
            continue
    raise SerlfdError(
        f"could not take a free episode name in {attempts} tries (another writer?)", path=folder
    )


def demo_folder(folder_or_domain: str | Path) -> tuple[Path, str | None]:
    """Resolve a folder path or a domain short name to (folder, expected domain or None)."""
    candidate = Path(folder_or_domain)
    if str(folder_or_domain) in DOMAINS and not candidate.is_dir():
        return DEMOS_ROOT / str(folder_or_domain), str(folder_or_domain)
    expected = candidate.name if candidate.name in DOMAINS else None
    return candidate, expected


def load_demos(
    folder_or_domain: str | Path, expected_domain: str | None = None
) -> list[Trajectory]:
    """Every episode of a folder (or of ``demos/<domain>``), in file order, all of one domain."""
    folder, inferred = demo_folder(folder_or_domain)
    expected = expected_domain or inferred
    if not folder.is_dir():
        raise SerlfdError("no such demonstration folder", path=folder)
    paths = episode_paths(folder)
    if not paths:
        raise SerlfdError(f"no demonstrations ({EPISODE_GLOB}) found", path=folder)
    trajs = []
    for path in paths:
        traj = load_trajectory(path, expected_domain=expected)
        expected = expected or traj.domain
        trajs.append(traj)
    return trajs


def check_against_env(traj: Trajectory, env: Any, *, path: str | Path | None = None) -> None:
    """Check that ``traj`` was recorded in ``env``'s version, vocabulary and spaces."""
    unwrapped = getattr(env, "unwrapped", env)

    def fail(field_name: str, message: str) -> None:
        raise SerlfdError(message, path=path, field=field_name)

    env_id = getattr(getattr(env, "spec", None), "id", None)
    if env_id is not None and env_id != traj.meta.env_id:
        fail("meta.env_id", f"{traj.meta.env_id!r} != env {env_id!r}")
    version = getattr(unwrapped, "ENV_VERSION", None)
    if version is not None and version != traj.meta.env_version:
        fail(
            "meta.env_version",
            f"{traj.meta.env_version} != env version {version}: re-record the demos",
        )
    names = tuple(getattr(unwrapped, "predicate_names", traj.meta.predicate_names))
    if names != traj.meta.predicate_names:
        fail("meta.predicate_names", f"{list(traj.meta.predicate_names)} != env's {list(names)}")
    space = env.action_space
    if getattr(space, "shape", None) and tuple(space.shape) != traj.a.shape[1:]:
        fail("a", f"action shape {traj.a.shape[1:]} != env {tuple(space.shape)}")


def replay_in(env: Any, demos: list[Trajectory], setting: str) -> list[Trajectory]:
    """The demonstrations as they play out in ``env``: each one's actions replayed from its own
    reset (``meta.seed``, ``meta.reset_options``), with the states, rewards and ends that ``env``
    gives. Where ``env`` differs from the demonstrations' own env only in its reward, that is
    a relabelling; where its dynamics differ a little, the person's actions are kept and the
    states follow. A demonstration that no longer succeeds is refused, naming it and ``setting``
    (what makes ``env`` differ)."""
    out = []
    for i, demo in enumerate(demos):
        n_pred = len(demo.meta.predicate_names)
        obs, _ = env.reset(seed=demo.meta.seed, options=demo.meta.reset_options)
        x, p = split_observation(obs, n_pred)
        steps: dict[str, list] = {
            k: [] for k in ("x", "p", "a", "r", "x2", "p2", "terminated", "truncated")
        }
        info: dict = {}
        for action in demo.a:
            obs, r, terminated, truncated, info = env.step(action)
            x2, p2 = split_observation(obs, n_pred)
            for key, value in zip(
                steps, (x, p, action, r, x2, p2, terminated, truncated), strict=True
            ):
                steps[key].append(value)
            x, p = x2, p2
            if terminated or truncated:
                break
        if not info.get("is_success", False):
            raise SerlfdError(
                f"demonstration {i + 1} (seed {demo.meta.seed}) does not succeed under {setting} "
                f"(it ran {len(steps['r'])} of its {len(demo.r)} steps); record demonstrations "
                "in that env (serlfd collect)",
                field="train.env_options",
            )
        arrays = {k: np.asarray(v, dtype=getattr(demo, k).dtype) for k, v in steps.items()}
        out.append(replace(demo, **arrays, frames=None))
    return out
