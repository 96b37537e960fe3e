"""What the agent is rewarded with: one small object per kind (a variant's ``reward``).

The trainer calls the kind on each step of an n-step window of stored transitions,
``reward(r, h_s, h_next, log_q) -> (reward, shaping term or None)``::

    env            r                                                   rlfd, se-nrs
    shaped         r + F,  F = min(scale * clip(h(s') - h(s), -c, c), 0)   se, se-nu (Eq. 5, bounded)
    discriminator  f - log q(a|s),  f = h(s') - h(s)                   gan-gcl-potential (no env r)
    airl           r^(s,a) - log q(a|s)                              gan-gcl (Eq. 2; no env reward)

``h`` is the SE-Net's potential of a state, ``r^`` SA-GAN-GCL's learned reward
(``explain/airl.py``) and ``log q`` the agent's log-probability of the stored action; the
trainer computes them only for a kind that ``needs_h`` / ``needs_rhat`` / ``needs_log_q``. While the
agent pretrains on the demonstrations alone the SE-Net has seen no rollout: the trainer then uses
the kind's ``before_shaping`` reward.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from serlfd_cli.errors import SerlfdError, unknown_choice
from serlfd_cli.explain.discriminator import airl_reward
from serlfd_cli.explain.shaping import ShapingConfig, shaping_term


class EnvReward:
    """The environment's reward, unchanged."""

    needs_h = needs_log_q = needs_rhat = False
    shaping: ShapingConfig | None = None

    @property
    def before_shaping(self) -> EnvReward:
        return self

    def __call__(self, r: torch.Tensor, h_s=None, h_next=None, log_q=None, rhat=None):
        return r, None


class ShapedReward(EnvReward):
    """The environment's reward plus the SE-Net's bounded shaping term."""

    needs_h = True

    def __init__(self, shaping: ShapingConfig):
        self.shaping = shaping

    @property
    def before_shaping(self) -> EnvReward:
        return EnvReward()

    def __call__(self, r: torch.Tensor, h_s, h_next, log_q=None, rhat=None):
        term = shaping_term(h_s, h_next, self.shaping)
        return r + term, term


class DiscriminatorReward(EnvReward):
    """gan-gcl-potential's reward: the SE-Net discriminator's logit, no environment reward."""

    needs_h = needs_log_q = True

    def __call__(self, r: torch.Tensor, h_s, h_next, log_q, rhat=None):
        return airl_reward(h_next - h_s, log_q), None


class LearnedReward(EnvReward):
    """SA-GAN-GCL's reward (Eq. 2): the learned r^(s, a) minus log q(a|s), no environment reward."""

    needs_log_q = needs_rhat = True

    def __call__(self, r: torch.Tensor, h_s, h_next, log_q, rhat):
        return rhat - log_q, None


# A variant's ``reward`` names one of these: the kind's class, built with the recipe's shaping
# settings. ``register_reward`` adds a kind from outside the package (tests/test_new_variant.py).
REWARDS: dict[str, Callable[[ShapingConfig], EnvReward]] = {}


def register_reward(kind: str, build: Callable[[ShapingConfig], EnvReward]) -> None:
    if kind in REWARDS:
        raise ValueError(f"reward kind {kind!r} is already registered")
    REWARDS[kind] = build


def unregister_reward(kind: str) -> None:
    REWARDS.pop(kind, None)


def agent_reward(kind: str, shaping: ShapingConfig) -> EnvReward:
    """The reward object of a variant's ``reward`` (a kind of ``REWARDS``)."""
    if kind not in REWARDS:
        raise SerlfdError(unknown_choice("reward kind", kind, REWARDS), field="variant.reward")
    return REWARDS[kind](shaping)


register_reward("env", lambda shaping: EnvReward())
register_reward("shaped", ShapedReward)
register_reward("discriminator", lambda shaping: DiscriminatorReward())
register_reward("airl", lambda shaping: LearnedReward())
