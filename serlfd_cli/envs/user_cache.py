"""This user's private cache folder: files that are the same on every run and slow to make.

It holds the Panda's light model (:mod:`serlfd_cli.envs.panda`) and an empty MLflow store for the
installed MLflow (:mod:`serlfd_cli.tracking.mlflow`). The folder is ``$XDG_CACHE_HOME/serlfd``
(else ``~/.cache/serlfd``), made with mode 0700, and used only while it is this user's own and no
one else may write to it; else each process gets a folder of its own from ``mkdtemp``, removed at
exit. A file read from it is therefore one this user wrote.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

_private_fallback: list[Path] = []  # this process's own folder, when the cache cannot be used


def private_folder(folder: Path) -> bool:
    """``folder`` is a real folder (not a link) of this user that nobody else may write to."""
    try:
        st = folder.lstat()
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid() and not st.st_mode & 0o022


def cache_folder() -> Path:
    """The cache folder (see the module's docstring), made if it is missing."""
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    folder = (Path(base) if base else Path.home() / ".cache") / "serlfd"
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError:
        pass
    if private_folder(folder):
        return folder
    if not _private_fallback:
        import atexit
        import shutil

        own = Path(tempfile.mkdtemp(prefix="serlfd-cache-"))
        atexit.register(shutil.rmtree, own, ignore_errors=True)
        _private_fallback.append(own)
    return _private_fallback[0]


def read_own(path: Path) -> bytes | None:
    """The bytes of ``path`` if it is a regular file (not a link) of this user that nobody else
    may write to; else None."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o022:
            return None
        return fh.read()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through ``mkstemp`` beside it and an atomic rename (mode 0644):
    a reader sees the old file or the whole new one, and a link put at ``path`` is replaced, not
    written through. A concurrent writer of the same bytes is harmless."""
    fd, partial = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(partial, 0o644)
        os.replace(partial, path)
    except BaseException:
        Path(partial).unlink(missing_ok=True)
        raise
