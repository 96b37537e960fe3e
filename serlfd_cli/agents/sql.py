"""SQLfD: soft Q-learning (Haarnoja et al. 2017, discrete form) with DQfD's demonstration losses.

Soft values V(s) = alpha * logsumexp(Q(s, .) / alpha); soft TD targets r + gamma (1 - done) V'(s')
from a Polyak-averaged target network, for the 1-step and the n-step transition (weight
``lambda_nstep``); DQfD's large-margin loss (Hester et al. 2018) on demonstration samples,
max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E), with a weight that decays over episodes.
The policy is softmax(Q / alpha); alpha anneals from 0.1 to 0.01 over episodes. Both schedules
are multiplicative per ``end_episode()`` call, as in the authors' SQLfD.

Note: the authors' code computed V with a probability-weighted variant of logsumexp; this uses the
soft value as the authors' code computes it.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field, PositiveInt, model_validator

from serlfd_cli.agents.base import (
    AgentBase,
    AgentBatch,
    AgentConfig,
    clip_grads,
    frozen_copy,
    make_adam,
    one_and_n_step_targets,
    polyak_update,
)
from serlfd_cli.agents.networks import (
    CNN_CHANNELS,
    CNN_KERNELS,
    CNN_STRIDES,
    QNetwork,
    init_from_generator,
)


class SQLConfig(AgentConfig):
    """SQLfD hyperparameters; defaults are the paper's hyperparameter table, else the authors' code."""

    default_overrides = {"weight_decay": 1e-6}

    channels: tuple[PositiveInt, ...] = Field(
        CNN_CHANNELS, description="CNN output channels per conv layer (frames only)."
    )
    kernels: tuple[PositiveInt, ...] = Field(
        CNN_KERNELS, description="CNN kernel sizes per conv layer."
    )
    strides: tuple[PositiveInt, ...] = Field(CNN_STRIDES, description="CNN strides per conv layer.")
    hidden: tuple[PositiveInt, ...] = Field(
        (512, 512),
        description="Hidden layer sizes of the MLP after the CNN (p and u are concatenated to its input).",
    )
    lr: float = Field(1e-4, gt=0, description="Adam learning rate of the Q network.")
    adam_eps: float = Field(1e-6, gt=0, description="Adam epsilon (the authors' 1e-6).")
    target_update_interval: int = Field(
        1, ge=1, description="The target network is averaged once every this many updates."
    )
    alpha: float = Field(
        0.1,
        gt=0,
        description="Initial entropy temperature alpha of the soft values and of the Boltzmann policy.",
    )
    alpha_final: float = Field(0.01, gt=0, description="Lower bound alpha anneals to.")
    alpha_decay: float = Field(
        0.995,
        gt=0,
        le=1,
        description="alpha <- max(alpha_final, alpha * alpha_decay) at every end_episode().",
    )
    margin: float = Field(
        0.8, ge=0, description="DQfD large-margin value for non-demonstrated actions."
    )
    margin_weight: float = Field(
        1.0, ge=0, description="Initial weight of the large-margin loss (the authors' lambda2)."
    )
    margin_weight_final: float = Field(
        1e-4, ge=0, description="Lower bound the margin-loss weight decays to."
    )
    margin_weight_decay: float = Field(
        0.99,
        gt=0,
        le=1,
        description="margin_weight <- max(final, margin_weight * decay) at every end_episode().",
    )

    @model_validator(mode="after")
    def _one_entry_per_conv_layer(self) -> SQLConfig:
        if not (len(self.channels) == len(self.kernels) == len(self.strides)):
            raise ValueError(
                "channels, kernels and strides must have the same length (one per conv layer)"
            )
        return self


class SQLfD(AgentBase):
    """SQLfD agent; see the module docstring. Actions are ints in [0, n_actions)."""

    _counters = ("n_updates", "n_episodes", "alpha", "margin_weight")

    def __init__(
        self,
        config: SQLConfig,
        x_shape: Sequence[int],
        z_dim: int,
        action_space: gymnasium.spaces.Discrete,
        device: str | torch.device,
        generator: torch.Generator,
    ):
        self.config = c = config
        n_actions = int(action_space.n)
        self.x_shape, self.z_dim, self.n_actions = tuple(x_shape), int(z_dim), int(n_actions)
        self.q = init_from_generator(
            QNetwork(x_shape, z_dim, n_actions, c.hidden, c.channels, c.kernels, c.strides),
            generator,
        )
        self.q_target = frozen_copy(self.q)
        self.opt = make_adam(self.q.parameters(), c.lr, c.weight_decay, eps=c.adam_eps)
        self._nets = {"q": self.q, "q_target": self.q_target}
        self._optims = {"q": self.opt}
        self.n_updates = 0
        self.n_episodes = 0
        self.alpha = float(c.alpha)
        self.margin_weight = float(c.margin_weight)
        self._setup_rng(device, generator)
        self.to(self.device)

    def end_episode(self) -> None:
        c = self.config
        self.n_episodes += 1
        self.alpha = max(c.alpha_final, self.alpha * c.alpha_decay)
        self.margin_weight = max(c.margin_weight_final, self.margin_weight * c.margin_weight_decay)

    @torch.no_grad()
    def act(self, x: np.ndarray, z: np.ndarray, explore: bool) -> int:
        q = self.q(self._tensor(x), self._tensor(z))[0]
        if explore:
            probs = torch.softmax(q / self.alpha, dim=-1)
            return int(torch.multinomial(probs, 1, generator=self.gen).item())
        return int(q.argmax().item())

    @torch.no_grad()
    def log_q(self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """log softmax(Q(s, .) / alpha)[a] of the stored action."""
        logp = F.log_softmax(self.q(x, z) / self.alpha, dim=-1)
        return logp.gather(1, a.long().reshape(-1, 1)).squeeze(1)

    @torch.no_grad()
    def _target(
        self,
        r: torch.Tensor,
        x: torch.Tensor,
        z: torch.Tensor,
        done: torch.Tensor,
        discount: torch.Tensor | float,
    ) -> torch.Tensor:
        """r + discount * (1 - done) * alpha * logsumexp(Q'(s', .) / alpha)."""
        v = self.alpha * torch.logsumexp(self.q_target(x, z) / self.alpha, dim=-1)
        return r + discount * (1.0 - done) * v

    def update(self, batch: AgentBatch) -> tuple[dict[str, float], np.ndarray]:
        c, b = self.config, batch
        self.n_updates += 1
        # 1-step and n-step targets in one batched forward of the target network
        y1, yn = one_and_n_step_targets(self._target, b)

        q_all = self.q(b.x, b.z)
        a = b.a.long().reshape(-1, 1)
        q_a = q_all.gather(1, a).squeeze(1)
        td1 = q_a - y1
        td_loss = (b.weights * (td1**2 + c.lambda_nstep * (q_a - yn) ** 2)).mean()
        # DQfD large margin: l(a_E, a) = margin for a != a_E, 0 for a = a_E (demo samples only).
        margins = torch.full_like(q_all, c.margin).scatter_(1, a, 0.0)
        margin_elem = (q_all + margins).max(dim=1).values - q_a
        margin_loss = (b.is_demo.float() * margin_elem).mean()
        loss = td_loss + self.margin_weight * margin_loss

        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        clip_grads(self.q, c.grad_clip)
        self.opt.step()
        if self.n_updates % c.target_update_interval == 0:
            polyak_update(self.q, self.q_target, c.tau)

        metrics = {
            "critic_loss": td_loss,
            "margin_loss": margin_loss,
            "q": q_a.mean(),
            "alpha": self.alpha,
            "margin_weight": self.margin_weight,
        }
        return self._finish(metrics, td1.detach().abs())


def check_fits(config: SQLConfig, domain) -> None:
    """The CNN must fit the domain's frames (a vector state takes no CNN)."""
    if domain.state_shape is None or len(domain.state_shape) != 3:
        return
    _, h, w = domain.state_shape
    for i, (k, s) in enumerate(zip(config.kernels, config.strides, strict=True)):
        h, w = (h - k) // s + 1, (w - k) // s + 1
        if h < 1 or w < 1:
            raise ValueError(
                f"sql.kernels/sql.strides: conv layer {i + 1} (kernel {k}, stride {s}) does not "
                f"fit the {domain.state_shape[1]} x {domain.state_shape[2]} {domain.title} frames"
            )
