"""Keyboard teleoperation: key maps, three key sources (terminal, pybullet GUI, scripted), the Collector.

One key press is one environment step. The ``Collector`` owns the episode loop and the session keys
(save, discard, undo, quit); a ``KeySource`` only turns key presses into key names. The shipped demos
are recorded by ``scripts/record_demos.py`` feeding an expert's keys (``ScriptedKeys``) into the very
same ``Collector`` that a person drives with ``TerminalKeys`` or ``GuiKeys``.

Key names: single characters (``"w"``, ``" "``, ``"Q"``); the terminal and GUI translate the arrow
keys to ``w``/``s``/``a``/``d`` (up/down/left/right), so the stored key sequence only ever holds
the keys of the key map below.
"""

from __future__ import annotations

import itertools
import os
import select
import signal
import sys
import termios
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

from serlfd_cli.demos.format import (
    DemoMeta,
    Trajectory,
    is_robot,
    save_next_episode,
)
from serlfd_cli.demos.views import LineView, View
from serlfd_cli.envs.registry import DomainSpec, domain_spec
from serlfd_cli.errors import SerlfdError

KEYMAP_HELP = """\
\b
Keys (one key is one move):
  robot   w / s   away from / towards the robot (+x / -x, map up / down)
          a / d   to the robot's left / right (+y / -y, map left / right)
          r / f   raise / lower the gripper
          q / e   turn the gripper left / right (+yaw / -yaw)
  Pacman  w / s / a / d   up / down / left / right;   space   wait one step
  The arrow keys work as w / s / a / d, here and in the pybullet window.
\b
Session keys:
  n        save this episode and start the next one
  x        discard this episode and start a new one
  z        undo the last move
  h or ?   show these keys
  Q        quit (capital Q; Ctrl-C also quits). Saved episodes are kept;
           an unsaved current episode is dropped.
"""

SAVE, DISCARD, UNDO, QUIT = "n", "x", "z", "Q"
RESIZE = "\x00resize"  # not a key: the terminal changed size, the views redraw
HELP_KEYS = ("h", "?")
ARROWS = {"up": "w", "down": "s", "left": "a", "right": "d"}


def collected_domain(domain: str) -> DomainSpec:
    """The registry's entry for any name of a domain (its name, short name or env id); unknown
    -> SerlfdError, worded as every command words it."""
    return domain_spec(domain, "--domain")


def action_keymap(domain: str) -> dict[str, Any]:
    """Key -> env action for a domain."""
    return dict(collected_domain(domain).load("keymap"))


def check_domain(domain: str) -> str:
    """The name of a domain given by any of its names; unknown -> SerlfdError."""
    return collected_domain(domain).name


# --------------------------------------------------------------------------------------------------
# Key sources


class KeySource(Protocol):
    """Where key presses come from. ``read_key`` blocks until the next key and returns its name."""

    collected_by: str

    def read_key(self, collector: Collector) -> str: ...


class TerminalKeys:
    """Raw keys from a terminal (works over SSH): cbreak mode while in use, restored no matter what.

    Use as a context manager. Escape sequences of the arrow keys become w/s/a/d; Ctrl-C raises
    KeyboardInterrupt (by the terminal's SIGINT, or by the byte itself); end of input means quit.
    """

    collected_by = "keyboard-terminal"
    _ESCAPES = {
        b"\x1b[A": "up",
        b"\x1b[B": "down",
        b"\x1b[C": "right",
        b"\x1b[D": "left",
        b"\x1bOA": "up",
        b"\x1bOB": "down",
        b"\x1bOC": "right",
        b"\x1bOD": "left",
    }

    def __init__(self, fd: int | None = None):
        self.fd = sys.stdin.fileno() if fd is None else fd
        self._saved: list | None = None
        self._old_handlers: dict[int, Any] = {}
        self._buf = bytearray()
        self._resized = False  # set by SIGWINCH

    def __enter__(self) -> TerminalKeys:
        if not os.isatty(self.fd):
            raise SerlfdError(
                "standard input is not a terminal: the terminal front end reads raw keys from a tty "
                "(run it in a terminal or over ssh -t, or use --frontend gui)",
                field="--frontend",
            )
        self._saved = termios.tcgetattr(self.fd)
        for sig in (signal.SIGTERM, signal.SIGHUP):  # a closed SSH session still restores the tty

            def _raise(signum, frame):
                raise KeyboardInterrupt

            self._old_handlers[sig] = signal.signal(sig, _raise)

        def _resized(signum, frame):
            self._resized = True

        self._old_handlers[signal.SIGWINCH] = signal.signal(signal.SIGWINCH, _resized)
        try:
            tty.setcbreak(self.fd, termios.TCSADRAIN)  # keep keys typed ahead
        except BaseException:
            self.restore()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def restore(self) -> None:
        if self._saved is not None:
            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass
            self._saved = None
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        self._old_handlers.clear()

    def _fill(self, timeout: float | None) -> bool:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return False
        chunk = os.read(self.fd, 64)
        if not chunk:
            raise EOFError
        self._buf.extend(chunk)
        return True

    def read_key(self, collector: Collector | None = None) -> str:
        while True:
            try:
                while not self._buf:  # a resize redraws at once, not at the next key
                    if self._resized:
                        self._resized = False
                        return RESIZE
                    self._fill(0.2)
                if self._buf[0] == 0x1B:
                    while len(self._buf) < 3 and self._fill(0.05):
                        pass
                    seq = bytes(self._buf[:3])
                    if seq in self._ESCAPES:
                        del self._buf[:3]
                        return ARROWS[self._ESCAPES[seq]]
                    del self._buf[:1]  # a lone Esc or an unknown sequence: skip the Esc byte
                    continue
            except EOFError:
                return QUIT
            byte = self._buf.pop(0)
            if byte == 0x03:
                raise KeyboardInterrupt
            if byte == 0x04:  # Ctrl-D
                return QUIT
            if byte < 0x80:
                return chr(byte)
            # a multi-byte UTF-8 character is no key of ours: drop its continuation bytes
            while self._buf and 0x80 <= self._buf[0] < 0xC0:
                self._buf.pop(0)


class GuiKeys:
    """Keys pressed in the pybullet GUI window of a robot env (``getKeyboardEvents``).

    pybullet reports letters as lower case, so capital Q is q with Shift held; Esc also quits.
    Closing the window quits. Pacman has no GUI front end: it is terminal only.

    pybullet's event states are bits: down (1), pressed since the last poll (2), released since
    the last poll (4). A key pressed and released between two polls (a quick tap while the window
    is busy drawing; ``xdotool key``) is often reported as "released" alone, its press lost, and
    Shift in ``shift+q`` as released in the same poll as q's press. So a release of a key that was
    not down in the poll before counts as a press, and Shift counts as held for a letter when it
    was down in the poll before or shows up in the same poll. (A held key is reported as down in
    every poll.)
    """

    collected_by = "keyboard-gui"

    def __init__(self, client_id: int, poll_s: float = 0.02):
        import pybullet

        self._p = pybullet
        self.client_id = client_id
        self.poll_s = poll_s
        self._queue: deque[str] = deque()
        self._down: set[int] = set()  # codes down in the last poll
        self._codes = {
            pybullet.B3G_UP_ARROW: "w",
            pybullet.B3G_DOWN_ARROW: "s",
            pybullet.B3G_LEFT_ARROW: "a",
            pybullet.B3G_RIGHT_ARROW: "d",
            27: QUIT,
        }
        try:  # the GUI's own shortcuts (w = wireframe, s = shadows, ...) would fight our keys
            pybullet.configureDebugVisualizer(
                pybullet.COV_ENABLE_KEYBOARD_SHORTCUTS, 0, physicsClientId=client_id
            )
        except pybullet.error:
            pass

    def _presses(self, events: dict[int, int]) -> list[str]:
        """The key names pressed in one poll's events; updates what is down."""
        p = self._p
        shift_code = p.B3G_SHIFT
        shift = shift_code in self._down or bool(events.get(shift_code, 0))
        names = []
        for code, state in events.items():
            pressed = bool(state & p.KEY_WAS_TRIGGERED) or (
                bool(state & p.KEY_WAS_RELEASED) and code not in self._down
            )
            if not pressed or code == shift_code:
                continue
            if code in self._codes:
                names.append(self._codes[code])
            elif 32 <= code < 127:
                ch = chr(code)
                names.append(ch.upper() if shift else ch)
        # pybullet reports a held key in every poll, so what this poll does not hold is up
        self._down = {code for code, state in events.items() if state & p.KEY_IS_DOWN}
        return names

    def read_key(self, collector: Collector | None = None) -> str:
        p = self._p
        while not self._queue:
            try:
                events = p.getKeyboardEvents(physicsClientId=self.client_id)
            except p.error:
                return QUIT  # the window was closed
            self._queue.extend(self._presses(events))
            if not self._queue:
                time.sleep(self.poll_s)
        return self._queue.popleft()


class ScriptedKeys:
    """Keys from a script: a fixed key list, or an expert callback ``expert(env) -> key``.

    With a list, the keys are sent as they are (session keys included) and Q follows the last one.
    With a callback, the expert plays each episode; when it ends, the script sends n if
    ``accept(collector)`` holds (default: the episode succeeded) and x if not, and Q instead of
    playing once ``max_attempts`` episodes have been started.
    """

    collected_by = "scripted-keys"

    def __init__(
        self,
        script: Callable[[Any], str] | Sequence[str],
        *,
        max_attempts: int | None = None,
        accept: Callable[[Collector], bool] | None = None,
    ):
        self._expert = script if callable(script) else None
        self._keys: Iterator[str] | None = None if callable(script) else iter(list(script))
        self.max_attempts = max_attempts
        self.accept = accept if accept is not None else (lambda collector: collector.success)

    def read_key(self, collector: Collector) -> str:
        if self._keys is not None:
            return next(self._keys, QUIT)
        if collector.episode_over:
            return SAVE if self.accept(collector) else DISCARD
        if (
            collector.steps == 0
            and self.max_attempts is not None
            and collector.attempts > self.max_attempts
        ):
            return QUIT  # a fresh episode past the allowed number of attempts
        return self._expert(collector.env)


# --------------------------------------------------------------------------------------------------
# The collector


@dataclass
class CollectSummary:
    saved: list[Path] = field(default_factory=list)
    discarded: int = 0
    dropped_steps: int = 0  # steps of an unsaved episode dropped on quit
    attempts: int = 0


class Collector:
    """The episode loop: reset with a seed, one step per action key, session keys, atomic saves.

    ``seeds`` defaults to ``seed, seed + 1, ...`` (one per started episode). ``reset_options`` is
    passed to every ``reset`` (robots: ``{"colour_layout": ...}``) and stored in each episode's meta.
    """

    def __init__(
        self,
        env: Any,
        domain: str,
        keys: KeySource,
        out: str | Path,
        *,
        seed: int = 0,
        seeds: Iterable[int] | None = None,
        episodes: int = 0,
        reset_options: dict[str, Any] | None = None,
        frames: bool = False,
        stream: TextIO | None = None,
        verbose: bool = True,
        views: Sequence[View] | None = None,
    ):
        from serlfd_cli.envs import split_observation

        self._split = split_observation
        self.env = env
        self.domain = check_domain(domain)
        self.keys = keys
        self.out = Path(out)
        self.seeds: Iterator[int] = iter(seeds) if seeds is not None else itertools.count(seed)
        self.episodes = episodes
        self.reset_options = reset_options
        self.frames = frames
        self.stream = stream if stream is not None else sys.stdout
        self.verbose = verbose
        if views is None:
            views = [LineView(self.stream)] if verbose else []
        self.views: list[View] = list(views)
        self.keymap = action_keymap(self.domain)
        unwrapped = env.unwrapped
        self.predicate_names: tuple[str, ...] = tuple(unwrapped.predicate_names)
        self.env_id = env.spec.id if env.spec is not None else type(unwrapped).__name__
        self.env_version = int(unwrapped.ENV_VERSION)
        self.summary = CollectSummary()
        self.attempts = 0
        self.saved_current = False
        self._seed = 0
        self._clear()

    # -- episode state -------------------------------------------------------------------------
    def _clear(self) -> None:
        self.ep_keys: list[str] = []
        self.xs: list[np.ndarray] = []
        self.ps: list[np.ndarray] = []
        self.actions: list[Any] = []
        self.rewards: list[float] = []
        self.ends: list[tuple[bool, bool]] = []
        self.images: list[np.ndarray] = []
        self.info: dict[str, Any] = {}

    @property
    def steps(self) -> int:
        return len(self.actions)

    @property
    def episode_over(self) -> bool:
        return bool(self.ends) and any(self.ends[-1])

    @property
    def success(self) -> bool:
        return bool(self.info.get("is_success", False))

    @property
    def score(self) -> float:
        return float(sum(self.rewards))

    @property
    def seed(self) -> int:
        """The reset seed of the current episode."""
        return self._seed

    def say(self, text: str, kind: str = "info") -> None:
        """A message for every view (kinds: see ``serlfd_cli.demos.views``)."""
        for view in self.views:
            view.message(text, kind)

    def _update(self, event: str) -> None:
        for view in self.views:
            view.update(self, event)

    def _observe(self, obs: Any) -> None:
        x, p = self._split(obs, len(self.predicate_names))
        self.xs.append(np.array(x, copy=True))
        self.ps.append(np.asarray(p, dtype=np.float32).copy())
        if self.frames:
            image = self.env.render()
            if image is None and hasattr(
                self.env.unwrapped, "sim"
            ):  # GUI robot env: render off-screen
                image = self.env.unwrapped.sim.render()
            if image is None:
                raise SerlfdError("--frames needs an env that renders RGB images", field="--frames")
            self.images.append(np.asarray(image, dtype=np.uint8)[..., :3].copy())

    def _act(self, key: str) -> float:
        action = self.keymap[key]
        if is_robot(self.domain):
            action = np.asarray(action, dtype=np.float32).copy()
        else:
            action = np.int64(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.ep_keys.append(key)
        self.actions.append(action)
        self.rewards.append(float(reward))
        self.ends.append((bool(terminated), bool(truncated)))
        self.info = dict(info)
        self._observe(obs)
        return float(reward)

    def _replay(self, keys: Sequence[str]) -> None:
        """Reset with this episode's seed and play ``keys`` (the envs are deterministic)."""
        self._clear()
        obs, info = self.env.reset(seed=self._seed, options=self.reset_options)
        self.info = dict(info)
        self._observe(obs)
        for key in keys:
            self._act(key)

    def _new_episode(self) -> None:
        try:
            self._seed = int(next(self.seeds))
        except StopIteration:
            raise _SeedsExhausted from None
        self.attempts += 1
        self.saved_current = False
        self._replay([])
        self.say(
            f"episode {self.attempts} (seed {self._seed}): ready | "
            + self._predicate_text(self.ps[-1], None),
            "ready",
        )
        self._update("reset")

    # -- printing -------------------------------------------------------------------------------
    def _predicate_text(self, p: np.ndarray, before: np.ndarray | None) -> str:
        """True predicates by name, '*' marking a change on this step; false ones counted."""
        parts = []
        for i, name in enumerate(self.predicate_names):
            changed = before is not None and before[i] != p[i]
            if p[i] > 0:
                parts.append(f"+{name}{'*' if changed else ''}")
            elif changed:
                parts.append(f"-{name}*")
        n_false = int((p < 0).sum())
        return (
            "p: "
            + (" ".join(parts) if parts else "(none true)")
            + f"  ({n_false} of {len(p)} false)"
        )

    def _print_step(self) -> None:
        t = self.steps
        self.say(
            f"step {t:3d} | key {self.ep_keys[-1]!r} | r {self.rewards[-1]:+8.3f} | score {self.score:+8.3f}\n"
            f"         {self._predicate_text(self.ps[-1], self.ps[-2])}",
            "step",
        )

    def _print_end(self) -> None:
        terminated, truncated = self.ends[-1]
        outcome = "SUCCESS" if self.success else "FAILURE"
        reason = self.info.get("failure")
        detail = (
            f" ({reason})"
            if reason and not self.success
            else (" (step limit)" if truncated and not self.success else "")
        )
        self.say(
            f"episode over after {self.steps} steps: {outcome}{detail}, score {self.score:+.3f} -- "
            f"press n to save, x to discard, z to undo the last step",
            "over",
        )

    # -- session --------------------------------------------------------------------------------
    def trajectory(self) -> Trajectory:
        """The current episode as a validated Trajectory."""
        terminated = np.array([e[0] for e in self.ends], dtype=bool)
        truncated = np.array([e[1] for e in self.ends], dtype=bool)
        meta = DemoMeta(
            domain=self.domain,
            env_id=self.env_id,
            env_version=self.env_version,
            predicate_names=self.predicate_names,
            colour_layout=getattr(self.env.unwrapped, "colour_layout", None)
            if is_robot(self.domain)
            else None,
            seed=self._seed,
            reset_options=self.reset_options,
            collected_by=self.keys.collected_by,
            keys=tuple(self.ep_keys),
            success=self.success and bool(terminated[-1]),
        )
        actions = (
            np.stack(self.actions).astype(np.float32)
            if is_robot(self.domain)
            else np.array(self.actions, dtype=np.int64)
        )
        return Trajectory(
            x=np.stack(self.xs[:-1]),
            p=np.stack(self.ps[:-1]),
            a=actions,
            r=np.array(self.rewards, dtype=np.float32),
            x2=np.stack(self.xs[1:]),
            p2=np.stack(self.ps[1:]),
            terminated=terminated,
            truncated=truncated,
            meta=meta,
            frames=np.stack(self.images) if self.frames else None,
        )

    def _save(self) -> Path:
        # the next free ep_NNN.npz, taken exclusively: another session saving into the same
        # folder at the same moment gets the one after it
        path = save_next_episode(self.trajectory(), self.out)
        self.summary.saved.append(path)
        self.saved_current = True
        self.say(
            f"saved {path.name} ({self.steps} steps, {'success' if self.success else 'not a success'}, score {self.score:+.3f})",
            "saved",
        )
        return path

    def _undo(self) -> None:
        if not self.actions:
            self.say("nothing to undo")
            self._update("key")
            return
        last = self.xs[-2]
        keys = self.ep_keys[:-1]
        self._replay(keys)
        if not np.array_equal(self.xs[-1], last):
            self.say(
                "warning: replaying the episode did not reproduce its states (env not deterministic?)",
                "warn",
            )
        self.say(
            f"undone: back at step {self.steps} | score {self.score:+.3f} | {self._predicate_text(self.ps[-1], None)}"
        )
        self._update("undo")

    def handle(self, key: str) -> bool:
        """Apply one key; False when the session should end."""
        key = ARROWS.get(key, key)
        if key == QUIT:
            return False
        if key == RESIZE:
            self._update("resize")
            return True
        if key in HELP_KEYS:
            self.say(KEYMAP_HELP.replace("\b\n", ""), "help")
            self._update("help")
        elif key == SAVE:
            if not self.actions:
                self.say("nothing to save yet: make a move first (x starts a new episode)")
                self._update("key")
                return True
            self._save()
            if self.episodes and len(self.summary.saved) >= self.episodes:
                self.say(f"saved the {self.episodes} episodes asked for")
                return False
            self._new_episode()
        elif key == DISCARD:
            self.summary.discarded += 1
            self.say(f"discarded the episode ({self.steps} steps)")
            self._new_episode()
        elif key == UNDO:
            self._undo()
        elif key in self.keymap:
            if self.episode_over:
                self.say("the episode is over: n saves it, x discards it, z undoes the last step")
                self._update("key")
                return True
            self._act(key)
            self._print_step()
            if self.episode_over:
                self._print_end()
            self._update("step")
        else:
            self.say(f"key {key!r} does nothing here (h shows the key map)")
            self._update("key")
        return True

    def run(self) -> CollectSummary:
        """Run the session until Q, Ctrl-C, the episode count, or the seeds run out."""
        try:
            for view in self.views:
                view.open(self)
            self._new_episode()
            while self.handle(self.keys.read_key(self)):
                pass
        except KeyboardInterrupt:
            self.say("Ctrl-C: quitting")
        except _SeedsExhausted:
            self.say("no more seeds: quitting")
        finally:
            try:
                self.summary.attempts = self.attempts
                if self.actions and not self.saved_current:
                    self.summary.dropped_steps = self.steps
                    self.say(f"dropped the unsaved current episode ({self.steps} steps)", "end")
                n = len(self.summary.saved)
                self.say(f"{n} episode{'s' if n != 1 else ''} saved in {self.out}", "end")
            finally:
                for view in self.views:
                    view.close(self)
        return self.summary


class _SeedsExhausted(Exception):
    pass
