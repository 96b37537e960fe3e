"""RLfD agents: TD3fD, SACfD (continuous, robot) and SQLfD (discrete, Pacman) behind one contract.

The paper's three are registered here (``registry``), in the paper's order; another agent is one
module and one ``register_agent`` call.
"""

from gymnasium.spaces import Box, Discrete

from serlfd_cli.agents.base import Agent, AgentBatch
from serlfd_cli.agents.registry import AGENTS, AgentSpec, agent_spec, register_agent
from serlfd_cli.agents.sac import SACConfig, SACfD
from serlfd_cli.agents.sql import SQLConfig, SQLfD, check_fits
from serlfd_cli.agents.td3 import TD3Config, TD3fD

register_agent(AgentSpec("td3", "TD3fD", "TD3", TD3Config, TD3fD, Box))
register_agent(AgentSpec("sac", "SACfD", "SAC", SACConfig, SACfD, Box))
register_agent(AgentSpec("sql", "SQLfD", "SQL", SQLConfig, SQLfD, Discrete, check_fits))

__all__ = ["AGENTS", "Agent", "AgentBatch", "AgentSpec", "SACConfig", "SACfD", "SQLConfig"]
__all__ += ["SQLfD", "TD3Config", "TD3fD", "agent_spec", "register_agent"]
