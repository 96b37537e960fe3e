"""What the agent is rewarded with: one small object per kind (a variant's ``reward``).

The trainer calls the kind on each step of an n-step window of stored transitions,
``reward(r, h_s, h_next, log_q) -> (reward, shaping term or None)``::

    env            r                                                   rlfd, se-nrs
    shaped         r + F,  F = min(scale * clip(h(s') - h(s), -c, c), 0)   se, se-nu (Eq. 5, bounded)
    discriminator  f - log q(a|s),  f = h(s') - h(s)                   gan-gcl (AIRL; no env reward)

``h`` is the SE-Net's potential of a state and ``log q`` the agent's log-probability of the stored
action; the trainer computes them only for a kind that ``needs_h`` / ``needs_log_q``. While the
agent pretrains on the demonstrations alone the SE-Net has seen no rollout: the trainer then uses
the kind's ``before_shaping`` reward.
"""

from __future__ import annotations

import torch

from serlfd_cli.explain.discriminator import airl_reward
from serlfd_cli.explain.shaping import ShapingConfig, shaping_term


class EnvReward:
    """The environment's reward, unchanged."""

    needs_h = needs_log_q = False
    shaping: ShapingConfig | None = None

    @property
    def before_shaping(self) -> EnvReward:
        return self

    def __call__(self, r: torch.Tensor, h_s=None, h_next=None, log_q=None):
        return r, None


class ShapedReward(EnvReward):
    """The environment's reward plus the SE-Net's bounded shaping term."""

    needs_h = True

    def __init__(self, shaping: ShapingConfig):
        self.shaping = shaping

    @property
    def before_shaping(self) -> EnvReward:
        return EnvReward()

    def __call__(self, r: torch.Tensor, h_s, h_next, log_q=None):
        term = shaping_term(h_s, h_next, self.shaping)
        return r + term, term


class DiscriminatorReward(EnvReward):
    """SA-GAN-GCL's reward: the discriminator's logit, no environment reward."""

    needs_h = needs_log_q = True

    def __call__(self, r: torch.Tensor, h_s, h_next, log_q):
        return airl_reward(h_next - h_s, log_q), None


def agent_reward(kind: str, shaping: ShapingConfig) -> EnvReward:
    """The reward object of a variant's ``reward`` (``"env"``, ``"shaped"``, ``"discriminator"``)."""
    if kind == "shaped":
        return ShapedReward(shaping)
    return {"env": EnvReward, "discriminator": DiscriminatorReward}[kind]()
