"""The one error type the CLI turns into a single clear line and exit code 2."""

from __future__ import annotations

from collections.abc import Iterable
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

    def __reduce__(self):
        # a grid worker's error crosses a process boundary; a subclass's own constructor takes
        # other arguments (DiskFull: a path and a size), so it is rebuilt from the line's parts
        return (_restore, (type(self), self.message, self.path, self.field))

    def line(self) -> str:
        parts = []
        if self.path:
            parts.append(f"{self.path}:")
        if self.field:  # a flag or an argument as the user typed it; a recipe or file field quoted
            bare = self.field.startswith("-") or self.field.isupper()
            parts.append(f"{self.field}:" if bare else f"field '{self.field}':")
        parts.append(self.message)
        return one_line(" ".join(parts))


def _restore(cls: type, message: str, path: str | None, field: str | None) -> SerlfdError:
    err = cls.__new__(cls)
    SerlfdError.__init__(err, message, path=path, field=field)
    return err


def unknown_choice(
    what: str, value: object, choices: Iterable[str], verb: str = "choose from"
) -> str:
    """The message for a value that is none of ``choices``:
    ``unknown agent 'x'; choose from td3, sac, sql``."""
    return f"unknown {what} {value!r}; {verb} {', '.join(choices)}"


def check_choice(
    value: str,
    choices: Iterable[str],
    what: str,
    *,
    field: str | None = None,
    verb: str = "choose from",
) -> str:
    """``value`` when it is one of ``choices`` (a registry's names, a command's formats); else a
    SerlfdError with ``unknown_choice``'s message, naming ``field``."""
    choices = tuple(choices)
    if value not in choices:
        raise SerlfdError(unknown_choice(what, value, choices, verb), field=field)
    return value


# Line breaks (for str.splitlines and for terminals) and every other control character.
_ESCAPES = {c: f"\\x{c:02x}" for c in (*range(0x20), 0x7F, *range(0x80, 0xA0))}
_ESCAPES.update(
    {ord("\n"): "\\n", ord("\r"): "\\r", ord("\t"): "\\t", 0x2028: "\\u2028", 0x2029: "\\u2029"}
)


def one_line(text: str) -> str:
    """``text`` as one printable line, whatever the input held: a line break or another control
    character in a file name, a field name or a value is shown escaped (``\\n``, ``\\x1e``)."""
    return text.translate(_ESCAPES)
