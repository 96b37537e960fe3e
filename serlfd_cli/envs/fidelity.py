"""The authors' settings of the push tasks, as options of our env (issue 29).

``results/env-fidelity/README.md`` compares our robot tasks with the paper and with the authors'
code (YantianZha/SERLfD at ``AUTHORS_COMMIT``; paths below are under ``SERLfD_Robot/``). Where a
difference sets the task's difficulty and one of our parameters can take the authors' value, the
value is here, grouped by factor, each with the line it comes from. Nothing changes by default:
the options reach the task only through ``RobotEnv(task_options=...)``::

    from serlfd_cli.envs import make_env
    from serlfd_cli.envs.fidelity import authors_task_options
    env = make_env("robot-push", task_options=authors_task_options("push"))
    env = make_env("robot-push", task_options=authors_task_options("push", ["control"]))

Not matched (reasons in the README): the robot (a Fetch there, a Panda here), the yaw action (an
absolute angle there, a turn per step here), the objects' exact shapes (meshes there; here a box
and a 16-sided prism of the same footprint and height), and Robot-Remove-and-Push (the authors'
repository has no 20-predicate version of it).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

AUTHORS_REPO = "YantianZha/SERLfD"
AUTHORS_COMMIT = "5802a279599e400d478cb2583f7887c437d70670"

# factor -> task options (TaskConfig fields or task constants, see RobotTask.configure)
AUTHORS_FACTORS: dict[str, dict[str, Any]] = {
    # The action's per-step limit and the time one action runs. scripts/envs/fetch/
    # pushing_env_fetch.py:161-162 bounds dx, dy, dz at +-0.2 m, and the agent's [-1, 1] is scaled
    # to that box (scripts/algorithms/common/abstract/agent.py:40, :127-138); each action then runs
    # 200 physics steps of 1/200 s (pushing_env_fetch.py:109, :116, :529-530): one second. Ours:
    # 6 cm and 20 steps of 1/240 s. 240 steps of 1/240 s are the same second.
    "control": {"ee_step": 0.2, "substeps": 240},
    # The gripper's height. scripts/envs/fetch/fetch_step.py:324-328 clamps the gripper link's
    # target at z 0.4 whenever it is above it, and the table top is at z 0.365
    # (scripts/envs/models/table/table_big.urdf:14-19, placed at pushing_env_fetch.py:224-226):
    # the fingertips stay at the table (measured: median 4 mm, 90th percentile 1.9 cm above it
    # under random actions), so the gripper cannot lift over an object. Ours: fingertips from
    # 0.4 cm to 29 cm. A grasp-target ceiling of 3 cm keeps them within 0.4 to 1.9 cm.
    "table_height": {"workspace_high": (0.25, 0.35, 0.03)},
    # Where the objects start. pushing_env_fetch.py:212 puts them at fixed positions (no
    # randomisation), 0.20 m from their regions (x 0.55 against the regions' x 0.35 at :231, :235).
    # Ours: 0.16 m, jittered +-1.5 cm and the block's yaw +-0.2 rad.
    "start": {
        "START_JITTER": 0.0,
        "BLOCK_YAW_JITTER": 0.0,
        "BLOCK_START": (-0.10, -0.10),
        "RING_START": (-0.10, 0.10),
    },
    # The reward. pushing_env_fetch.py:582-603: 50 on the success step alone; else 25 when more
    # objects are in than before; else 100 x the drop of the summed distance below its smallest
    # value so far. Ours: 100 x each object's signed change of distance, plus 25 per first entry,
    # plus 50 on success.
    "reward": {"REWARD_MODE": "authors"},
    # The table's edge beyond the regions. table_big.urdf:14-19 (a 1.0 m box offset -0.23 m) at
    # x 1.0 (pushing_env_fetch.py:225) ends at x 0.27, 0.08 m past the regions' centres (x 0.35):
    # an object pushed 3 cm past its region's far side falls off (failure at z <= 0.35,
    # pushing_env_fetch.py:571-574). Ours ends 0.30 m past them.
    "table_edge": {"TABLE_X": (-0.70, 0.18)},
    # The objects. scripts/envs/models/insert_task_cube2_block4/model.urdf:5, :12 (the block) and
    # scripts/envs/models/push_ico1/model.urdf:5, :12 (the "ring"): 0.2 kg each; their meshes
    # measure 8 x 8 x 10 cm and 12.9 x 12.9 x 5.4 cm in pybullet. Neither URDF, nor the table's,
    # sets a friction, so pybullet's default 0.5 holds for all three (0.25 object on table; ours
    # 0.6). URDF inertias are not used (pybullet computes them unless asked). Ours: 5 x 5 x 4 cm
    # and 8 x 8 x 3 cm, 0.1 kg.
    "objects": {
        "BLOCK_HALF": (0.04, 0.04, 0.05),
        "RING_OUTER": 0.0645,
        "RING_HALF_H": 0.027,
        "OBJECT_MASS": 0.2,
        "OBJECT_FRICTION": 0.5,
        "TABLE_FRICTION": 0.5,
    },
}
FACTORS: tuple[str, ...] = tuple(AUTHORS_FACTORS)
PUSH_TASKS = ("push-simple", "push")


def authors_task_options(task: str, factors: Iterable[str] | None = None) -> dict[str, Any]:
    """The ``task_options`` that give ``task`` (``push-simple`` or ``push``; the domain names
    ``robot-push-simple`` and ``robot-push`` work too) the authors' settings of ``factors``
    (default: all of ``FACTORS``)."""
    name = task.removeprefix("robot-")
    if name not in PUSH_TASKS:
        raise ValueError(f"the authors' settings exist for {PUSH_TASKS}, not {task!r}")
    chosen = FACTORS if factors is None else tuple(factors)
    options: dict[str, Any] = {}
    for factor in chosen:
        if factor not in AUTHORS_FACTORS:
            raise ValueError(f"unknown factor {factor!r}; choose from {FACTORS}")
        options.update(AUTHORS_FACTORS[factor])
    return options
