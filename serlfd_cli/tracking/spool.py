"""What a run sends to its tracking store, written ahead to its run folder and sent by a thread.

Training never waits on the store. Every operation a tracked run sends (a batch of metrics,
params, tags, an artifact, the end of the run) is first appended to ``<run folder>/tracking.spool``
(one JSON record a line, numbered, flushed and fsynced), then handed to a :class:`Writer` thread
that sends the records in order. ``tracking.sent`` (replaced atomically) holds the number of the
last record the store took; once every record is sent the spool is emptied, so in the normal case
it holds only the last few seconds of a run.

When the store does not answer, the writer prints one line, keeps the records and tries the
oldest again (every 2 s, then up to every 15 s) until the store answers; then it sends the
backlog in order and says so in one line. What is still unsent when the run ends stays in the
spool: ``serlfd sync RUN`` or ``serlfd train --resume RUN`` sends it.

Nothing is sent twice with a different meaning: a record is resent only when the process died
between sending it and writing ``tracking.sent``, and every operation is idempotent for the
same record (metrics carry the timestamp they were logged with, and MLflow drops a metric
whose key, step, timestamp and value it holds already; params and tags get the same values,
artifacts the same file). So the history has every step once.

A spool has one owner: the process that trains the run (or ``serlfd sync``) holds an exclusive
``flock`` on ``tracking.lock`` (released by the kernel if it is killed), so two processes never
send one run's records, or train one run, at once.

A run folder may come from someone else (a shared machine, a copied folder), so what its files
say is not taken on trust. ``tracking.sent`` (mode 0600) keeps the store's URI only with its
password masked (``serlfd_cli.tracking.masked_uri``), and a seal: an HMAC of the URI, the run and
the folder under a key only this user can read (``$XDG_CONFIG_HOME/serlfd/spool.key``, made on
first use, mode 0600). :attr:`Spool.sealed` says whether this user's serlfd wrote that URI for this
folder; ``serlfd sync`` sends to a URI it did not seal only when the user confirms it.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import hmac
import json
import os
import secrets
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from serlfd_cli.envs.user_cache import private_folder
from serlfd_cli.errors import SerlfdError, one_line
from serlfd_cli.system.files import open_nofollow
from serlfd_cli.tracking import masked_uri

SPOOL_NAME, SENT_NAME, LOCK_NAME = "tracking.spool", "tracking.sent", "tracking.lock"
REJECTED_NAME = "tracking.rejected"  # records the store refused (kept, never dropped)
RETRY_FIRST_S, RETRY_MAX_S = 2.0, 15.0
KEY_NAME = "spool.key"  # in the user's config folder: the key of tracking.sent's seal


def _config_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME", "").strip()
    return (Path(base) if base else Path.home() / ".config") / "serlfd"


def user_key(create: bool = True) -> bytes | None:
    """This user's seal key (32 random bytes), made on first use; None when it cannot be kept
    privately (no home, a folder others may write to, a file others may read)."""
    folder = _config_dir()
    path = folder / KEY_NAME
    try:
        if create:
            folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        if not private_folder(folder):
            return None
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except FileNotFoundError:
            if not create:
                return None
            tmp = folder / f".{KEY_NAME}.{os.getpid()}.{secrets.token_hex(4)}"
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "wb") as fh:
                fh.write(secrets.token_bytes(32))
                fh.flush()
                os.fsync(fh.fileno())
            try:
                os.link(tmp, path)  # the first one made wins; every process then reads it
            except FileExistsError:
                pass
            finally:
                tmp.unlink(missing_ok=True)
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "rb") as fh:
            st = os.fstat(fh.fileno())
            if st.st_uid != os.geteuid() or st.st_mode & 0o077:
                return None
            key = fh.read()
    except OSError:
        return None
    return key if len(key) == 32 else None


def _seal(key: bytes, folder: Path, uri: str | None, run_id: str | None) -> str:
    message = json.dumps([str(folder.resolve()), uri, run_id]).encode()
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class Spool:
    """The append-only record of one run folder's tracking operations (see the module doc).

    ``Spool(folder, uri=..., run_id=...)`` takes the folder's lock (SerlfdError when another
    process holds it), reads what is there (a torn last line, from a kill mid-write, is dropped)
    and is ready to append. ``unsent()`` is what the store has not confirmed, oldest first."""

    def __init__(self, folder: Path | str, uri: str | None = None, run_id: str | None = None):
        self.folder = Path(folder)
        self.path = self.folder / SPOOL_NAME
        self.sent_path = self.folder / SENT_NAME
        self._lock = threading.Lock()
        self._lock_fh = self._take_lock()
        try:
            state = self._read_state()
            self.acked = int(state.get("seq", 0))
            stored_uri = state.get("uri") if isinstance(state.get("uri"), str) else None
            stored_run = state.get("run_id") if isinstance(state.get("run_id"), str) else None
            self.uri = masked_uri(uri) or stored_uri
            self.run_id = run_id or stored_run
            # the URI and run were given by this process, or sealed by this user for this folder
            self.sealed = (uri is not None and run_id is not None) or self._sealed(
                state, stored_uri, stored_run
            )
            self.records = self._read_records()
            last = self.records[-1]["seq"] if self.records else 0
            self.next_seq = max(self.acked, last) + 1
            if uri is not None or run_id is not None or not self.sent_path.exists():
                self._write_state(self.acked)
        except BaseException:
            self.close()
            raise

    # -- files ------------------------------------------------------------------------------

    def _take_lock(self):
        import fcntl

        self.folder.mkdir(parents=True, exist_ok=True)
        fh = open_nofollow(self.folder / LOCK_NAME, "a+")  # held for the spool's life
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise SerlfdError(
                "the run folder is in use by another process (a run still training it, or "
                "`serlfd sync`); wait for it to end, or stop it",
                path=self.folder,
            ) from None
        return fh

    def _read_state(self) -> dict[str, Any]:
        try:
            with open_nofollow(self.sent_path, "r") as fh:
                state = json.loads(fh.read())
            return state if isinstance(state, dict) else {}
        except (OSError, ValueError):
            return {}

    def _sealed(self, state: dict[str, Any], uri: str | None, run_id: str | None) -> bool:
        seal = state.get("seal")
        if not isinstance(seal, str) or uri is None:
            return False
        key = user_key(create=False)
        return key is not None and hmac.compare_digest(seal, _seal(key, self.folder, uri, run_id))

    def _write_state(self, seq: int) -> None:
        tmp = self.sent_path.with_name(self.sent_path.name + ".tmp")
        state: dict[str, Any] = {"seq": seq, "uri": self.uri, "run_id": self.run_id}
        key = user_key() if self.sealed and self.uri is not None else None
        if key is not None:
            state["seal"] = _seal(key, self.folder, self.uri, self.run_id)
        # a leftover, or a link someone put there: removed, never written through
        tmp.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(json.dumps(state))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.sent_path)

    def _read_records(self) -> list[dict[str, Any]]:
        """Every complete record of the spool file; a torn tail is cut off the file."""
        if not self.path.exists() and not self.path.is_symlink():
            return []
        with open_nofollow(self.path, "rb") as fh:
            raw = fh.read()
        records, good = [], 0
        for line in raw.splitlines(keepends=True):
            if not line.endswith(b"\n"):
                break
            try:
                record = json.loads(line)
                int(record["seq"]), str(record["op"])
            except (ValueError, KeyError, TypeError):
                break  # a torn or foreign line: nothing after it is trusted
            records.append(record)
            good += len(line)
        if good != len(raw):
            with open_nofollow(self.path, "r+b") as fh:
                fh.truncate(good)
                os.fsync(fh.fileno())
        return records

    # -- use --------------------------------------------------------------------------------

    def unsent(self) -> list[dict[str, Any]]:
        with self._lock:
            return [r for r in self.records if r["seq"] > self.acked]

    def append(self, ops: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
        """Number the operations, write them, fsync; returns the records."""
        with self._lock:
            records = []
            for op in ops:
                records.append({"seq": self.next_seq, **op})
                self.next_seq += 1
            if not records:
                return records
            text = "".join(json.dumps(r, allow_nan=True) + "\n" for r in records)
            new = not self.path.exists()
            with open_nofollow(self.path, "a") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            if new:
                _fsync_dir(self.folder)
            self.records.extend(records)
            return records

    def ack(self, seq: int) -> None:
        """The store has every record up to ``seq``; an emptied spool is truncated."""
        with self._lock:
            if seq <= self.acked:
                return
            self._write_state(seq)
            self.acked = seq
            if self.records and self.records[-1]["seq"] <= seq:
                # Every record is sent: truncate (a kill mid-way leaves only sent records).
                with open_nofollow(self.path, "r+b") as fh:
                    fh.truncate(0)
                    os.fsync(fh.fileno())
                self.records = []
            else:
                self.records = [r for r in self.records if r["seq"] > seq]

    def reject(self, record: dict[str, Any], why: str) -> Path:
        """Keep a record the store refused in ``tracking.rejected`` (then it can be acked)."""
        path = self.folder / REJECTED_NAME
        with self._lock, open_nofollow(path, "a") as fh:
            fh.write(json.dumps({**record, "why": why}, allow_nan=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        return path

    def max_step(self, key: str) -> int:
        """The largest step of metric ``key`` in the records still in the file (sent or not)."""
        best = 0
        with self._lock:
            for r in self.records:
                if r["op"] == "metrics":
                    for k, _, _, step in r["m"]:
                        if k == key:
                            best = max(best, int(step))
        return best

    def close(self) -> None:
        fh, self._lock_fh = getattr(self, "_lock_fh", None), None
        if fh is not None:
            fh.close()  # releases the flock


@contextlib.contextmanager
def abandoned(folder: Path | str, run_id: str) -> Iterator[bool]:
    """Whether run ``run_id``'s folder proves the run is this user's and dead: the folder is on
    this machine, its ``tracking.sent`` names the run under this user's seal (so this user's
    serlfd opened the run's spool there), and no process holds its ``tracking.lock`` (a run
    that trains holds it from the opening of its spool to its end; the kernel drops it when the
    process dies). True is yielded while this process holds the lock, so that nothing can take
    the folder up meanwhile. Nothing is created or written. A run still setting up (no spool
    yet), trained elsewhere (no folder here) or by someone else (no seal) is never abandoned."""
    import fcntl

    folder = Path(folder)
    lock = folder / LOCK_NAME
    fd = None
    try:
        if not folder.is_dir() or not lock.is_file():
            yield False
            return
        try:
            fd = os.open(lock, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held: the run trains (or `serlfd sync` sends it) now
            yield False
            return
        try:
            state = json.loads((folder / SENT_NAME).read_text())
        except (OSError, ValueError):
            state = None
        if not isinstance(state, dict) or state.get("run_id") != run_id:
            yield False
            return
        key = user_key(create=False)
        seal = state.get("seal")
        uri = state.get("uri")
        yield (
            key is not None
            and isinstance(seal, str)
            and isinstance(uri, str)
            and hmac.compare_digest(seal, _seal(key, folder, uri, run_id))
        )
    finally:
        if fd is not None:
            os.close(fd)  # releases the flock


def describe(records: list[dict[str, Any]]) -> str:
    """``"1,240 metrics and 3 other operations"``."""
    metrics = sum(len(r["m"]) for r in records if r["op"] == "metrics")
    others = sum(1 for r in records if r["op"] != "metrics")
    parts = []
    if metrics:
        parts.append(f"{metrics:,} metric{'s' if metrics != 1 else ''}")
    if others:
        parts.append(f"{others} other operation{'s' if others != 1 else ''}")
    return " and ".join(parts) or "nothing"


class PermanentError(Exception):
    """The store answered and refused the record: sending it again would fail again."""


class Writer:
    """Sends a spool's records in order on a daemon thread; ``submit`` never waits on the store.

    ``send(record)`` does one record (raises on failure; :class:`PermanentError`, or an error
    ``is_permanent`` says is one, is reported in one line and the record skipped; anything else
    means the store is unreachable and the record is retried). ``reason(exc)`` words a failed
    send in a few words, as the store's side knows them (``tracking.mlflow.reason``); ``say``
    prints one line."""

    def __init__(
        self,
        spool: Spool,
        send: Callable[[dict[str, Any]], None],
        *,
        uri: str,
        is_permanent: Callable[[BaseException], bool] = lambda exc: False,
        reason: Callable[[BaseException], str] = str,
        say: Callable[[str], None] | None = None,
        skip: Callable[[dict[str, Any]], bool] | None = None,
    ):
        self.spool, self._send, self.uri = spool, send, masked_uri(uri)
        self._is_permanent, self._reason = is_permanent, reason
        self._say = say or (lambda line: print(line, file=sys.stderr, flush=True))
        self._cond = threading.Condition()
        self._queue: collections.deque[dict[str, Any]] = collections.deque()
        for record in spool.unsent():
            if skip is not None and skip(record):
                record = {**record, "skip": True}  # superseded (a resumed run's old end)
            self._queue.append(record)
        self.down = False  # the last try failed
        self.down_since: float | None = None
        self.sent_while_down = 0
        self.rejected = 0
        self._fails = 0  # failed tries so far
        self._stopping = False
        self._give_up = False
        self._busy = False
        self._wake = threading.Event()
        self.broken: BaseException | None = None  # what stopped the thread (a full disk)
        self._thread = threading.Thread(target=self._guarded, name="serlfd-tracking", daemon=True)
        self._thread.start()

    # -- the training side ---------------------------------------------------------------

    def submit(self, ops: list[dict[str, Any]]) -> None:
        records = self.spool.append(ops)
        with self._cond:
            self._queue.extend(records)
            self._cond.notify_all()

    @property
    def backlog(self) -> int:
        with self._cond:
            return len(self._queue)

    def unsent(self) -> list[dict[str, Any]]:
        with self._cond:
            return list(self._queue)

    def wait(self, timeout: float | None = None, give_up_when_down: bool = True) -> bool:
        """Wait until every record is sent (True), or ``timeout`` s pass, or (with
        ``give_up_when_down``) the store fails a try after this call began: False."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            if give_up_when_down and self.down:
                self._wake.set()  # one more try now, not after the back-off
            fails_at_start = self._fails
            while self._queue or self._busy:
                if give_up_when_down and self._fails > fails_at_start:
                    return False
                if self.broken is not None:  # nothing will send them: they stay in the spool
                    return False
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(0.2 if left is None else min(0.2, left))
            return True

    def close(self, timeout: float | None = None, give_up_when_down: bool = True) -> list:
        """Send what is left (see :meth:`wait`), stop the thread, release the spool; returns
        the records still unsent (they stay in the spool file)."""
        self.wait(timeout, give_up_when_down)
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._wake.set()
        self._thread.join(timeout=1.0 if timeout is None else max(0.1, min(timeout, 15.0)))
        left = self.unsent()
        if not self._thread.is_alive():
            self.spool.close()
        return left

    # -- the thread ----------------------------------------------------------------------

    def _guarded(self) -> None:
        """The thread: ``_run``, and if the spool itself cannot be written (its disk is full),
        the thread ends, saying so, and ``wait`` returns at once instead of waiting for it."""
        try:
            self._run()
        except BaseException as exc:  # noqa: BLE001 - reported; the records stay in the spool
            with self._cond:
                self.broken, self._busy = exc, False
                self._fails += 1
                self._cond.notify_all()
            self._say(
                f"tracking: {self.spool.path} could not be written ({self._first_line(exc)}); "
                "what it holds is sent by `serlfd sync` once there is room"
            )

    def _run(self) -> None:
        delay = RETRY_FIRST_S
        while True:
            with self._cond:
                while not self._queue and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    break
                record = self._queue[0]
                self._busy = True
            try:
                if not record.get("skip"):
                    self._send(record)
            except BaseException as exc:  # noqa: BLE001 - the thread must never die
                if isinstance(exc, PermanentError) or self._is_permanent(exc):
                    self.rejected += 1
                    kept = self.spool.reject(record, self._first_line(exc))
                    self._say(
                        f"tracking: {self.uri} refused a record ({record['op']}: "
                        f"{self._first_line(exc)}); it is kept in {kept}, the next ones are sent"
                    )
                    self._done(record)
                    continue
                with self._cond:
                    self._busy = False
                    self._fails += 1
                    first = not self.down
                    self.down = True
                    if first:
                        self.down_since = time.monotonic()
                        self.sent_while_down = 0
                    self._cond.notify_all()
                if first:
                    self._say(
                        f"tracking: {self.uri} does not answer ({self._first_line(exc)}); training "
                        f"goes on, and what it logs is kept in {self.spool.path} and sent when "
                        "the store answers again"
                    )
                self._wake.wait(delay)
                self._wake.clear()
                delay = min(RETRY_MAX_S, delay * 2)
                continue
            delay = RETRY_FIRST_S
            if self.down:
                with self._cond:
                    self.down = False
                    waited = time.monotonic() - (self.down_since or time.monotonic())
                self._say(
                    f"tracking: {self.uri} answers again after {waited:.0f} s; sending the "
                    f"{describe(self.unsent())} kept meanwhile"
                )
            self._done(record)
        self.spool.close()  # (also when close() stopped waiting for a try still under way)

    def _first_line(self, exc: BaseException) -> str:
        return one_line(self._reason(exc))

    def _done(self, record: dict[str, Any]) -> None:
        self.spool.ack(record["seq"])
        with self._cond:
            if self._queue and self._queue[0] is record:
                self._queue.popleft()
            self._busy = False
            self._cond.notify_all()
