"""Importing a module whose C code prints on import (pybullet's "pybullet build time" banner)."""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import os
import sys
from types import ModuleType


def _flush_c_stdio() -> None:
    # what C's printf buffered (a pipe's stdout is fully buffered) goes to where fd 1 points now
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


def import_quietly(module: str) -> ModuleType | None:
    """Import ``module`` with file descriptors 1 and 2 sent to /dev/null, its C output flushed
    there before they come back, so that nothing it printed turns up later (on a live bar, or
    after a full-screen view has quit). An import that fails is left to the module's first real
    use to report (None)."""
    if module in sys.modules:
        return sys.modules[module]
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return None
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        with contextlib.suppress(ImportError):
            return importlib.import_module(module)
        return None
    finally:
        _flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)
