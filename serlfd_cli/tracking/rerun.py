"""Rerun recordings of training episodes: every Rerun call of the project lives in this file.

Pinned to rerun-sdk 0.41.x. Names used (all without deprecation warnings in 0.41):
``rr.RecordingStream(application_id, recording_id=...)`` (one stream per run, never the global
one, so several runs in one process do not mix), ``RecordingStream.save(path)`` (file sink,
footer written on close), ``RecordingStream.set_time(timeline, sequence=...)``,
``RecordingStream.log(entity, archetype, static=...)``, ``RecordingStream.flush()`` /
``.disconnect()``, archetypes ``rr.Image`` (``.compress(jpeg_quality)`` optional),
``rr.Scalars``, ``rr.SeriesLines``, ``rr.BarChart``; ``rr.escape_entity_path_part``; and
``rerun.chunk.RrdReader`` to read a file back.

Layout of one recording (timelines ``episode`` and ``step``, plus Rerun's own ``log_time``)::

    camera               Image             the env frame (stacked Pacman frames: the newest)
    predicates/<name>    Scalars           p_i in {-1, +1}, one series per predicate
    utilities/bar        BarChart          u, one bar per predicate (in predicate order)
    utilities/<name>     Scalars           u_i, one series per predicate
    reward/env           Scalars           environment reward
    reward/shaped        Scalars           shaped reward (when given)
    diagnostics/<name>   Scalars           every episode: the SE-Net's diagnostics (episode timeline)
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import rerun as rr

from serlfd_cli.errors import SerlfdError

CAMERA = "camera"
PREDICATES = "predicates"
UTILITIES = "utilities"
UTILITIES_BAR = "utilities/bar"
REWARD_ENV = "reward/env"
REWARD_SHAPED = "reward/shaped"
DIAGNOSTICS = "diagnostics"
DIAGNOSTICS_EVERY = 10  # episodes of diagnostics sent together
EPISODE_TIMELINE = "episode"
STEP_TIMELINE = "step"


def _application_id(text: str) -> str:
    # Rerun 0.41 rewrites ids with '/' or '.' (and warns); keep a plain, stable one.
    return re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-") or "serlfd"


def _to_image(frame: np.ndarray) -> tuple[np.ndarray, str]:
    """An (H, W[, C]) array and its colour model from an env frame.

    Accepts H x W (grey), H x W x {1,3,4}, channels first {1,3,4} x H x W, and stacked
    channels-first RGB frames 3k x H x W (Pacman's 9 x 36 x 100), of which the newest (the
    last three channels) is shown."""
    a = np.asarray(frame)
    if a.ndim == 2:
        return a, "L"
    if a.ndim != 3:
        raise SerlfdError(
            f"camera frame has shape {a.shape}; expected H x W, H x W x C or C x H x W",
            field="frame",
        )
    if a.shape[-1] not in (1, 3, 4):
        if a.shape[0] in (1, 3, 4):
            a = np.moveaxis(a, 0, -1)
        elif a.shape[0] % 3 == 0:
            a = np.moveaxis(a[-3:], 0, -1)
        else:
            raise SerlfdError(
                f"camera frame has shape {a.shape}; expected H x W, H x W x C or C x H x W",
                field="frame",
            )
    channels = a.shape[-1]
    if channels == 1:
        return a[..., 0], "L"
    return np.ascontiguousarray(a), "RGB" if channels == 3 else "RGBA"


class RerunRecorder:
    """One ``.rrd`` file per run, written through a recording stream this object owns.

    Use from one thread (Rerun keeps the current time per thread and stream). ``close()``
    (or leaving a ``with`` block) flushes and writes the file's footer.
    """

    def __init__(
        self,
        path: Path | str,
        application_id: str,
        predicate_names: Sequence[str],
        recording_id: str | None = None,
        jpeg_quality: int | None = None,
    ):
        self.path = Path(path).expanduser().resolve()
        self.predicate_names = tuple(str(n) for n in predicate_names)
        if len(set(self.predicate_names)) != len(self.predicate_names):
            raise SerlfdError(
                f"predicate names repeat: {self.predicate_names}", field="predicate_names"
            )
        parts = [rr.escape_entity_path_part(n) for n in self.predicate_names]
        if "bar" in parts:  # utilities/bar is the bar chart
            raise SerlfdError("a predicate may not be named 'bar'", field="predicate_names")
        self._predicate_paths = [f"{PREDICATES}/{p}" for p in parts]
        self._utility_paths = [f"{UTILITIES}/{p}" for p in parts]
        self.jpeg_quality = jpeg_quality
        self.recording_id = recording_id or uuid.uuid4().hex
        self.application_id = _application_id(application_id)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream(self.application_id, recording_id=self.recording_id)
        self._rec.save(self.path)
        self._closed = False
        self.steps_logged = 0
        # diagnostics waiting to be sent, per metric: (episodes, values); sent as columns
        self._pending: dict[str, tuple[list[int], list[float]]] = {}
        self._pending_episodes = 0
        self._log_series_names()

    def _log_series_names(self) -> None:
        rec = self._rec
        for name, p_path, u_path in zip(
            self.predicate_names, self._predicate_paths, self._utility_paths, strict=True
        ):
            rec.log(p_path, rr.SeriesLines(names=name), static=True)
            rec.log(u_path, rr.SeriesLines(names=f"u({name})"), static=True)
        rec.log(REWARD_ENV, rr.SeriesLines(names="env reward"), static=True)
        rec.log(REWARD_SHAPED, rr.SeriesLines(names="shaped reward"), static=True)

    def _vector(self, values: np.ndarray, what: str) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape[0] != len(self.predicate_names):
            raise SerlfdError(
                f"{what} has {v.shape[0]} values for {len(self.predicate_names)} predicates",
                field=what,
            )
        return v

    def log_step(
        self,
        episode: int,
        step: int,
        frame: np.ndarray | None,
        p: np.ndarray,
        u: np.ndarray | None,
        reward: float,
        shaped_reward: float | None,
    ) -> None:
        """Log one environment step at (episode, step); ``frame``, ``u`` and ``shaped_reward``
        may be None (not logged then)."""
        if self._closed:
            raise SerlfdError("recording is closed", path=self.path)
        pv = self._vector(p, "p")
        uv = None if u is None else self._vector(u, "u")
        rec = self._rec
        rec.set_time(EPISODE_TIMELINE, sequence=int(episode))
        rec.set_time(STEP_TIMELINE, sequence=int(step))
        if frame is not None:
            image, model = _to_image(frame)
            archetype = rr.Image(image, color_model=model)
            if self.jpeg_quality is not None and model != "RGBA":
                archetype = archetype.compress(jpeg_quality=self.jpeg_quality)
            rec.log(CAMERA, archetype)
        for entity, value in zip(self._predicate_paths, pv, strict=True):
            rec.log(entity, rr.Scalars(value))
        if uv is not None:
            rec.log(UTILITIES_BAR, rr.BarChart(uv))
            for entity, value in zip(self._utility_paths, uv, strict=True):
                rec.log(entity, rr.Scalars(value))
        rec.log(REWARD_ENV, rr.Scalars(float(reward)))
        if shaped_reward is not None:
            rec.log(REWARD_SHAPED, rr.Scalars(float(shaped_reward)))
        self.steps_logged += 1

    def log_diagnostics(self, episode: int, metrics: dict[str, float]) -> None:
        """One point per metric on the ``episode`` timeline, under ``diagnostics/<name>``: the
        SE-Net's held-out and explanation numbers, every episode (not only recorded ones).

        They are kept and sent every ``DIAGNOSTICS_EVERY`` episodes (and on ``flush`` / ``close``)
        as one column per metric (one ``rr.log`` per metric and episode cost about 5 ms an
        episode). A killed run's recording lacks at most the 9 episodes' points before the kill
        (its MLflow run has them)."""
        if self._closed:
            raise SerlfdError("recording is closed", path=self.path)
        for name, value in metrics.items():
            episodes, values = self._pending.setdefault(name, ([], []))
            episodes.append(int(episode))
            values.append(float(value))
        self._pending_episodes += 1
        if self._pending_episodes >= DIAGNOSTICS_EVERY:
            self._send_diagnostics()

    def _send_diagnostics(self) -> None:
        for name, (episodes, values) in self._pending.items():
            self._rec.send_columns(
                f"{DIAGNOSTICS}/{rr.escape_entity_path_part(name)}",
                indexes=[rr.TimeColumn(EPISODE_TIMELINE, sequence=episodes)],
                columns=rr.Scalars.columns(scalars=values),
            )
        self._pending.clear()
        self._pending_episodes = 0

    def flush(self) -> None:
        if not self._closed:
            self._send_diagnostics()
            self._rec.flush()

    def close(self) -> None:
        """Flush, write the footer and close the file (idempotent)."""
        if self._closed:
            return
        self._send_diagnostics()
        self._closed = True
        self._rec.flush()
        self._rec.disconnect()

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RecordingContents:
    """What an ``.rrd`` holds: per entity path (no leading '/'), its number of temporal rows
    (one per ``log_step`` that logged it) and of static rows."""

    application_id: str
    recording_id: str
    rows: dict[str, int] = field(default_factory=dict)
    static_rows: dict[str, int] = field(default_factory=dict)
    timelines: set[str] = field(default_factory=set)
    name: str | None = None  # the recording's name, where one was sent

    @property
    def entity_paths(self) -> list[str]:
        return sorted(self.rows)


def read_recordings(path: Path | str) -> list[RecordingContents]:
    """Every recording in an ``.rrd`` (a live session's file holds one per episode), read with
    Rerun's own reader (``rerun.chunk.RrdReader``); Rerun's internal ``__properties`` entities
    are left out of the rows (the recording's name is read from them)."""
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise SerlfdError("Rerun recording not found", path=path)
    try:
        reader = RrdReader(path)
        stores = reader.recordings()
    except Exception as exc:  # the reader raises plain ValueError/IOError on a bad file
        raise SerlfdError(f"not a readable Rerun recording ({exc})", path=path) from None
    if not stores:
        raise SerlfdError("file holds no Rerun recording", path=path)
    out = []
    for store in stores:
        contents = RecordingContents(
            application_id=store.application_id, recording_id=store.recording_id
        )
        for chunk in reader.stream(store=store):
            entity = chunk.entity_path.lstrip("/")
            if entity.startswith("__"):
                if entity == "__properties":
                    batch = chunk.to_record_batch()
                    if "RecordingInfo:name" in batch.schema.names:
                        names = batch.column("RecordingInfo:name").to_pylist()
                        contents.name = str(names[-1][0]) if names and names[-1] else None
                continue
            target = contents.static_rows if chunk.is_static else contents.rows
            target[entity] = target.get(entity, 0) + chunk.num_rows
            contents.timelines.update(chunk.timeline_names)
        out.append(contents)
    return out


def read_recording(path: Path | str) -> RecordingContents:
    """The first recording in an ``.rrd`` (see ``read_recordings``)."""
    return read_recordings(path)[0]


# --------------------------------------------------------------------------------------------
# The viewer
# --------------------------------------------------------------------------------------------


def viewer_command(path: Path | str) -> str:
    """The exact shell command that opens the recording: ``rerun FILE`` where ``rerun`` is on
    PATH, else with the full path of the one beside this Python (a venv's, not on PATH)."""
    binary = "rerun" if shutil.which("rerun") else rerun_binary() or "rerun"
    return f"{shlex.quote(binary)} {shlex.quote(str(Path(path).expanduser().resolve()))}"


def has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_binary() -> str | None:
    """The ``rerun`` viewer executable (on PATH, or next to this Python), or None."""
    found = shutil.which("rerun")
    if found:
        return found
    sibling = Path(sys.executable).with_name("rerun")
    return str(sibling) if sibling.is_file() and os.access(sibling, os.X_OK) else None


@lru_cache(maxsize=4)
def _binary_works(binary: str) -> bool:
    try:
        done = subprocess.run([binary, "--version"], capture_output=True, timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


def open_viewer(path: Path | str) -> str:
    """Open the recording in the Rerun viewer when this machine has a display and a working
    ``rerun`` binary (spawned detached); otherwise open nothing. Returns the line to print:
    what happened, the path and the exact command."""
    path = Path(path).expanduser().resolve()
    if not path.is_file():
        raise SerlfdError("Rerun recording not found", path=path)
    command = viewer_command(path)
    if not has_display():
        return f"no display here; recording: {path}\nopen it on a machine with a display: {command}"
    binary = rerun_binary()
    if binary is None or not _binary_works(binary):
        return (
            f"the rerun viewer is not available here; recording: {path}\n"
            f"install rerun-sdk 0.41 and run: {command}"
        )
    subprocess.Popen(
        [binary, str(path)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    return f"opened {path} in the Rerun viewer ({command})"


# --------------------------------------------------------------------------------------------
# Live view of keyboard collection
# --------------------------------------------------------------------------------------------

LIVE_APPLICATION = "serlfd-collect"
LIVE_STATUS = "status"
REWARD_SCORE = "reward/score"
VIEWER_PORT = 9876


def live_blueprint(predicate_names: Sequence[str]):
    """The live view's layout: the camera beside the status text, p and the reward over steps."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin=CAMERA, name="camera"),
            rrb.Vertical(
                rrb.TextDocumentView(origin=LIVE_STATUS, name="status"),
                rrb.TimeSeriesView(origin=PREDICATES, name="predicates p"),
                rrb.TimeSeriesView(origin="reward", name="reward"),
                row_shares=[2, 3, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=STEP_TIMELINE),
        collapse_panels=True,
    )


class RerunLive:
    """Streams keyboard collection to a live Rerun viewer: one recording per episode (and per undo,
    so an undone step's data never lingers), each on the timeline ``step``.

    ``url`` (``rerun+http://HOST:PORT/proxy``) connects to a viewer that is already running (also
    one on another machine, through a forwarded port); without it a local viewer is spawned on
    ``VIEWER_PORT`` (or the one already listening there is used). Layout of a recording:
    ``camera`` (Image), ``predicates/<name>`` (Scalars), ``reward/env`` and ``reward/score``
    (Scalars), ``status`` (a markdown TextDocument: step, key, reward, true predicates)."""

    def __init__(
        self,
        predicate_names: Sequence[str],
        *,
        url: str | None = None,
        application_id: str = LIVE_APPLICATION,
        port: int = VIEWER_PORT,
    ):
        self.predicate_names = tuple(str(n) for n in predicate_names)
        self._paths = [
            f"{PREDICATES}/{rr.escape_entity_path_part(n)}" for n in self.predicate_names
        ]
        self.url = url
        self.port = int(port)
        self.application_id = _application_id(application_id)
        self._blueprint = live_blueprint(self.predicate_names)
        self._rec: rr.RecordingStream | None = None
        self.recordings = 0

    def _connect(self, rec: rr.RecordingStream) -> None:
        if self.url is None:
            try:  # the viewer next to this Python (a venv's bin/ is often not on PATH)
                rr.spawn(
                    port=self.port,
                    connect=True,
                    default_blueprint=self._blueprint,
                    recording=rec,
                    executable_path=rerun_binary(),
                )
            except Exception as exc:  # no viewer binary, or it failed to start
                first_line = (str(exc).strip().splitlines() or [""])[0]  # errors are one line
                raise SerlfdError(
                    f"could not start the Rerun viewer ({type(exc).__name__}: {first_line}); start "
                    "`rerun` yourself and pass its address with --rerun-url",
                    field="--view",
                ) from None
            self.url = f"rerun+http://127.0.0.1:{self.port}/proxy"
        else:
            try:
                rec.connect_grpc(self.url, default_blueprint=self._blueprint)
            except Exception as exc:  # a malformed URL (a viewer that is not there is no error)
                raise SerlfdError(f"{type(exc).__name__}: {exc}", field="--rerun-url") from None

    def start_recording(self, name: str) -> None:
        """End the current recording (if any) and start a new one called ``name``."""
        self._end()
        rec = rr.RecordingStream(self.application_id, recording_id=uuid.uuid4().hex)
        self._connect(rec)
        rec.send_recording_name(name)
        for name_, path in zip(self.predicate_names, self._paths, strict=True):
            rec.log(path, rr.SeriesLines(names=name_), static=True)
        rec.log(REWARD_ENV, rr.SeriesLines(names="reward of the step"), static=True)
        rec.log(REWARD_SCORE, rr.SeriesLines(names="score"), static=True)
        self._rec = rec
        self.recordings += 1

    def log_state(
        self,
        step: int,
        frame: np.ndarray | None,
        p: np.ndarray,
        reward: float | None,
        score: float,
        status: str,
    ) -> None:
        """One state of the episode at ``step`` (0: the reset state, whose reward is None)."""
        if self._rec is None:
            raise SerlfdError("no live recording started", field="--view")
        rec = self._rec
        rec.set_time(STEP_TIMELINE, sequence=int(step))
        if frame is not None:
            image, model = _to_image(frame)
            rec.log(CAMERA, rr.Image(image, color_model=model))
        pv = np.asarray(p, dtype=np.float64).reshape(-1)
        if pv.shape[0] != len(self._paths):
            raise SerlfdError(
                f"p has {pv.shape[0]} values for {len(self._paths)} predicates", field="p"
            )
        for path, value in zip(self._paths, pv, strict=True):
            rec.log(path, rr.Scalars(float(value)))
        if reward is not None:
            rec.log(REWARD_ENV, rr.Scalars(float(reward)))
        rec.log(REWARD_SCORE, rr.Scalars(float(score)))
        rec.log(LIVE_STATUS, rr.TextDocument(status, media_type="text/markdown"))

    def flush(self) -> None:
        if self._rec is not None:
            self._rec.flush()

    def _end(self) -> None:
        if self._rec is not None:
            self._rec.flush()
            self._rec.disconnect()
            self._rec = None

    def close(self) -> None:
        self._end()
