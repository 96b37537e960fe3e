"""``--view rerun``: the camera image, p and each step's reward streamed to a live Rerun viewer
while the keys are typed in the terminal (the terminal keeps drawing its own view too).

The robot camera is the GUI window's view (``RobotEnv.view_frame``: from above, the robot at the
bottom); Pacman is drawn at 20 px per cell. Each episode is one Rerun recording named after it
("episode 2 (seed 1)"); an undo starts a fresh recording of the replayed episode, so no undone
step stays on the plots. Every Rerun call is in ``serlfd_cli.tracking.rerun``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from serlfd_cli.demos.views import View

ROBOT_FRAME = (320, 240)  # width, height
PACMAN_CELL_PX = 20


def camera_frame(env: Any, renderers: dict | None = None) -> np.ndarray | None:
    """What the camera shows now: an HxWx3 uint8 frame, or None for an env without one.
    ``renderers`` keeps the Pacman renderer between calls (it draws the board incrementally)."""
    u = env.unwrapped
    if hasattr(u, "view_frame"):
        return u.view_frame(*ROBOT_FRAME)
    game = getattr(u, "game", None)
    if game is None:
        return None
    from serlfd_cli.envs.pacman import Renderer

    renderers = {} if renderers is None else renderers
    renderer = renderers.get(id(game))
    if renderer is None:
        renderer = renderers[id(game)] = Renderer(game.layout, PACMAN_CELL_PX)
    return np.ascontiguousarray(renderer.draw(game).transpose(1, 2, 0))


def status_text(collector: Any, t: int | None = None) -> str:
    """The markdown status beside the camera, for the state after step ``t`` (default: now)."""
    t = collector.steps if t is None else int(t)
    lines = [
        f"**{collector.domain}**, episode {collector.attempts} (seed {collector.seed}), step {t}",
        "",
    ]
    if t > 0:
        key = collector.ep_keys[t - 1]
        lines.append(
            f"last key `{'space' if key == ' ' else key}`, reward {collector.rewards[t - 1]:+.3f}, "
            f"score {sum(collector.rewards[:t]):+.3f}"
        )
    else:
        lines.append("ready: press a move key")
    true = [n for n, v in zip(collector.predicate_names, collector.ps[t], strict=True) if v > 0]
    lines += ["", "true: " + (", ".join(f"`{n}`" for n in true) if true else "(none)")]
    if t == collector.steps and collector.episode_over:
        outcome = "SUCCESS" if collector.success else f"FAILURE ({collector.info.get('failure')})"
        lines += ["", f"**episode over: {outcome}**: n saves, x discards, z undoes"]
    return "\n".join(lines)


class RerunView(View):
    """Streams every state of the episode to a live Rerun viewer (``tracking.rerun.RerunLive``)."""

    def __init__(self, url: str | None = None, live: Any = None):
        self.url = url
        self.live = live
        self._frames: list[np.ndarray | None] = []
        self._undos = 0
        self._renderers: dict = {}

    def open(self, collector: Any) -> None:
        if self.live is None:
            from serlfd_cli.tracking.rerun import RerunLive

            self.live = RerunLive(collector.predicate_names, url=self.url)

    def _name(self, collector: Any) -> str:
        name = f"episode {collector.attempts} (seed {collector.seed})"
        return name + (f" after undo {self._undos}" if self._undos else "")

    def _log(self, collector: Any, t: int) -> None:
        reward = collector.rewards[t - 1] if t > 0 else None
        score = float(sum(collector.rewards[:t]))
        self.live.log_state(
            t, self._frames[t], collector.ps[t], reward, score, status_text(collector, t)
        )

    def update(self, collector: Any, event: str) -> None:
        if self.live is None or not collector.xs:
            return
        if event == "reset":
            self._undos = 0
            self._frames = [camera_frame(collector.env, self._renderers)]
            self.live.start_recording(self._name(collector))
            self._log(collector, 0)
        elif event == "step":
            self._frames.append(camera_frame(collector.env, self._renderers))
            self._log(collector, collector.steps)
        elif event == "undo":
            self._undos += 1
            del self._frames[collector.steps + 1 :]
            self.live.start_recording(self._name(collector))
            for t in range(collector.steps + 1):
                self._log(collector, t)
        else:
            return
        self.live.flush()

    def close(self, collector: Any) -> None:
        if self.live is not None:
            self.live.close()
