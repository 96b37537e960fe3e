"""Screenshots of `serlfd collect` for docs/screenshots/, each taken from the real program.

    python scripts/screenshots.py terminal   # the robot map and Pacman: the real process on an
                                             # 80 x 24 pseudo-terminal, its screen read back by a
                                             # terminal emulator (pyte) and drawn with PIL
    python scripts/screenshots.py gui        # the pybullet window (needs DISPLAY, xdotool, xwd
                                             # and ImageMagick's convert)
    python scripts/screenshots.py rerun      # the live Rerun viewer while keys are typed (needs
                                             # DISPLAY and a Vulkan or GL driver, e.g. lavapipe)
    python scripts/screenshots.py meshes     # recorded frames with the full and the light Panda
                                             # meshes side by side, with the time a frame takes

Without a display:

    xvfb-run -a -s "-screen 0 1600x900x24" python scripts/screenshots.py terminal gui rerun

The keys are chosen as in the end-to-end tests: from what the screen shows (tests/screen_players.py),
or, for the windows, the first keys of that successful Push-Simple demonstration of seed 0.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
OUT = ROOT / "docs" / "screenshots"
FIRST_KEYS = "aafwwww"  # seed 0: over to the ring, down behind it, push it into L1
WAIT = 600.0  # seconds to wait for a frame (a busy machine is slow)

# xterm's palette, the names pyte gives SGR colours
PALETTE = {
    "black": (0, 0, 0),
    "red": (205, 0, 0),
    "green": (0, 205, 0),
    "brown": (205, 205, 0),
    "blue": (40, 70, 238),
    "magenta": (205, 0, 205),
    "cyan": (0, 205, 205),
    "white": (229, 229, 229),
    "brightblack": (127, 127, 127),
    "brightred": (255, 60, 60),
    "brightgreen": (60, 255, 60),
    "brightbrown": (255, 255, 60),
    "brightblue": (92, 92, 255),
    "brightmagenta": (255, 80, 255),
    "brightcyan": (80, 255, 255),
    "brightwhite": (255, 255, 255),
}
DEFAULT_FG, DEFAULT_BG = (210, 210, 210), (24, 24, 28)


def _colour(name: str, default: tuple[int, int, int]) -> tuple[int, int, int]:
    if name in PALETTE:
        return PALETTE[name]
    if len(name) == 6:  # pyte gives 256-colour and true-colour values as hex
        try:
            return tuple(int(name[i : i + 2], 16) for i in (0, 2, 4))  # type: ignore[return-value]
        except ValueError:
            pass
    return default


def screen_png(screen, path: Path, font_px: int = 18) -> None:
    """Draw a pyte screen (characters, colours, bold) into a PNG, like a dark terminal."""
    import matplotlib
    from PIL import Image, ImageDraw, ImageFont

    fonts = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
    regular = ImageFont.truetype(str(fonts / "DejaVuSansMono.ttf"), font_px)
    bold = ImageFont.truetype(str(fonts / "DejaVuSansMono-Bold.ttf"), font_px)
    left, top, right, bottom = regular.getbbox("M")
    cw = round(regular.getlength("M"))
    ch = round(font_px * 1.25)
    pad = 12
    img = Image.new("RGB", (screen.columns * cw + 2 * pad, screen.lines * ch + 2 * pad), DEFAULT_BG)
    draw = ImageDraw.Draw(img)
    for y in range(screen.lines):
        row = screen.buffer[y]
        for x in range(screen.columns):
            c = row[x]
            fg = _colour(c.fg, DEFAULT_FG)
            bg = _colour(c.bg, DEFAULT_BG)
            if c.reverse:
                fg, bg = bg, fg
            x0, y0 = pad + x * cw, pad + y * ch
            if bg != DEFAULT_BG:
                draw.rectangle([x0, y0, x0 + cw - 1, y0 + ch - 1], fill=bg)
            if c.data.strip():
                draw.text(
                    (x0, y0 + (ch - font_px) // 2 - top // 2),
                    c.data,
                    font=bold if c.bold else regular,
                    fill=fg,
                )
    img.save(path)


def terminal_shots(out: Path) -> list[Path]:
    from screen_players import (
        header_step,
        pacman_key,
        read_pacman_screen,
        read_robot_screen,
        robot_key,
    )
    from terminal_session import CLI, PtySession

    made = []
    work = Path(tempfile.mkdtemp(prefix="serlfd-shots-"))
    try:
        for domain, choose, read, stop, name in (
            # the ring pushed into L1, the gripper on its way to the block
            ("robot-push-simple", robot_key, read_robot_screen, 10, "collect_robot_map.png"),
            # the capsule eaten: the ghost is scared, Pacman chases it
            ("pacman", pacman_key, read_pacman_screen, 10, "collect_pacman.png"),
        ):
            s = PtySession([*CLI, "collect", "--domain", domain, "--out", str(work / domain)], work)
            try:
                lines = s.wait_screen(lambda lines: header_step(lines) == 0, timeout=WAIT)
                for n in range(1, stop + 1):
                    s.send(choose(read(lines)), delay=0)
                    lines = s.wait_screen(lambda lines, n=n: header_step(lines) == n, timeout=WAIT)
                path = out / name
                screen_png(s.screen, path)
                made.append(path)
                s.send("Q")
                s.wait()
            finally:
                s.kill()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return made


def _xdotool(*args: str) -> str:
    done = subprocess.run(["xdotool", *args], capture_output=True, text=True, timeout=60)
    return done.stdout.strip()


def _window(name: str, timeout: float = WAIT) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = _xdotool("search", "--name", name).split("\n")[0]
        if found:
            return found
        time.sleep(0.3)
    raise SystemExit(f"no window named {name!r} appeared on {os.environ.get('DISPLAY')}")


def _lines(stream, into: list[str]) -> None:
    for line in stream:
        into.append(line.rstrip("\n"))


def _wait_line(lines: list[str], text: str, timeout: float = WAIT) -> None:
    deadline = time.monotonic() + timeout
    while not any(text in line for line in lines):
        if time.monotonic() > deadline:
            raise SystemExit(f"did not see {text!r}:\n" + "\n".join(lines[-30:]))
        time.sleep(0.2)


def window_png(window: str, path: Path, timeout: float = 120) -> None:
    """``xwd -silent -id WINDOW | convert xwd:- PATH`` without a shell: each argument is passed
    as it is, so a folder name with spaces, quotes or ``;`` is a name, never a command."""
    grab = subprocess.Popen(["xwd", "-silent", "-id", str(window)], stdout=subprocess.PIPE)
    try:
        subprocess.run(
            ["convert", "xwd:-", f"png:{path}"], stdin=grab.stdout, check=True, timeout=timeout
        )
    finally:
        grab.stdout.close()
        if grab.wait(timeout=timeout) != 0:
            raise subprocess.CalledProcessError(grab.returncode, "xwd")


def gui_shot(out: Path) -> Path:
    """The pybullet window of `collect --frontend gui` after the first keys of a demonstration."""
    import threading

    from terminal_session import CLI

    work = Path(tempfile.mkdtemp(prefix="serlfd-shots-"))
    proc = subprocess.Popen(
        [*CLI, "collect", "--domain", "robot-push-simple", "--frontend", "gui", "--out", str(work)],
        cwd=work,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
    try:
        _wait_line(lines, "episode 1 (seed 0): ready")
        window = _window("Bullet")
        _xdotool("windowfocus", "--sync", window)
        for n, key in enumerate(FIRST_KEYS, start=1):
            _xdotool("key", key)
            _wait_line(lines, f"step {n:3d} | key '{key}'")
        time.sleep(5)  # let the window draw the last step
        path = out / "collect_pybullet_gui.png"
        window_png(window, path)
        _xdotool("key", "shift+q")
        proc.wait(timeout=WAIT)
        return path
    finally:
        if proc.poll() is None:
            proc.kill()
        shutil.rmtree(work, ignore_errors=True)


def rerun_shot(out: Path, port: int = 9876) -> list[Path]:
    """The live Rerun viewer, spawned by `collect --view rerun`, after the first keys, as the
    viewer renders its window (``ViewerClient.save_screenshot``: under Xvfb with a software
    Vulkan driver the X framebuffer of its window stays black)."""
    from rerun.experimental import ViewerClient
    from screen_players import header_step
    from terminal_session import CLI, PtySession

    work = Path(tempfile.mkdtemp(prefix="serlfd-shots-"))
    made = []
    s = PtySession(
        [*CLI, "collect", "--domain", "robot-push-simple", "--out", str(work), "--view", "rerun"],
        work,
        env={"WGPU_BACKEND": os.environ.get("WGPU_BACKEND", "vulkan")},
    )
    try:
        s.wait_screen(lambda lines: header_step(lines) == 0, timeout=WAIT)
        try:
            window = _window("Rerun")
        except SystemExit:
            print(s.tail(), file=sys.stderr)  # what the viewer said when it failed to start
            raise
        time.sleep(20)  # the viewer is slow to start on a software rasterizer
        for n, key in enumerate(FIRST_KEYS, start=1):
            s.send(key, delay=0)
            s.wait_screen(lambda lines, n=n: header_step(lines) == n, timeout=WAIT)
            time.sleep(1.0)
        time.sleep(20)
        _xdotool("mousemove", "0", "0")  # the pointer in a plot shows a tooltip over it
        time.sleep(5)
        viewer = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
        path = out / "collect_rerun_live.png"
        for attempt in range(10):  # each request waits 15 s at most for the viewer to paint
            try:
                viewer.save_screenshot(str(path))
                break
            except Exception as exc:
                print(f"screenshot attempt {attempt + 1}: {exc}", file=sys.stderr)
                time.sleep(10)
        else:
            raise SystemExit("the Rerun viewer took no screenshot")
        made.append(path)
        s.send("Q")
        s.wait(timeout=WAIT)
        pid = _xdotool("getwindowpid", window)  # the viewer outlives collect (it is detached)
        if pid.isdigit():
            os.kill(int(pid), signal.SIGTERM)
    finally:
        s.kill()
        shutil.rmtree(work, ignore_errors=True)
    return made


def meshes_shot(out: Path, frames: int = 40) -> Path:
    """Each robot domain at three moments of one episode of the scripted expert, rendered as a
    recording renders them: the top row with pybullet_data's meshes, the bottom row with the
    light ones; the time a frame takes, both measured in alternation."""
    import numpy as np
    from PIL import Image, ImageDraw

    from serlfd_cli.envs.robot_env import ROBOT_KEYMAP, RobotEnv
    from serlfd_cli.envs.robot_expert import robot_expert_key

    rows: dict[str, list[np.ndarray]] = {"full": [], "light": []}
    seconds = {"full": 0.0, "light": 0.0}
    for task in ("push-simple", "push", "remove-and-push"):
        envs = {m: RobotEnv(task, render_mode="rgb_array", panda_meshes=m) for m in rows}
        try:
            for env in envs.values():
                env.reset(seed=0)
            ended = False
            for t in range(9):  # the moments: after 3, 6 and 9 of the expert's steps
                if not ended:
                    a = ROBOT_KEYMAP[robot_expert_key(envs["full"])]
                    for env in envs.values():
                        _, _, terminated, truncated, _ = env.step(a)
                        ended = terminated or truncated
                if t % 3 == 2:
                    for meshes, env in envs.items():
                        rows[meshes].append(env.render())
            for _ in range(frames // 2):
                for meshes, env in envs.items():
                    t0 = time.perf_counter()
                    env.render()
                    seconds[meshes] += time.perf_counter() - t0
        finally:
            for env in envs.values():
                env.close()
    ms = {m: 1e3 * seconds[m] / (3 * (frames // 2)) for m in seconds}
    scale, gap = 3, 6
    top, bottom = np.concatenate(rows["full"], axis=1), np.concatenate(rows["light"], axis=1)
    grid = np.concatenate([top, np.full((gap, top.shape[1], 3), 255, np.uint8), bottom])
    image = Image.fromarray(grid).resize((grid.shape[1] * scale, grid.shape[0] * scale), 0)
    canvas = Image.new("RGB", (image.width, image.height + 44), "white")
    canvas.paste(image, (0, 44))
    ImageDraw.Draw(canvas).text(
        (8, 6),
        f"top: pybullet_data's Panda meshes, {ms['full']:.1f} ms a frame; bottom: the light "
        f"meshes (links 1-6 at a tenth of the faces), {ms['light']:.1f} ms a frame\n"
        "Push-Simple, Push, Remove-and-Push (3 moments each), 128 x 128 as recorded",
        fill="black",
    )
    path = out / "panda_meshes_full_vs_light.png"
    canvas.save(path)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["terminal", "gui", "rerun", "meshes"], nargs="+")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for what in args.what:
        if what == "terminal":
            made = terminal_shots(args.out)
        elif what == "gui":
            made = [gui_shot(args.out)]
        elif what == "meshes":
            made = [meshes_shot(args.out)]
        else:
            made = rerun_shot(args.out)
        for path in made:
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
