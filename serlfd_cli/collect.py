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
import typer

from serlfd_cli.demos import (
    DemoMeta,
    Trajectory,
    is_robot,
    next_episode_path,
    save_trajectory,
)
from serlfd_cli.envs.registry import DOMAINS, DomainSpec, domain_spec
from serlfd_cli.errors import SerlfdError

KEYMAP_HELP = """\
\b
Key map (one key = one environment step):
  robot   w / s   +x / -x        Pacman   w   up
          a / d   +y / -y                 s   down
          r / f   +z / -z                 a   left
          q / e   +yaw / -yaw             d   right
                                          space  no-op
  Arrow keys (terminal and GUI): up/down/left/right = w/s/a/d.
\b
Session keys:
  n        save this episode and start the next one
  x        discard this episode and start a new one
  z        undo the last step (replays the episode from its seed)
  h or ?   show this key map
  Q        quit (capital Q; Ctrl-C also quits). Saved episodes are kept;
           an unsaved current episode is dropped.
"""

SAVE, DISCARD, UNDO, QUIT = "n", "x", "z", "Q"
HELP_KEYS = ("h", "?")
ARROWS = {"up": "w", "down": "s", "left": "a", "right": "d"}
FRONTENDS = ("terminal", "gui")


def collected_domain(domain: str) -> DomainSpec:
    """The registry's entry for a domain given by short name or env id; unknown -> SerlfdError."""
    try:
        return domain_spec(domain)
    except SerlfdError:
        known = ", ".join(DOMAINS)
        raise SerlfdError(f"unknown domain {domain!r} (known: {known})", field="--domain") from None


def action_keymap(domain: str) -> dict[str, Any]:
    """Key -> env action for a domain."""
    return dict(collected_domain(domain).load("keymap"))


def check_domain(domain: str) -> str:
    """The short name of a domain given by short name or env id; unknown -> SerlfdError."""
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
                if not self._buf:
                    self._fill(None)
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
    """

    collected_by = "keyboard-gui"

    def __init__(self, client_id: int, poll_s: float = 0.02):
        import pybullet

        self._p = pybullet
        self.client_id = client_id
        self.poll_s = poll_s
        self._queue: deque[str] = deque()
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

    def read_key(self, collector: Collector | None = None) -> str:
        p = self._p
        while not self._queue:
            try:
                events = p.getKeyboardEvents(physicsClientId=self.client_id)
            except p.error:
                return QUIT  # the window was closed
            shift = events.get(p.B3G_SHIFT, 0) & p.KEY_IS_DOWN
            for code, state in events.items():
                if not state & p.KEY_WAS_TRIGGERED or code == p.B3G_SHIFT:
                    continue
                if code in self._codes:
                    self._queue.append(self._codes[code])
                elif 32 <= code < 127:
                    ch = chr(code)
                    self._queue.append(ch.upper() if shift else ch)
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

    def say(self, text: str) -> None:
        if self.verbose:
            self.stream.write(text + "\n")
            self.stream.flush()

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
            + self._predicate_text(self.ps[-1], None)
        )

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
            f"         {self._predicate_text(self.ps[-1], self.ps[-2])}"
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
            f"press n to save, x to discard, z to undo the last step"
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
        path = save_trajectory(self.trajectory(), next_episode_path(self.out))
        self.summary.saved.append(path)
        self.saved_current = True
        self.say(
            f"saved {path} ({self.steps} steps, {'success' if self.success else 'not a success'}, score {self.score:+.3f})"
        )
        return path

    def _undo(self) -> None:
        if not self.actions:
            self.say("nothing to undo")
            return
        last = self.xs[-2]
        keys = self.ep_keys[:-1]
        self._replay(keys)
        if not np.array_equal(self.xs[-1], last):
            self.say(
                "warning: replaying the episode did not reproduce its states (env not deterministic?)"
            )
        self.say(
            f"undone: back at step {self.steps} | score {self.score:+.3f} | {self._predicate_text(self.ps[-1], None)}"
        )

    def handle(self, key: str) -> bool:
        """Apply one key; False when the session should end."""
        key = ARROWS.get(key, key)
        if key == QUIT:
            return False
        if key in HELP_KEYS:
            self.say(KEYMAP_HELP.replace("\b\n", ""))
        elif key == SAVE:
            if not self.actions:
                self.say("nothing to save yet: make a move first (x starts a new episode)")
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
                return True
            self._act(key)
            self._print_step()
            if self.episode_over:
                self._print_end()
        else:
            self.say(f"key {key!r} does nothing here (h shows the key map)")
        return True

    def run(self) -> CollectSummary:
        """Run the session until Q, Ctrl-C, the episode count, or the seeds run out."""
        try:
            self._new_episode()
            while self.handle(self.keys.read_key(self)):
                pass
        except KeyboardInterrupt:
            self.say("Ctrl-C: quitting")
        except _SeedsExhausted:
            self.say("no more seeds: quitting")
        finally:
            self.summary.attempts = self.attempts
            if self.actions and not self.saved_current:
                self.summary.dropped_steps = self.steps
                self.say(f"dropped the unsaved current episode ({self.steps} steps)")
        n = len(self.summary.saved)
        self.say(f"{n} episode{'s' if n != 1 else ''} saved in {self.out}")
        return self.summary


class _SeedsExhausted(Exception):
    pass


# --------------------------------------------------------------------------------------------------
# The `serlfd collect-demos` command


def make_collect_env(domain: str, *, gui: bool = False, frames: bool = False) -> Any:
    """The env for collecting: DIRECT (or GUI) robot env, rgb rendering when frames are recorded."""
    from serlfd_cli.envs import make_env

    kwargs: dict[str, Any] = {}
    if gui:
        kwargs["render_mode"] = "human"
    elif frames:
        kwargs["render_mode"] = "rgb_array"
    try:
        return make_env(domain, **kwargs)
    except SerlfdError:
        raise
    except Exception as err:
        what = "open the pybullet GUI window (is there a display?)" if gui else "make the env"
        raise SerlfdError(
            f"could not {what}: {type(err).__name__}: {err}",
            field="--frontend" if gui else "--domain",
        ) from None


def gui_client_id(env: Any) -> int:
    unwrapped = env.unwrapped
    for owner in (unwrapped, getattr(unwrapped, "sim", None)):
        for name in ("client_id", "client", "physics_client_id", "cid"):
            value = getattr(owner, name, None)
            if isinstance(value, int):
                return value
    raise SerlfdError("the robot env does not expose its pybullet client id", field="--frontend")


def collect_demos(
    domain: str = typer.Option(
        ..., "--domain", "-d", help=f"Domain short name: {', '.join(DOMAINS)}."
    ),
    out: Path = typer.Option(
        None,
        "--out",
        "-o",
        help="Folder for the ep_NNN.npz episode files. Default: demos/<domain>.",
    ),
    frontend: str = typer.Option(
        "terminal",
        "--frontend",
        help="terminal: raw keys from this terminal (works over SSH). gui: keys pressed in the "
        "pybullet GUI window (robot domains only; Pacman is terminal only).",
    ),
    seed: int = typer.Option(
        0, "--seed", help="Reset seed of the first episode; each new episode adds 1."
    ),
    episodes: int = typer.Option(
        0, "--episodes", help="Stop after saving this many episodes (0: until you quit)."
    ),
    layout: str = typer.Option(
        "blue_on_L1",
        "--layout",
        help="Robot colour layout forced at every reset (blue_on_L1 or yellow_on_L1). SPEC: record every "
        "robot demo in blue_on_L1, so colour and location explain the demos equally well.",
    ),
    frames: bool = typer.Option(
        False,
        "--frames/--no-frames",
        help="Also store a rendered RGB image of every state (bigger files).",
    ),
) -> None:
    """Record demonstrations by keyboard: one key per step, n saves, x discards, z undoes, Q quits."""
    domain = check_domain(domain)
    if frontend not in FRONTENDS:
        raise SerlfdError(
            f"unknown front end {frontend!r} (known: {', '.join(FRONTENDS)})", field="--frontend"
        )
    if frontend == "gui" and not is_robot(domain):
        raise SerlfdError("Pacman is terminal only: use --frontend terminal", field="--frontend")
    if seed < 0:
        raise SerlfdError(f"must be >= 0, got {seed}", field="--seed")
    if episodes < 0:
        raise SerlfdError(f"must be >= 0, got {episodes}", field="--episodes")
    layouts = collected_domain(domain).colour_layouts
    if layouts and layout not in layouts:
        raise SerlfdError(
            f"unknown layout {layout!r} (known: {', '.join(layouts)})", field="--layout"
        )
    out = Path("demos") / domain if out is None else out
    if out.exists() and not out.is_dir():
        raise SerlfdError("is not a folder", path=out, field="--out")
    reset_options = {"colour_layout": layout} if layouts else None

    terminal = TerminalKeys() if frontend == "terminal" else None
    if terminal is not None:
        terminal.__enter__()  # checks for a tty before the (slow) env is built
    env = None
    try:
        env = make_collect_env(domain, gui=frontend == "gui", frames=frames)
        keys: KeySource = terminal if terminal is not None else GuiKeys(gui_client_id(env))
        print(
            f"serlfd collect: {domain} -> {out.resolve()}  (front end {frontend}, first seed {seed})"
        )
        print(KEYMAP_HELP.replace("\b\n", ""), flush=True)
        Collector(
            env,
            domain,
            keys,
            out,
            seed=seed,
            episodes=episodes,
            reset_options=reset_options,
            frames=frames,
        ).run()
    finally:
        if terminal is not None:
            terminal.restore()
        if env is not None:
            env.close()


def check_demos(
    paths: list[str] = typer.Argument(
        None, help="Episode files, folders or domain names (default: every demos/<domain> folder)."
    ),
) -> None:
    """Validate demonstration files (format v1) and print count, mean length and successes."""
    from serlfd_cli.demos import DEMOS_ROOT, load_demos, load_trajectory

    targets = (
        list(paths)
        if paths
        else [str(DEMOS_ROOT / d) for d in DOMAINS if (DEMOS_ROOT / d).is_dir()]
    )
    if not targets:
        raise SerlfdError("no demonstration folders found", path=DEMOS_ROOT)
    for target in targets:
        if target.endswith(".npz"):
            trajs = [load_trajectory(target)]
        else:
            trajs = load_demos(target)
        lengths = [len(t) for t in trajs]
        wins = sum(t.success for t in trajs)
        print(
            f"{target}: {len(trajs)} episodes of {trajs[0].domain}, mean length "
            f"{np.mean(lengths):.1f} (min {min(lengths)}, max {max(lengths)}), {wins} successful"
        )
