"""The agent registry: one :class:`AgentSpec` per RLfD agent, registered by the agent's module.

Every agent is built the same way, ``spec.agent(config, x_shape, z_dim, action_space, device,
generator)``: the config section of the recipe, the agent's observation (the raw state x of that
shape and the extra vector z of ``z_dim`` values: p, or [p, u]), the domain's action space, the
torch device, and the generator its networks are initialised from.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
from pydantic import BaseModel

from serlfd_cli.errors import SerlfdError


@dataclass(frozen=True)
class AgentSpec:
    """One agent.

    Attributes:
        name: the recipe's ``agent:`` and the name of its config section (``td3:``).
        title: the paper's name for it (TD3fD), in help texts and figures.
        label: what ``{agent}`` becomes in a variant's legend (TD3fD+SE).
        config: its config model (the recipe section).
        agent: its class (or any callable with the constructor signature above).
        action_space: the kind of action space it acts in; it fits the domains with one.
        check_fits: ``check_fits(config, domain) -> None`` raises ValueError when a config cannot
            work on a domain (a CNN too deep for its frames); None: every config fits.
    """

    name: str
    title: str
    label: str
    config: type[BaseModel]
    agent: Callable
    action_space: type[gym.spaces.Space]
    check_fits: Callable | None = None

    def fits(self, domain) -> bool:
        return isinstance(domain.action_space, self.action_space)


AGENTS: dict[str, AgentSpec] = {}  # name -> spec, in registration order


def register_agent(spec: AgentSpec) -> AgentSpec:
    AGENTS[spec.name] = spec
    return spec


def agent_spec(name: str) -> AgentSpec:
    if name not in AGENTS:
        raise SerlfdError(f"unknown agent {name!r}; choose from {', '.join(AGENTS)}", field="agent")
    return AGENTS[name]
