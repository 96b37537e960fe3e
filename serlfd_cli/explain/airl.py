"""SA-GAN-GCL, the imitation baseline of the paper's Fig. 3 (Eq. 2; Fu et al. 2018, "AIRL").

The discriminator tells the demonstrations (label 1) from the agent's own samples (label 0):

.. math::

    D_\\theta(s, a) = \\frac{\\exp \\hat r_\\theta(s, a)}{\\exp \\hat r_\\theta(s, a) + q(a \\mid s)}
    \\quad\\Longleftrightarrow\\quad
    \\operatorname{logit} D_\\theta = \\hat r_\\theta(s, a) - \\log q(a \\mid s)

trained with the binary cross-entropy of Eq. 1 on state-action pairs. The agent gets no
environment reward; it maximises ``log D - log(1 - D) = r^_theta(s, a) - log q(a|s)``, the
logit, recomputed with the current ``r^_theta`` and ``q`` whenever a batch is drawn.

Where the paper is silent, this is what was chosen:

* ``r^_theta(s, a)`` is a network of the agent's own inputs ``<s, p>`` and the action (one-hot
  for a discrete one): the SE-Net's trunk (an MLP, or the frame CNN then an MLP) with
  ``senet.hidden`` widths and one output. It is trained like the SE-Net (``senet.lr``,
  ``senet.batch_size`` per class, ``senet.updates_per_episode``, ``senet.grad_clip``), so both
  discriminators get the same budget.
* ``q(a|s)`` of one of the agent's own steps is the density of the policy that sampled it, at
  the moment it did (the agent's ``behaviour_log_density``, kept with the step in the replay): for
  TD3 the clipped Gaussian around ``pi(s)`` with the exploration noise's std of that step, for
  SAC and SQL their own policies, for the random rollouts the uniform density. Evaluating the
  current policy instead would score every older action by its distance to today's ``pi(s)``:
  with TD3's std of 0.1 (0.005 after 100 episodes) ``-log q`` reached several hundred, and the
  discriminator's loss stayed at 100 times chance. A demonstration's q is unknown (a person
  chose it); it takes ``log q_mean``, the mean log q of the agent's own steps in the same batch,
  so that demonstrations and agent steps differ by ``r^_theta`` and by how far an agent step's
  density lies from that mean. q is an input of the discriminator, never trained.
* **Absorbing states** (Kostrikov et al. 2019, "DAC"). An episode that *terminates* (success, or
  an object off the table) moves to an absorbing state ``s_a`` that it never leaves, instead of
  ending the return. Its reward ``r_a = r^_theta(s_a) - log q_a`` is learned like any other:
  after every terminal transition the discriminator also sees one absorbing row of the same
  class, and the agent's TD target of a terminal transition bootstraps
  ``V_a = r_a / (1 - gamma)`` instead of 0. ``log q_a = log q_mean``: the offset that ``-log q``
  adds to an agent step on average. A constant ``c`` added to every reward then raises the value of every state
  by ``c / (1 - gamma)``, ended or not, so it can be neither a bonus for staying alive nor one
  for ending the episode (a truncated episode, at the step limit, still bootstraps its next
  state as before).

The earlier form, with the SE-Net's potential difference ``f = h(s') - h(s)`` in place of
``r^_theta``, no absorbing state and TD3's constant q, stays runnable as ``gan-gcl-potential``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from serlfd_cli.explain.discriminator import LARGE_LOGIT, auc, gradient_step, se_loss
from serlfd_cli.explain.senet import (
    CONV_LAYERS,
    SENetConfig,
    conv_output_hw,
    frame_encoder,
    in_encoder_layout,
    init_from_generator_,
    mlp,
)


class StateActionReward(nn.Module):
    """``r^_theta(s, a)``: ``(x, p, a, absorbing) -> (B,)``.

    Args:
        x_shape: one raw state, ``(d,)`` or ``(C, H, W)`` uint8 frames (scaled by 1/255 here).
        n_predicates: the length of ``p``.
        n_actions: the action's dimension, or the number of discrete actions (one-hot).
        discrete: the action is an index.
        hidden: the MLP's widths.
        generator: the run's torch generator; all initial weights come from it.
    """

    def __init__(
        self,
        x_shape: Sequence[int],
        n_predicates: int,
        n_actions: int,
        discrete: bool,
        hidden: Sequence[int],
        generator: torch.Generator,
    ):
        super().__init__()
        self.x_shape = tuple(int(n) for n in x_shape)
        self.n_predicates, self.n_actions, self.discrete = n_predicates, n_actions, discrete
        if len(self.x_shape) == 3:
            self.encoder: nn.Module = frame_encoder(self.x_shape[0])
            height, width = conv_output_hw(*self.x_shape[1:])
            features = CONV_LAYERS[-1][0] * height * width
        elif len(self.x_shape) == 1:
            self.encoder = nn.Identity()
            features = self.x_shape[0]
        else:
            raise ValueError(f"x_shape must be (d,) or (C, H, W), got {self.x_shape}")
        self.head = mlp(features + n_predicates + n_actions + 1, hidden, 1)
        init_from_generator_(self, generator)

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        if len(self.x_shape) == 3:
            return self.encoder(in_encoder_layout(x, self.encoder).to(torch.float32) / 255.0)
        return x.float()

    def forward(
        self, x: torch.Tensor, p: torch.Tensor, a: torch.Tensor, absorbing: torch.Tensor
    ) -> torch.Tensor:
        if self.discrete:
            a = F.one_hot(a.long().reshape(-1), self.n_actions).float()
        inputs = [self._features(x), p.float(), a.float().reshape(len(x), -1)]
        return self.head(torch.cat(inputs + [absorbing.float().reshape(-1, 1)], dim=1)).squeeze(1)


class StateActionDiscriminator:
    """``r^_theta`` inside its discriminator (module docstring), with its Adam optimiser."""

    def __init__(
        self,
        x_shape: Sequence[int],
        n_predicates: int,
        n_actions: int,
        discrete: bool,
        config: SENetConfig,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
    ):
        self.config, self.device = config, torch.device(device)
        self.x_shape = tuple(x_shape)
        self.net = StateActionReward(
            x_shape, n_predicates, n_actions, discrete, config.hidden, generator
        ).to(self.device)
        self.optimizer = torch.optim.Adam(
            self.net.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        # the absorbing state's input: zeros, with the absorbing flag set
        self._a_shape = () if discrete else (n_actions,)
        self._absorbing_input = (
            torch.zeros(1, *self.x_shape, device=self.device),
            torch.zeros(1, n_predicates, device=self.device),
            torch.zeros(1, *self._a_shape, device=self.device),
            torch.ones(1, device=self.device),
        )

    def _rhat(self, x: torch.Tensor, p: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(x, p, a, torch.zeros(len(x), device=self.device))

    def _rhat_absorbing(self) -> torch.Tensor:
        return self.net(*self._absorbing_input)[0]

    @torch.no_grad()
    def rhat(self, x: torch.Tensor, p: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``r^_theta(s, a)`` of a batch of stored steps, without gradient."""
        return self._rhat(x, p, a)

    @torch.no_grad()
    def absorbing_value(self, log_q_absorbing: torch.Tensor | float, gamma: float) -> torch.Tensor:
        """``V_a = (r^_theta(s_a) - log q_a) / (1 - gamma)``: what a terminal transition bootstraps."""
        return (self._rhat_absorbing() - log_q_absorbing) / (1.0 - gamma)

    def _class_logits(
        self, b: Mapping[str, torch.Tensor], log_q: torch.Tensor, log_q_absorbing: torch.Tensor
    ) -> torch.Tensor:
        """The logits of a batch's rows, then one absorbing row per terminal transition."""
        logits = self._rhat(b["x"], b["p"], b["a"]) - log_q
        n_end = int(b["terminated"].sum())
        if n_end == 0:
            return logits
        absorbing = (self._rhat_absorbing() - log_q_absorbing).expand(n_end)
        return torch.cat([logits, absorbing])

    def _logits(self, demo: Mapping, agent: Mapping):
        lq_agent = agent["log_q"].float()
        lq_mean = lq_agent.mean()
        lq_demo = lq_mean.expand(len(demo["x"]))
        logit_demo = self._class_logits(demo, lq_demo, lq_mean)
        logit_agent = self._class_logits(agent, lq_agent, lq_mean)
        return logit_demo, logit_agent, lq_agent, lq_mean

    def update(self, demo: Mapping, agent: Mapping) -> dict[str, float]:
        """One gradient step of Eq. 1 on a batch of demonstration steps against the agent's.

        Batches are dicts of tensors ``x, p, a, terminated``, and the agent's ``log_q``. The
        metrics take the SE-Net's names (``se_loss``, ``se_logit_success`` for the
        demonstrations, ``se_logit_failure`` for the agent) so the discriminator tables read both
        kinds."""
        logit_demo, logit_agent, log_q, lq_absorbing = self._logits(demo, agent)
        out = se_loss(logit_demo, logit_agent)
        grad_norm = gradient_step(out.loss, self.optimizer, self.net, self.config.grad_clip)
        if grad_norm is None:
            return {"se_skipped": 1.0, "se_nonfinite": 1.0}
        logits = torch.cat([logit_demo, logit_agent]).detach()
        return {
            "se_loss": out.loss.item(),
            "se_acc": out.acc,
            "se_acc_success": out.acc_success,
            "se_acc_failure": out.acc_failure,
            "se_auc": auc(logit_demo.detach(), logit_agent.detach()),
            "se_logit_success": logit_demo.mean().item(),
            "se_logit_failure": logit_agent.mean().item(),
            "se_grad_norm": float(grad_norm),
            "se_logit_large_share": float((logits.abs() > LARGE_LOGIT).float().mean()),
            "se_log_q_min": float(log_q.min()),
            "se_log_q_max": float(log_q.max()),
            "gan_log_q_absorbing": float(lq_absorbing),
            "gan_rhat_absorbing": float(self._rhat_absorbing().detach()),
        }

    def state_dict(self) -> dict[str, Any]:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        # a deep copy: torch's optimiser would otherwise share the moment tensors of a live state
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
