"""The five variants of the ablation as data (SPEC section 3).

| name    | label            | agent state | agent reward                          | SE-Net trained as       |
|---------|------------------|-------------|---------------------------------------|-------------------------|
| rlfd    | {agent}fD        | <s,p>       | env r                                 | (none)                  |
| se      | {agent}fD+SE     | <s,p,u>     | shaped r^ (Eq. 5, bounded)            | success vs failure      |
| se-nu   | {agent}fD+SE+nu  | <s,p>       | shaped r^                             | success vs failure      |
| se-nrs  | {agent}fD+SE+nrs | <s,p,u>     | env r                                 | success vs failure      |
| gan-gcl | SA-GAN-GCL+{agent} | <s,p>     | discriminator f - log q (no env r)    | demos vs agent samples  |

Every +SE variant trains its SE-Net the same way (the outcome discriminator); ``se-nrs`` still trains
it, for the ``u`` in its state, but does not shape. Labels follow the paper's figure; colours were read
off it (blue, red, magenta, aquamarine, gold).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from serlfd_cli.errors import SerlfdError

Reward = Literal["env", "shaped", "discriminator"]


@dataclass(frozen=True)
class Variant:
    """One column of the ablation.

    Attributes:
        name: the CLI / recipe name (``--variant``).
        label: legend template; ``{agent}`` becomes TD3, SAC or SQL (see ``label_for``).
        colour: the curve's colour in every figure (hex).
        uses_se: an SE-Net is trained (as the outcome discriminator for +SE variants, as the
            demonstration-vs-agent discriminator for SA-GAN-GCL).
        utilities_in_state: the agent sees ``<s,p,u>`` rather than ``<s,p>``
            (``serlfd_cli.explain.state``).
        reward: what the agent maximises: ``"env"`` (r), ``"shaped"`` (r plus the bounded shaping
            term) or ``"discriminator"`` (the AIRL reward f - log q, no environment reward).
    """

    name: str
    label: str
    colour: str
    uses_se: bool
    utilities_in_state: bool
    reward: Reward

    @property
    def se_mode(self) -> Literal["outcome", "imitation"] | None:
        """The ``SelfExplainer`` mode this variant trains, or None without an SE-Net."""
        if not self.uses_se:
            return None
        return "imitation" if self.reward == "discriminator" else "outcome"

    @property
    def state(self) -> str:
        """``"<s,p,u>"`` or ``"<s,p>"``."""
        return "<s,p,u>" if self.utilities_in_state else "<s,p>"

    def label_for(self, agent: str) -> str:
        """The legend label for an agent name (``"td3"`` gives ``"TD3fD+SE"``)."""
        from serlfd_cli.agents import AGENTS

        spec = AGENTS.get(agent.lower())
        return self.label.format(agent=spec.label if spec is not None else agent.upper())


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            "rlfd", "{agent}fD", "#5488DD", uses_se=False, utilities_in_state=False, reward="env"
        ),
        Variant(
            "se", "{agent}fD+SE", "#DA4D4D", uses_se=True, utilities_in_state=True, reward="shaped"
        ),
        Variant(
            "se-nu",
            "{agent}fD+SE+nu",
            "#C566C7",
            uses_se=True,
            utilities_in_state=False,
            reward="shaped",
        ),
        Variant(
            "se-nrs",
            "{agent}fD+SE+nrs",
            "#88CEBF",
            uses_se=True,
            utilities_in_state=True,
            reward="env",
        ),
        Variant(
            "gan-gcl",
            "SA-GAN-GCL+{agent}",
            "#EDB732",
            uses_se=True,
            utilities_in_state=False,
            reward="discriminator",
        ),
    )
}


def get_variant(name: str) -> Variant:
    """The variant called ``name``; a ``SerlfdError`` naming the valid ones otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        valid = ", ".join(VARIANTS)
        raise SerlfdError(f"unknown variant {name!r}; valid: {valid}", field="variant") from None
