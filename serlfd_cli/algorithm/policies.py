"""How Algorithm 1 acts: ``random`` (step 3's K random episodes), ``agent`` (step 4, exploring on
the agent's state augmentation) and ``greedy`` (the evaluation episodes of the diagnostics).

Each is a ``rollout.Policy``: ``policy(x, p) -> (action, u, log q)``, with u the SE-Net's
utilities of the state (None without an SE-Net) and log q the density of the behaviour that drew
the action, kept for SA-GAN-GCL (paper Eq. 2; NaN for a greedy action, None for every other
variant).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from serlfd_cli.algorithm.rollout import Policy


class Policies:
    """The three policies over one run's agent, SE-Net and random generator."""

    def __init__(self, agent, agent_state, explainer, discriminator, action_space, rng, device):
        self.agent, self.agent_state, self.explainer = agent, agent_state, explainer
        self.discriminator, self.space, self.rng = discriminator, action_space, rng
        self.device = torch.device(device)
        self.discrete = isinstance(action_space, spaces.Discrete)

    def act(self, x: np.ndarray, p: np.ndarray, explore: bool) -> tuple[Any, np.ndarray | None]:
        """The agent's action on ``<s,p>`` or ``<s,p,u>``, and the SE-Net's u of the state."""
        u = None
        if self.explainer is not None:
            u = self.explainer.utilities(torch.as_tensor(x[None], device=self.device))[0]
        z = self.agent_state(
            torch.as_tensor(p[None], device=self.device), None if u is None else u[None]
        )[0]
        action = self.agent.act(x, z.cpu().numpy(), explore)
        return action, None if u is None else u.cpu().numpy()

    def __call__(self, name: str) -> Policy:
        """The policy called ``name``: "random", "agent" or "greedy"."""
        if name == "random":
            return self._random
        explore = name == "agent"

        def choose(x, p):
            action, u = self.act(x, p, explore)
            log_q = None
            if self.discriminator is not None:
                log_q = self._behaviour_log_q(x, p, action) if explore else math.nan
            return action, u, log_q

        return choose

    def _random(self, x, p):
        if self.discrete:
            action, log_q = int(self.rng.np.integers(self.space.n)), -math.log(self.space.n)
        else:
            action = self.rng.np.uniform(-1.0, 1.0, self.space.shape).astype(np.float32)
            log_q = -math.log(2.0) * int(np.prod(self.space.shape))  # uniform on [-1, 1]
        return action, None, log_q if self.discriminator is not None else None

    def _behaviour_log_q(self, x: np.ndarray, p: np.ndarray, action) -> float:
        z = self.agent_state(torch.as_tensor(p[None], device=self.device), None)
        x, a = (torch.as_tensor(np.asarray(v)[None], device=self.device) for v in (x, action))
        return float(self.agent.behaviour_log_density(x, z, a)[0])

    def last_utilities(self, x: np.ndarray, p: np.ndarray) -> np.ndarray | None:
        """The SE-Net's u of a recorded episode's last state (None without an SE-Net)."""
        return None if self.explainer is None else self.act(x, p, explore=False)[1]
