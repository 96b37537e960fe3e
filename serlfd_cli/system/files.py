"""Files in folders serlfd may not own, written without following a link planted there.

A run folder, a spool, a ledger or a store may come from someone else (a shared disk, a
cluster's results folder, a colleague's run), so a name in it may be a symbolic link to a file
that is not serlfd's. Every file serlfd writes (or truncates) in such a folder goes through here:

- ``open_nofollow(path, mode)`` opens with ``O_NOFOLLOW``, so a link where the file should be is
  refused, its target untouched;
- ``write_atomic(path, data)`` writes a private temporary file made by ``mkstemp`` in the same
  folder, then renames it over ``path`` (a rename replaces a link itself, never its target), so a
  kill mid-write leaves the old file whole and a planted temporary name is never written through;
- ``atomic_file(path)`` is the same for a writer that wants a file handle (``torch.save`` of a
  checkpoint, ``np.savez``);
- ``refuse_link(path)`` is the check and its one-line error for the others;
- ``probe_writable(folder)`` writes and removes a private file, to fail early on a read-only
  folder.

A full disk is one line too: ``DiskFull`` names the file and the bytes it needed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from serlfd_cli.errors import SerlfdError

_MODES = {
    "r": os.O_RDONLY,
    "rb": os.O_RDONLY,
    "r+": os.O_RDWR,
    "r+b": os.O_RDWR,
    "a": os.O_WRONLY | os.O_APPEND | os.O_CREAT,
    "ab": os.O_WRONLY | os.O_APPEND | os.O_CREAT,
    "a+": os.O_RDWR | os.O_APPEND | os.O_CREAT,
    "w": os.O_WRONLY | os.O_TRUNC | os.O_CREAT,
    "wb": os.O_WRONLY | os.O_TRUNC | os.O_CREAT,
}
NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


class LinkRefused(SerlfdError):
    """A symbolic link stands where serlfd reads or writes a file of its own."""

    def __init__(self, path: str | Path):
        super().__init__(
            "is a symbolic link where serlfd keeps a file of its own; refusing to follow it "
            "(its target is left untouched): remove the link",
            path=path,
        )


class DiskFull(SerlfdError):
    """The disk (or a quota) has no room for a file serlfd must write."""

    def __init__(self, path: str | Path, needed: int | None = None):
        folder = Path(path).parent
        try:
            free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
        except OSError:
            free = None
        need = f"about {size_text(needed)} needed, " if needed else ""
        left = f"{size_text(free)} free" if free is not None else "no space left"
        super().__init__(
            f"no space left on the device to write it ({need}{left} on {folder}); what was "
            "written before is kept: free space and run the command again to resume",
            path=path,
        )


def size_text(n: float | None) -> str:
    """``512 B``, ``8.5 MiB``, ``2.1 GiB``."""
    if n is None:
        return "?"
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def refuse_link(path: str | Path) -> Path:
    path = Path(path)
    if path.is_symlink():
        raise LinkRefused(path)
    return path


def open_nofollow(path: str | Path, mode: str = "rb", perms: int = 0o644) -> IO:
    """``open(path, mode)``, refusing a symbolic link at ``path`` (``LinkRefused``)."""
    flags = _MODES[mode] | NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, perms)
    except OSError as exc:
        if exc.errno == errno.ELOOP or (exc.errno == errno.EMLINK and Path(path).is_symlink()):
            raise LinkRefused(path) from None
        raise
    text = "b" not in mode
    return os.fdopen(fd, mode, encoding="utf-8" if text else None)


@contextlib.contextmanager
def atomic_file(path: str | Path, fsync: bool = True) -> Iterator[IO[bytes]]:
    """A binary handle on a private temporary file beside ``path``, renamed over it when the
    block ends without an error (and removed when it raises: the old file stays whole)."""
    path = refuse_link(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            if fsync:
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFull(path) from None
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, data: bytes | str, fsync: bool = True) -> None:
    """Replace ``path`` with ``data`` through a private temporary file in its folder."""
    raw = data.encode() if isinstance(data, str) else data
    try:
        with atomic_file(path, fsync) as handle:
            handle.write(raw)
    except DiskFull:
        raise DiskFull(path, len(raw)) from None


def probe_writable(folder: str | Path, size: int = 4096) -> None:
    """Write ``size`` bytes to a private new file in ``folder`` and remove it (OSError if not)."""
    fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-probe-")
    try:
        os.write(fd, b"0" * size)
    finally:
        os.close(fd)
        os.unlink(probe)
