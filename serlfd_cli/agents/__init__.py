"""RLfD agents: TD3fD, SACfD (continuous, robot) and SQLfD (discrete, Pacman) behind one contract.

The paper's three are registered here (``registry``), in the paper's order; another agent is one
module and one ``register_agent`` call. This file imports no torch: the agents' modules are named
in their specs and imported on use, and the classes are re-exported lazily
(``from serlfd_cli.agents import TD3fD`` works).
"""

from __future__ import annotations

import importlib
from typing import Any

from gymnasium.spaces import Box, Discrete

from serlfd_cli.agents.registry import AGENTS, AgentSpec, agent_help, agent_spec, register_agent

_TD3, _SAC, _SQL = "serlfd_cli.agents.td3", "serlfd_cli.agents.sac", "serlfd_cli.agents.sql"
_PAPER = {"digest_legacy": True}  # their runs were tracked before the registry (AgentSpec)
register_agent(
    AgentSpec("td3", "TD3fD", "TD3", f"{_TD3}:TD3Config", f"{_TD3}:TD3fD", Box, **_PAPER)
)
register_agent(
    AgentSpec(
        "sac",
        "SACfD",
        "SAC",
        f"{_SAC}:SACConfig",
        f"{_SAC}:SACfD",
        Box,
        digest_neutral={"log_q_min": None},
        **_PAPER,
    )
)
register_agent(
    AgentSpec(
        "sql",
        "SQLfD",
        "SQL",
        f"{_SQL}:SQLConfig",
        f"{_SQL}:SQLfD",
        Discrete,
        f"{_SQL}:check_fits",
        **_PAPER,
    )
)

__all__ = ["AGENTS", "Agent", "AgentBatch", "AgentSpec", "SACConfig", "SACfD", "SQLConfig"]
__all__ += ["SQLfD", "TD3Config", "TD3fD", "agent_help", "agent_spec", "register_agent"]

_LAZY = {
    "Agent": "serlfd_cli.agents.base",
    "AgentBatch": "serlfd_cli.agents.base",
    "TD3Config": _TD3,
    "TD3fD": _TD3,
    "SACConfig": _SAC,
    "SACfD": _SAC,
    "SQLConfig": _SQL,
    "SQLfD": _SQL,
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
