"""RLfD agents: TD3fD, SACfD (continuous, robot) and SQLfD (discrete, Pacman) behind one contract."""

from serlfd_cli.agents.base import Agent, AgentBatch
from serlfd_cli.agents.sac import SACConfig, SACfD
from serlfd_cli.agents.sql import SQLConfig, SQLfD
from serlfd_cli.agents.td3 import TD3Config, TD3fD

__all__ = ["Agent", "AgentBatch", "SACConfig", "SACfD", "SQLConfig", "SQLfD", "TD3Config", "TD3fD"]
