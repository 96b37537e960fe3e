"""The SERLfD domains as gymnasium environments, each registered by its own module.

``registry`` holds one ``DomainSpec`` per domain; importing this package registers the paper's four
(``robot_domains`` the three robot tasks in one loop, ``pacman`` the discrete one).
"""

from __future__ import annotations

import importlib

import gymnasium as gym
import numpy as np

from serlfd_cli.envs.registry import DOMAINS, DomainSpec, domain_spec, register_domain

__all__ = ["DOMAINS", "DomainSpec", "domain_name", "domain_spec", "env_id", "make_env"]
__all__ += ["register_domain", "split_observation"]


def env_id(name: str) -> str:
    """A short domain name or a registered id -> the registered id."""
    return domain_spec(name).env_id


def domain_name(name: str, field: str | None = "domain") -> str:
    """Any name of a domain (its name, its ``serlfd runs`` short name, its env id) -> its name;
    unknown -> SerlfdError naming ``field``."""
    return domain_spec(name, field).name


def make_env(name: str, **kwargs) -> gym.Env:
    """Make a domain's env from its short name (``robot-push``) or its id (``serlfd/RobotPush-v0``)."""
    return gym.make(env_id(name), disable_env_checker=True, **kwargs)


def split_observation(obs, n_predicates: int) -> tuple[np.ndarray, np.ndarray]:
    """(raw state x, predicate values p): frames and predicates for Pacman, the two halves of the vector otherwise."""
    if isinstance(obs, dict):
        return obs["frames"], np.asarray(obs["predicates"], dtype=np.float32)
    obs = np.asarray(obs, dtype=np.float32)
    return obs[:-n_predicates], obs[-n_predicates:]


# The paper's domains register themselves on import, in the paper's order.
for _module in ("robot_domains", "pacman"):
    importlib.import_module(f"serlfd_cli.envs.{_module}")
