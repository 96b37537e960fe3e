"""What the agent sees beside the raw state x: one small object per kind of state (a variant's
``state``).

The trainer builds the agent's extra vector ``z`` from the predicates ``p`` and, for a kind that
``needs_u``, the SE-Net's raw output ``u`` of the same state, ``augment(p, u) -> z``::

    <s,p>      z = p                                             rlfd, se-nu, gan-gcl
    <s,p,u>    z = [p, u_state(u, p)]  (senet.u_in_state)          se, se-nrs

The kind is chosen once from the variant (:func:`agent_state`); the agent is built with
``z_dim(n_predicates)`` extra inputs.
"""

from __future__ import annotations

from typing import Protocol

import torch

from serlfd_cli.explain.senet import SENetConfig
from serlfd_cli.explain.shaping import active_utilities


def state_utilities(u: torch.Tensor, p: torch.Tensor, config: SENetConfig) -> torch.Tensor:
    """The ``u`` of the agent's state ``<s,p,u>``: each predicate's active utility, then raw,
    clipped or normalised (``senet.u_in_state``)."""
    v = active_utilities(u, p, config.encoding)
    how = config.u_in_state
    if how == "clip":
        return torch.clamp(v, -config.u_clip, config.u_clip)
    if how == "normalise":
        norm = v.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        return v / norm * (v.shape[-1] ** 0.5)
    return v


class StateAugmentation(Protocol):
    """``augment(p, u) -> z``; ``u`` is used (and must be given) only where ``needs_u``."""

    needs_u: bool

    def z_dim(self, n_predicates: int) -> int: ...

    def __call__(self, p: torch.Tensor, u: torch.Tensor | None) -> torch.Tensor: ...


class PredicateState:
    """``<s,p>``: the predicates alone."""

    needs_u = False

    def z_dim(self, n_predicates: int) -> int:
        return n_predicates

    def __call__(self, p: torch.Tensor, u: torch.Tensor | None = None) -> torch.Tensor:
        return p


class UtilityState:
    """``<s,p,u>``: the predicates, then each predicate's utility as ``senet.u_in_state`` says."""

    needs_u = True

    def __init__(self, config: SENetConfig):
        self.config = config

    def z_dim(self, n_predicates: int) -> int:
        return 2 * n_predicates

    def __call__(self, p: torch.Tensor, u: torch.Tensor | None) -> torch.Tensor:
        return torch.cat([p, state_utilities(u, p, self.config)], dim=-1)


def agent_state(kind: str, config: SENetConfig) -> StateAugmentation:
    """The augmentation of a variant's ``state`` (``"<s,p>"`` or ``"<s,p,u>"``)."""
    if kind == "<s,p,u>":
        return UtilityState(config)
    if kind == "<s,p>":
        return PredicateState()
    raise ValueError(f"unknown agent state {kind!r}")
