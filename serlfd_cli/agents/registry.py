"""The agent registry: one :class:`AgentSpec` per RLfD agent (the paper's are registered by
``serlfd_cli.agents``).

Every agent is built the same way, ``spec.load("agent")(config, x_shape, z_dim, action_space,
device, generator)``: the config section of the recipe, the agent's observation (the raw state x of
that shape and the extra vector z of ``z_dim`` values: p, or [p, u]), the domain's action space, the
torch device, and the generator its networks are initialised from.

Like the domain registry it imports no torch: ``config``, ``agent`` and ``check_fits`` may be given
as ``"module:attribute"`` strings, resolved on use, so the CLI's help and the shell completion list
the agents from here at no cost.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from serlfd_cli.envs.registry import DOMAINS, Ref, domain_spec, one_of, resolve
from serlfd_cli.errors import SerlfdError, check_choice


@dataclass(frozen=True)
class AgentSpec:
    """One agent.

    Attributes:
        name: the recipe's ``agent:`` and the name of its config section (``td3:``).
        title: the paper's name for it (TD3fD), in help texts and figures.
        label: what ``{agent}`` becomes in a variant's legend (TD3fD+SE).
        config: its config model (the recipe section), or ``"module:Class"``.
        agent: its class (or any callable with the constructor signature above), or
            ``"module:Class"``.
        action_space: the kind of action space it acts in; it fits the domains with one.
        check_fits: ``check_fits(config, domain) -> None`` raises ValueError when a config cannot
            work on a domain (a CNN too deep for its frames); None: every config fits.
        digest_legacy: the recipe digest hashes this agent's section as the first tracked runs
            had it (null when another agent is used, the discount inside it): True for the
            paper's three only, so that their runs' digests stay valid (``Recipe.digest``).
        digest_neutral: fields added to the config after runs were tracked, with the value that
            keeps the old behaviour; the digest leaves a field out at that value.
    """

    name: str
    title: str
    label: str
    config: Ref
    agent: Ref
    action_space: type[gym.spaces.Space]
    check_fits: Ref = None
    digest_legacy: bool = False
    digest_neutral: Mapping[str, Any] = field(default_factory=dict)

    def fits(self, domain) -> bool:
        return isinstance(domain.action_space, self.action_space)

    def load(self, attribute: str) -> Any:
        """The object behind a reference field (``"module:name"`` strings imported now)."""
        return resolve(getattr(self, attribute))

    @property
    def domains(self) -> tuple[str, ...]:
        """The registered domains it fits."""
        return tuple(name for name, spec in DOMAINS.items() if self.fits(spec))


AGENTS: dict[str, AgentSpec] = {}  # name -> spec, in registration order


def register_agent(spec: AgentSpec) -> AgentSpec:
    AGENTS[spec.name] = spec
    return spec


def unregister_agent(name: str) -> None:
    AGENTS.pop(name)


def agent_spec(name: str) -> AgentSpec:
    return AGENTS[check_choice(name, AGENTS, "agent", field="agent")]


def agent_help() -> str:
    """``"td3 (TD3fD), sac (SACfD) or sql (SQLfD)"``: the registered agents, for help texts."""
    return one_of([f"{name} ({spec.title})" for name, spec in AGENTS.items()])


def default_agent(name: str, field: str | None = "--domain") -> str:
    """The agent ``train`` and ``ablate`` use on a domain when none is given: the first
    registered agent that fits its actions (td3 on the robot domains, sql on Pacman)."""
    spec = domain_spec(name, field)
    for agent, agent_spec in AGENTS.items():
        if agent_spec.fits(spec):
            return agent
    raise SerlfdError(f"no registered agent fits domain {spec.name!r}", field=field)
