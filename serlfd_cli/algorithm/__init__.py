"""The algorithm: Algorithm 1 of the paper, one seed at a time.

``loop.py`` is the story (the ``Trainer``: steps 1 to 4, top to bottom); ``parts.py`` what step 1
builds (the env, the agent and its learners, the demonstrations); ``rollout.py`` one
episode in the env, ``batch.py`` what an agent update trains on, ``buffers.py`` D_RL, D_success,
D_failure and how an episode is filed, ``replay.py`` the prioritized replay and the outcome
buffers under them, ``precision.py`` the bf16 autocast of ``train.precision``,
``se_diagnostics.py`` and ``checkpoint_state.py`` what a run shows and keeps of itself. The agents
(``serlfd_cli.agents``), the SE-Net and its kin (``serlfd_cli.explain``), the envs and the
demonstrations (``serlfd_cli.demos``: their format and the fields of a transition) come in as
parts; it imports nothing from ``tracking``, ``plots``, ``grid`` or the collector's views, and
never sees a run folder (running a seed to its end, checkpointed and tracked, is
``serlfd_cli.grid.train``). The classes are re-exported lazily (``from serlfd_cli.algorithm
import Trainer`` works), so that ``recipes.py`` can import ``algorithm.replay``'s config without
the loop, which imports the recipes.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["Episode", "NonFinite", "Trainer"]

_LAZY = {
    "Episode": "serlfd_cli.algorithm.rollout",
    "NonFinite": "serlfd_cli.algorithm.loop",
    "Trainer": "serlfd_cli.algorithm.loop",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
