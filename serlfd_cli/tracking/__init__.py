"""Experiment tracking: MLflow runs (``tracking.mlflow``) and Rerun recordings (``tracking.rerun``).

``mlflow.py`` is the tracker (``MlflowTracker``, ``probe_store``), ``spool.py`` a run's write-ahead
spool and the writer thread that sends it, ``lookup.py`` the tracked runs (``find_tracked_run``,
shared by the commands, ``--resume`` and the grid), ``rerun.py`` every Rerun call,
``observers.py`` the run's MLflow, Rerun and explanation-artifact observers,
``explanations.py`` the explanation record's file format, ``runs.py`` the ``serlfd runs``,
``view`` and ``sync`` commands. It may import the envs, the errors and the package root; never
the algorithm, the grid, the demonstrations, the plots or the studies, which import it (an
observer only reads the trainer it is handed).

This package file holds only the tag names every module agrees on and the masking of secrets in
URIs; it imports neither mlflow nor rerun (both take seconds to import), so ``serlfd --help`` stays
fast, and it imports none of its modules (each of them imports it): the classes are imported from
their own modules (``from serlfd_cli.tracking.mlflow import MlflowTracker``).

Tag names (on every MLflow run the project creates):

- ``serlfd.kind``: ``"seed"`` (one training run) or ``"parent"`` (a group, e.g. an ablation)
- ``serlfd.domain``, ``serlfd.agent``, ``serlfd.variant``, ``serlfd.seed``, ``serlfd.profile``
- ``serlfd.label``: the group the run is compared in (the variant's name unless ``--label``
  names a configuration of it, e.g. ``se-frozen``); figures and tables group by it
- ``serlfd.version`` (``serlfd_cli.__version__``), ``serlfd.git_commit`` (also written to
  MLflow's own ``mlflow.source.git.commit``), ``serlfd.git_dirty``
- ``serlfd.rerun_path``: the run's ``.rrd`` recording, set by the trainer (absolute path)

Secrets. A tracking URI may hold a password (``http://alice:pw@host``,
``postgresql://alice:pw@host/db``). It is shown and stored only through :func:`masked_uri`
(``http://alice:***@host``): in errors, progress lines, logs, ``tracking.sent`` and hints.
:func:`mask_secrets` does the same to every URI inside a longer text (an exception's message).
"""

from __future__ import annotations

import re

MASK = "***"
# where a URI starts inside a text: its scheme and "://"
_URI_START = re.compile(r"[A-Za-z][A-Za-z0-9+.\-]*://")
_URI_END = re.compile(r"[\s'\"<>`]")
# a secret given as a query parameter (?password=..., &token=...)
_QUERY_SECRET = re.compile(
    r"([?&;](?:password|passwd|pwd|pass|token|access_token|secret|api_key|apikey)=)[^&;#\s'\"]*",
    re.IGNORECASE,
)


def _password_span(rest: str) -> tuple[int, int] | None:
    """Where the password of a URI's user info lies in ``rest`` (the URI after ``scheme://``):
    after the first ``:`` of the user name, up to the ``@`` that ends the user info, read both as
    ``urllib`` reads it (the last ``@`` before the first ``/``) and as SQLAlchemy does (the first
    ``@`` after the ``:``, which lets the password hold a ``/``); the wider of the two wins."""
    colon = -1
    for i, char in enumerate(rest):
        if char == ":":
            colon = i
            break
        if char in "/@?#":
            return None
    if colon < 0:
        return None
    ends = [rest.find("@", colon + 1)]
    cut = min((i for i in (rest.find(c) for c in "/?#") if i >= 0), default=len(rest))
    ends.append(rest.rfind("@", 0, cut))
    end = max(ends)
    if end <= colon:
        return None
    return colon + 1, end


# The passwords of the URIs this process was given (``masked_uri``), parsed whole by urllib:
# a quote, a space or a backtick in one would end a URI for the scanner below, so every
# remembered password is also replaced wherever it appears.
_PASSWORDS: set[str] = set()


def remember_password(uri: str) -> None:
    """Parse ``uri``'s user info (``urllib.parse``) and remember its password, as written and
    percent-decoded, for ``mask_secrets``."""
    from urllib.parse import unquote, urlsplit

    try:
        netloc = urlsplit(str(uri)).netloc
    except ValueError:
        return
    userinfo, at, _ = netloc.rpartition("@")
    _, colon, password = userinfo.partition(":")
    if at and colon and password and password != MASK:
        _PASSWORDS.update(p for p in (password, unquote(password)) if len(p) >= 2)


def mask_secrets(text: str) -> str:
    """``text`` with the password of every URI in it (and every ``password=``/``token=`` query
    parameter) replaced by ``***``: ``http://alice:S3cret@host`` -> ``http://alice:***@host``."""
    text = str(text)
    for password in sorted(_PASSWORDS, key=len, reverse=True):
        text = text.replace(password, MASK)
    out, pos = [], 0
    for start in _URI_START.finditer(text):
        if start.start() < pos:
            continue
        begin = start.end()
        stop = _URI_END.search(text, begin)
        rest = text[begin : stop.start() if stop else len(text)]
        span = _password_span(rest)
        if span is None or span[0] == span[1] or rest[span[0] : span[1]] == MASK:
            continue
        out.append(text[pos : begin + span[0]])
        out.append(MASK)
        pos = begin + span[1]
    out.append(text[pos:])
    return _QUERY_SECRET.sub(lambda m: m.group(1) + MASK, "".join(out))


def masked_uri(uri: str | None) -> str | None:
    """A tracking URI as it may be shown or stored: its password (if any) replaced by ``***``."""
    if uri is None:
        return None
    remember_password(uri)
    return mask_secrets(uri)


def without_masked_password(uri: str) -> str:
    """A URI read back from a file that stored it masked: the ``:***`` dropped (``http://alice@
    host``), so that the credentials come from the environment (``MLFLOW_TRACKING_PASSWORD``),
    never the placeholder."""
    start = _URI_START.match(uri)
    if start is None:
        return uri
    rest = uri[start.end() :]
    span = _password_span(rest)
    if span is None or rest[span[0] : span[1]] != MASK:
        return uri
    return uri[: start.end()] + rest[: span[0] - 1] + rest[span[1] :]


TAG_PREFIX = "serlfd."
KIND_TAG = "serlfd.kind"
DOMAIN_TAG = "serlfd.domain"
AGENT_TAG = "serlfd.agent"
VARIANT_TAG = "serlfd.variant"
LABEL_TAG = "serlfd.label"  # the group a run is plotted in: its variant, or a name like se-frozen
SEED_TAG = "serlfd.seed"
PROFILE_TAG = "serlfd.profile"
VERSION_TAG = "serlfd.version"
GIT_COMMIT_TAG = "serlfd.git_commit"
GIT_DIRTY_TAG = "serlfd.git_dirty"
RESUMED_TAG = "serlfd.resumed_from_episode"
RERUN_PATH_TAG = "serlfd.rerun_path"
RUN_DIR_TAG = "serlfd.run_dir"
MACHINE_TAG = "serlfd.machine"  # numerics.record() where the run started, as JSON
MACHINE_RESUMED_TAG = "serlfd.machine_resumed"  # and where it was last resumed
RECIPE_DIGEST_TAG = "serlfd.recipe_digest"  # Recipe.digest(): runs are reused only when it matches  # the run folder: checkpoints, recordings, run.json

# MLflow's own tag names (the UI understands them).
MLFLOW_PARENT_TAG = "mlflow.parentRunId"
MLFLOW_GIT_COMMIT_TAG = "mlflow.source.git.commit"

KIND_SEED = "seed"
KIND_PARENT = "parent"

__all__ = [
    "AGENT_TAG",
    "DOMAIN_TAG",
    "GIT_COMMIT_TAG",
    "GIT_DIRTY_TAG",
    "KIND_PARENT",
    "KIND_SEED",
    "KIND_TAG",
    "LABEL_TAG",
    "MACHINE_RESUMED_TAG",
    "MACHINE_TAG",
    "MLFLOW_GIT_COMMIT_TAG",
    "MLFLOW_PARENT_TAG",
    "PROFILE_TAG",
    "RERUN_PATH_TAG",
    "RESUMED_TAG",
    "RUN_DIR_TAG",
    "RECIPE_DIGEST_TAG",
    "SEED_TAG",
    "TAG_PREFIX",
    "VARIANT_TAG",
    "VERSION_TAG",
    "mask_secrets",
    "masked_uri",
    "without_masked_password",
]
