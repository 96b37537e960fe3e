"""The discriminator that trains the SE-Net, in the AIRL form (Fu et al. 2017; paper Eq. 3).

.. math::

    D(s, a, s') = \\frac{\\exp f(s, a, s')}{\\exp f(s, a, s') + q(a \\mid s)}
    \\quad\\Longleftrightarrow\\quad
    \\operatorname{logit} D = f(s, a, s') - \\log q(a \\mid s)

with ``q(a|s)`` the agent's probability of the stored action (TD3: the constant 0.1, the authors'
choice for a deterministic policy; SAC: the log-density of the stored action; SQL: the softmax of
``Q / alpha`` at the stored action). ``q`` is an input of the discriminator, not a parameter: it is
evaluated without gradient and only the SE-Net is updated.

Two modes, one formula for ``f`` each, both with the shaping's sign ``+h(s') - h(s)`` (the authors'
code used opposite signs in the discriminator and the shaping):

* ``"outcome"`` (SERLfD, every +SE variant): success transitions (label 1) against failure
  transitions (label 0), and ``f`` is Eq. 5 itself, unscaled and unclipped, lambda = 1:

  .. math:: f = \\hat r(s, u, a, s', u') = r(s, a) + h(s', u') - h(s, u)

  (the agent's shaping term in ``shaping.py`` bounds the same difference; the discriminator does not).
* ``"imitation"`` (SA-GAN-GCL, the imitation baseline): demonstrations (label 1) against the agent's
  samples (label 0), no environment reward, ``f = h(s', u') - h(s, u)``; the agent is then trained
  on the AIRL reward ``log D - log(1 - D) = f - log q(a|s)`` instead of the environment's.

The SE loss is the binary cross-entropy of Eq. 6, computed from logits:

.. math::

    L_{SE} = \\mathbb{E}_{success}[-\\log D] + \\mathbb{E}_{failure}[-\\log(1 - D)]
           = \\mathbb{E}_{success}[\\operatorname{softplus}(-\\operatorname{logit})]
           + \\mathbb{E}_{failure}[\\operatorname{softplus}(\\operatorname{logit})]

In every case ``u = SE-Net(s)`` and ``u' = SE-Net(s')``: the next state's utilities are computed
from the next state (reusing ``u`` for ``s'`` is another of the authors' bugs).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from serlfd_cli.explain.agent_state import agent_state, state_utilities
from serlfd_cli.explain.senet import SENet, SENetConfig
from serlfd_cli.explain.shaping import (
    ShapingConfig,
    encode,
    n_utilities,
    per_predicate,
    potential,
    shaping_term,
)

Mode = Literal["outcome", "imitation"]
MODES: tuple[str, ...] = ("outcome", "imitation")

# log_q_fn(x, z, a) -> log q(a|s), a tensor of shape (B,) or a scalar (TD3's constant log 0.1).
LogQFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], "torch.Tensor | float"]


# --- the formulas -------------------------------------------------------------------------------


def reward_estimate(
    h_s: torch.Tensor,
    h_s2: torch.Tensor,
    r: torch.Tensor | None = None,
    reward_weight: float = 1.0,
    clamp: float | None = None,
) -> torch.Tensor:
    """``f = w r + h(s', u') - h(s, u)`` (Eq. 5, lambda = 1, w = 1 in the paper), clamped above at
    ``clamp`` when given (the authors' MAX_ENERGY); ``r = None`` for imitation (no env reward)."""
    f = h_s2 - h_s
    if r is not None:
        f = f + (r if reward_weight == 1.0 else reward_weight * r)
    return f if clamp is None else torch.clamp(f, max=clamp)


def discriminator_logit(f: torch.Tensor, log_q: torch.Tensor | float) -> torch.Tensor:
    """``logit D = f - log q(a|s)`` (Eq. 3; the AIRL logit of Fu et al. 2017, the form imitation's
    ``airl.py`` also uses)."""
    return f - log_q


def airl_reward(f: torch.Tensor, log_q: torch.Tensor | float) -> torch.Tensor:
    """The imitation agent's reward ``log D - log(1 - D)``, which is the discriminator's logit."""
    return discriminator_logit(f, log_q)


class SELoss(NamedTuple):
    """Eq. 6 and how well the discriminator separates the two classes (logit > 0 means "success")."""

    loss: torch.Tensor
    acc: float  # mean of the two per-class accuracies
    acc_success: float
    acc_failure: float


def se_loss(logit_success: torch.Tensor, logit_failure: torch.Tensor) -> SELoss:
    """Binary cross-entropy with success = label 1 (Eq. 6), stable for any logit (BCE-with-logits).

    The two expectations are averaged per class and added, as in Eq. 6.
    """
    loss = F.binary_cross_entropy_with_logits(
        logit_success, torch.ones_like(logit_success)
    ) + F.binary_cross_entropy_with_logits(logit_failure, torch.zeros_like(logit_failure))
    with torch.no_grad():
        acc_s = (logit_success > 0).float().mean().item()
        acc_f = (logit_failure < 0).float().mean().item()
    return SELoss(loss, 0.5 * (acc_s + acc_f), acc_s, acc_f)


def auc(score_positive: torch.Tensor, score_negative: torch.Tensor) -> float:
    """The area under the ROC curve: P(a positive scores above a negative), ties one half
    (the Mann-Whitney U statistic over the two samples)."""
    a = score_positive.reshape(-1, 1)
    b = score_negative.reshape(1, -1)
    return ((a > b).float() + 0.5 * (a == b).float()).mean().item()


def gradient_step(
    loss: torch.Tensor, optimizer: torch.optim.Optimizer, net: torch.nn.Module, clip: float
) -> float | None:
    """One clipped step of ``optimizer`` on ``loss``; its gradient norm, or None (and no step)
    when the loss is not finite. Both discriminators train with it."""
    if not torch.isfinite(loss):
        return None
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(), clip)
    optimizer.step()
    return float(grad_norm)


LARGE_LOGIT = 20.0  # |logit D| beyond this: D is 0 or 1 to 9 digits, its gradient is gone
CHANCE_LOSS = 2.0 * math.log(2.0)  # Eq. 6 at logit 0 for both classes


class ExplosionWatch:
    """Warns once, in one line, when the discriminator's loss stays above ``factor`` times chance
    for ``patience`` episodes in a row (it does not stop the run). The count restarts on resume."""

    def __init__(self, factor: float = 10.0, patience: int = 20):
        self.factor, self.patience = factor, patience
        self.streak, self.warned = 0, False

    def check(self, episode: int, metrics: dict[str, float]) -> str | None:
        loss = metrics.get("se_heldout_loss", metrics.get("se_loss"))
        if loss is None:
            return None
        self.streak = self.streak + 1 if loss > self.factor * CHANCE_LOSS else 0
        if self.warned or self.streak < self.patience:
            return None
        self.warned = True
        return (
            f"warning: the SE discriminator has blown up at episode {episode}: loss {loss:.1f} "
            f"(chance {CHANCE_LOSS:.2f}) for {self.streak} episodes, logits "
            f"{metrics.get('se_logit_success', float('nan')):.1f} on success and "
            f"{metrics.get('se_logit_failure', float('nan')):.1f} on failure, log q in "
            f"[{metrics.get('se_log_q_min', float('nan')):.1f}, "
            f"{metrics.get('se_log_q_max', float('nan')):.1f}]; training goes on"
        )


# --- batches ------------------------------------------------------------------------------------


@dataclass
class SEBatch:
    """Transitions for the discriminator: raw states ``x, x2``, predicates ``p, p2``, action ``a``,
    environment reward ``r`` (unused, and may be None, in imitation mode)."""

    x: torch.Tensor
    p: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor | None
    x2: torch.Tensor
    p2: torch.Tensor

    def __len__(self) -> int:
        return int(self.x.shape[0])


def _get(batch: Any, name: str) -> Any:
    if isinstance(batch, Mapping):
        return batch.get(name)
    return getattr(batch, name, None)


def as_batch(batch: Any, device: torch.device | str | None = None) -> SEBatch | None:
    """An ``SEBatch`` on ``device`` from a dict or any object with fields ``x, p, a, r, x2, p2``
    (tensors or numpy arrays); ``None`` when the batch is missing or empty."""
    if batch is None:
        return None
    x = _get(batch, "x")
    if x is None or len(x) == 0:
        return None

    def tensor(name: str, float32: bool) -> torch.Tensor | None:
        v = _get(batch, name)
        if v is None:
            return None
        v = torch.as_tensor(v if isinstance(v, torch.Tensor) else np.asarray(v), device=device)
        return v.float() if float32 else v

    return SEBatch(
        x=tensor("x", False),
        p=tensor("p", True),
        a=tensor("a", False),
        r=tensor("r", True),
        x2=tensor("x2", False),
        p2=tensor("p2", True),
    )


def _as_log_q(value: torch.Tensor | float, n: int, device: torch.device) -> torch.Tensor:
    """A ``(n,)`` float tensor from whatever ``log_q_fn`` returned (scalar, ``(n,)`` or ``(n, 1)``)."""
    lq = torch.as_tensor(value, dtype=torch.float32, device=device)
    return lq.expand(n) if lq.ndim == 0 else lq.reshape(n)


# --- the trainable discriminator ----------------------------------------------------------------


class SelfExplainer:
    """The SE-Net inside its discriminator, with its Adam optimiser.

    Args:
        x_shape, n_predicates, config, generator: as for ``SENet``; ``config`` also gives lr,
            weight decay and the gradient-norm clip.
        mode: ``"outcome"`` (success vs failure, ``f`` includes ``r``) or ``"imitation"``
            (demonstrations vs agent samples, no ``r``).
        utilities_in_state: hand ``log_q_fn`` the agent's ``z = [p, u(s)]`` (``<s,p,u>`` variants)
            instead of ``z = p``. Leave it False if the closure composes ``z`` itself from ``p``.
        predicate_names: names for the per-predicate metrics (default ``"0", "1", ...``).
        device: where the SE-Net lives and computes; its initial weights are drawn on the CPU
            from ``generator`` first, so a run's net does not depend on the device.
    """

    def __init__(
        self,
        x_shape: Sequence[int],
        n_predicates: int,
        config: SENetConfig,
        generator: torch.Generator,
        *,
        mode: Mode = "outcome",
        utilities_in_state: bool = False,
        predicate_names: Sequence[str] | None = None,
        device: torch.device | str = "cpu",
    ):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.config = config
        self.mode: Mode = mode
        self.agent_state = agent_state("<s,p,u>" if utilities_in_state else "<s,p>", config)
        self.device = torch.device(device)
        self.n_predicates = int(n_predicates)
        self.encoding = config.encoding
        n_out = n_utilities(self.n_predicates, self.encoding)
        self.net = SENet(x_shape, n_out, config, generator).to(self.device)
        names = tuple(predicate_names) if predicate_names is not None else None
        if names is not None and len(names) != n_predicates:
            raise ValueError(f"{len(names)} predicate names for {n_predicates} predicates")
        self.predicate_names = names or tuple(str(i) for i in range(n_predicates))
        self.optimizer = torch.optim.Adam(
            self.net.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )

    # -- the predicate encoding: h, what the agent sees, what the figures rank --

    def h(self, u: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """The potential ``h(s, u)`` of Eq. 4 over the recipe's predicate encoding."""
        return potential(u, encode(p, self.encoding))

    def per_predicate(self, u: torch.Tensor) -> torch.Tensor:
        """``(..., N)``: how much each predicate raises h when it becomes true (``shaping.per_predicate``)."""
        return per_predicate(u, self.n_predicates, self.encoding)

    def state_utilities(self, u: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """The ``u`` of the agent's state ``<s,p,u>``: each predicate's active utility, then raw,
        clipped or normalised (``senet.u_in_state``)."""
        return state_utilities(u, p, self.config)

    # -- inference (no gradient) for the trainer --

    @torch.no_grad()
    def utilities(self, x: torch.Tensor | np.ndarray) -> torch.Tensor:
        """``u = SE-Net(x)`` without gradient; ``x`` batched ``(B, *x_shape)`` or one state."""
        x = torch.as_tensor(x, device=self.device)
        single = x.ndim == len(self.net.x_shape)
        u = self.net(x.unsqueeze(0) if single else x)
        return u.squeeze(0) if single else u

    @torch.no_grad()
    def potentials(
        self,
        x: torch.Tensor | np.ndarray,
        p: torch.Tensor | np.ndarray,
        x2: torch.Tensor | np.ndarray,
        p2: torch.Tensor | np.ndarray,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(h(s, u), h(s', u'), u, u')`` with ``u = SE-Net(x)`` and ``u' = SE-Net(x2)``."""
        u, u2 = self.utilities(x), self.utilities(x2)
        p = torch.as_tensor(p, dtype=torch.float32, device=self.device)
        p2 = torch.as_tensor(p2, dtype=torch.float32, device=self.device)
        return self.h(u, p), self.h(u2, p2), u, u2

    @torch.no_grad()
    def imitation_reward(self, batch: Any, log_q_fn: LogQFn) -> torch.Tensor:
        """SA-GAN-GCL's agent reward ``f - log q(a|s)`` with ``f = h(s', u') - h(s, u)``."""
        b = as_batch(batch, self.device)
        if b is None:
            return torch.zeros(0)
        h_s, h_s2, u, _ = self.potentials(b.x, b.p, b.x2, b.p2)
        return airl_reward(reward_estimate(h_s, h_s2), self._log_q(log_q_fn, b, u))

    # -- training --

    @torch.no_grad()
    def _log_q(self, log_q_fn: LogQFn, b: SEBatch, u: torch.Tensor) -> torch.Tensor:
        return _as_log_q(log_q_fn(b.x, self.agent_state(b.p, u.detach()), b.a), len(b), self.device)

    def _f(self, b: SEBatch, u: torch.Tensor, u2: torch.Tensor) -> torch.Tensor:
        r = b.r if self.mode == "outcome" else None
        if self.mode == "outcome" and r is None:
            raise ValueError("outcome mode needs the environment reward r in every batch")
        c = self.config
        return reward_estimate(
            self.h(u, b.p), self.h(u2, b.p2), r, reward_weight=c.reward_weight, clamp=c.log_p_clamp
        )

    def update(self, success_batch: Any, failure_batch: Any, log_q_fn: LogQFn) -> dict[str, float]:
        """One gradient step on Eq. 6; returns metrics.

        ``success_batch`` is label 1 (in imitation mode: demonstrations), ``failure_batch`` label 0
        (in imitation mode: agent samples). If either is missing or empty nothing is updated and
        ``{"se_skipped": 1.0}`` comes back (an empty failure buffer early in training is normal).
        """
        pos, neg = as_batch(success_batch, self.device), as_batch(failure_batch, self.device)
        if pos is None or neg is None:
            return {"se_skipped": 1.0}
        n_pos, n_neg = len(pos), len(neg)
        # One forward pass over every state; u' comes from s' itself.
        u_all = self.net(torch.cat([pos.x, pos.x2, neg.x, neg.x2]))
        u_pos, u2_pos, u_neg, u2_neg = torch.split(u_all, [n_pos, n_pos, n_neg, n_neg])
        lq_pos, lq_neg = self._log_q(log_q_fn, pos, u_pos), self._log_q(log_q_fn, neg, u_neg)
        logit_pos = discriminator_logit(self._f(pos, u_pos, u2_pos), lq_pos)
        logit_neg = discriminator_logit(self._f(neg, u_neg, u2_neg), lq_neg)
        out = se_loss(logit_pos, logit_neg)
        grad_norm = gradient_step(out.loss, self.optimizer, self.net, self.config.grad_clip)
        if grad_norm is None:
            return {"se_skipped": 1.0, "se_nonfinite": 1.0}
        metrics = {
            "se_loss": out.loss.item(),
            "se_acc": out.acc,
            "se_acc_success": out.acc_success,
            "se_acc_failure": out.acc_failure,
            "se_logit_success": logit_pos.mean().item(),
            "se_logit_failure": logit_neg.mean().item(),
            "se_grad_norm": float(grad_norm),
            # guards: a discriminator whose logits run away, and the q(a|s) they are made of
            "se_logit_large_share": float(
                (torch.cat([logit_pos, logit_neg]).detach().abs() > LARGE_LOGIT).float().mean()
            ),
            "se_log_q_min": float(torch.minimum(lq_pos.min(), lq_neg.min())),
            "se_log_q_max": float(torch.maximum(lq_pos.max(), lq_neg.max())),
        }
        u_mean = self.per_predicate(u_pos.detach()).mean(0)  # over the success batch's states s
        for name, value in zip(self.predicate_names, u_mean.tolist(), strict=True):
            metrics[f"se_u/{name}"] = value
        return metrics

    # -- diagnostics (no gradient, nothing updated) --

    @torch.no_grad()
    def evaluate(
        self,
        success_batch: Any,
        failure_batch: Any,
        log_q_fn: LogQFn,
        shaping: ShapingConfig | None = None,
    ) -> dict[str, float]:
        """How well the discriminator separates transitions it has not trained on.

        Returns, with the prefix ``se_heldout_``: the loss of Eq. 6 (chance: 2 ln 2), the balanced
        accuracy and each class's, the AUC of the logits (chance 0.5); the parts of the mean logit
        per class: ``se_delta_h_*`` (h(s') - h(s)), ``se_logit_r_*`` (the weighted reward),
        ``se_log_q`` (mean log q, subtracted); ``se_u_abs_mean`` and ``se_u_abs_max`` over the
        states; and with ``shaping``, ``shaping_success`` / ``shaping_failure``, the agent's
        shaping term on each class.
        """
        pos, neg = as_batch(success_batch, self.device), as_batch(failure_batch, self.device)
        if pos is None or neg is None:
            return {}
        out: dict[str, float] = {}
        logits, u_abs = {}, []
        for name, b in (("success", pos), ("failure", neg)):
            u, u2 = self.net(b.x), self.net(b.x2)
            h_s, h_s2 = self.h(u, b.p), self.h(u2, b.p2)
            log_q = self._log_q(log_q_fn, b, u)
            logits[name] = discriminator_logit(self._f(b, u, u2), log_q)
            out[f"se_delta_h_{name}"] = (h_s2 - h_s).mean().item()
            outcome = self.mode == "outcome"
            r_part = self.config.reward_weight * b.r.mean().item() if outcome else 0.0
            out[f"se_logit_r_{name}"] = float(r_part)
            out[f"se_log_q_{name}"] = log_q.mean().item()
            if shaping is not None:
                out[f"shaping_{name}"] = shaping_term(h_s, h_s2, shaping).mean().item()
            u_abs.append(u.abs())
        loss = se_loss(logits["success"], logits["failure"])
        u_abs_all = torch.cat(u_abs)
        out.update(
            {
                "se_heldout_loss": loss.loss.item(),
                "se_heldout_acc": loss.acc,
                "se_heldout_acc_success": loss.acc_success,
                "se_heldout_acc_failure": loss.acc_failure,
                "se_heldout_auc": auc(logits["success"], logits["failure"]),
                "se_u_abs_mean": u_abs_all.mean().item(),
                "se_u_abs_max": u_abs_all.max().item(),
            }
        )
        return out

    @torch.no_grad()
    def explanation_accuracy(
        self, x: torch.Tensor, pairs: Sequence[tuple[int, int]]
    ) -> tuple[float, float]:
        """The share of (true predicate, distractor) pairs the utilities rank right, averaged
        over the probe states ``x``: by signed utility (the true one raises h more) and by |u|.
        Ties count one half, so an explainer that cannot tell them apart scores 0.5."""
        v = self.per_predicate(self.net(torch.as_tensor(x, device=self.device)))
        true = torch.as_tensor([t for t, _ in pairs], device=v.device)
        other = torch.as_tensor([d for _, d in pairs], device=v.device)

        def share(a: torch.Tensor, b: torch.Tensor) -> float:
            return ((a > b).float() + 0.5 * (a == b).float()).mean().item()

        return share(v[:, true], v[:, other]), share(v[:, true].abs(), v[:, other].abs())

    # -- checkpoints --

    def state_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("mode", self.mode) != self.mode:
            raise ValueError(f"checkpoint is for mode {state['mode']!r}, this is {self.mode!r}")
        self.net.load_state_dict(state["net"])
        # A deep copy: torch's optimiser would otherwise share the moment tensors of a live state.
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
