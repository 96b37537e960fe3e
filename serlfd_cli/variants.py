"""The variants of the ablation as data: the paper's five (Fig. 3), the r-free SE-Net's three and
the first SA-GAN-GCL of this project.

| name         | label                          | agent state | agent reward               | SE-Net trained as      |
|--------------|--------------------------------|-------------|----------------------------|------------------------|
| rlfd         | {agent}fD                      | <s,p>       | env r                      | (none)                 |
| se           | {agent}fD+SE (paper logit)     | <s,p,u>     | shaped r^ (Eq. 5, bounded) | success vs failure     |
| se-nu        | {agent}fD+SE+nu (paper logit)  | <s,p>       | shaped r^                  | success vs failure     |
| se-nrs       | {agent}fD+SE+nrs (paper logit) | <s,p,u>     | env r                      | success vs failure     |
| se-rfree     | {agent}fD+SE (r-free logit)    | <s,p,u>     | shaped r^                  | success vs failure, r out of the logit |
| se-nu-rfree  | {agent}fD+SE+nu (r-free logit) | <s,p>       | shaped r^                  | as se-rfree            |
| se-nrs-rfree | {agent}fD+SE+nrs (r-free logit)| <s,p,u>     | env r                      | as se-rfree            |
| gan-gcl      | SA-GAN-GCL+{agent}             | <s,p>       | r^(s,a) - log q (Eq. 2, no env r) | demos vs agent samples (no SE-Net) |
| gan-gcl-potential | SA-GAN-GCL+{agent} (potential f) | <s,p>  | f - log q, f = h(s') - h(s) | demos vs agent samples |

**The two logits.** The discriminator of Eq. 3 is ``D = sigmoid(logit)``. The paper's Eq. 5 puts
the shaped reward inside it, so ``logit = r + h(s',u') - h(s,u) - log q(a|s)`` (the *paper
logit*, ``senet.reward_weight: paper``, i.e. 1). The environment reward then does much of the
separating of success from failure, and ``h`` can learn ``h(s') - h(s) ~ -r``: utilities of the
right size with the wrong sign (``results/claim1/``). The *r-free logit* drops ``r``:
``logit = h(s',u') - h(s,u) - log q(a|s)`` (``senet.reward_weight: r-free``, i.e. 0), so only the
explanation can separate the two classes. It is the configuration claim 1's pre-registered
search picked. A variant fixes its logit: ``se`` and its ablations run the paper's; ``se-rfree``
and its ablations set the r-free one. A recipe (or ``--set``) that gives a paper-logit variant
another weight must also give the runs a label of their own, so that no legend calls two
configurations by one name.

**The two SA-GAN-GCLs.** ``gan-gcl`` is the paper's Eq. 2: a learned reward of the state and
action minus the log-density of the policy the agent samples from, with absorbing states
(``explain/airl.py``). ``gan-gcl-potential`` is this project's first form, kept runnable: the
SE-Net's potential difference in place of the learned reward, TD3's constant q, no absorbing
state, so that a constant offset in its reward pays the agent for every step it survives.

Every +SE variant trains its SE-Net the same way (the outcome discriminator); ``se-nrs`` still trains
it, for the ``u`` in its state, but does not shape. Labels follow the paper's figure; colours were read
off it (blue, red, magenta, aquamarine, gold); the r-free variants take darker shades of theirs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from serlfd_cli.errors import SerlfdError

Logit = Literal["paper", "r-free"]
# The weight of r inside the discriminator's logit that each named logit stands for
# (``senet.reward_weight``; the recipe field accepts the names too).
LOGIT_REWARD_WEIGHT: dict[str, float] = {"paper": 1.0, "r-free": 0.0}
# The reward kinds of the package (``explain/rewards.py``'s registry; a kind registered there
# from outside, e.g. a test file, is a reward of its own).
Reward = str


@dataclass(frozen=True)
class Variant:
    """One column of the ablation.

    Attributes:
        name: the CLI / recipe name (``--variant``).
        label: legend template; ``{agent}`` becomes TD3, SAC or SQL (see ``label_for``).
        colour: the curve's colour in every figure (hex).
        uses_se: an SE-Net is trained (as the outcome discriminator for +SE variants, as the
            demonstration-vs-agent discriminator for gan-gcl-potential; gan-gcl has none, its
            discriminator is a learned reward of the state and action).
        logit: the outcome discriminator's logit this variant trains with (``"paper"`` or
            ``"r-free"``, see the module docstring); None where there is no outcome SE-Net.
        utilities_in_state: the agent sees ``<s,p,u>`` rather than ``<s,p>``
            (``serlfd_cli.explain.agent_state``).
        reward: what the agent maximises: ``"env"`` (r), ``"shaped"`` (r plus the bounded shaping
            term), ``"discriminator"`` (f - log q with the SE-Net's f, no environment reward) or
            ``"airl"`` (the learned r^(s,a) - log q of Eq. 2, no environment reward).
    """

    name: str
    label: str
    colour: str
    uses_se: bool
    utilities_in_state: bool
    reward: Reward
    logit: Logit | None = None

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


def _se(name: str, label: str, colour: str, in_state: bool, reward: Reward, logit: Logit):
    return Variant(name, label, colour, True, in_state, reward, logit)


VARIANTS: dict[str, Variant] = {}  # the registry: the package's, then any registered later


def register_variant(variant: Variant) -> Variant:
    """Add a variant (from a module of the package or from outside it, e.g. a test file); its
    name is then valid wherever a variant is: ``--variant``, ablate's grids, a study's arms."""
    if variant.name in VARIANTS:
        raise ValueError(f"variant {variant.name!r} is already registered")
    check_label(variant.name, field="variant")
    if variant.logit is not None and variant.logit not in LOGIT_REWARD_WEIGHT:
        raise ValueError(f"variant {variant.name!r}: unknown logit {variant.logit!r}")
    VARIANTS[variant.name] = variant
    return variant


def unregister_variant(name: str) -> None:
    VARIANTS.pop(name, None)


# The paper's own five, in its legend order (``--variants paper``).
PAPER_VARIANTS: tuple[str, ...] = ("rlfd", "se", "se-nu", "se-nrs", "gan-gcl")


def get_variant(name: str, field: str = "variant") -> Variant:
    """The variant called ``name``; a ``SerlfdError`` naming the valid ones otherwise, and
    ``field`` (a flag such as ``--variant``, where the user typed it)."""
    try:
        return VARIANTS[name]
    except KeyError:
        valid = ", ".join(VARIANTS)
        raise SerlfdError(f"unknown variant {name!r}; valid: {valid}", field=field) from None


def for_variant(recipe, variant: Variant, label: str | None = None):
    """``recipe`` as ``variant`` runs it: its logit's ``senet.reward_weight`` set.

    A recipe whose weight is neither the default (the paper's 1) nor the variant's own is refused
    unless the runs carry a ``label`` other than the variant's name: the legend would otherwise
    call that configuration by the variant's name."""
    if variant.logit is None:
        return recipe
    wanted = LOGIT_REWARD_WEIGHT[variant.logit]
    have = recipe.senet.reward_weight
    if have == wanted:
        return recipe
    if have == LOGIT_REWARD_WEIGHT["paper"]:  # the recipe's default: the variant names its logit
        senet = recipe.senet.model_copy(update={"reward_weight": wanted})
        return recipe.model_copy(update={"senet": senet})
    if label and label != variant.name:
        return recipe
    raise SerlfdError(
        f"variant {variant.name!r} is the {variant.logit} logit (reward weight {wanted:g}) but the "
        f"recipe gives {have:g}; give the runs a --label of their own",
        field="senet.reward_weight",
    )


LABEL_CHARS = frozenset("abcdefghijklmnopqrstuvwxyz0123456789-")  # runs, grids and study arms
VARIANT_PLACEHOLDER = "{variant}"


def check_label(label: str | None, *, template: bool = False, field: str = "--label") -> None:
    """A label names a run's folder (and its group): lower case letters, digits and '-', not
    starting with '-'; with ``template`` (ablate's ``--label``) ``{variant}`` may stand in it for
    the variant's name. SerlfdError otherwise, before anything is written."""
    if not label:  # none given: the variant's name
        return
    text = label.replace(VARIANT_PLACEHOLDER, "v") if template else label
    if not set(text) <= LABEL_CHARS or text.startswith("-"):
        allowed = "lower case letters, digits and '-'" + (
            f" (and {VARIANT_PLACEHOLDER})" if template else ""
        )
        raise SerlfdError(
            f"a label is {allowed}, not starting with '-'; got {label!r}", field=field
        )


# The package's variants, in the paper's legend order first (the order of every figure).
for _variant in (
    Variant("rlfd", "{agent}fD", "#5488DD", False, False, "env"),
    _se("se", "{agent}fD+SE (paper logit)", "#DA4D4D", True, "shaped", "paper"),
    _se("se-nu", "{agent}fD+SE+nu (paper logit)", "#C566C7", False, "shaped", "paper"),
    _se("se-nrs", "{agent}fD+SE+nrs (paper logit)", "#88CEBF", True, "env", "paper"),
    Variant("gan-gcl", "SA-GAN-GCL+{agent}", "#EDB732", False, False, "airl"),
    _se("se-rfree", "{agent}fD+SE (r-free logit)", "#5C0E0E", True, "shaped", "r-free"),
    _se("se-nu-rfree", "{agent}fD+SE+nu (r-free logit)", "#7A2A7C", False, "shaped", "r-free"),
    _se("se-nrs-rfree", "{agent}fD+SE+nrs (r-free logit)", "#3C8C7C", True, "env", "r-free"),
    Variant(
        "gan-gcl-potential",
        "SA-GAN-GCL+{agent} (potential f)",
        "#A67C12",
        True,
        False,
        "discriminator",
    ),
):
    register_variant(_variant)
