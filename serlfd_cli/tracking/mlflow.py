"""MLflow tracking: one experiment per (domain, agent), one run per seed, metrics in batches.

Store. Embedded by default: ``sqlite:///<results>/mlflow.db`` (absolute path), artifacts under
``<results>/mlartifacts/<domain>_<agent>/``. An explicit ``tracking_uri`` argument wins, then the
``MLFLOW_TRACKING_URI`` environment variable; a remote ``mlflow server`` URI (``http://...``)
works unchanged because only :class:`mlflow.MlflowClient` calls that exist in the REST API are
used (create/get experiment, create/update run, log_batch, set_tag, search_runs,
get_metric_history, artifacts), never the fluent ``mlflow.start_run`` global state.

Metrics. ``log_episode`` only appends to a buffer; ``flush`` sends it with ``log_batch`` in
chunks of 1,000 metrics (the MLflow per-request limit). ``mlflow.log_metric`` costs ~3.8 ms
a call on SQLite, 1,000 metrics in one batch ~0.2 s (measured on this project's machines).

Non-finite values, checked against MLflow 3.18: NaN is accepted by ``log_batch`` and stored
as NaN (SQL stores keep an ``is_nan`` flag; ``get_metric_history`` gives ``nan`` back);
+/-inf are accepted but stored as +/-1.7976931348623157e308 (SQL cannot hold infinities).
They are logged as they come: the trainer stops on NaN losses itself.

SQLite and several worker processes. MLflow already sets ``PRAGMA busy_timeout = 20000`` on
its sessions, but SQLite still answers "database is locked" at once when a reader's
transaction has to be upgraded to a writer while another process writes, and the first
processes to open a fresh file race to create the schema (two of them running the
migrations at once fails). So every store call goes through :func:`with_retry` (exponential
backoff with jitter on "database is locked"), and a new SQLite file is created under an
exclusive ``flock`` on ``<db>.lock``, aside and renamed into place (a process killed during
MLflow's migrations would otherwise leave a half-made schema no later open accepts).
Retrying ``log_batch`` is idempotent: a metric with the same key, step, timestamp and value is
de-duplicated by the store.

A remote store that does not answer. MLflow's HTTP client retries a failed request 7 times with
exponential back-off and waits up to 120 s for each answer, so one call can hang for minutes.
This module sets bounded defaults for a serlfd process (``MLFLOW_HTTP_REQUEST_TIMEOUT=10``,
``MLFLOW_HTTP_REQUEST_MAX_RETRIES=2``, ``MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR=1``; a value set in the
environment wins), :func:`probe_store` asks a server once, with a 5 s connect and 10 s read
timeout, before any command uses it, and a tracker given a run folder (``start(...,
spool_dir=run_dir)``, as the trainer does) never sends from the training loop: its operations go
to the run folder's spool and a writer thread (``serlfd_cli.tracking.spool``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import random
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol, TypeVar
from urllib.parse import unquote

import yaml
from mlflow import MlflowClient
from mlflow.entities import Experiment, Metric, Param, Run, RunTag, ViewType
from mlflow.exceptions import MlflowException

import serlfd_cli
from serlfd_cli.envs.user_cache import cache_folder, read_own
from serlfd_cli.errors import SerlfdError
from serlfd_cli.system.files import NOFOLLOW, open_nofollow, write_atomic
from serlfd_cli.tracking import (
    AGENT_TAG,
    DOMAIN_TAG,
    GIT_COMMIT_TAG,
    GIT_DIRTY_TAG,
    KIND_PARENT,
    KIND_SEED,
    KIND_TAG,
    LABEL_TAG,
    MLFLOW_GIT_COMMIT_TAG,
    MLFLOW_PARENT_TAG,
    PROFILE_TAG,
    RERUN_PATH_TAG,
    RESUMED_TAG,
    RUN_DIR_TAG,
    SEED_TAG,
    TAG_PREFIX,
    VARIANT_TAG,
    VERSION_TAG,
    mask_secrets,
    masked_uri,
    remember_password,
)
from serlfd_cli.tracking.spool import describe

# Bounded HTTP retries and timeouts for every MLflow request this process makes (read by MLflow at
# each request, so setting them here, before any request, is enough); the environment wins.
HTTP_DEFAULTS = {
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "10",
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
}
for _name, _value in HTTP_DEFAULTS.items():
    os.environ.setdefault(_name, _value)
# MLflow prints a link to each run it ends on a server, made of the URI: with its password
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")


class _MaskedLog(logging.Filter):
    """MLflow's and urllib3's log lines (a grid's run logs keep them) with every URI's password
    masked (``serlfd_cli.tracking.mask_secrets``)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a record logging cannot format: left as it is
            return True
        masked = mask_secrets(text)
        if masked != text:
            record.msg, record.args = masked, None
        return True


def _install_masked_records() -> None:
    """Every log record of MLflow and urllib3 is masked where it is made, so whichever handler
    prints it (MLflow replaces its own when it configures logging again) prints no password."""
    previous = logging.getLogRecordFactory()
    if getattr(previous, "serlfd_masked", False):
        return
    masker = _MaskedLog()

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        record = previous(*args, **kwargs)
        if record.name.startswith(("mlflow", "urllib3", "requests", "sqlalchemy", "alembic")):
            masker.filter(record)
        return record

    factory.serlfd_masked = True  # type: ignore[attr-defined]
    logging.setLogRecordFactory(factory)


_install_masked_records()
PROBE_TIMEOUT = (5.0, 10.0)  # connect, read: a dead or mistyped server is named within ~15 s
STORE_HINT = "check the URI, or give another with --tracking-uri or MLFLOW_TRACKING_URI"
TRAIN_HINT = STORE_HINT + ", or train without tracking with --no-track"
# urllib3 logs a warning line for each retry of a refused connection: the writer says it once.
logging.getLogger("urllib3.connectionpool").setLevel(logging.ERROR)

# MLflow REST limits (mlflow/utils/validation.py, the same on a remote server of the pinned range).
MAX_METRICS_PER_BATCH = 1000
MAX_PARAMS_TAGS_PER_BATCH = 100
MAX_PARAM_VAL_LENGTH = 6000
MAX_TAG_VAL_LENGTH = 8000
MAX_KEY_LENGTH = 250
TRUNCATED_MARKER = "...[truncated]"

DB_FILENAME = "mlflow.db"
ARTIFACTS_DIRNAME = "mlartifacts"
SCORE_METRIC = "score"
TERMINAL_STATUSES = ("FINISHED", "FAILED", "KILLED")

# Valid metric/param names: MLflow's rule on POSIX (alphanumerics, _ - . space : /).
_KEY_RE = re.compile(r"^[/\w.\- :]*$")
_QUOTE_RE = re.compile(r"['\"\\]")

T = TypeVar("T")


class RecipeLike(Protocol):
    domain: str
    agent: str

    def flat_params(self) -> dict[str, Any]: ...

    def model_dump(self, *args: Any, **kwargs: Any) -> dict[str, Any]: ...


# --------------------------------------------------------------------------------------------
# URIs, the client, retries
# --------------------------------------------------------------------------------------------


def resolve_tracking_uri(results: Path | str, explicit: str | None = None) -> str:
    """The tracking URI to use: ``explicit``, else ``$MLFLOW_TRACKING_URI``, else the embedded
    SQLite file ``sqlite:///<absolute results>/mlflow.db``. Explicit and environment URIs are
    returned unchanged (a remote server URI must keep working). In the embedded one a ``%`` or
    ``?`` of the results folder's path is percent-encoded: a bare ``?`` would end the path there
    (SQLAlchemy and :func:`sqlite_path` read the rest as a query), so the store would land in
    another folder."""
    if explicit is not None and explicit.strip():
        remember_password(explicit.strip())  # masked wherever it is printed or stored
        return check_uri_form(explicit.strip(), "--tracking-uri")
    env = os.environ.get("MLFLOW_TRACKING_URI", "").strip()
    if env:
        remember_password(env)
        return check_uri_form(env, "MLFLOW_TRACKING_URI")
    return sqlite_uri(Path(results).expanduser().resolve() / DB_FILENAME)


# The schemes MLflow's tracking client opens (its REST, database and file stores).
URI_SCHEMES = ("http", "https", "sqlite", "postgresql", "mysql", "mssql", "file", "databricks")


def check_uri_form(uri: str, field: str) -> str:
    """``uri`` when it has a scheme MLflow's tracking client takes; a one-line refusal naming
    the URI to write instead for a plain path (``/data/m.db`` -> ``sqlite:////data/m.db``), and
    the schemes for an unknown one (``htp://x``)."""
    import re

    scheme = re.match(r"([A-Za-z][A-Za-z0-9+.\-]*):", uri)
    if scheme is None or len(scheme.group(1)) == 1:  # none, or a Windows drive letter
        path = Path(uri).expanduser().resolve()
        target = path if path.suffix else path / DB_FILENAME
        raise SerlfdError(
            f"{masked_uri(uri)} is a path, not a tracking URI: for a SQLite store there, write "
            f"{sqlite_uri(target)}",
            field=field,
        )
    name = scheme.group(1).lower().split("+")[0]
    if name not in URI_SCHEMES:
        raise SerlfdError(
            f"unknown URI scheme {scheme.group(1)!r} in {masked_uri(uri)}; use one of "
            + ", ".join(f"{s}://" for s in URI_SCHEMES),
            field=field,
        )
    return uri


def sqlite_uri(db: Path | str) -> str:
    """``sqlite:///<db>`` with the path's ``%`` and ``?`` percent-encoded (read back the same
    by SQLAlchemy and :func:`sqlite_path`)."""
    return "sqlite:///" + str(db).replace("%", "%25").replace("?", "%3F")


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (``None`` for other stores and ``:memory:``)."""
    if not uri.startswith("sqlite:///"):
        return None
    raw = unquote(uri[len("sqlite:///") :].split("?", 1)[0])
    if not raw or raw == ":memory:":
        return None
    return Path(raw)


def _is_locked_error(exc: BaseException) -> bool:
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        text = str(cur).lower()
        if "database is locked" in text or "database table is locked" in text:
            return True
        cur = cur.__cause__ or cur.__context__
    return False


_jitter = random.Random()  # its own generator: never touch the global random state of a run


def with_retry(
    fn: Callable[..., T], *args: Any, attempts: int = 8, base_delay: float = 0.05, **kwargs: Any
) -> T:
    """Call ``fn``; on SQLite "database is locked" wait (0.05 s doubling, jittered) and retry.

    Other errors are raised at once; the last locked error is raised after ``attempts`` tries
    (about 6 s of waiting in all, on top of SQLite's own 20 s busy timeout per try)."""
    for attempt in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            if attempt == attempts - 1 or not _is_locked_error(exc):
                raise
            time.sleep(base_delay * (2**attempt) * (0.5 + _jitter.random()))
    raise AssertionError("unreachable")  # pragma: no cover


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: rely on the retries alone
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def open_client(tracking_uri: str, hint: str = STORE_HINT) -> MlflowClient:
    """An ``MlflowClient`` for the URI. For SQLite the creation of a new store (its schema) is
    serialized across processes with a file lock next to the database and atomic (see
    :func:`_create_sqlite_store`); opening a store that exists takes no lock, so the workers of
    a grid do not wait for each other's (seconds-long) client start-up."""
    db = sqlite_path(tracking_uri)
    try:
        if db is None:
            if is_remote(tracking_uri):
                probe_store(tracking_uri, hint)
                return MlflowClient(tracking_uri=tracking_uri)
            return _asked_once(MlflowClient(tracking_uri=tracking_uri))
        db.parent.mkdir(parents=True, exist_ok=True)
        _check_sqlite_file(db)
        if not db.exists():  # only a creation needs the lock: a store that exists is complete
            with _file_lock(db.with_name(db.name + ".lock")):
                if not db.exists():
                    _create_sqlite_store(db)
        return with_retry(MlflowClient, tracking_uri=tracking_uri)
    except SerlfdError:
        raise
    except (
        Exception
    ) as exc:  # an unknown scheme, an unwritable or corrupt file, a full disk: one line
        raise SerlfdError(
            f"cannot open the MLflow tracking store ({_first_line(exc)})",
            path=masked_uri(tracking_uri),
        ) from None


def _asked_once(client: MlflowClient) -> MlflowClient:
    """A store other than SQLite or an HTTP server (a database server, Databricks, a file
    store) is asked one question now, so that one it cannot use (no driver, no credentials)
    fails here, before a command writes anything; its log lines stay out of the error's line."""
    logger = logging.getLogger("mlflow")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        client.search_experiments(max_results=1)
    finally:
        logger.setLevel(level)
    return client


SQLITE_HEADER = b"SQLite format 3\x00"


def _create_sqlite_store(db: Path) -> None:
    """Create MLflow's schema in a hidden file beside ``db``, then rename it into place.

    MLflow's migrations are not one transaction on SQLite: a process killed while they run leaves
    a half-made schema that every later open refuses ("table _alembic_tmp_... already exists").
    Built aside and renamed, a store is either complete or absent; a leftover of a killed
    creation, or of a try that SQLite's lock stopped, is removed by the next one. (Called under
    the store's file lock.)

    The migrations take seconds and give the same schema every time, so the first store made
    with this MLflow is also kept, without its Default experiment, in this user's private cache
    (:func:`_empty_store_template`), and later stores start from a copy of it: MLflow then adds
    the Default experiment itself, with this store's own artifact root and time."""
    tmp = db.with_name(f".{db.name}.creating")
    template = _empty_store_template()
    empty = read_own(template) if template is not None else None
    if empty is not None and not empty.startswith(SQLITE_HEADER):
        empty = None

    def create() -> MlflowClient:
        # every try starts from nothing: a try that met "database is locked" halfway through the
        # migrations left tables that the next one would find ("table ... already exists")
        for leftover in (tmp, tmp.with_name(tmp.name + "-journal")):
            leftover.unlink(missing_ok=True)
        # made here, new and never through a link (O_EXCL), before SQLite opens it
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | NOFOLLOW, 0o644)
        with os.fdopen(fd, "wb") as fh:
            fh.write(empty or b"")
        return MlflowClient(tracking_uri=sqlite_uri(tmp))

    with_retry(create)
    if empty is None and template is not None:
        _save_empty_store(tmp, template)
    with open_nofollow(tmp, "r+b") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, db)


def _empty_store_template() -> Path | None:
    """The cached empty store of the installed MLflow and SQLAlchemy (their migrations make the
    schema), or None where no cache folder can be had."""
    import mlflow
    import sqlalchemy

    try:
        folder = cache_folder()
    except OSError:
        return None
    return folder / f"mlflow-{mlflow.__version__}-sqlalchemy-{sqlalchemy.__version__}-empty.db"


def _save_empty_store(store: Path, template: Path) -> None:
    """Keep a copy of the freshly made ``store`` less its Default experiment as ``template``. A
    cache that cannot be written costs the next store its seconds, nothing else."""
    import sqlite3

    partial = template.with_name(f".{template.name}.{os.getpid()}.partial")
    try:
        partial.write_bytes(store.read_bytes())
        con = sqlite3.connect(partial)
        try:
            with con:
                con.execute("DELETE FROM experiments WHERE experiment_id = 0")
            con.execute("VACUUM")
        finally:
            con.close()
        os.chmod(partial, 0o644)
        os.replace(partial, template)  # beside it, so atomic; a concurrent maker writes the same
    except (OSError, sqlite3.Error):
        pass
    finally:
        partial.unlink(missing_ok=True)


def _check_sqlite_file(db: Path) -> None:
    """Refuse at once a store SQLite cannot use: MLflow itself retries opening it for ~100 s,
    printing a warning each time. An existing store must be an SQLite file; for a new one the
    folder must take a file (not full, not read-only)."""
    if db.exists():
        if not db.is_file():
            raise SerlfdError("the MLflow store is not a file", path=db)
        with db.open("rb") as fh:
            head = fh.read(len(SQLITE_HEADER))
        if not head:
            # SQLite would take an empty file as an empty database, and MLflow would build its
            # schema in it in place, not aside: a store that is either whole or absent no more
            raise SerlfdError(
                "an empty file, not an MLflow store (remove it to start a new store)", path=db
            )
        if head != SQLITE_HEADER:
            raise SerlfdError("not an SQLite database (a corrupt MLflow store?)", path=db)
        return
    probe = db.with_name(f".{db.name}.probe")
    try:
        probe.write_bytes(b"0" * 4096)
    except OSError as exc:
        raise SerlfdError(
            f"cannot write the MLflow store's folder ({exc.strerror or exc})", path=db.parent
        ) from None
    finally:
        probe.unlink(missing_ok=True)


def _first_line(exc: BaseException) -> str:
    lines = [line.strip() for line in mask_secrets(str(exc)).splitlines() if line.strip()]
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


_ERRNO_RE = re.compile(r"\[Errno -?\d+\] ([^'\")\]]+)")


def reason(exc: BaseException) -> str:
    """A short cause of a failed store call: ``connection refused``, ``no answer within 10 s``,
    ``HTTP 503``, or the first line of the message."""
    import requests

    seen: set[int] = set()
    cur: BaseException | None = exc
    chain = []
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        chain.append(cur)
        cur = cur.__cause__ or cur.__context__
    for err in chain:
        if isinstance(err, requests.exceptions.ConnectTimeout):
            return "no connection within the timeout"
        if isinstance(err, requests.exceptions.ReadTimeout):
            return "no answer within the timeout"
        if isinstance(err, (requests.exceptions.InvalidURL, requests.exceptions.InvalidSchema)):
            return "not a valid URL"
    text = mask_secrets(" ".join(str(err) for err in chain))
    if "Invalid url" in text or "No connection adapters" in text:  # (MLflow rewords requests')
        return "not a valid URL"
    if "timed out" in text.lower() or "timeout exception" in text.lower():
        return "no answer within the timeout"
    match = _ERRNO_RE.search(text)
    if match:
        return match.group(1).strip().rstrip(".").lower()
    if "NameResolutionError" in text or "Name or service not known" in text:
        return "unknown host"
    if "RemoteDisconnected" in text or "Connection aborted" in text:
        return "the connection was closed without an answer"
    return _first_line(exc)


def is_remote(uri: str) -> bool:
    """An ``http(s)://`` server, parsed as MLflow parses it (``urlsplit`` drops tabs and line
    breaks, so ``ht<TAB>tp://host`` is one too)."""
    from urllib.parse import urlsplit

    try:
        return urlsplit(uri).scheme.lower() in ("http", "https")
    except ValueError:
        return False


_probed: dict[str, float] = {}


def probe_store(uri: str, hint: str = STORE_HINT) -> None:
    """Ask a remote tracking server one question (search one experiment) with a short timeout
    and no retries; SerlfdError naming the URI, the cause and ``hint`` when it does not answer
    as an MLflow server. Local stores (SQLite, files) are checked by :func:`open_client`. A
    server that answered in the last minute is not asked again."""
    if not is_remote(uri) or time.monotonic() - _probed.get(uri, -1e9) < 60:
        return
    from mlflow.utils.credentials import get_default_host_creds
    from mlflow.utils.rest_utils import http_request

    where = f"MLflow tracking server {masked_uri(uri)}"
    try:
        response = http_request(
            get_default_host_creds(uri),
            "/api/2.0/mlflow/experiments/search",
            "POST",
            max_retries=0,
            backoff_factor=0,
            timeout=PROBE_TIMEOUT,
            raise_on_status=False,
            json={"max_results": 1},
        )
    except Exception as exc:  # noqa: BLE001 - any failure to get an answer is the one line
        raise SerlfdError(f"{where} does not answer ({reason(exc)}); {hint}") from None
    status = response.status_code
    if status in (401, 403):
        raise SerlfdError(
            f"{where} refused the credentials (HTTP {status}); set MLFLOW_TRACKING_USERNAME and "
            f"MLFLOW_TRACKING_PASSWORD (or MLFLOW_TRACKING_TOKEN), or {hint}"
        )
    if status != 200:
        raise SerlfdError(f"{where} answered HTTP {status}, not as an MLflow server; {hint}")
    try:  # an MLflow server answers a JSON object ({} or {"experiments": [...]})
        answer = response.json()
    except ValueError:
        answer = None
    if not isinstance(answer, dict) or not isinstance(answer.get("experiments", []), list):
        raise SerlfdError(f"{where} answered, but not as an MLflow server; {hint}")
    _probed[uri] = time.monotonic()


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def git_state() -> tuple[str, str]:
    """(commit, dirty) of the repository holding this package: ``("unknown", "unknown")`` when
    git or the repository is missing."""
    root = Path(serlfd_cli.__file__).resolve().parents[1]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown", "unknown"
    if not commit:
        return "unknown", "unknown"
    try:
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = "true" if status else "false"
    except (OSError, subprocess.SubprocessError):
        dirty = "unknown"
    return commit, dirty


def experiment_name(domain: str, agent: str) -> str:
    return f"{domain}/{agent}"


def default_run_name(variant: str, seed: int, profile: str) -> str:
    return f"{variant}-seed{seed}-{profile}"


def _param_value(value: Any) -> str:
    text = json.dumps(value) if isinstance(value, (list, tuple, dict)) else str(value)
    text = mask_secrets(text)  # a URI's password is never stored
    if len(text) > MAX_PARAM_VAL_LENGTH:  # the full value is in the recipe.yaml artifact
        text = text[: MAX_PARAM_VAL_LENGTH - len(TRUNCATED_MARKER)] + TRUNCATED_MARKER
    return text


def _tag_value(value: Any) -> str:
    text = mask_secrets(str(value))  # a URI's password is never stored
    if len(text) > MAX_TAG_VAL_LENGTH:
        text = text[: MAX_TAG_VAL_LENGTH - len(TRUNCATED_MARKER)] + TRUNCATED_MARKER
    return text


def _check_key(key: str, what: str) -> None:
    if not isinstance(key, str) or not key or len(key) > MAX_KEY_LENGTH or not _KEY_RE.match(key):
        raise SerlfdError(
            f"{what} name {key!r} is not a valid MLflow key (1-{MAX_KEY_LENGTH} characters: "
            "letters, digits, _ - . : / and spaces)",
            field=str(key),
        )


def _chunks(items: Sequence[T], size: int) -> Iterator[Sequence[T]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def recipe_yaml(recipe: RecipeLike, variant: str, seed: int, profile: str) -> str:
    """The fully resolved recipe as YAML; ``load_recipe`` reads it back to the same Recipe."""
    data = recipe.model_dump(mode="json")
    # Validation fills the active agent's section; the other agents' sections are None.
    data = {k: v for k, v in data.items() if v is not None}
    header = (
        f"# serlfd {serlfd_cli.__version__}: fully resolved recipe of one run\n"
        f"# variant: {variant}  seed: {seed}  profile: {profile}  git: {git_state()[0]}\n"
    )
    return header + yaml.safe_dump(data, sort_keys=False)


def _quote(value: Any, field: str) -> str:
    text = str(value)
    if _QUOTE_RE.search(text):
        raise SerlfdError(f"value {text!r} may not contain quotes or backslashes", field=field)
    return f"'{text}'"


def last_step(client: MlflowClient, run_id: str, key: str = SCORE_METRIC) -> int:
    """Largest step logged for metric ``key`` of the run (0 when nothing was logged).
    Episodes are counted from 1 (``Trainer.episode`` after its increment), so this is the
    number of episodes done."""
    history = with_retry(client.get_metric_history, run_id, key)
    return max((int(m.step) for m in history), default=0)


def _get_experiment(client: MlflowClient, experiment: str | Experiment) -> Experiment | None:
    if isinstance(experiment, Experiment):
        return experiment
    exp = with_retry(client.get_experiment_by_name, str(experiment))
    if exp is None and str(experiment).isdigit():
        try:
            exp = with_retry(client.get_experiment, str(experiment))
        except MlflowException:
            exp = None
    return exp


def find_run(
    client: MlflowClient,
    experiment: str | Experiment,
    domain: str,
    agent: str,
    variant: str,
    seed: int,
    profile: str,
    label: str | None = None,
) -> Run | None:
    """The newest (by start time) non-deleted seed run with these tags (``label`` defaults to
    the variant) in ``experiment`` (a
    name such as ``"robot-push/td3"``, an id or an Experiment), or ``None``. The caller decides
    what its status means (FINISHED: skip it; RUNNING/FAILED/KILLED: resume or redo)."""
    exp = _get_experiment(client, experiment)
    if exp is None:
        return None
    filter_string = " and ".join(
        f"tags.`{key}` = {_quote(value, key)}"
        for key, value in (
            (KIND_TAG, KIND_SEED),
            (DOMAIN_TAG, domain),
            (AGENT_TAG, agent),
            (VARIANT_TAG, variant),
            (SEED_TAG, int(seed)),
            (PROFILE_TAG, profile),
            (LABEL_TAG, label or variant),
        )
    )
    runs = with_retry(
        client.search_runs,
        [exp.experiment_id],
        filter_string=filter_string,
        run_view_type=ViewType.ACTIVE_ONLY,
        max_results=1,
        order_by=["attributes.start_time DESC"],
    )
    return runs[0] if runs else None


# --------------------------------------------------------------------------------------------
# The tracker
# --------------------------------------------------------------------------------------------


class MlflowTracker:
    """One tracked run at a time (per tracker); several trackers may share one store.

    Typical use by the trainer::

        tracker = MlflowTracker(results, tracking_uri)      # None -> env var -> sqlite default
        run_id = tracker.start(recipe, variant.name, seed, profile, spool_dir=run_dir)
        # (or tracker.resume(run_id, spool_dir=run_dir))
        for ...:
            tracker.log_episode(episode, metrics)           # buffered
            if episode % recipe.tracking.log_every == 0:
                tracker.flush()
        tracker.set_tag(RERUN_PATH_TAG, str(rrd_path))
        tracker.log_artifact(run_dir / "metrics.csv")
        tracker.set_terminated("FINISHED")                  # flushes first

    With ``spool_dir`` (a run folder) only the creation of the run and the reads of
    :meth:`resume` talk to the store; every later operation of the run is written ahead to the
    folder's spool and sent by a writer thread (``serlfd_cli.tracking.spool``), so training never
    waits on the store, and :meth:`set_terminated` waits for the writer only while the store
    answers. Without it every call is sent at once, as before.

    As a context manager it ends the current run FINISHED, or FAILED on an exception
    (KILLED on KeyboardInterrupt).
    """

    def __init__(
        self,
        results: Path | str = "results",
        tracking_uri: str | None = None,
        hint: str = STORE_HINT,
    ):
        self.results = Path(results).expanduser().resolve()
        self.tracking_uri = resolve_tracking_uri(self.results, tracking_uri)
        # what is shown and stored: the URI without its password (tracking_uri is only used)
        self.shown_uri = masked_uri(self.tracking_uri)
        self.client = open_client(self.tracking_uri, hint)
        self.run_id: str | None = None
        self._buffer: list[Metric] = []
        self._known_keys: set[str] = set()
        self._experiments: dict[str, str] = {}
        self._writer = None  # a spool.Writer while the current run has a spool
        self.spool_dir: Path | None = None
        self.unsent_at_end = 0  # records left in the spool when the last spooled run ended

    # -- experiments ---------------------------------------------------------------------

    def _artifact_location(self, domain: str, agent: str) -> str | None:
        db = sqlite_path(self.tracking_uri)
        if db is None:  # remote server or other store: the server decides
            return None
        return (db.expanduser().resolve().parent / ARTIFACTS_DIRNAME / f"{domain}_{agent}").as_uri()

    def experiment_id(self, domain: str, agent: str) -> str:
        """Id of the experiment ``"<domain>/<agent>"``, created (or restored) when missing."""
        name = experiment_name(domain, agent)
        if name in self._experiments:
            return self._experiments[name]
        exp = with_retry(self.client.get_experiment_by_name, name)
        if exp is None:
            try:
                exp_id = with_retry(
                    self.client.create_experiment,
                    name,
                    artifact_location=self._artifact_location(domain, agent),
                    tags={DOMAIN_TAG: domain, AGENT_TAG: agent},
                )
            except MlflowException as exc:
                # Another worker created it between our lookup and our create.
                exp = with_retry(self.client.get_experiment_by_name, name)
                if exp is None:
                    raise SerlfdError(
                        f"cannot create MLflow experiment {name!r}: {mask_secrets(exc.message)}",
                        path=self.shown_uri,
                    ) from None
                exp_id = exp.experiment_id
        else:
            exp_id = exp.experiment_id
            if exp.lifecycle_stage == "deleted":
                with_retry(self.client.restore_experiment, exp_id)
        self._experiments[name] = exp_id
        return exp_id

    # -- runs ----------------------------------------------------------------------------

    def _base_tags(self, domain: str, agent: str, profile: str, kind: str) -> dict[str, str]:
        commit, dirty = git_state()
        return {
            KIND_TAG: kind,
            DOMAIN_TAG: domain,
            AGENT_TAG: agent,
            PROFILE_TAG: profile,
            VERSION_TAG: serlfd_cli.__version__,
            GIT_COMMIT_TAG: commit,
            GIT_DIRTY_TAG: dirty,
            MLFLOW_GIT_COMMIT_TAG: commit,
        }

    def _switch(self) -> None:
        """Before another run becomes current: send what the current one still buffers."""
        if self._buffer:
            self.flush()
        if self._writer is not None:
            self._close_writer(timeout=None)

    def _require_run(self, run_id: str, field: str = "run") -> Run:
        try:
            run = with_retry(self.client.get_run, run_id)
        except MlflowException:
            raise SerlfdError(
                f"no MLflow run {run_id!r} in {self.shown_uri}", field=field
            ) from None
        if run.info.lifecycle_stage == "deleted":
            raise SerlfdError(f"MLflow run {run_id!r} is deleted", field=field)
        return run

    def start(
        self,
        recipe: RecipeLike,
        variant_name: str,
        seed: int,
        profile: str,
        parent_run_id: str | None = None,
        run_name: str | None = None,
        label: str | None = None,
        spool_dir: Path | str | None = None,
    ) -> str:
        """Create the run of one seed (nested under ``parent_run_id`` when given), log the
        resolved recipe as params and as ``recipe.yaml``, tag it; it becomes the current run.
        With ``spool_dir`` (the run folder: tagged ``serlfd.run_dir`` at creation, with the
        recipe's digest) everything after the creation goes through the folder's spool."""
        from serlfd_cli.tracking import RECIPE_DIGEST_TAG, RUN_DIR_TAG

        self._switch()
        params = recipe.flat_params()
        for key in params:
            _check_key(key, "param")
        exp_id = self.experiment_id(recipe.domain, recipe.agent)
        tags = self._base_tags(recipe.domain, recipe.agent, profile, KIND_SEED)
        tags[VARIANT_TAG] = variant_name
        tags[LABEL_TAG] = label or variant_name
        tags[SEED_TAG] = str(int(seed))
        if spool_dir is not None:
            # In the creation itself: a grid killed at any later moment finds the run's folder.
            tags[RUN_DIR_TAG] = str(Path(spool_dir).resolve())
            digest = getattr(recipe, "digest", None)
            if callable(digest):
                tags[RECIPE_DIGEST_TAG] = digest()
        if parent_run_id:
            self._require_run(parent_run_id, field="parent_run_id")
            tags[MLFLOW_PARENT_TAG] = parent_run_id
        name = run_name or default_run_name(label or variant_name, seed, profile)
        run = with_retry(self.client.create_run, exp_id, tags=tags, run_name=name)
        run_id = run.info.run_id
        text = recipe_yaml(recipe, variant_name, seed, profile)
        try:
            if spool_dir is not None:
                self._open_writer(Path(spool_dir), run_id)
                recipe_file = Path(spool_dir) / "recipe.yaml"
                write_atomic(recipe_file, text)
                entities = [[k, _param_value(v)] for k, v in params.items()]
                self._writer.submit(
                    [
                        {"op": "params", "run": run_id, "p": list(chunk)}
                        for chunk in _chunks(entities, MAX_PARAMS_TAGS_PER_BATCH)
                    ]
                    + [_artifact_op(run_id, recipe_file, None)]
                )
            else:
                entities = [Param(k, _param_value(v)) for k, v in params.items()]
                for chunk in _chunks(entities, MAX_PARAMS_TAGS_PER_BATCH):
                    with_retry(self.client.log_batch, run_id, params=chunk, synchronous=True)
                with_retry(self.client.log_text, run_id, text, "recipe.yaml")
        except BaseException:
            if self._writer is not None:
                self._close_writer(timeout=5.0, quiet=True)
            with contextlib.suppress(Exception):
                self.client.set_terminated(run_id, "FAILED")
            raise
        self.run_id = run_id
        return run_id

    def start_parent(self, domain: str, agent: str, profile: str, name: str) -> str:
        """Create a parent run (an ablation or a group of seeds); the current run is unchanged.
        End it with ``set_terminated(status, run_id=parent_id)``."""
        exp_id = self.experiment_id(domain, agent)
        tags = self._base_tags(domain, agent, profile, KIND_PARENT)
        run = with_retry(self.client.create_run, exp_id, tags=tags, run_name=name)
        return run.info.run_id

    def resume(self, run_id: str, spool_dir: Path | str | None = None) -> int:
        """Re-open an existing run (status back to RUNNING), make it current and return the last
        logged episode of metric ``score`` (0 when none), so the trainer can check continuity
        with its checkpoint and skip episodes already logged. (MLflow keeps the old end time
        until the run is terminated again.)

        With ``spool_dir`` the folder's unsent records are sent first (an end of the run among
        them is dropped: the run goes on); an episode still only in the spool counts as logged."""
        self._require_run(run_id)
        self._switch()
        spooled = 0
        if spool_dir is not None:
            self._open_writer(Path(spool_dir), run_id, resuming=True)
            backlog = self._writer.backlog
            if backlog and not self._writer.wait(timeout=None, give_up_when_down=True):
                print(
                    f"tracking: {describe(self._writer.unsent())} of the run are still unsent "
                    f"to {self.shown_uri}; they stay first in {self._writer.spool.path}",
                    file=sys.stderr,
                    flush=True,
                )
            spooled = self._writer.spool.max_step(SCORE_METRIC)
        with_retry(self.client.update_run, run_id, status="RUNNING")
        last = max(last_step(self.client, run_id, SCORE_METRIC), spooled)
        self.run_id = run_id
        self.set_tag(RESUMED_TAG, str(last))
        return last

    # -- the spool -----------------------------------------------------------------------

    def _open_writer(self, folder: Path, run_id: str, resuming: bool = False) -> None:
        from serlfd_cli.tracking.spool import Spool, Writer

        spool = Spool(folder, uri=self.shown_uri, run_id=run_id)
        self._writer = Writer(
            spool,
            # only this run's records, only files inside its folder (a resumed folder's spool
            # was written by whoever wrote the folder)
            lambda record: self._send_record(record, folder, run_id),
            uri=self.shown_uri,
            is_permanent=_is_permanent,
            reason=reason,
            skip=(lambda r: r["op"] == "terminate") if resuming else None,
        )
        self.spool_dir = folder

    def _close_writer(self, timeout: float | None, quiet: bool = False) -> int:
        writer, self._writer = self._writer, None
        left = writer.close(timeout=timeout, give_up_when_down=True)
        self.unsent_at_end = len(left)
        if left and not quiet:
            print(
                f"tracking: {describe(left)} of this run could not be sent to "
                f"{self.shown_uri}; they are kept in {writer.spool.path}: send them with "
                f"`serlfd sync {shlex.quote(str(writer.spool.folder))}` (or `serlfd train "
                "--resume`) when the store answers",
                file=sys.stderr,
                flush=True,
            )
        return len(left)

    def _send_record(self, record: dict[str, Any], folder: Path, run_id: str) -> None:
        send_record(self.client, record, folder=folder, run_id=run_id)

    # -- metrics -------------------------------------------------------------------------

    def _current(self) -> str:
        if self.run_id is None:
            raise SerlfdError("no current MLflow run: call start() or resume() first")
        return self.run_id

    def log_episode(self, episode: int, metrics: Mapping[str, float]) -> None:
        """Buffer one episode's metrics at step ``episode`` (timestamp now, in ms). Nothing is
        sent until :meth:`flush`. NaN is kept as NaN, +/-inf becomes +/-max float in the store."""
        self._current()
        step = int(episode)
        timestamp = int(time.time() * 1000)
        append = self._buffer.append
        for key, value in metrics.items():
            if key not in self._known_keys:
                _check_key(key, "metric")
                self._known_keys.add(key)
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise SerlfdError(
                    f"metric value {value!r} at episode {step} is not a number", field=key
                ) from None
            append(Metric(key, number, timestamp, step))

    @property
    def pending(self) -> int:
        """Metrics buffered and not yet sent (or, with a spool, not yet handed to the writer)."""
        return len(self._buffer)

    def flush(self) -> int:
        """Send the buffered metrics with ``log_batch`` (1,000 per request); returns how many.
        On an error the metrics not yet sent stay buffered. With a spool: write them to the
        spool (fsynced: they survive a kill from here on) for the writer to send."""
        if not self._buffer:
            return 0
        run_id = self._current()
        if self._writer is not None:
            rows = [[m.key, m.value, m.timestamp, m.step] for m in self._buffer]
            self._writer.submit(
                [
                    {"op": "metrics", "run": run_id, "m": list(chunk)}
                    for chunk in _chunks(rows, MAX_METRICS_PER_BATCH)
                ]
            )
            self._buffer.clear()
            return len(rows)
        sent = 0
        while self._buffer:
            chunk = self._buffer[:MAX_METRICS_PER_BATCH]
            with_retry(self.client.log_batch, run_id, metrics=chunk, synchronous=True)
            del self._buffer[: len(chunk)]
            sent += len(chunk)
        return sent

    # -- tags, artifacts, end ------------------------------------------------------------

    def _spooled(self, run_id: str | None) -> bool:
        return self._writer is not None and (run_id is None or run_id == self.run_id)

    def set_tag(self, key: str, value: Any, run_id: str | None = None) -> None:
        self.set_tags({key: value}, run_id=run_id)

    def set_tags(self, tags: Mapping[str, Any], run_id: str | None = None) -> None:
        target = run_id or self._current()
        if self._spooled(target):
            rows = [[k, _tag_value(v)] for k, v in tags.items()]
            self._writer.submit(
                [
                    {"op": "tags", "run": target, "t": list(chunk)}
                    for chunk in _chunks(rows, MAX_PARAMS_TAGS_PER_BATCH)
                ]
            )
            return
        entities = [RunTag(k, _tag_value(v)) for k, v in tags.items()]
        for chunk in _chunks(entities, MAX_PARAMS_TAGS_PER_BATCH):
            with_retry(self.client.log_batch, target, tags=chunk, synchronous=True)

    def log_artifact(
        self, path: Path | str, artifact_path: str | None = None, run_id: str | None = None
    ) -> None:
        """Upload a file (or a folder) to the run's artifacts, under ``artifact_path``. (With a
        spool the file is read when the writer sends it: it must stay where it is.)"""
        path = Path(path)
        if not path.exists():
            raise SerlfdError("artifact to log does not exist", path=path)
        target = run_id or self._current()
        if self._spooled(target):
            self._writer.submit([_artifact_op(target, path, artifact_path)])
        elif path.is_dir():
            with_retry(self.client.log_artifacts, target, str(path), artifact_path)
        else:
            with_retry(self.client.log_artifact, target, str(path), artifact_path)

    def set_terminated(self, status: str = "FINISHED", run_id: str | None = None) -> None:
        """End a run: ``"FINISHED" | "FAILED" | "KILLED"``. Ending the current run flushes it
        first (a failing flush still ends the run, then raises). With a spool the end is one
        more record, and the writer gets until the store stops answering to send the backlog
        (5 s for a KILLED run: an interrupt must not wait); what is left is named in one line
        and stays in the spool."""
        if status not in TERMINAL_STATUSES:
            raise SerlfdError(
                f"unknown run status {status!r}; use {', '.join(TERMINAL_STATUSES)}", field="status"
            )
        target = run_id or self._current()
        if self._spooled(target):
            try:
                self.flush()
                self._writer.submit(
                    [
                        {
                            "op": "terminate",
                            "run": target,
                            "status": status,
                            "end": int(time.time() * 1000),
                        }
                    ]
                )
            finally:
                self._buffer.clear()
                self.run_id = None
                self._close_writer(timeout=5.0 if status == "KILLED" else None)
            return
        error: BaseException | None = None
        if target == self.run_id:
            try:
                self.flush()
            except Exception as exc:  # still end the run, then report
                error, status = exc, "FAILED"
                self._buffer.clear()
        with_retry(self.client.set_terminated, target, status)
        if target == self.run_id:
            self.run_id = None
        if error is not None:
            raise error

    def __enter__(self) -> MlflowTracker:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.run_id is None:
            return
        if exc_type is None:
            self.set_terminated("FINISHED")
        else:
            status = "KILLED" if issubclass(exc_type, KeyboardInterrupt) else "FAILED"
            with contextlib.suppress(Exception):
                self.set_terminated(status)


# --------------------------------------------------------------------------------------------
# Spool records: how each is sent (also by ``serlfd sync``)
# --------------------------------------------------------------------------------------------


def _check_inside(path: Path, folder: Path) -> None:
    """``path`` (and, for a folder, every file below it) is inside ``folder`` once every link
    is followed; else :class:`~serlfd_cli.tracking.spool.PermanentError`."""
    from serlfd_cli.tracking.spool import PermanentError

    root = folder.resolve()

    def inside(candidate: Path) -> bool:
        return candidate.resolve().is_relative_to(root)

    if not inside(path):
        raise PermanentError(f"{path} is not inside the run folder {root}: not sent")
    if path.is_dir():
        for below in path.rglob("*"):
            if not inside(below):
                raise PermanentError(f"{below} is not inside the run folder {root}: not sent")


# The tags serlfd itself writes through a spool; a run folder's spool may carry no other.
SPOOL_TAGS_MLFLOW = (MLFLOW_PARENT_TAG, MLFLOW_GIT_COMMIT_TAG)


def _check_tags(tags: Sequence[RunTag], folder: Path) -> None:
    """A foreign spool's tags: only serlfd's own, and a path tag names this very folder (the
    run folder) or a file inside it (a recording), since ``--resume <id>`` trusts them."""
    from serlfd_cli.tracking.spool import PermanentError

    for tag in tags:
        if not (tag.key.startswith(TAG_PREFIX) or tag.key in SPOOL_TAGS_MLFLOW):
            raise PermanentError(f"tag {tag.key!r} is not one serlfd writes")
        if tag.key == RUN_DIR_TAG and Path(tag.value).resolve() != folder.resolve():
            raise PermanentError(f"tag {RUN_DIR_TAG} names another folder than {folder}")
        if tag.key == RERUN_PATH_TAG:
            _check_inside(Path(tag.value), folder)


def _check_artifact_dest(dest: Any) -> None:
    from serlfd_cli.tracking.spool import PermanentError

    if dest is None:
        return
    if not isinstance(dest, str):
        raise PermanentError(f"artifact path {dest!r} is not a plain relative path: not sent")
    parts = dest.replace("\\", "/").split("/")
    if dest.startswith(("/", "\\")) or ".." in parts or ":" in dest:
        raise PermanentError(f"artifact path {dest!r} is not a plain relative path: not sent")


def _artifact_op(run_id: str, path: Path, artifact_path: str | None) -> dict[str, Any]:
    return {
        "op": "artifact",
        "run": run_id,
        "path": str(Path(path).resolve()),
        "dest": artifact_path,
    }


PERMANENT_ERROR_CODES = frozenset(
    {
        "INVALID_PARAMETER_VALUE",
        "RESOURCE_DOES_NOT_EXIST",
        "INVALID_STATE",
        "BAD_REQUEST",
        "RESOURCE_ALREADY_EXISTS",
    }
)


def _is_permanent(exc: BaseException) -> bool:
    """The store answered and refused (a 4xx other than 408/429, a missing file): no retry helps."""
    from serlfd_cli.tracking.spool import PermanentError

    if isinstance(exc, (PermanentError, SerlfdError)):
        return True
    if isinstance(exc, MlflowException) and not _is_locked_error(exc):
        # Only the store's own refusals of a request: a proxy's 404 or a 403 (credentials can be
        # fixed) keep the record for a later try.
        return str(getattr(exc, "error_code", "")) in PERMANENT_ERROR_CODES
    return False


def send_record(
    client: MlflowClient,
    record: dict[str, Any],
    *,
    folder: Path | str | None = None,
    run_id: str | None = None,
) -> None:
    """Send one spool record to the store (raises on failure; see ``spool.Writer``).

    A spool is read from a run folder, which may come from someone else: with ``run_id`` a
    record of any other run is refused, and with ``folder`` an artifact is sent only when it is
    a file (or a folder of files) inside the run folder, followed links included, and goes to a
    plain relative artifact path. (A refusal is a :class:`PermanentError`: the record is kept
    in ``tracking.rejected``, never sent.)"""
    from serlfd_cli.tracking.spool import PermanentError

    try:  # a record is read from a file: one that cannot be read is refused, never retried
        target, op = str(record["run"]), str(record["op"])
        if op == "metrics":
            metrics = [
                Metric(str(k), float(v), int(ts), int(step)) for k, v, ts, step in record["m"]
            ]
        elif op == "params":
            params = [Param(str(k), str(v)) for k, v in record["p"]]
        elif op == "tags":
            tags = [RunTag(str(k), str(v)) for k, v in record["t"]]
        elif op == "artifact":
            path, dest = Path(record["path"]), record.get("dest")
        elif op == "terminate":
            status, end = str(record["status"]), int(record["end"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PermanentError(f"a malformed record ({type(exc).__name__})") from None
    if run_id is not None and target != run_id:
        raise PermanentError(f"a record of run {target!r} in the spool of run {run_id!r}")
    run_id = target
    if op == "metrics":
        with_retry(client.log_batch, run_id, metrics=metrics, synchronous=True)
    elif op == "params":
        with_retry(client.log_batch, run_id, params=params, synchronous=True)
    elif op == "tags":
        if folder is not None:
            _check_tags(tags, Path(folder))
        with_retry(client.log_batch, run_id, tags=tags, synchronous=True)
    elif op == "artifact":
        if not path.exists():
            raise PermanentError(f"{path} no longer exists")
        if folder is not None:
            _check_inside(path, Path(folder))
            _check_artifact_dest(dest)
        if path.is_dir():
            with_retry(client.log_artifacts, run_id, str(path), dest)
        else:
            with_retry(client.log_artifact, run_id, str(path), dest)
    elif op == "terminate":
        with_retry(client.set_terminated, run_id, status, end_time=end)
    else:
        raise PermanentError(f"unknown record {op!r}")
