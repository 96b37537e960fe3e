"""The one error type the CLI turns into a single clear line and exit code 2."""

from __future__ import annotations

from pathlib import Path


class SerlfdError(Exception):
    """Bad input: names the file (if any), the field (if any) and what is wrong.

    ``str(err)`` is the one line the CLI prints, e.g.
    ``demos/robot-push/ep_003.npz: field 'actions': shape (18, 3) != expected (18, 4)``.
    """

    exit_code = 2

    def __init__(self, message: str, *, path: str | Path | None = None, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.message = message
        super().__init__(self.line())

    def line(self) -> str:
        parts = []
        if self.path:
            parts.append(f"{self.path}:")
        if self.field:
            parts.append(f"field '{self.field}':")
        parts.append(self.message)
        # One line, whatever the input held: a newline in a file or field name is shown escaped.
        return " ".join(parts).replace("\r", "\\r").replace("\n", "\\n")
