"""The four SERLfD domains as gymnasium environments, registered in one loop."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from serlfd_cli.errors import SerlfdError

ENV_SPECS: dict[str, tuple[str, dict]] = {  # id -> (entry point, kwargs)
    "serlfd/RobotPushSimple-v0": ("serlfd_cli.envs.robot_env:RobotEnv", {"task": "push-simple"}),
    "serlfd/RobotPush-v0": ("serlfd_cli.envs.robot_env:RobotEnv", {"task": "push"}),
    "serlfd/RobotRemoveAndPush-v0": (
        "serlfd_cli.envs.robot_env:RobotEnv",
        {"task": "remove-and-push"},
    ),
    "serlfd/Pacman-v0": ("serlfd_cli.envs.pacman:PacmanEnv", {}),
}
ENV_IDS: list[str] = list(ENV_SPECS)
DOMAINS: dict[str, str] = {
    "robot-push-simple": "serlfd/RobotPushSimple-v0",
    "robot-push": "serlfd/RobotPush-v0",
    "robot-remove-and-push": "serlfd/RobotRemoveAndPush-v0",
    "pacman": "serlfd/Pacman-v0",
}

for _env_id, (_entry_point, _kwargs) in ENV_SPECS.items():
    if _env_id not in gym.registry:
        # The envs end their own episodes (50 / 2,000 steps), so no TimeLimit wrapper.
        gym.register(id=_env_id, entry_point=_entry_point, kwargs=_kwargs)


def env_id(name: str) -> str:
    """A short domain name or a registered id -> the registered id."""
    if name in ENV_SPECS:
        return name
    if name in DOMAINS:
        return DOMAINS[name]
    raise SerlfdError(f"unknown domain {name!r}; choose from {', '.join(DOMAINS)}", field="domain")


def domain_name(name: str) -> str:
    """A short domain name or a registered id -> the short name."""
    wanted = env_id(name)
    return next(short for short, eid in DOMAINS.items() if eid == wanted)


def make_env(name: str, **kwargs) -> gym.Env:
    """Make a domain's env from its short name (``robot-push``) or its id (``serlfd/RobotPush-v0``)."""
    return gym.make(env_id(name), disable_env_checker=True, **kwargs)


def split_observation(obs, n_predicates: int) -> tuple[np.ndarray, np.ndarray]:
    """(raw state x, predicate values p): frames and predicates for Pacman, the two halves of the vector otherwise."""
    if isinstance(obs, dict):
        return obs["frames"], np.asarray(obs["predicates"], dtype=np.float32)
    obs = np.asarray(obs, dtype=np.float32)
    return obs[:-n_predicates], obs[-n_predicates:]
