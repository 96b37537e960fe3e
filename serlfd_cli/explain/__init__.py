"""Self-explanations: the SE-Net, the shaping potential and the discriminator that trains them."""

from serlfd_cli.explain.discriminator import (
    SEBatch,
    SelfExplainer,
    SELoss,
    airl_reward,
    as_batch,
    discriminator_logit,
    reward_estimate,
    se_loss,
)
from serlfd_cli.explain.senet import SENet, SENetConfig
from serlfd_cli.explain.shaping import ShapingConfig, potential, shaped_reward, shaping_term

__all__ = [
    "SEBatch",
    "SELoss",
    "SENet",
    "SENetConfig",
    "SelfExplainer",
    "ShapingConfig",
    "airl_reward",
    "as_batch",
    "discriminator_logit",
    "potential",
    "reward_estimate",
    "se_loss",
    "shaped_reward",
    "shaping_term",
]
