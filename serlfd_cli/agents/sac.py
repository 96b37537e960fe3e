"""SACfD: soft actor-critic (Haarnoja et al. 2018, with automatic entropy tuning) from demonstrations.

The update follows SAC as in the paper and Stable-Baselines3's ``sac.py`` ``train()``: twin Q
critics with Polyak-averaged targets, a squashed-Gaussian actor, the entropy coefficient alpha
tuned towards the target entropy -|A|. From the authors' SACfD: a 1-step and an
n-step soft TD loss (weight ``lambda_nstep``), PER importance weights, Adam weight decay, delayed
actor / target updates; new priorities are the 1-step TD errors.

``log_q`` is the log-density of the *stored* action under the current policy, with the tanh (and
action-scale) change of variables; the authors' code evaluated a freshly sampled action instead
(a bug of the authors' code), which this does not copy. The squashed Gaussian has no density *at* the bounds
(atanh(+-1) is infinite) and keyboard demonstrations are exactly +-1, so a stored action is first
clipped ``log_q_epsilon`` inside them, then evaluated in float64 in the stable form

.. math::

    \\log q(a|s) = \\sum_i \\log \\mathcal N(\\operatorname{atanh} a_i; \\mu_i, \\sigma_i)
                 - \\log(1 - a_i^2) - \\log \\text{scale}_i,
    \\qquad \\operatorname{atanh} a = \\tfrac12(\\operatorname{log1p} a - \\operatorname{log1p}(-a)),
    \\quad \\log(1 - a^2) = \\operatorname{log1p}(a) + \\operatorname{log1p}(-a).

With ``log_q_epsilon = 1e-6`` (the first build) a +-1 action scored about -17 at the initial
policy against -3.5 inside, and the discriminator's logit was all -log q.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gymnasium
import numpy as np
import torch
from pydantic import Field, PositiveInt
from torch import nn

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
from serlfd_cli.agents.networks import SquashedGaussianActor, TwinCritic, init_from_generator


def squashed_gaussian_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, a: torch.Tensor
) -> torch.Tensor:
    """log density of ``a = tanh(u)``, ``u ~ N(mean, exp(log_std))``, for ``|a| < 1``, summed over
    the last axis; stable up to the bounds (log1p forms, see the module docstring)."""
    log1p_a, log1m_a = torch.log1p(a), torch.log1p(-a)
    u = 0.5 * (log1p_a - log1m_a)
    gauss = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    return (gauss - (log1p_a + log1m_a)).sum(dim=-1)


class SACConfig(AgentConfig):
    """SACfD hyperparameters; defaults are the paper's hyperparameter table, else the authors' code."""

    default_overrides = {"tau": 5e-3}

    lr_actor: float = Field(3e-4, gt=0, description="Adam learning rate of the actor.")
    lr_critic: float = Field(3e-4, gt=0, description="Adam learning rate of the twin critics.")
    lr_alpha: float = Field(
        3e-4, gt=0, description="Adam learning rate of log(alpha) (automatic entropy tuning)."
    )
    hidden: tuple[PositiveInt, ...] = Field(
        (256, 256), description="Hidden layer sizes of the actor and of each critic (ReLU MLPs)."
    )
    policy_delay: int = Field(
        2,
        ge=1,
        description="The actor, alpha and the target critics are updated once every this many critic updates (the authors' DELAYED_UPDATE).",
    )
    auto_entropy: bool = Field(
        True,
        description="Tune alpha automatically towards target_entropy; if false alpha stays at init_alpha.",
    )
    target_entropy: float | None = Field(
        None,
        description="Target entropy of the policy; unset means -|A| (minus the action dimension).",
    )
    init_alpha: float = Field(1.0, gt=0, description="Initial entropy coefficient alpha.")
    log_q_epsilon: float = Field(
        1e-3,
        gt=0,
        lt=1,
        description="Stored actions are clipped this far inside the bounds before their density "
        "q(a|s) is taken for the discriminator (the squashed Gaussian has none at +-1); "
        "1e-6 was the first build's choice.",
    )
    log_q_min: float | None = Field(
        None,
        description="Lower bound of the discriminator's log q(a|s) of a stored action; null: none "
        "(the paper). As the policy narrows, stored actions far from its mean get a log q of "
        "hundreds below zero and -log q swamps the logit (issue 16); SACfD never evaluates q.",
    )
    log_std_min: float = Field(
        -20.0, description="Lower clamp of the actor's log standard deviation."
    )
    log_std_max: float = Field(
        2.0, description="Upper clamp of the actor's log standard deviation."
    )


class _LogAlpha(nn.Module):
    def __init__(self, init_alpha: float):
        super().__init__()
        self.value = nn.Parameter(torch.tensor(math.log(init_alpha), dtype=torch.float32))


class SACfD(AgentBase):
    """SACfD agent; see the module docstring. ``update`` is one critic step."""

    _counters = ("n_updates",)

    def __init__(
        self,
        config: SACConfig,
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
            SquashedGaussianActor(
                x_shape, z_dim, action_dim, c.hidden, c.log_std_min, c.log_std_max
            ),
            generator,
        )
        self.critic = init_from_generator(
            TwinCritic(x_shape, z_dim, action_dim, c.hidden), generator
        )
        self.critic_target = frozen_copy(self.critic)
        self.log_alpha = _LogAlpha(c.init_alpha)
        self.target_entropy = float(-action_dim if c.target_entropy is None else c.target_entropy)
        self.actor_opt = make_adam(self.actor.parameters(), c.lr_actor, c.weight_decay)
        self.critic_opt = make_adam(self.critic.parameters(), c.lr_critic, c.weight_decay)
        self.alpha_opt = make_adam(self.log_alpha.parameters(), c.lr_alpha)
        self._nets = {
            "actor": self.actor,
            "critic": self.critic,
            "critic_target": self.critic_target,
            "log_alpha": self.log_alpha,
        }
        self._optims = {"actor": self.actor_opt, "critic": self.critic_opt, "alpha": self.alpha_opt}
        low, high = (
            np.asarray(action_space.low, np.float32),
            np.asarray(action_space.high, np.float32),
        )
        self._scale_np, self._bias_np = (high - low) / 2, (high + low) / 2
        self.n_updates = 0
        # (actor_loss, entropy) of the latest actor step, reported on the steps between
        self._last_actor = (torch.zeros(()), torch.zeros(()))
        self._setup_rng(device, generator)
        self.to(self.device)

    def _move_extra(self, device: torch.device) -> None:
        self.scale = torch.as_tensor(self._scale_np, device=device)
        self.bias = torch.as_tensor(self._bias_np, device=device)
        self.log_scale_sum = torch.log(self.scale).sum()
        self._last_actor = tuple(t.to(device) for t in self._last_actor)
        # parameter lists for the Polyak update and the actor loss (parameters() walks modules)
        self._params = {k: list(m.parameters()) for k, m in self._nets.items()}

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.value.exp().detach()

    def _sample(self, x: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(action in the Box, its log-density in Box units)."""
        a, logp = self.actor.sample(x, z, self.gen)
        return a * self.scale + self.bias, logp - self.log_scale_sum

    @torch.no_grad()
    def act(self, x: np.ndarray, z: np.ndarray, explore: bool) -> np.ndarray:
        xt, zt = self._tensor(x), self._tensor(z)
        if explore:
            a, _ = self._sample(xt, zt)
        else:
            a = torch.tanh(self.actor(xt, zt)[0]) * self.scale + self.bias
        return a[0].cpu().numpy()

    def stored_unit_action(self, a: torch.Tensor) -> torch.Tensor:
        """A stored action in the squashing's (-1, 1) units, float64, clipped ``log_q_epsilon``
        inside the bounds: what ``log_q`` evaluates."""
        bound = 1.0 - self.config.log_q_epsilon
        return ((a.double() - self.bias.double()) / self.scale.double()).clamp(-bound, bound)

    @torch.no_grad()
    def log_q(self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """log pi(a|s) of the stored action a, clipped ``log_q_epsilon`` inside the bounds (see
        the module docstring), computed in float64; at least ``log_q_min`` when that is set."""
        mean, log_std = (t.double() for t in self.actor(x, z))
        a_unit = self.stored_unit_action(a)
        log_q = squashed_gaussian_log_prob(mean, log_std, a_unit).float() - self.log_scale_sum
        floor = self.config.log_q_min
        return log_q if floor is None else log_q.clamp_min(floor)

    @torch.no_grad()
    def _target(
        self,
        r: torch.Tensor,
        x: torch.Tensor,
        z: torch.Tensor,
        done: torch.Tensor,
        discount: torch.Tensor | float,
        alpha: torch.Tensor,
    ) -> torch.Tensor:
        """r + discount * (1 - done) * (min_i Q_i'(s', a') - alpha log pi(a'|s')), a' ~ pi(s')."""
        a_next, logp_next = self._sample(x, z)
        q1, q2 = self.critic_target(x, z, a_next)
        return r + discount * (1.0 - done) * (torch.min(q1, q2) - alpha * logp_next)

    def update(self, batch: AgentBatch) -> tuple[dict[str, float], np.ndarray]:
        c, b = self.config, batch
        self.n_updates += 1
        alpha = self.alpha
        # 1-step and n-step targets in one batched forward of the actor and the target critics
        y1, yn = one_and_n_step_targets(self._target, b, alpha)

        q1, q2 = self.critic(b.x, b.z, b.a)
        td1 = q1 - y1
        critic_elem = td1**2 + (q2 - y1) ** 2 + c.lambda_nstep * ((q1 - yn) ** 2 + (q2 - yn) ** 2)
        critic_loss = (b.weights * critic_elem).mean()
        zero_grads(self.critic_opt)
        critic_loss.backward()
        clip_grads(self.critic, c.grad_clip)
        adam_step(self.critic_opt)

        metrics: dict[str, torch.Tensor | float] = {"critic_loss": critic_loss, "q1": q1.mean()}
        if self.n_updates % c.policy_delay == 0:
            # the critics' weights get no gradient from the actor loss (it would be discarded)
            with no_param_grads(self._params["critic"]):
                a_pi, logp = self._sample(b.x, b.z)
                q_pi = torch.min(*self.critic(b.x, b.z, a_pi))
                actor_loss = (b.weights * (alpha * logp - q_pi)).mean()
                zero_grads(self.actor_opt)
                actor_loss.backward()
            clip_grads(self.actor, c.grad_clip)
            adam_step(self.actor_opt)
            if c.auto_entropy:
                alpha_loss = -(self.log_alpha.value * (logp.detach() + self.target_entropy)).mean()
                zero_grads(self.alpha_opt)
                alpha_loss.backward()
                adam_step(self.alpha_opt)
            polyak_update(self._params["critic"], self._params["critic_target"], c.tau)
            self._last_actor = (actor_loss.detach(), -logp.detach().mean())
        metrics["actor_loss"], metrics["entropy"] = self._last_actor
        metrics["alpha"] = alpha
        return self._finish(metrics, td1.detach().abs())
