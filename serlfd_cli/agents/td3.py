"""TD3fD: TD3 (Fujimoto et al. 2018) learning from demonstrations kept in a prioritized replay.

The update follows TD3 as written in the paper and Stable-Baselines3's ``td3.py`` ``train()``
(clipped double-Q targets with target policy smoothing, delayed actor and target updates, Polyak
averaging), plus what the authors' TD3fD adds: a 1-step and an n-step TD
loss (weight ``lambda_nstep``), PER importance weights on every loss, Adam weight decay, and new
priorities |TD error| + lambda3 * (actor loss)^2. No behaviour-cloning loss.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import gymnasium
import numpy as np
import torch
from pydantic import Field, PositiveInt

from serlfd_cli.agents.base import (
    AgentBase,
    AgentBatch,
    AgentConfig,
    adam_step,
    clip_grads,
    frozen_copy,
    make_adam,
    no_param_grads,
    one_and_n_step_targets,
    polyak_update,
    zero_grads,
)
from serlfd_cli.agents.networks import DeterministicActor, TwinCritic, init_from_generator


class TD3Config(AgentConfig):
    """TD3fD hyperparameters; defaults are the paper's hyperparameter table, else the authors' code."""

    lr_actor: float = Field(3e-4, gt=0, description="Adam learning rate of the actor.")
    lr_critic: float = Field(3e-4, gt=0, description="Adam learning rate of the twin critics.")
    hidden: tuple[PositiveInt, ...] = Field(
        (400, 300), description="Hidden layer sizes of the actor and of each critic (ReLU MLPs)."
    )
    policy_delay: int = Field(
        2,
        ge=1,
        description="The actor and the targets are updated once every this many critic updates.",
    )
    target_noise: float = Field(
        0.2,
        ge=0,
        description="Std of the target policy smoothing noise (fraction of the action half-range).",
    )
    target_noise_schedule: Literal["constant", "exploration"] = Field(
        "constant",
        description="constant: target_noise throughout (TD3's usual 0.2; the paper is silent); "
        "exploration: the exploration noise's schedule (the authors' code: 0.1 decaying to 0.005).",
    )
    target_noise_clip: float = Field(
        0.5,
        ge=0,
        description="The smoothing noise is clipped to +- this (fraction of the action half-range).",
    )
    expl_noise: float = Field(
        0.1,
        ge=0,
        description="Initial std of the Gaussian exploration noise (fraction of the action half-range).",
    )
    expl_noise_final: float = Field(
        0.005, ge=0, description="Exploration noise std after the decay."
    )
    expl_noise_decay_steps: int = Field(
        5000,
        ge=1,
        description="Exploring act() calls over which the noise std decays linearly to expl_noise_final.",
    )
    lambda_actor_prio: float = Field(
        1.0,
        ge=0,
        description="Weight of the squared per-sample actor loss in the new priorities (lambda3).",
    )
    log_q: Literal["constant", "gaussian"] = Field(
        "constant",
        description="q(a|s) of the deterministic policy inside the discriminator: constant, "
        "log q = log_q_constant (the authors' code); gaussian, the density of the exploration "
        "noise around the actor's action, N(a; pi(s), sigma^2) with the current sigma.",
    )
    log_q_constant: float = Field(
        math.log(0.1),
        description="log q(a|s) of the deterministic policy for the discriminator (the authors' log 0.1).",
    )


def gaussian_log_density(a: torch.Tensor, mean: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Per dimension, log N(a; mean, sigma^2)."""
    return -0.5 * ((a - mean) / sigma) ** 2 - torch.log(sigma) - 0.5 * math.log(2 * math.pi)


class TD3fD(AgentBase):
    """TD3fD agent; see the module docstring. ``update`` is one critic step (actor every policy_delay)."""

    _counters = ("n_updates", "n_explore")

    def __init__(
        self,
        config: TD3Config,
        x_shape: Sequence[int],
        z_dim: int,
        action_space: gymnasium.spaces.Box,
        device: str | torch.device,
        generator: torch.Generator,
    ):
        self.config = c = config
        self.x_shape, self.z_dim = tuple(x_shape), int(z_dim)
        action_dim = int(np.prod(action_space.shape))
        self.actor = init_from_generator(
            DeterministicActor(x_shape, z_dim, action_dim, c.hidden), generator
        )
        self.critic = init_from_generator(
            TwinCritic(x_shape, z_dim, action_dim, c.hidden), generator
        )
        self.actor_target, self.critic_target = frozen_copy(self.actor), frozen_copy(self.critic)
        self.actor_opt = make_adam(self.actor.parameters(), c.lr_actor, c.weight_decay)
        self.critic_opt = make_adam(self.critic.parameters(), c.lr_critic, c.weight_decay)
        self._nets = {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
        }
        self._optims = {"actor": self.actor_opt, "critic": self.critic_opt}
        low, high = (
            np.asarray(action_space.low, np.float32),
            np.asarray(action_space.high, np.float32),
        )
        self._scale_np, self._bias_np = (high - low) / 2, (high + low) / 2
        self.n_updates = 0
        self.n_explore = 0
        self.last_sigma = c.expl_noise  # the exploration std of the last act(explore=True)
        self._setup_rng(device, generator)
        self.to(self.device)

    def _move_extra(self, device: torch.device) -> None:
        self.scale = torch.as_tensor(self._scale_np, device=device)
        self.bias = torch.as_tensor(self._bias_np, device=device)
        self.low, self.high = self.bias - self.scale, self.bias + self.scale
        # parameter lists for the Polyak updates and the actor loss (parameters() walks modules)
        self._params = {k: list(m.parameters()) for k, m in self._nets.items()}
        self._q1_params = list(self.critic.q1.parameters())

    @property
    def exploration_sigma(self) -> float:
        c = self.config
        frac = min(1.0, self.n_explore / c.expl_noise_decay_steps)
        return c.expl_noise + (c.expl_noise_final - c.expl_noise) * frac

    def _policy(self, actor: torch.nn.Module, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return actor(x, z) * self.scale + self.bias

    @torch.no_grad()
    def act(self, x: np.ndarray, z: np.ndarray, explore: bool) -> np.ndarray:
        a = self._policy(self.actor, self._tensor(x), self._tensor(z))[0]
        if explore:
            sigma = self.last_sigma = self.exploration_sigma
            self.n_explore += 1
            noise = torch.randn(a.shape, generator=self.gen, device=self.device) * (
                sigma * self.scale
            )
            a = torch.clamp(a + noise, self.low, self.high)
        return a.cpu().numpy()

    @property
    def target_sigma(self) -> float:
        c = self.config
        return (
            self.exploration_sigma if c.target_noise_schedule == "exploration" else c.target_noise
        )

    @torch.no_grad()
    def log_q(self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """log q(a|s): the recipe's constant, or the exploration noise's Gaussian log-density of
        the stored action around pi(s) (actions at the bounds are not corrected for clipping)."""
        if self.config.log_q == "constant":
            return torch.full((x.shape[0],), self.config.log_q_constant, device=x.device)
        mean = self._policy(self.actor, x, z)
        sigma = max(self.exploration_sigma, 1e-3) * self.scale
        return gaussian_log_density(a.reshape(mean.shape).to(mean.dtype), mean, sigma).sum(-1)

    @torch.no_grad()
    def behaviour_log_density(
        self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> torch.Tensor:
        """log q(a|s) of the policy the last ``act(explore=True)`` drew from: ``clip(pi(s) + eps)``,
        ``eps ~ N(0, sigma^2)`` per dimension with that call's sigma (the noise decays per call).
        The clip puts a point mass on each bound, so an action on a bound scores the log of the
        Gaussian's tail beyond it (``log_ndtr``), any other the log-density."""
        mean = self._policy(self.actor, x, z)
        sigma = max(self.last_sigma, 1e-3) * self.scale
        a = a.reshape(mean.shape).to(mean.dtype)
        inside = gaussian_log_density(a, mean, sigma)
        eps = 1e-6 * self.scale
        at_high = torch.special.log_ndtr((mean - self.high) / sigma)
        at_low = torch.special.log_ndtr((self.low - mean) / sigma)
        log_q = torch.where(a >= self.high - eps, at_high, inside)
        log_q = torch.where(a <= self.low + eps, at_low, log_q)
        return log_q.sum(-1)

    @torch.no_grad()
    def _target(
        self,
        r: torch.Tensor,
        x: torch.Tensor,
        z: torch.Tensor,
        done: torch.Tensor,
        discount: torch.Tensor | float,
    ) -> torch.Tensor:
        """r + discount * (1 - done) * min_i Q_i'(s', clip(pi'(s') + clip(noise)))."""
        c = self.config
        noise = (
            torch.randn((x.shape[0], self.scale.numel()), generator=self.gen, device=self.device)
            * self.target_sigma
        )
        noise = noise.clamp(-c.target_noise_clip, c.target_noise_clip) * self.scale
        a_next = torch.clamp(self._policy(self.actor_target, x, z) + noise, self.low, self.high)
        q1, q2 = self.critic_target(x, z, a_next)
        return r + discount * (1.0 - done) * torch.min(q1, q2)

    def update(self, batch: AgentBatch) -> tuple[dict[str, float], np.ndarray]:
        c, b = self.config, batch
        self.n_updates += 1
        # 1-step and n-step targets in one batched forward of the target networks
        y1, yn = one_and_n_step_targets(self._target, b)

        q1, q2 = self.critic(b.x, b.z, b.a)
        td1 = q1 - y1
        critic_elem = td1**2 + (q2 - y1) ** 2 + c.lambda_nstep * ((q1 - yn) ** 2 + (q2 - yn) ** 2)
        critic_loss = (b.weights * critic_elem).mean()
        zero_grads(self.critic_opt)
        critic_loss.backward()
        clip_grads(self.critic, c.grad_clip)
        adam_step(self.critic_opt)

        if self.n_updates % c.policy_delay == 0:
            # the critic's weights get no gradient from the actor loss (it would be discarded)
            with no_param_grads(self._q1_params):
                actor_elem = -self.critic.q1(b.x, b.z, self._policy(self.actor, b.x, b.z))
                actor_loss = (b.weights * actor_elem).mean()
                zero_grads(self.actor_opt)
                actor_loss.backward()
            clip_grads(self.actor, c.grad_clip)
            adam_step(self.actor_opt)
            P = self._params
            polyak_update(P["critic"], P["critic_target"], c.tau)
            polyak_update(P["actor"], P["actor_target"], c.tau)
            actor_elem = actor_elem.detach()
        else:  # the latest actor's per-sample loss on this batch, for the priorities only
            with torch.no_grad():
                actor_elem = -self.critic.q1(b.x, b.z, self._policy(self.actor, b.x, b.z))
                actor_loss = (b.weights * actor_elem).mean()

        priorities = td1.detach().abs() + c.lambda_actor_prio * actor_elem**2
        metrics = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "q1": q1.mean(),
            "expl_sigma": self.exploration_sigma,
        }
        return self._finish(metrics, priorities)
