"""Live progress of an ablation grid (`serlfd ablate`, `make reproduce-paper`).

The channel is a plain file per run. Each worker's ``run_training`` rewrites
``<results>/progress/<parent run id>/<label>_seed<seed>.json`` (``ProgressFile``: a temp file
renamed into place, at most every half second, always at the first and last episode) and sends
its own stdout and stderr, where pybullet's banner and MLflow's start-up logs go, to the ``.log``
beside it (``worker_output``). The parent (``GridProgress``) reads those files:

- in a terminal, a live table with one row per running or finished run (variant, seed, episode,
  100-episode score, success rate, steps/s, the run's ETA) under a line with the grid's counts and
  overall ETA;
- elsewhere (a log file, ``nohup``), one line per run every N episodes (default: a tenth of the
  run), one when a run starts, ends or fails;
- in both, a summary table at the end, skipped runs included.

The files need no shared memory and survive a kill; a Ray worker on another node writes them in
its own ``--results`` folder, so there live per-episode rows need shared storage (without it a row
appears when its run ends). ETAs are rough: a run's from its episodes per second since its first
episode, the grid's from the remaining episodes at the runs' mean pace, spread over the workers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PROGRESS_DIR = "progress"
WRITE_INTERVAL = 0.5  # seconds between two writes of a run's file (first and last always written)
INTERVAL_ENV = "SERLFD_PROGRESS_INTERVAL"  # overrides WRITE_INTERVAL (0: write every episode)
QUIET_LOGGERS = ("mlflow", "alembic")  # their INFO start-up lines stay out of the display


# --- worker side -------------------------------------------------------------------------------
def _now() -> float:
    return time.time()


def write_interval() -> float:
    """Seconds between two writes of a progress file: ``$SERLFD_PROGRESS_INTERVAL`` or 0.5."""
    raw = os.environ.get(INTERVAL_ENV, "").strip()
    try:
        return max(0.0, float(raw)) if raw else WRITE_INTERVAL
    except ValueError:
        return WRITE_INTERVAL


class ProgressFile:
    """One run's progress as a small JSON record, rewritten atomically; never fails the run."""

    def __init__(
        self,
        path: str | Path,
        total: int,
        *,
        interval: float = WRITE_INTERVAL,
        clock: Callable[[], float] = _now,
    ) -> None:
        self.path = Path(path)
        self.interval = interval
        self.clock = clock
        now = clock()
        self.record: dict[str, Any] = {
            "state": "setup",  # setup (demos, pretraining, random steps) | training | done | failed | stopped
            "episode": 0,
            "total": int(total),
            "score_100": None,
            "success_rate_100": None,
            "steps_per_second": None,
            "started": now,
            "first_episode": None,  # the first episode this process trained, and when it ended
            "first_time": None,
            "updated": now,
            "wall_seconds": None,
            "error": None,
            "pid": os.getpid(),
        }
        self._written = -math.inf
        self.write()

    def write(self) -> None:
        self._written = self.clock()
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(self.record))
            os.replace(tmp, self.path)
        except OSError:
            pass  # progress is for people watching; a full disk must not stop training

    def episode(self, episode: int, metrics: dict[str, float]) -> None:
        now = self.clock()
        r = self.record
        if r["first_episode"] is None:
            r["first_episode"], r["first_time"] = int(episode), now
        r.update(
            state="training",
            episode=int(episode),
            score_100=_number(metrics.get("score_100")),
            success_rate_100=_number(metrics.get("success_rate_100")),
            steps_per_second=_number(metrics.get("steps_per_second")),
            updated=now,
        )
        if episode in (r["first_episode"], r["total"]) or now - self._written >= self.interval:
            self.write()

    def finish(self, summary: dict[str, Any]) -> None:
        self.record.update(
            state="done",
            episode=int(summary.get("episodes", self.record["episode"])),
            score_100=_number(summary.get("score_100")),
            success_rate_100=_number(summary.get("success_rate_100")),
            wall_seconds=_number(summary.get("wall_seconds")),
            updated=self.clock(),
        )
        self.write()

    def fail(self, error: BaseException) -> None:
        """The run raised: ``failed``, or ``stopped`` for an interrupt (the grid was stopped; the
        run keeps its last checkpoint)."""
        from serlfd_cli.errors import one_line

        if isinstance(error, KeyboardInterrupt):
            self.record.update(state="stopped", updated=self.clock())
        else:
            self.record.update(
                state="failed",
                error=one_line(f"{type(error).__name__}: {error}"),
                updated=self.clock(),
            )
        self.write()


@contextlib.contextmanager
def failure_reported(reporter: ProgressFile | None) -> Iterator[None]:
    """A run that raises says so in its progress file (``reporter`` None: nothing to say)."""
    try:
        yield
    except BaseException as exc:
        if reporter is not None:
            reporter.fail(exc)
        raise


def _number(value: Any) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def read_progress(path: str | Path) -> dict[str, Any] | None:
    """A run's record, or None while it has none (or an unreadable one)."""
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


@contextlib.contextmanager
def worker_output(progress_path: str | Path | None) -> Iterator[None]:
    """In a grid worker: this process's output goes to the run's ``.log`` beside its progress
    file (see ``output_to``); ``progress_path`` None leaves it where it is."""
    if progress_path is None:
        yield
        return
    with output_to(Path(progress_path).with_suffix(".log")):
        yield


@contextlib.contextmanager
def output_to(log: str | Path) -> Iterator[None]:
    """This process's stdout and stderr (file descriptors 1 and 2, so C libraries' prints and
    child processes too, e.g. pybullet's banner) are appended to ``log``, then come back."""
    log = Path(log)
    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    except OSError:
        yield
        return
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = [os.dup(1), os.dup(2)]
    os.write(fd, f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()}\n".encode())
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    try:
        yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for saved_fd in saved:
            os.close(saved_fd)


def clock(seconds: float | None) -> str:
    """``H:MM:SS`` (hours past 24 stay hours: ``31:02:00``); ``-:--:--`` when unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "-:--:--"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def train_bar_columns(width: int, total: int) -> tuple:
    """The columns of ``serlfd train``'s live bar, on one line of a ``width``-column terminal:
    episodes, the bar (whatever width is left), the 100-episode score, the success rate, steps
    per second, the elapsed time and the time left. Nothing is cut at 80 columns whatever the
    episode budget; narrower terminals drop steps/s, then the success rate."""
    from rich.progress import BarColumn, ProgressColumn, TextColumn
    from rich.table import Column
    from rich.text import Text

    class Clock(ProgressColumn):
        def __init__(self, label: str, remaining: bool):
            self.label, self.remaining = label, remaining
            super().__init__(table_column=Column(no_wrap=True))

        def render(self, task) -> Text:
            if self.remaining:
                seconds = 0.0 if task.finished else task.time_remaining
                if seconds is None and task.completed and task.elapsed and task.total:
                    # rich's speed needs two updates; after the first, the mean so far
                    seconds = task.elapsed / task.completed * (task.total - task.completed)
                style = "progress.remaining"
            else:
                seconds = task.finished_time if task.finished else task.elapsed
                style = "progress.elapsed"
            return Text(f"{self.label}{clock(seconds)}", style=style)

    def text(template: str) -> TextColumn:
        return TextColumn(template, table_column=Column(no_wrap=True))

    digits = len(str(int(total)))
    columns = [
        text(f"ep {{task.completed:>{digits}.0f}}/{int(total)}"),
        BarColumn(bar_width=None, table_column=Column(ratio=1, min_width=3)),
        text("score {task.fields[score]:7.2f}"),
    ]
    if width >= 64:
        columns.append(text("success {task.fields[success]:4.0%}"))
    if width >= 78:
        columns.append(text("{task.fields[sps]:6.1f} steps/s"))
    columns += [Clock("", remaining=False), Clock("ETA ", remaining=True)]
    return tuple(columns)


def progress_file_name(label: str, seed: int) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", f"{label}_seed{seed}") + ".json"


# --- parent side -------------------------------------------------------------------------------
def duration(seconds: float | None) -> str:
    """42s, 4m10s, 1h02m; ? when unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


@dataclass
class Row:
    """What the parent knows of one run of the grid."""

    label: str
    seed: int
    total: int
    path: Path | None
    variant: str = ""
    state: str = "queued"  # queued | setup | training | done | failed | stopped | skipped
    episode: int = 0
    score: float | None = None
    success: float | None = None
    sps: float | None = None
    first: tuple[int, float] | None = None  # (episode, time) of the first trained episode
    started: float | None = None  # when the worker took the run up
    updated: float | None = None
    wall: float | None = None
    error: str | None = None
    run_id: str | None = None
    logged: int = 0  # the last N-episode mark printed (log mode)
    announced: bool = False  # "started" printed (log mode)

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed", "stopped", "skipped")

    def seconds_per_episode(self) -> float | None:
        if self.first is None or self.updated is None:
            return None
        episodes = self.episode - self.first[0]
        elapsed = self.updated - self.first[1]
        return elapsed / episodes if episodes > 0 and elapsed > 0 else None

    def eta(self) -> float | None:
        if self.state in ("done", "skipped"):
            return 0.0
        pace = self.seconds_per_episode()
        return None if pace is None else pace * (self.total - self.episode)

    def update(self, record: dict[str, Any]) -> None:
        if self.state in ("done", "failed", "stopped", "skipped") and record.get("state") not in (
            "done",
            "failed",
            "stopped",
        ):
            return  # on_done has spoken; an older file does not undo it
        self.state = str(record.get("state", self.state))
        self.episode = int(record.get("episode") or 0)
        self.total = int(record.get("total") or self.total)
        self.score = record.get("score_100")
        self.success = record.get("success_rate_100")
        self.sps = record.get("steps_per_second")
        self.updated = record.get("updated")
        self.error = record.get("error") or self.error
        if record.get("first_episode") is not None and record.get("first_time") is not None:
            self.first = (int(record["first_episode"]), float(record["first_time"]))
        self.started = record.get("started", self.started)
        if self.started is not None and self.updated is not None:
            self.wall = float(self.updated) - float(self.started)  # setup and training


class GridProgress:
    """The parent's view of a grid; pass it as ``ablate(..., progress=GridProgress())``.

    ``live``: a live table (default: when the console is a terminal), else log lines every
    ``every`` episodes of a run (default: a tenth of its episodes). ``ablate`` calls ``begin``
    once the grid is planned and ``end`` when it is over (also when it fails)."""

    def __init__(
        self,
        console=None,
        *,
        title: str = "",
        live: bool | None = None,
        every: int | None = None,
        refresh: float | None = None,
        clock: Callable[[], float] = _now,
    ) -> None:
        from rich.console import Console

        if every is not None and every < 1:
            from serlfd_cli.errors import SerlfdError

            raise SerlfdError(f"must be at least 1, got {every}", field="--progress-every")
        self.console = console if console is not None else Console(stderr=True)
        self.title = title
        self.live = self.console.is_terminal if live is None else live
        self.every = every
        self.refresh = refresh if refresh is not None else (0.5 if self.live else 2.0)
        self.clock = clock
        self.rows: list[Row] = []
        self.workers = 1
        self._panels = False  # rows named by panel and label (several panels, or a study)
        self.panel_labels = False  # a study sets it: its progress files always name the panel
        self.started = clock()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._display = None
        self._quiet: dict[str, Any] = {}
        self._quiet_loggers()  # from now: the grid's planning creates the store (MLflow logs)

    # -- the grid's life -----------------------------------------------------------------
    def begin(
        self,
        jobs: list,
        skipped: list[tuple[str, int, str]],
        *,
        results: Path,
        parent_run_id: str,
        workers: int,
        on_done=None,
        tracking_uri: str | None = None,
    ):
        """Give each job its progress file, start the display; returns (jobs, on_done).
        Skipped runs get their final numbers from the tracking store."""
        folder = Path(results) / PROGRESS_DIR / parent_run_id
        placed = []
        if not self._quiet:  # a GridProgress used for a second grid
            self._quiet_loggers()
        with self._lock:
            self.rows = []
            self._stop = threading.Event()
            self.started = self.clock()
            self.workers = max(1, min(workers, len(jobs) or 1))
            self._panels = self.panel_labels or (
                len({(j.recipe.get("domain"), j.recipe.get("agent")) for j in jobs}) > 1
            )
            for variant, seed, run_id in skipped:
                # labelled by its variant until the store says (``_fill_skipped``)
                self.rows.append(
                    Row(variant, seed, 0, None, variant, state="skipped", run_id=run_id)
                )
            for job in jobs:
                label = self._label(job)
                path = folder / progress_file_name(label, job.seed)
                with contextlib.suppress(OSError):
                    path.unlink()  # a file left by an earlier run of this grid is stale
                total = int(job.recipe.get("train", {}).get("episodes", 0))
                self.rows.append(Row(label, job.seed, total, path, job.variant))
                placed.append(dataclasses.replace(job, progress_path=str(path)))
        if skipped:
            self._fill_skipped(Path(results), tracking_uri)
        self._start()

        def done(job, result, error) -> None:
            self.on_done(job, result, error)
            if on_done is not None:
                on_done(job, result, error)

        return placed, done

    def _fill_skipped(self, results: Path, tracking_uri: str | None) -> None:
        try:
            from serlfd_cli.tracking import LABEL_TAG
            from serlfd_cli.tracking.lookup import latest_metric, store_missing
            from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri, with_retry

            uri = resolve_tracking_uri(results, tracking_uri)
            if store_missing(uri):
                return
            client = open_client(uri)
            for row in self.rows:
                if row.state == "skipped" and row.run_id:
                    run = with_retry(client.get_run, row.run_id)
                    row.label = run.data.tags.get(LABEL_TAG) or row.label
                    row.episode = latest_metric(run, "score")[1] or 0
                    row.score = _number(latest_metric(run, "score_100")[0])
                    row.success = _number(latest_metric(run, "success_rate_100")[0])
                    info = run.info
                    if info.start_time and info.end_time:
                        row.wall = (info.end_time - info.start_time) / 1000
        except Exception:  # noqa: BLE001 - the summary shows "-" where the store said nothing
            pass

    def end(self) -> None:
        """Stop the display and print the summary table."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.poll()
        if self._display is not None:
            self._display.stop()
            self._display = None
        self._restore_loggers()
        if self.rows:
            self.console.print(self.summary())

    def _start(self) -> None:
        if self.live:
            from rich.live import Live

            self._display = Live(
                console=self.console,
                get_renderable=self.render,
                refresh_per_second=1 / self.refresh,
                transient=True,  # the summary table takes its place
                redirect_stdout=True,
                redirect_stderr=True,
            )
            self._display.start()
        else:
            for row in self.rows:
                if row.state == "skipped":
                    self._line(f"{row.label} seed {row.seed}: skipped, already finished")
            self._thread = threading.Thread(
                target=self._log_loop, name="grid-progress", daemon=True
            )
            self._thread.start()

    def _quiet_loggers(self) -> None:
        """MLflow's INFO lines (creating a store, its migrations) stay out of the display, here
        and in the workers it starts; ``end`` puts the levels back."""
        self._quiet = {"env": os.environ.get("MLFLOW_LOGGING_LEVEL")}
        os.environ["MLFLOW_LOGGING_LEVEL"] = "WARNING"  # read when mlflow is imported
        for name in QUIET_LOGGERS:
            logger = logging.getLogger(name)
            self._quiet[name] = logger.level
            logger.setLevel(logging.WARNING)

    def _restore_loggers(self) -> None:
        if not self._quiet:
            return
        env = self._quiet.pop("env")
        if env is None:
            os.environ.pop("MLFLOW_LOGGING_LEVEL", None)
        else:
            os.environ["MLFLOW_LOGGING_LEVEL"] = env
        for name, level in self._quiet.items():
            logging.getLogger(name).setLevel(level)
        self._quiet = {}

    # -- news ------------------------------------------------------------------------------
    def poll(self) -> None:
        """Read every unfinished run's progress file."""
        with self._lock:
            for row in self.rows:
                if row.path is not None and not row.finished:
                    record = read_progress(row.path)
                    if record is not None:
                        row.update(record)

    def _label(self, job) -> str:
        """The job's row: its label, after its panel when the jobs span several (a study)."""
        label = job.label or job.variant
        if self._panels:
            return f"{job.recipe.get('domain')}/{job.recipe.get('agent')} {label}"
        return label

    def on_done(self, job, result: dict[str, Any] | None, error: BaseException | None) -> None:
        label = self._label(job)
        with self._lock:
            row = next(
                (r for r in self.rows if r.label == label and r.seed == job.seed),
                None,
            )
            if row is None:
                return
            if row.path is not None:
                record = read_progress(row.path)
                if record is not None:
                    row.update(record)
            if error is not None:
                from serlfd_cli.errors import one_line

                row.state, row.error = "failed", one_line(str(error))
            else:
                row.state = "done"
                row.episode = int(result.get("episodes", row.episode))
                row.score = _number(result.get("score_100"))
                row.success = _number(result.get("success_rate_100"))
                if row.wall is None:  # no progress file: the training loop's own time
                    row.wall = _number(result.get("wall_seconds"))
            grid = self._grid_status()
        if error is not None:
            self.console.print(
                f"[red]failed[/] {label} seed {job.seed}: {row.error}", highlight=False
            )
        elif not self.live:
            self._line(
                f"{label} seed {job.seed}: done, {row.episode} episodes in {duration(row.wall)}, "
                f"score100 {_fmt(row.score)}, success {_pct(row.success)} ({grid})"
            )

    def _log_loop(self) -> None:
        while not self._stop.wait(self.refresh):
            self.log_tick()

    def log_tick(self) -> None:
        """Log mode: a line for each run that started, or passed an N-episode mark, since the last."""
        self.poll()
        lines = []
        with self._lock:
            for row in self.rows:
                if row.finished or row.state == "queued":
                    continue
                if not row.announced:
                    row.announced = True
                    lines.append(f"{row.label} seed {row.seed}: started ({row.total} episodes)")
                if row.state != "training":
                    continue
                mark = row.episode // self._every(row)
                # the last episode is told by the "done" line
                if mark > row.logged and 0 < row.episode < row.total:
                    row.logged = mark
                    lines.append(
                        f"{row.label} seed {row.seed}: episode {row.episode}/{row.total}, "
                        f"score100 {_fmt(row.score)}, success {_pct(row.success)}, "
                        f"{_fmt(row.sps, 1)} steps/s, ETA {duration(row.eta())} "
                        f"({self._grid_status()})"
                    )
        for line in lines:
            self._line(line)

    def _every(self, row: Row) -> int:
        return self.every or max(1, row.total // 10)

    def _line(self, text: str) -> None:
        self.console.print(f"[{time.strftime('%H:%M:%S')}] {text}", highlight=False, soft_wrap=True)

    # -- what is shown ---------------------------------------------------------------------
    def grid_eta(self) -> float | None:
        """Seconds left for the whole grid, or None before any run has a pace."""
        with self._lock:
            todo = [r for r in self.rows if not r.finished]
            if not todo:
                return 0.0
            paces = [p for p in (r.seconds_per_episode() for r in self.rows) if p is not None]
            if not paces:
                return None
            mean = sum(paces) / len(paces)
            setup = [
                r.first[1] - self.started for r in self.rows if r.first is not None
            ]  # demos, pretraining and random steps before the first episode
            setup_time = max(0.0, sum(setup) / len(setup)) if setup else 0.0
            work = 0.0
            for r in todo:
                pace = r.seconds_per_episode() or mean
                work += pace * max(0, r.total - r.episode)
                if r.state in ("queued", "setup"):
                    work += setup_time
            return work / min(self.workers, len(todo))

    def counts(self) -> dict[str, int]:
        with self._lock:
            out = {"done": 0, "running": 0, "queued": 0, "failed": 0, "skipped": 0}
            for r in self.rows:
                key = "running" if r.state in ("setup", "training") else r.state
                out[key] = out.get(key, 0) + 1
            return out

    def _grid_status(self) -> str:
        c = self.counts()
        ran = len(self.rows) - c["skipped"]
        return f"grid {c['done'] + c['failed']}/{ran} done, ETA {duration(self.grid_eta())}"

    def headline(self) -> str:
        c = self.counts()
        parts = [f"{c['done']}/{len(self.rows) - c['skipped']} done"]
        parts += [
            f"{c[k]} {k}" for k in ("running", "queued", "failed", "stopped", "skipped") if c.get(k)
        ]
        elapsed = duration(self.clock() - self.started)
        head = f"{self.title}: " if self.title else ""
        return f"{head}{', '.join(parts)}; {elapsed} elapsed, ETA {duration(self.grid_eta())}"

    def render(self):
        """The live table: one row per running or finished run."""
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        self.poll()
        table = Table(box=None, pad_edge=False)
        for header, right in (
            ("variant", False),
            ("seed", True),
            ("episode", True),
            ("score100", True),
            ("success", True),
            ("steps/s", True),
            ("ETA", True),
        ):
            _column(table, header, right)
        with self._lock:
            for r in self.rows:
                if r.state in ("queued", "skipped"):
                    continue
                if r.state == "setup":
                    episode = "setup"
                else:
                    episode = f"{r.episode}/{r.total}"
                eta = {"done": "done", "failed": "[red]failed[/]", "stopped": "stopped"}.get(
                    r.state, duration(r.eta())
                )
                table.add_row(
                    _escape(r.label),
                    str(r.seed),
                    episode,
                    _fmt(r.score),
                    _pct(r.success),
                    _fmt(r.sps, 1),
                    eta,
                )
        return Group(Text(self.headline(), style="bold"), table)

    def summary(self):
        """Every run of the grid: episodes, final score and success, time, status."""
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        c = self.counts()
        head = f"{self.title}: " if self.title else ""
        stopped = f", {c['stopped']} stopped" if c.get("stopped") else ""
        title = (
            f"{head}{c['done']} done, {c['failed']} failed{stopped}, {c['skipped']} skipped "
            f"(finished before) in {duration(self.clock() - self.started)}"
        )
        table = Table(box=None, pad_edge=False)
        for header, right in (
            ("variant", False),
            ("seed", True),
            ("episodes", True),
            ("score100", True),
            ("success", True),
            ("time", True),
            ("status", False),
        ):
            _column(table, header, right)
        colours = {"done": "green", "failed": "red", "stopped": "yellow", "skipped": "dim"}
        with self._lock:
            rows = sorted(self.rows, key=_grid_order)
            for r in rows:
                status = r.state
                table.add_row(
                    _escape(r.label),
                    str(r.seed),
                    str(r.episode),
                    _fmt(r.score),
                    _pct(r.success),
                    duration(r.wall) if r.wall is not None else "-",
                    f"[{colours.get(r.state, 'white')}]{_escape(status)}[/]",
                )
        return Group(Text(title, style="bold"), table)


def _column(table, header: str, right: bool) -> None:
    """A column that is never cut: the first (the run's label) wraps onto a second line where
    the terminal is narrow, the others keep at least their header's width."""
    if not table.columns:
        table.add_column(header, overflow="fold", ratio=1)
    else:
        table.add_column(
            header, justify="right" if right else "left", no_wrap=True, min_width=len(header)
        )


def _grid_order(row: Row) -> tuple:
    """The paper's variant order (rlfd, se, se-nu, se-nrs, gan-gcl), then label and seed."""
    from serlfd_cli.variants import VARIANTS

    order = list(VARIANTS)
    rank = order.index(row.variant) if row.variant in order else len(order)
    return (rank, row.label, row.seed)


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)
