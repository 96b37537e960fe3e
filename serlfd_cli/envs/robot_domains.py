"""The paper's three robot domains (the paper's Sec. 4.1 and its appendix C), registered in one loop.

This module stays light (no pybullet): the env, its key map and its scripted demonstrator are named
as ``"module:attribute"`` and imported when first used. Per task: its env id, figure title,
``serlfd runs`` name, demonstration count and Fig. 3's final scores per agent (rlfd, se, se-nu,
se-nrs, gan-gcl), and what a correct explanation says: each object's true predicate (the task's
goal) and the predicates that explain the one-layout demonstrations equally well but not the task
(the wrong colour and the locations).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from serlfd_cli.envs import predicates as P
from serlfd_cli.envs.registry import DomainSpec, register_domain

ROBOT_DOMAINS: dict[str, dict[str, Any]] = {
    "push-simple": dict(
        env_id="serlfd/RobotPushSimple-v0",
        predicate_names=P.PUSH_SIMPLE_PREDICATES,
        title="Robot-Push-Simple",
        short_title="push-simple",
        paper_demos=8,
        paper_panels={"td3": (1.0, 37.0, 23.0, 41.0, 6.0), "sac": (39.5, 35.0, 26.0, 29.0, 1.0)},
        explanation_keys=(
            ("block_at_yellow", ("block_at_blue",)),
            ("ring_at_blue", ("ring_at_yellow",)),
        ),
    ),
    "push": dict(
        env_id="serlfd/RobotPush-v0",
        predicate_names=P.PUSH_PREDICATES,
        title="Robot-Push",
        short_title="push",
        paper_demos=15,
        paper_panels={"td3": (0.5, 29.0, 4.0, 28.0, 3.0), "sac": (4.5, 29.0, 4.5, 13.0, 4.0)},
        explanation_keys=(
            ("block_at_yellow", ("block_at_blue", "block_at_L1", "block_at_L2")),
            ("ring_at_blue", ("ring_at_yellow", "ring_at_L1", "ring_at_L2")),
        ),
    ),
    "remove-and-push": dict(
        env_id="serlfd/RobotRemoveAndPush-v0",
        predicate_names=P.REMOVE_AND_PUSH_PREDICATES,
        title="Robot-Remove-and-Push",
        short_title="remove-push",
        paper_demos=16,
        paper_panels={"td3": (3.5, 11.0, 0.0, 13.0, 0.0)},
        explanation_keys=(
            (
                "is_cube_pushedTo_blue",
                ("is_cube_pushedTo_yellow", "is_cube_pushedTo_L1", "is_cube_pushedTo_L2"),
            ),
            (
                "is_cylinder_pushedTo_yellow",
                ("is_cylinder_pushedTo_blue", "is_cylinder_pushedTo_L1", "is_cylinder_pushedTo_L2"),
            ),
        ),
    ),
}

for _task, _domain in ROBOT_DOMAINS.items():
    register_domain(
        DomainSpec(
            name=f"robot-{_task}",
            entry_point="serlfd_cli.envs.robot_env:RobotEnv",
            kwargs={"task": _task},
            action_space=gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32),
            max_episode_steps=P.ROBOT_MAX_EPISODE_STEPS,
            keymap="serlfd_cli.envs.robot_env:ROBOT_KEYMAP",
            expert="serlfd_cli.envs.robot_expert:robot_expert_key",
            probe_states="serlfd_cli.envs.robot_expert:expert_probe_states",
            colour_layouts=P.LAYOUTS,
            **_domain,
        )
    )
