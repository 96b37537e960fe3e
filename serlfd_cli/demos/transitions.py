"""The fields of one transition, defined once for the demonstrations, the buffers and the trainer.

A step t of an episode holds::

    x, p        the raw state s_t and its predicate values (each -1 or +1)
    a           the action taken in s_t
    r           the environment's reward for it (never shaped: the trainer shapes on sampling)
    x2, p2      the next state s_{t+1} and its predicates
    terminated  s_{t+1} ended the episode (success or failure)
    truncated   the step limit ended it

A demonstration file, an ``Episode`` of the trainer and ``PrioritizedReplay.add_episode`` take all
of them; D_success / D_failure (``OutcomeBuffer``) and the SE-Net's batches take ``STEP_FIELDS``.
"""

from __future__ import annotations

STEP_FIELDS: tuple[str, ...] = ("x", "p", "a", "r", "x2", "p2")
END_FIELDS: tuple[str, ...] = ("terminated", "truncated")
TRANSITION_FIELDS: tuple[str, ...] = STEP_FIELDS + END_FIELDS


def step_fields(arrays: dict) -> dict:
    """The ``STEP_FIELDS`` of a mapping of transition arrays (what D_success / D_failure store)."""
    return {k: arrays[k] for k in STEP_FIELDS}
