"""Potential-based reward shaping with the self-explanations.

The potential of a state is the utility-weighted sum of its predicate values (Eq. 4):

.. math::

    h(s, u) = \\sum_i u_i \\, c_i(s), \\qquad u = \\text{SE-Net}(s)

and the shaped reward follows Eq. 5 (Ng et al. 1999 potential shaping, lambda = 1):

.. math::

    \\hat r(s, u, a, s', u') = r(s, a) + \\text{term}\\big(h(s', u') - h(s, u)\\big)

where the agent's term is the authors' bounded version, every part a recipe field
(``ShapingConfig``):

.. math::

    \\text{term}(\\Delta) = \\min\\big(\\text{scale} \\cdot \\text{clip}(\\Delta, -c, c),\\; 0\\big)

(the ``min(., 0)`` only when ``nonpositive``). The SE discriminator uses the unscaled, unclipped
Eq. 5 with the same sign, ``+h(s') - h(s)`` (see ``discriminator.py``).

``u'`` must come from ``SE-Net(s')``: reusing the current state's utilities for the next state is one
of the authors' code's bugs. Turning shaping off during pretraining is the trainer's job.

All functions take torch tensors or numpy arrays (the same type comes back).
"""

from __future__ import annotations

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

Array = torch.Tensor | np.ndarray


class ShapingConfig(BaseModel):
    """How the agent's shaping term is bounded (the authors' code)."""

    model_config = ConfigDict(extra="forbid")

    scale: float = Field(
        0.05, ge=0, description="Multiplier on the clipped potential difference h(s') - h(s)."
    )
    clip: float | None = Field(
        10.0,
        gt=0,
        description="h(s') - h(s) is clipped to [-clip, clip] before scaling; null: no clipping.",
    )
    nonpositive: bool = Field(
        True, description="Clip the scaled term to at most 0, as the authors' code does."
    )


def n_utilities(n_predicates: int, encoding: str) -> int:
    """How many utilities the SE-Net outputs: N (signed) or 2N + 1 (one-hot with a bias)."""
    return n_predicates if encoding == "signed" else 2 * n_predicates + 1


def encode(p: torch.Tensor, encoding: str) -> torch.Tensor:
    """The predicate vector h is taken over: ``p`` itself (signed, {-1,+1}), or, one-hot,
    ``[p_1 false .. p_N false, p_1 true .. p_N true, 1]`` (the authors' code)."""
    if encoding == "signed":
        return p
    true = (p > 0).to(p.dtype)
    return torch.cat([1.0 - true, true, torch.ones_like(p[..., :1])], dim=-1)


def per_predicate(u: torch.Tensor, n_predicates: int, encoding: str) -> torch.Tensor:
    """One number per predicate, "how much h rises when it becomes true" up to a factor: ``u``
    (signed: h rises by 2u) or ``u_true - u_false`` (one-hot). The explanation metrics and
    figures rank by it."""
    if encoding == "signed":
        return u
    n = n_predicates
    return u[..., n : 2 * n] - u[..., :n]


def active_utilities(u: torch.Tensor, p: torch.Tensor, encoding: str) -> torch.Tensor:
    """Per predicate, the utility of the entry that is active in ``p`` (what the agent sees)."""
    if encoding == "signed":
        return u
    n = p.shape[-1]
    return torch.where(p > 0, u[..., n : 2 * n], u[..., :n])


def potential(u: Array, p: Array) -> Array:
    """``h(s, u) = sum_i u_i p_i`` over the last axis (Eq. 4): ``(..., N), (..., N) -> (...)``;
    ``p`` is the encoded predicate vector (``encode``)."""
    return (u * p).sum(-1)


def _clamp(v: Array, low: float | None, high: float | None) -> Array:
    if isinstance(v, torch.Tensor):
        return torch.clamp(v, min=low, max=high)
    return np.clip(v, low, high)


def shaping_term(h_s: Array, h_s2: Array, cfg: ShapingConfig) -> Array:
    """The agent's bounded shaping term ``min(scale * clip(h(s') - h(s), -c, c), 0)``."""
    delta = h_s2 - h_s
    if cfg.clip is not None:
        delta = _clamp(delta, -cfg.clip, cfg.clip)
    term = cfg.scale * delta
    if cfg.nonpositive:
        term = _clamp(term, None, 0.0)
    return term


def shaped_reward(r: Array, h_s: Array, h_s2: Array, cfg: ShapingConfig) -> Array:
    """Eq. 5 with the recipe's bounds: ``r + shaping_term(h(s), h(s'))``."""
    return r + shaping_term(h_s, h_s2, cfg)
