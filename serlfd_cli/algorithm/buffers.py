"""The buffers of Algorithm 1 and how an episode is filed into them.

* D_RL: the prioritized replay the agent learns from, the demonstrations kept in it for good;
* D_success and D_failure: what the SE-Net learns to tell apart, an episode filed by its
  outcome, every ``senet.holdout_every``-th of each class into a held-out slice instead (never
  trained on: the SE-Net's diagnostics);
* for SA-GAN-GCL, the demonstrations and the agent's own samples, the two classes of its
  discriminator (with each step's end, and the agent's log q, for ``explain/airl.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from serlfd_cli.algorithm.replay import OutcomeBuffer, PrioritizedReplay
from serlfd_cli.demos.transitions import step_fields

HELDOUT_CAPACITY = 20_000  # transitions per class kept in the SE-Net's held-out slice


class Buffers:
    """Every buffer of one run (module docstring).

    Args:
        recipe: capacities come from ``replay`` and ``senet``.
        spec: ``(x_shape, x_dtype, n_predicates, action_shape, action_dtype)``.
        rng: the run's numpy generator, which every buffer samples with.
        holdout: keep the SE-Net's held-out slice (a run with an SE-Net).
        imitation: keep the demonstrations and the agent's samples apart (SA-GAN-GCL).
        airl: those two also keep each step's end and the agent's log q (the faithful form).
        n_demo_steps: the demonstrations' transitions.
        share_frames: frame observations keep each distinct plane once (``frames.py``); False
            keeps every row whole, as before (the bench's "before").
    """

    def __init__(
        self,
        recipe: Any,
        spec: tuple,
        rng: np.random.Generator,
        *,
        holdout: bool,
        imitation: bool,
        airl: bool,
        n_demo_steps: int,
        share_frames: bool = True,
    ):
        senet = recipe.senet
        self.airl = airl
        kw = {"rng": rng, "share_frames": share_frames}
        self.replay = PrioritizedReplay(recipe.replay, *spec, keep_log_q=airl, **kw)
        self.success = OutcomeBuffer(senet.success_capacity, *spec, **kw)
        self.failure = OutcomeBuffer(senet.failure_capacity, *spec, **kw)
        self.holdout_every = senet.holdout_every if holdout else 0
        self.heldout = {"success": None, "failure": None}
        if self.holdout_every:
            self.heldout = {k: OutcomeBuffer(HELDOUT_CAPACITY, *spec, **kw) for k in self.heldout}
        self.filed = {"success": 0, "failure": 0}
        self.agent_samples = self.demo_samples = None
        self.classes = (self.success, self.failure)  # label 1, label 0 of the discriminator
        if imitation:
            self.agent_samples = OutcomeBuffer(
                senet.failure_capacity,
                *spec,
                extra=("terminated", "log_q") if airl else (),
                **kw,
            )
            self.demo_samples = OutcomeBuffer(
                n_demo_steps, *spec, extra=("terminated",) if airl else (), **kw
            )
            self.classes = (self.demo_samples, self.agent_samples)

    def _imitation_rows(self, arrays: dict, log_q: list | None = None) -> dict[str, np.ndarray]:
        rows = step_fields(arrays)
        if self.airl:
            rows["terminated"] = arrays["terminated"]
            if log_q is not None:
                rows["log_q"] = np.asarray(log_q, np.float32)
        return rows

    def add_demo(self, arrays: dict[str, np.ndarray]) -> None:
        """A demonstration: into D_RL for good, into D_success (or its held-out slice)."""
        self.replay.add_demos(**arrays)
        self.file_outcome(True, step_fields(arrays))
        if self.demo_samples is not None:
            self.demo_samples.add_episode(**self._imitation_rows(arrays))

    def add_episode(self, arrays: dict[str, np.ndarray], success: bool, log_q: list | None) -> None:
        """One of the agent's episodes: into D_RL, and into D_success or D_failure by outcome."""
        self.replay.add_episode(**arrays, log_q=log_q if self.airl else None)
        self.file_outcome(success, step_fields(arrays))
        if self.agent_samples is not None:
            self.agent_samples.add_episode(**self._imitation_rows(arrays, log_q))

    def file_outcome(self, success: bool, outcome: dict[str, np.ndarray]) -> None:
        """Into D_success or D_failure, or every ``holdout_every``-th of each into its held-out slice."""
        key = "success" if success else "failure"
        count, self.filed[key] = self.filed[key], self.filed[key] + 1
        k = self.holdout_every
        if k and count % k == k - 1:
            self.heldout[key].add_episode(**outcome)
        else:
            (self.success if success else self.failure).add_episode(**outcome)

    def named(self) -> dict[str, PrioritizedReplay | OutcomeBuffer | None]:
        """The buffers by their checkpoint names."""
        return {
            "replay": self.replay,
            "success": self.success,
            "failure": self.failure,
            "agent_samples": self.agent_samples,
            "demo_samples": self.demo_samples,
            "heldout_success": self.heldout["success"],
            "heldout_failure": self.heldout["failure"],
        }

    def state_dict(self) -> dict[str, Any]:
        return {k: None if b is None else b.state_dict() for k, b in self.named().items()}

    def load_state_dict(self, state: dict[str, Any], filed: dict[str, int]) -> None:
        for key, buf in self.named().items():
            if buf is not None and state.get(key) is not None:
                buf.load_state_dict(state[key])
        self.filed.update(filed)
