"""pybullet, imported once and quietly: its C code prints a build-time banner on import, which
would split a live progress bar or turn up after the collector's screen has quit."""

from __future__ import annotations

from serlfd_cli.system.imports import import_quietly

import_quietly("pybullet")

import pybullet as pb  # noqa: E402  (after the quiet import, which leaves it in sys.modules)

__all__ = ["pb"]
