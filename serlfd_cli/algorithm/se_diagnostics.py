"""What a run shows of its SE-Net besides training it: the held-out diagnostics, the shaping an
episode would get, and the greedy episode in the colour layout the demonstrations never show.
A mixin of ``Trainer`` (``loop.py``); nothing here changes what the algorithm computes."""

from __future__ import annotations

import numpy as np
import torch

from serlfd_cli.algorithm.rollout import Episode
from serlfd_cli.envs import DOMAINS

HELDOUT_EVAL = 512  # the newest this many held-out transitions per class are evaluated
SWAPPED_LAYOUT = "yellow_on_L1"  # the demonstrations are all blue_on_L1


class Diagnostics:
    """``diagnostics``, ``shaped_rewards`` and ``swapped_layout_episode`` of a ``Trainer``."""

    def diagnostics(self) -> dict[str, float]:
        """The SE-Net on data it never trained on: the newest ``HELDOUT_EVAL`` held-out
        transitions of each class (no random draw), and the explanation accuracy on the fixed
        probe states."""
        if self.explainer is None:
            return {}
        out: dict[str, float] = {}
        held = self.buffers.heldout
        if held["success"] is not None and len(held["success"]) and len(held["failure"]):
            pos, neg = held["success"].newest(HELDOUT_EVAL), held["failure"].newest(HELDOUT_EVAL)
            out.update(
                self.explainer.evaluate(
                    self._batch(pos), self._batch(neg), self._log_q, self.reward.shaping
                )
            )
        if self.probe_x is not None:
            signed, by_abs = self.explainer.explanation_accuracy(
                self.probe_x, self.explanation_pairs
            )
            out["se_explanation_accuracy"], out["se_explanation_accuracy_abs"] = signed, by_abs
        return out

    def shaped_rewards(self, ep: Episode) -> np.ndarray | None:
        """The shaping the agent would get for this episode's steps under the current SE-Net."""
        if self.explainer is None or self.reward.shaping is None:
            return None
        u = torch.as_tensor(np.stack(ep.utilities))
        p = torch.as_tensor(np.concatenate([np.asarray(ep.p), np.asarray(ep.p2[-1:])]))
        h = self.explainer.h(u, p)
        return self.reward(torch.as_tensor(ep.r), h[:-1], h[1:])[0].numpy()

    def swapped_layout_episode(self) -> Episode | None:
        """One greedy episode, recorded, in the colour layout the demonstrations never show (the
        explanation figures' test); None outside the robot domains, without an SE-Net, or when
        the env renders no frames (``tracking.rerun_every = 0``)."""
        if self.explainer is None or self.goal_predicates is None or self.env.render_mode is None:
            return None
        if SWAPPED_LAYOUT not in DOMAINS[self.recipe.domain].colour_layouts:
            return None
        steps = self.env_steps  # an evaluation, not training: the step count stays
        ep, _ = self.rollout("greedy", record=True, options={"colour_layout": SWAPPED_LAYOUT})
        self.env_steps = steps
        return ep
