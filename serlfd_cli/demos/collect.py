"""The ``serlfd collect`` (alias ``collect-demos``) and ``serlfd check-demos`` commands.

``collect_demos`` checks the options, builds the env (DIRECT, or the pybullet GUI window), the key
source and the views a person asked for, and hands them to a ``Collector``
(``demos.collector``), which owns the session; ``check_demos`` loads demonstration files and
folders and prints one line of counts each.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import typer

from serlfd_cli.demos.collector import (
    KEYMAP_HELP,
    Collector,
    GuiKeys,
    KeySource,
    TerminalKeys,
    check_domain,
    collected_domain,
)
from serlfd_cli.demos.format import is_robot
from serlfd_cli.demos.views import VIEWS, LineView, View
from serlfd_cli.envs.registry import DOMAINS, domain_names_help, domain_spec
from serlfd_cli.errors import SerlfdError

FRONTENDS = ("terminal", "gui")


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


def make_views(
    view: str, stream: TextIO, *, rerun_url: str | None = None
) -> tuple[list[View], str | None]:
    """The views for ``--view`` on ``stream``, and a note to print when the terminal cannot show
    the board (it then gets one line per step)."""
    from serlfd_cli.demos.views.canvas import can_redraw, colour_wanted

    views: list[View] = []
    note = None
    if view != "lines" and can_redraw(stream):
        from serlfd_cli.demos.views.screen import ScreenView

        views.append(ScreenView(stream, colour_wanted(stream), KEYMAP_HELP.replace("\b\n", "")))
    else:
        if view != "lines":
            note = (
                "this output cannot redraw a screen (not a terminal, or TERM="
                f"{os.environ.get('TERM', '')!r}): one line per step instead"
            )
        views.append(LineView(stream))
    if view == "rerun":
        from serlfd_cli.demos.views.rerun_view import RerunView

        views.append(RerunView(url=rerun_url))
    return views, note


def _check_rerun(rerun_url: str | None) -> None:
    """--view rerun without --rerun-url spawns a local viewer: it needs a display and the binary."""
    if rerun_url is not None:
        if not rerun_url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise SerlfdError(
                f"{rerun_url!r} is not a Rerun address (rerun+http://HOST:PORT/proxy)",
                field="--rerun-url",
            )
        return
    from serlfd_cli.tracking.rerun import has_display, rerun_binary

    if not has_display():
        raise SerlfdError(
            "no display here to open the Rerun viewer on: run `rerun` where you have a display "
            "(forward its port 9876 over ssh -R 9876:localhost:9876) and pass "
            "--rerun-url rerun+http://127.0.0.1:9876/proxy",
            field="--view",
        )
    if rerun_binary() is None:
        raise SerlfdError(
            "the `rerun` viewer is not installed here (pip install rerun-sdk==0.41.*)",
            field="--view",
        )


def _demos_folder(domain: str, out: Path | None, into_shipped: bool) -> Path:
    """Where a person's episodes go: ``my-demos/<domain>`` (or ``--out``), never the shipped
    ``demos/`` without ``--into-shipped`` (train reads those by default)."""
    from serlfd_cli.demos.format import DEMOS_ROOT

    shipped = DEMOS_ROOT / domain
    if into_shipped:
        if out is not None:
            raise SerlfdError("give --out or --into-shipped, not both", field="--into-shipped")
        return shipped
    out = Path("my-demos") / domain if out is None else out
    if out.resolve().is_relative_to(DEMOS_ROOT.resolve()):
        raise SerlfdError(
            "is inside the shipped demonstrations, which every train uses by default: "
            "record there only with --into-shipped",
            path=out,
            field="--out",
        )
    return out


def collect_demos(
    domain: str = typer.Option(
        ..., "--domain", "-d", help=f"What to demonstrate: {domain_names_help()}."
    ),
    out: Path = typer.Option(
        None,
        "--out",
        "-o",
        help="Folder the episodes are saved in, one ep_NNN.npz file each. Default: "
        "my-demos/<domain> in this folder (train with --demos my-demos/<domain>).",
    ),
    into_shipped: bool = typer.Option(
        False,
        "--into-shipped",
        help="Save into the shipped demonstrations (demos/<domain> of the repository, which "
        "every train uses by default) instead.",
    ),
    frontend: str = typer.Option(
        "terminal",
        "--frontend",
        help="Where you type. terminal: in this terminal (works over SSH). gui: in the pybullet "
        "window, which shows the robot and the table in 3-D (robot domains, needs a display).",
    ),
    view: str = typer.Option(
        "terminal",
        "--view",
        help="What you see. terminal: the Pacman maze or a map of the robot table from above, "
        "redrawn after every key, with the positions and distances to steer by. rerun: the same, "
        "and the camera image, the predicates and the reward live in a Rerun viewer. lines: one "
        "line of text per step (for logs and screen readers).",
    ),
    rerun_url: str | None = typer.Option(
        None,
        "--rerun-url",
        help="With --view rerun: the address of a Rerun viewer that is already running, e.g. "
        "rerun+http://127.0.0.1:9876/proxy. Default: open a viewer on this machine.",
    ),
    seed: int = typer.Option(
        0,
        "--seed",
        help="Seed of the first episode's start (the same seed always gives the same start); "
        "each new episode takes the next seed.",
    ),
    episodes: int = typer.Option(
        0, "--episodes", help="Stop after saving this many episodes (0: until you quit)."
    ),
    layout: str = typer.Option(
        "blue_on_L1",
        "--layout",
        help="Robot domains: which colour the region L1 has (blue_on_L1 or yellow_on_L1; L2 has "
        "the other). The shipped demos all use blue_on_L1, so in them an object's colour goal "
        "and its place goal look the same: the ambiguity the paper studies.",
    ),
    frames: bool = typer.Option(
        False,
        "--frames/--no-frames",
        help="Also save a camera image of every state in the episode files (bigger files).",
    ),
) -> None:
    """Record demonstrations by keyboard: one key is one move; n saves the episode, x discards it,
    z undoes a move, Q quits."""
    domain = check_domain(domain)
    if frontend not in FRONTENDS:
        raise SerlfdError(
            f"unknown front end {frontend!r} (known: {', '.join(FRONTENDS)})", field="--frontend"
        )
    if frontend == "gui" and not is_robot(domain):
        raise SerlfdError("Pacman is terminal only: use --frontend terminal", field="--frontend")
    if view not in VIEWS:
        raise SerlfdError(f"unknown view {view!r} (known: {', '.join(VIEWS)})", field="--view")
    if rerun_url is not None and view != "rerun":
        raise SerlfdError("only used with --view rerun", field="--rerun-url")
    if seed < 0:
        raise SerlfdError(f"must be >= 0, got {seed}", field="--seed")
    if episodes < 0:
        raise SerlfdError(f"must be >= 0, got {episodes}", field="--episodes")
    layouts = collected_domain(domain).colour_layouts
    if layouts and layout not in layouts:
        raise SerlfdError(
            f"unknown layout {layout!r} (known: {', '.join(layouts)})", field="--layout"
        )
    out = _demos_folder(domain, out, into_shipped)
    if out.exists() and not out.is_dir():
        raise SerlfdError("is not a folder", path=out, field="--out")
    if view == "rerun":
        _check_rerun(rerun_url)
    reset_options = {"colour_layout": layout} if layouts else None

    terminal = TerminalKeys() if frontend == "terminal" else None
    if terminal is not None:
        terminal.__enter__()  # checks for a tty before the (slow) env is built
    env = None
    try:
        print(
            f"serlfd collect: {domain} -> {out.resolve()}  (front end {frontend}, first seed {seed})"
        )
        print(KEYMAP_HELP.replace("\b\n", ""), flush=True)
        env = make_collect_env(domain, gui=frontend == "gui", frames=frames)
        keys: KeySource = terminal if terminal is not None else GuiKeys(gui_client_id(env))
        views, note = make_views(view, sys.stdout, rerun_url=rerun_url)
        if note:
            print(note, flush=True)
        Collector(
            env,
            domain,
            keys,
            out,
            seed=seed,
            episodes=episodes,
            reset_options=reset_options,
            frames=frames,
            views=views,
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
    """Check demonstration files and print, for each folder, how many episodes it holds, their mean length and how many of them succeeded."""  # noqa: E501  (one line: the help keeps line breaks)
    from serlfd_cli.demos.format import DEMOS_ROOT, load_demos, load_trajectory

    targets = (
        list(paths)
        if paths
        else [str(DEMOS_ROOT / d) for d in DOMAINS if (DEMOS_ROOT / d).is_dir()]
    )
    if not targets:
        raise SerlfdError("no demonstration folders found", path=DEMOS_ROOT)
    for target in targets:
        if not target.endswith(".npz") and not Path(target).exists():
            with contextlib.suppress(SerlfdError):  # a domain by any of its names
                target = domain_spec(target).name
        if target.endswith(".npz"):
            trajs = [load_trajectory(target)]
        else:
            trajs = load_demos(target)
        lengths = [len(t) for t in trajs]
        wins = sum(t.success for t in trajs)
        n = len(trajs)
        print(
            f"{target}: {n} episode{'s' if n != 1 else ''} of {trajs[0].domain}, mean length "
            f"{np.mean(lengths):.1f} (min {min(lengths)}, max {max(lengths)}), {wins} successful"
        )
