"""One episode in the environment: collection, kept apart from the updates (as Stable-Baselines3
keeps ``collect_rollouts`` apart from ``train()``).

``roll_out`` asks a policy for each action and calls ``after_step`` once every environment
step; the loop (``loop.py``) passes the agent's updates there, so Algorithm 1's "update the agent
``updates_per_step`` times per step" interleaves with collection without this module knowing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from serlfd_cli.demos.transitions import TRANSITION_FIELDS
from serlfd_cli.envs import split_observation

# The dtypes an episode's lists become (x and a keep the env's: floats, frames or ints).
EPISODE_DTYPES = dict(p=np.float32, r=np.float32, p2=np.float32, terminated=bool, truncated=bool)

# policy(x, p) -> (action, the SE-Net's u of the state or None, the action's log q or None)
Policy = Callable[[np.ndarray, np.ndarray], tuple[Any, np.ndarray | None, float | None]]


@dataclass
class Episode:
    """One rollout: a list per transition field (``serlfd_cli.demos.transitions``), one item a step."""

    x: list = field(default_factory=list)
    p: list = field(default_factory=list)
    a: list = field(default_factory=list)
    r: list = field(default_factory=list)
    x2: list = field(default_factory=list)
    p2: list = field(default_factory=list)
    terminated: list = field(default_factory=list)
    truncated: list = field(default_factory=list)
    success: bool = False
    frames: list = field(default_factory=list)
    utilities: list = field(default_factory=list)
    shaped: list = field(default_factory=list)
    log_q: list = field(default_factory=list)  # the behaviour's log q of each action (SA-GAN-GCL)

    @property
    def score(self) -> float:
        return float(np.sum(self.r))

    def append(self, **step) -> None:
        """One step: a value for each transition field."""
        for key in TRANSITION_FIELDS:
            getattr(self, key).append(step[key])

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            k: np.asarray(getattr(self, k), dtype=EPISODE_DTYPES.get(k)) for k in TRANSITION_FIELDS
        }


def roll_out(
    env: Any,
    n_predicates: int,
    policy: Policy,
    *,
    seed: int,
    options: dict | None = None,
    after_step: Callable[[], None] | None = None,
    record: Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None = None,
) -> Episode:
    """One episode from ``env.reset(seed=seed, options=options)`` to its end.

    ``record``, when given, keeps the frames and each state's utilities (the Rerun recording and
    the explanation figure); it is called on the last state for its utilities."""
    obs, info = env.reset(seed=seed, options=options)
    x, p = split_observation(obs, n_predicates)
    ep = Episode()
    while True:
        action, u, log_q = policy(x, p)
        if log_q is not None:
            ep.log_q.append(log_q)
        if record is not None:
            ep.frames.append(env.render())
            ep.utilities.append(u)
        obs, reward, terminated, truncated, info = env.step(action)
        x2, p2 = split_observation(obs, n_predicates)
        ep.append(
            x=x,
            p=p,
            a=action,
            r=float(reward),
            x2=x2,
            p2=p2,
            terminated=bool(terminated),
            truncated=bool(truncated),
        )
        if after_step is not None:
            after_step()
        x, p = x2, p2
        if terminated or truncated:
            ep.success = bool(info.get("is_success", False))
            break
    if record is not None:
        ep.frames.append(env.render())
        ep.utilities.append(record(x, p))
    return ep
