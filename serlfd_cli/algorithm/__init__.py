"""The algorithm: Algorithm 1 of the paper, one seed at a time.

``loop.py`` is the story (the ``Trainer``: steps 1 to 4, top to bottom); ``parts.py`` what step 1
builds (the env, the agent and its learners, the demonstrations); ``rollout.py`` one
episode in the env, ``batch.py`` what an agent update trains on, ``buffers.py`` D_RL, D_success,
D_failure and how an episode is filed, ``diagnostics.py`` and ``state.py`` what a run shows and
keeps of itself. The agents (``serlfd_cli.agents``), the SE-Net and its kin (``serlfd_cli.explain``)
and the envs come in as parts; running a seed to its end, checkpointed and tracked, is
``serlfd_cli.train``, and nothing here imports tracking, plots or a run folder.
"""

from serlfd_cli.algorithm.loop import NonFinite, Trainer
from serlfd_cli.algorithm.rollout import Episode

__all__ = ["Episode", "NonFinite", "Trainer"]
