"""A ``Trainer``'s state as one dict, and back: everything a resumed run needs to continue
exactly as an uninterrupted one (``serlfd_cli.grid.checkpoints`` writes it). A mixin of ``Trainer``."""

from __future__ import annotations

from typing import Any

import numpy as np

from serlfd_cli.algorithm.precision import optimizer_state_like_params


class TrainerState:
    """``state_dict`` / ``load_state_dict`` of a ``Trainer``."""

    def state_dict(self) -> dict[str, Any]:
        return {
            "episode": self.episode,
            "env_steps": self.env_steps,
            "scores": list(self.scores),
            "successes": list(self.successes),
            "one_objects": list(self.one_objects),
            "filed": dict(self.buffers.filed),
            "shaping_on": self.shaping_on,
            "rng": self.rng.state(),
            "agent": self.agent.state_dict(),
            "explainer": None if self.explainer is None else self.explainer.state_dict(),
            "discriminator": None
            if self.discriminator is None
            else self.discriminator.state_dict(),
            "buffers": self.buffers.state_dict(),
            "world": self._world_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.episode, self.env_steps = int(state["episode"]), int(state["env_steps"])
        self.scores.extend(state["scores"])
        self.successes.extend(state["successes"])
        self.one_objects.extend(state.get("one_objects", []))
        self.shaping_on = bool(state["shaping_on"])
        self.rng.load_state(state["rng"])
        self.agent.load_state_dict(state["agent"])
        if self.explainer is not None:
            self.explainer.load_state_dict(state["explainer"])
        if self.discriminator is not None:
            self.discriminator.load_state_dict(state["discriminator"])
        self.buffers.load_state_dict(state["buffers"], state.get("filed", {}))
        if state.get("world") is not None:  # a checkpoint from before 2026-12-24 has none
            self.env.unwrapped.load_world_state(np.asarray(state["world"]))
        self.batches.forget()
        optimizers = [*self.agent._optims.values()]
        optimizers += [m.optimizer for m in (self.explainer, self.discriminator) if m is not None]
        optimizer_state_like_params(optimizers)

    def _world_state(self) -> np.ndarray | None:
        """The env's simulator state beyond what its seed decides (pybullet's contact manifolds),
        or None for an env whose reset(seed) decides everything (Pacman)."""
        world_state = getattr(self.env.unwrapped, "world_state", None)
        return None if world_state is None else world_state()
