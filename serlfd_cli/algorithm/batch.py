"""The agent's batch (Algorithm 1, step 4): one named place for what an update trains on.

A prioritized sample of D_RL becomes n-step windows. Each window step gets the agent's state
``<s,p>`` or ``<s,p,u>`` (``u`` from the *current* SE-Net, never stored) and the variant's reward,
recomputed now: the environment's ``r`` (plus ``train.step_cost``), the shaped ``r + F`` of Eq. 5,
or a discriminator's ``f - log q`` / ``r^(s,a) - log q`` (SA-GAN-GCL). Then

.. math:: r_n = \\sum_{k < n} \\gamma^k r_k, \\qquad \\text{target} = r_n + \\gamma^n (1 - d_n) V(s_n)

and, for SA-GAN-GCL, a terminal step bootstraps the absorbing state's value instead of 0
(``explain/airl.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from serlfd_cli.agents import AgentBatch
from serlfd_cli.explain.utility_cache import ReplayUtilities


class BatchBuilder:
    """Builds ``AgentBatch`` es from the replay for one run (see the module docstring).

    ``utilities`` remembers the SE-Net's ``u`` of replay rows within an episode; None (or no SE-Net)
    runs the net on every window anew, the reference it must equal."""

    def __init__(
        self,
        replay: Any,
        agent: Any,
        agent_state: Any,
        reward: Any,
        recipe: Any,
        x_shape: tuple[int, ...],
        device: torch.device,
        explainer: Any = None,
        discriminator: Any = None,
    ):
        self.replay, self.agent, self.agent_state, self.reward = replay, agent, agent_state, reward
        self.recipe = recipe  # read at each batch: a test may change the step cost midway
        self.x_shape, self.device = x_shape, device
        self.explainer, self.discriminator = explainer, discriminator
        self.utilities: ReplayUtilities | None = None
        self._discounts_of: tuple[float, int] | None = None
        if explainer is not None:
            self.utilities = ReplayUtilities(
                replay, explainer.utilities, list(explainer.net.parameters()), device
            )

    def forget(self) -> None:
        """The replay was written or the SE-Net learned: the remembered utilities are stale."""
        if self.utilities is not None:
            self.utilities.forget()

    def _t(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, device=self.device)

    def _discounts(self, gamma: float, n: int) -> torch.Tensor:
        """``gamma ** k`` for the window's steps k < n (kept: the same tensor every batch)."""
        if self._discounts_of != (gamma, n):
            self._discounts_of = (gamma, n)
            self._discount_k = gamma ** torch.arange(n, device=self.device, dtype=torch.float32)
        return self._discount_k

    def _window_utilities(self, rb, x_win, nsteps: torch.Tensor, B: int, n: int):
        """u of every state of the windows and of the state after each (None without an SE-Net)."""
        if self.explainer is None:
            return None, None, None
        if self.utilities is not None:
            u_win, u_last = self.utilities(("x", rb.nidx.reshape(-1)), ("x2", rb.nlast))
            u_win = u_win.reshape(B, n, -1)
        else:  # the reference: one forward over every state of the windows
            x_last = self._t(self.replay.gather("x2", rb.nlast))
            u_all = self.explainer.utilities(
                torch.cat([x_win.reshape(B * n, *self.x_shape), x_last])
            )
            u_win, u_last = u_all[: B * n].reshape(B, n, -1), u_all[B * n :]
        # window step k goes from state k to state k+1 (or to the state after the window at its
        # last valid step)
        rows = torch.arange(B, device=self.device)
        u_next = torch.cat([u_win[:, 1:], u_last[:, None]], dim=1)
        u_next[rows, nsteps - 1] = u_last
        return u_win, u_next, u_last

    def __call__(
        self, batch_size: int, shaping_on: bool
    ) -> tuple[AgentBatch, np.ndarray, float | None]:
        """(the batch, its replay rows, the mean shaping term over its valid steps or None)."""
        rb = self.replay.sample(batch_size)
        gamma, step_cost, t = self.recipe.replay.gamma, self.recipe.train.step_cost, self._t
        B, n = rb.nidx.shape
        reward = self.reward if shaping_on else self.reward.before_shaping
        flat = rb.nidx.reshape(-1)
        # the whole window's states, features and actions only where a reward term (or the
        # uncached SE-Net) reads them; the first step's come with the sample
        x_win = p_win = a_win = None
        if reward.needs_log_q or (self.explainer is not None and self.utilities is None):
            x_win = t(self.replay.gather("x", flat)).reshape(B, n, *self.x_shape)
        if reward.needs_h or reward.needs_log_q or reward.needs_rhat:
            p_win = t(self.replay.gather("p", flat)).reshape(B, n, -1)
        if reward.needs_log_q or reward.needs_rhat:
            a_win = t(self.replay.gather("a", flat))
        r_win = t(self.replay.gather("r", flat)).reshape(B, n)
        x_last = t(self.replay.gather("x2", rb.nlast))
        p_last = t(self.replay.gather("p2", rb.nlast))
        mask = t(rb.nmask)
        nsteps = t(rb.nsteps).long()
        u_win, u_next, u_last = self._window_utilities(rb, x_win, nsteps, B, n)

        r_step = r_win + step_cost if step_cost else r_win
        h_s = h_next = log_q = rhat = log_q_mean = None
        if reward.needs_h:
            p_next = torch.cat([p_win[:, 1:], p_last[:, None]], dim=1)
            p_next[torch.arange(B, device=self.device), nsteps - 1] = p_last
            h_s, h_next = self.explainer.h(u_win, p_win), self.explainer.h(u_next, p_next)
        if reward.needs_log_q:
            z_win = self.agent_state(p_win, u_win).reshape(B * n, -1)
            x_rows = x_win.reshape(B * n, *self.x_shape)
            if self.discriminator is None:
                log_q = self.agent.log_q(x_rows, z_win, a_win).reshape(B, n)
            else:  # the behaviour's, kept with each agent step (NaN for a demonstration)
                log_q = t(self.replay.gather("log_q", rb.nidx)).reshape(B, n)
                known = torch.isfinite(log_q) & (mask > 0)
                log_q_mean = log_q[known].mean() if bool(known.any()) else log_q.new_zeros(())
                log_q = torch.where(torch.isfinite(log_q), log_q, log_q_mean)
        if reward.needs_rhat:
            rhat = self.discriminator.rhat(x_rows, p_win.reshape(B * n, -1), a_win).reshape(B, n)
        r_step, shaping = reward(r_step, h_s, h_next, log_q, rhat)
        mean_shaping = None if shaping is None else float((shaping * mask).sum() / mask.sum())

        rn = (r_step * mask * self._discounts(gamma, n)).sum(dim=1)
        r1, done1 = r_step[:, 0], t(rb.terminated).float()
        donen = t(self.replay.gather("terminated", rb.nlast)).float()
        gamma_n = gamma ** nsteps.float()
        if self.discriminator is not None:  # a terminal step leads to the absorbing state
            v_absorbing = self.discriminator.absorbing_value(log_q_mean, gamma)
            r1 = r1 + gamma * done1 * v_absorbing
            rn = rn + gamma_n * donen * v_absorbing
        batch = AgentBatch(
            x=t(rb.x),  # the window's first state
            z=self.agent_state(t(rb.p), None if u_win is None else u_win[:, 0]),
            a=t(rb.a),
            r1=r1,
            x1=t(rb.x2),
            z1=self.agent_state(t(rb.p2), None if u_next is None else u_next[:, 0]),
            done1=done1,
            rn=rn,
            xn=x_last,
            zn=self.agent_state(p_last, u_last),
            donen=donen,
            gamma_1=torch.full_like(gamma_n, gamma),
            gamma_n=gamma_n,
            weights=t(rb.weights).float(),
            is_demo=t(rb.is_demo),
        )
        return batch, rb.idx, mean_shaping
