"""A child process on a pseudo-terminal of a fixed size, typed into and read back as a screen.

What the child writes goes through a terminal emulator (pyte), so a test reads the screen as a
person sees it: the last frame, not the stream of escape sequences that drew it.

Every wait waits for something on the screen; its timeout only bounds a failure, so it is
generous (a loaded machine takes a while to import torch and build the simulation).
"""

from __future__ import annotations

import fcntl
import os
import pty
import select
import signal
import struct
import sys
import termios
import time
from collections.abc import Callable
from pathlib import Path

import pyte

# The real `serlfd` console script as a command line (conftest's `serlfd` fixtures run it too).
CLI = [
    sys.executable,
    "-c",
    "import sys; sys.argv[0] = 'serlfd'; from serlfd_cli.cli import main; main()",
]
FRAME_END = b"\x1b[J"  # the screen view ends every frame with "clear below"


class PtySession:
    """``serlfd ...`` on its own pseudo-terminal (its controlling tty) of ``columns`` x ``lines``."""

    def __init__(
        self,
        args: list[str],
        cwd: Path,
        *,
        columns: int = 80,
        lines: int = 24,
        env: dict[str, str] | None = None,
    ):
        child_env = dict(os.environ, PYTHONUNBUFFERED="1", TERM="xterm")
        for name in ("NO_COLOR", "COLUMNS", "LINES"):
            child_env.pop(name, None)
        child_env.update(env or {})
        pid, fd = pty.fork()
        if pid == 0:  # the child: its stdin/stdout/stderr are the pty slave
            try:
                fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", lines, columns, 0, 0))
                os.chdir(cwd)
                # a person's terminal: Ctrl-C interrupts, even where the tests run in the
                # background of a shell without job control (which ignores SIGINT)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                os.execve(args[0], args, child_env)
            finally:
                os._exit(127)
        self.pid, self.fd = pid, fd
        self.buf = b""
        self.pos = 0
        self.rc: int | None = None
        self.screen = pyte.Screen(columns, lines)
        self.stream = pyte.ByteStream(self.screen)
        self.keys_sent = 0

    # -- reading ------------------------------------------------------------------------------------
    def _read(self, timeout: float) -> bool:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return True
        try:
            chunk = os.read(self.fd, 65536)
        except OSError:  # EIO: the child closed the terminal
            return False
        self.buf += chunk
        self.stream.feed(chunk)
        return bool(chunk)

    def tail(self, n: int = 3000) -> str:
        return self.buf.decode(errors="replace")[-n:]

    def display(self) -> list[str]:
        """The screen now, one string per line, trailing blanks removed."""
        return [line.rstrip() for line in self.screen.display]

    def expect(self, text: str, timeout: float = 180.0) -> str:
        """Wait until ``text`` appears in the output after the last match; return the output up to it."""
        want = text.encode()
        deadline = time.monotonic() + timeout
        while want not in self.buf[self.pos :]:
            if time.monotonic() > deadline or not self._read(0.1):
                raise AssertionError(f"did not see {text!r}; output so far:\n{self.tail()}")
        end = self.buf.index(want, self.pos) + len(want)
        seen = self.buf[self.pos : end].decode(errors="replace")
        self.pos = end
        return seen

    def wait_screen(
        self, ready: Callable[[list[str]], bool], timeout: float = 180.0, what: str = "screen"
    ) -> list[str]:
        """Wait until a whole frame is drawn and ``ready(display)`` holds; return the display."""
        deadline = time.monotonic() + timeout
        while True:
            if self.buf.endswith(FRAME_END):
                lines = self.display()
                if ready(lines):
                    return lines
            if time.monotonic() > deadline:
                raise AssertionError(f"no {what}; the screen:\n" + "\n".join(self.display()))
            if not self._read(0.05):
                raise AssertionError(f"the child closed the terminal; output:\n{self.tail()}")

    # -- typing -------------------------------------------------------------------------------------
    def send(self, keys: str | bytes, delay: float = 0.03) -> None:
        data = keys.encode() if isinstance(keys, str) else keys
        os.write(self.fd, data)
        self.keys_sent += 1
        time.sleep(delay)

    # -- ending -------------------------------------------------------------------------------------
    def resize(self, columns: int, lines: int) -> None:
        """The window changes size, as a person drags it: the kernel sends the child SIGWINCH."""
        fcntl.ioctl(self.fd, termios.TIOCSWINSZ, struct.pack("HHHH", lines, columns, 0, 0))
        self.screen.resize(lines, columns)

    def wait(self, timeout: float = 120.0) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._read(0.05)  # keep draining so the child never blocks on a full pty
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.rc = os.waitstatus_to_exitcode(status)
                while self._read(0.05) and select.select([self.fd], [], [], 0)[0]:
                    pass
                return self.rc
        self.kill()
        raise AssertionError(f"child did not exit; output:\n{self.tail()}")

    def terminal_lflag(self) -> int:
        return termios.tcgetattr(self.fd)[3]

    def kill(self) -> None:
        if self.rc is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
            self.rc = -9
        try:
            os.close(self.fd)
        except OSError:
            pass
