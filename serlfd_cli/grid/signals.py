"""Stopping a grid on a signal: the driver's handlers and the pool workers' side.

The first Ctrl-C or SIGTERM stops every worker at its last checkpoint; the second exits at once.
Pool workers ignore the terminal's SIGINT and are stopped by the driver's SIGTERM, so each run is
interrupted exactly once and its clean-up (the MLflow run ended KILLED, the tracking spool
closed) is not cut short. A worker whose driver died (``kill -9``) stops its job the same way
and leaves. ``serlfd_cli.grid.ablate.execute`` uses these; nothing here imports torch or mlflow.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from serlfd_cli.errors import one_line

STOP_GRACE_S = 20.0  # how long the driver waits for the workers' clean-up before SIGKILL


class WorkerState:
    stopping = False  # this worker was told to stop: no further job
    active = False  # a job is training in this process


worker = WorkerState()


def worker_init(driver_pid: int) -> None:
    """Pool worker start-up: SIGINT ignored, SIGTERM stops the job, the driver watched."""

    def on_term(signum, frame):
        first = not worker.stopping
        worker.stopping = True
        if first and worker.active:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, on_term)
    # Spawned with both blocked by the driver (see Signals.blocked): from here they are handled.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    threading.Thread(target=watch_driver, args=(driver_pid,), daemon=True).start()


def watch_driver(driver_pid: int) -> None:
    """A driver that died (``kill -9``) leaves no worker training: stop the job as a SIGTERM
    would, give it time to end its run, then leave (the pool's queue would block forever)."""

    while os.getppid() == driver_pid:
        time.sleep(1.0)
    os.kill(os.getpid(), signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    while worker.active and time.monotonic() < deadline:
        time.sleep(0.2)
    os._exit(143)


STOP_FILE = "stop"  # in a grid's progress folder: its Ray tasks stop when it appears


def stop_file(progress_path: str | None) -> Path | None:
    """The stop file of the grid a job's progress file belongs to (None without one)."""
    return Path(progress_path).parent / STOP_FILE if progress_path else None


def ray_task(job_fn, job, stop: Path | None):
    """A Ray task's side of a grid stop: the first interrupt while the job trains (``stop``
    appearing, Ray's own cancel, or a SIGTERM) stops it at its last checkpoint; later ones are
    ignored so that its clean-up is not cut short. (``ray.cancel`` alone is not enough: a task
    here trained on for 20 s after it, until the force-cancel killed it mid-run.) The worker is
    marked stopping as a pool worker is, so that a stop surfacing as another library's error
    still ends the run KILLED, and Ray's SIGTERM handler (``SystemExit``, which would end it
    FAILED) waits until the task is over."""
    if stop is not None and stop.exists():
        return job_fn(job, stopped_before=True)
    taken: list[int] = []
    previous: dict[int, Any] = {}

    def on_interrupt(signum, frame):
        if worker.active:
            if not taken:
                taken.append(signum)
                worker.stopping = True
                raise KeyboardInterrupt
        elif signum == signal.SIGTERM:  # no run to end: Ray's own exit (or the default one)
            handler = previous.get(signum, signal.SIG_DFL)
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_interrupt)
    finished = threading.Event()

    def watch() -> None:
        while not finished.wait(0.25):
            if not taken and stop.exists():
                _thread.interrupt_main()  # a SIGINT in the main thread: on_interrupt

    if stop is not None:
        threading.Thread(target=watch, daemon=True).start()
    try:
        return job_fn(job)
    finally:
        finished.set()
        for sig, handler in previous.items():  # Ray reuses its workers
            signal.signal(sig, handler)
        worker.stopping = False


@contextlib.contextmanager
def interrupts_held():
    """SIGINT and SIGTERM (and Ray's cancel, which simulates a SIGINT) wait until the block ends,
    then are delivered as they came. For a checkpoint's write: a KeyboardInterrupt raised inside
    torch.save's C++ writer comes out as a RuntimeError ("unexpected pos"), and the run would end
    FAILED instead of KILLED at its previous checkpoint. Main thread only (elsewhere: no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    previous = {
        sig: signal.signal(sig, lambda signum, frame: came.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(came):
            signal.raise_signal(signum)


class Stop(BaseException):
    """Raised in the driver's main thread by the first SIGINT or SIGTERM."""

    def __init__(self, signame: str):
        super().__init__(signame)
        self.signame = signame


class GridInterrupted(Exception):
    """The grid was stopped by a signal: ``line()`` says what ran, what finished, how to resume."""

    exit_code = 130

    def __init__(
        self,
        signame: str,
        stopped: list,
        finished: list,
        not_started: list,
        failed: list[str],
        command: str | None = None,
    ):
        self.signame, self.stopped, self.finished = signame, stopped, finished
        self.not_started, self.failed, self.command = not_started, failed, command
        super().__init__(self.line())

    def line(self) -> str:
        def cells(jobs: list) -> str:
            return ", ".join(f"{j.label or j.variant} seed {j.seed}" for j in jobs) or "none"

        parts = [
            f"interrupted ({self.signame}): stopped {cells(self.stopped)} at their last "
            f"checkpoints; finished: {cells(self.finished)}; not started: {cells(self.not_started)}"
        ]
        if self.failed:
            parts.append(f"failed: {' | '.join(self.failed)}")
        parts.append(f"resume with: {self.command or 'the same serlfd ablate command'}")
        return one_line("; ".join(parts))


class Signals:
    """The driver's SIGINT and SIGTERM handlers while a grid runs (main thread only): the first
    raises :class:`Stop`; a second calls ``on_second`` (kill the workers, exit at once).

    ``deferred``: the first only records the signal, and :meth:`check` raises :class:`Stop`. For a
    loop that waits in a library that calls the handler itself (``ray.wait`` turns an exception
    raised there into a ``SystemError``)."""

    def __init__(self, deferred: bool = False) -> None:
        self.enabled = threading.current_thread() is threading.main_thread()
        self.deferred = deferred
        self.hits = 0
        self.signame: str | None = None
        self.on_second = None
        self._raised = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> Signals:
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def install(self) -> None:
        """Put the handlers back after a library replaced them (``ray.init`` sets its own
        SIGTERM handler); ``__exit__`` still restores those from before ``__enter__``."""
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.hits += 1
        if self.hits == 1:
            self.signame = signal.Signals(signum).name
            if not self.deferred:
                raise Stop(self.signame)
            return
        if self.on_second is not None:
            self.on_second()

    def check(self) -> None:
        """Raise :class:`Stop` once a deferred first signal has come."""
        if self.signame is not None and not self._raised:
            self._raised = True
            raise Stop(self.signame)

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def blocked(self):
        """SIGINT and SIGTERM blocked while pool workers are spawned: they start with them
        blocked (their initializer installs their handlers, then unblocks them), and the driver
        gets a signal of that moment right after."""
        if not self.enabled:
            return contextlib.nullcontext()

        @contextlib.contextmanager
        def block():
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            try:
                yield
            finally:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})

        return block()


def exit_now(code: int) -> None:
    """Leave at once (no clean-up: the second Ctrl-C). A live table hid the terminal's cursor:
    it is shown again."""
    with contextlib.suppress(OSError, ValueError):
        if sys.stderr.isatty():
            sys.stderr.write("\x1b[?25h\n")
            sys.stderr.flush()
    os._exit(code)


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
