"""The agent contract the trainer relies on: ``AgentBatch`` in, metrics and PER priorities out.

Speed notes (measured on this project's machines, results/BENCH.md): the trainer, not the agent, should call
``torch.set_flush_denormal(True)`` once where a run starts (a third to a half of Adam's moments go
subnormal after a few thousand updates, and CPU arithmetic on them is slow). The agents use
``torch.optim.Adam(fused=True)`` where the build supports it (about 10% faster on CPU), else the
foreach implementation. An ``update`` makes one host transfer at its end (metrics and priorities
together), no per-step syncs before it.

Randomness: an agent's networks are initialised from the ``torch.Generator`` given to its
constructor (a CPU generator, e.g. ``RunRNG.torch``); one seed drawn from that generator then seeds
the agent's own noise generator on its device, which all exploration / target / policy noise uses
and which ``state_dict`` saves. Same generator state => identical networks and actions.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn


class AgentConfig(BaseModel):
    """The fields every agent's config has (its recipe section adds the agent's own).

    An agent whose default differs says so in ``default_overrides`` (SACfD's tau), instead of
    declaring the field again. The discount is not here: it is the return's, ``replay.gamma``, and
    reaches the agent in every batch (``AgentBatch.gamma_1``, ``gamma_n``).
    """

    model_config = ConfigDict(extra="forbid")
    default_overrides: ClassVar[dict[str, Any]] = {}

    tau: float = Field(
        1e-3, gt=0, le=1, description="Polyak averaging rate of the target networks."
    )
    weight_decay: float = Field(
        1e-5, ge=0, description="L2 weight decay of the Adam optimizers (the authors' lambda2)."
    )
    lambda_nstep: float = Field(
        1.0,
        ge=0,
        description="Weight of the n-step TD loss against the 1-step one (the authors' lambda1).",
    )
    grad_clip: float | None = Field(
        None,
        gt=0,
        description="Gradient-norm clip of every network the agent trains; none if unset.",
    )

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        if cls.default_overrides:
            for name, value in cls.default_overrides.items():
                cls.model_fields[name].default = value
            cls.model_rebuild(force=True)


@dataclass
class AgentBatch:
    """One PER batch as torch tensors on the agent's device.

    x, x1, xn: raw states (float (B, d) or uint8 frames (B, 9, 36, 100)) at t, t+1 and after the
    n-step window; z, z1, zn: the matching extra vectors (p, or [p, u]), (B, k).
    a: the stored action, float (B, action_dim) or int64 (B,).
    r1: 1-step reward (already shaped by the trainer if the variant shapes); done1: terminated
    flag of the 1-step transition (float 0/1). rn: n-step discounted return; donen: terminated
    flag at the window's end; gamma_1: the discount of the 1-step target (``replay.gamma``) and
    gamma_n: gamma ** (steps in the window), per sample.
    weights: PER importance weights; is_demo: bool, True for demonstration samples.
    """

    x: torch.Tensor
    z: torch.Tensor
    a: torch.Tensor
    r1: torch.Tensor
    x1: torch.Tensor
    z1: torch.Tensor
    done1: torch.Tensor
    rn: torch.Tensor
    xn: torch.Tensor
    zn: torch.Tensor
    donen: torch.Tensor
    gamma_1: torch.Tensor
    gamma_n: torch.Tensor
    weights: torch.Tensor
    is_demo: torch.Tensor

    def to(self, device: str | torch.device) -> AgentBatch:
        return AgentBatch(
            **{f.name: getattr(self, f.name).to(device) for f in dataclasses.fields(self)}
        )

    @classmethod
    def from_numpy(
        cls, arrays: Mapping[str, np.ndarray], device: str | torch.device = "cpu"
    ) -> AgentBatch:
        """Build from numpy arrays: float64 -> float32, smaller ints -> int64, uint8 / bool kept."""
        out = {}
        for f in dataclasses.fields(cls):
            t = torch.as_tensor(np.asarray(arrays[f.name]))
            if t.dtype == torch.float64:
                t = t.float()
            elif t.dtype in (torch.int32, torch.int16, torch.int8):
                t = t.long()
            out[f.name] = t.to(device)
        return cls(**out)


@runtime_checkable
class Agent(Protocol):
    """What the trainer calls. ``x``, ``z`` in ``act`` are one state, no batch dimension."""

    def act(self, x: np.ndarray, z: np.ndarray, explore: bool) -> np.ndarray | int: ...

    def update(self, batch: AgentBatch) -> tuple[dict[str, float], np.ndarray]:
        """One gradient step; returns metrics and new PER priorities (B,) (before eps / demo bonus)."""
        ...

    def log_q(self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """log q(a|s) of the stored action a, (B,), without gradient."""
        ...

    def behaviour_log_density(
        self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> torch.Tensor:
        """log of the density (or probability) of an action the agent's ``act(explore=True)`` has
        just returned, under the policy it drew it from, (B,), without gradient: SA-GAN-GCL's
        q(a|s) (paper Eq. 2). Called before any update changes that policy."""
        ...

    def end_episode(self) -> None:
        """Per-episode schedules (SQLfD's alpha and margin weight); a no-op for TD3fD / SACfD."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...

    def to(self, device: str | torch.device) -> Agent: ...


def one_and_n_step_targets(target, batch: AgentBatch, *extra) -> tuple[torch.Tensor, torch.Tensor]:
    """(y1, yn): the 1-step and n-step TD targets from one batched forward of ``target``.

    ``target(r, x', z', done, discount, *extra)`` computes ``r + discount * (1 - done) * V(s')``;
    the 1-step half discounts by the batch's ``gamma_1``, the n-step half by its ``gamma_n``.
    """
    b = batch
    return target(
        torch.cat([b.r1, b.rn]),
        torch.cat([b.x1, b.xn]),
        torch.cat([b.z1, b.zn]),
        torch.cat([b.done1, b.donen]),
        torch.cat([b.gamma_1, b.gamma_n]),
        *extra,
    ).chunk(2)


def make_adam(
    params: Iterable[nn.Parameter], lr: float, weight_decay: float = 0.0, eps: float = 1e-8
) -> torch.optim.Adam:
    """Adam with L2 weight decay (as the authors' code), fused where supported, else foreach."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, eps=eps, foreach=True)


def _fast_adam_ok(opt: torch.optim.Optimizer) -> bool:
    """True when ``adam_step`` may call the fused kernel itself (see there)."""
    if (
        type(opt) is not torch.optim.Adam
        or opt._optimizer_step_pre_hooks
        or opt._optimizer_step_post_hooks
    ):
        return False
    from torch.optim import optimizer as _optimizer

    if _optimizer._global_optimizer_pre_hooks or _optimizer._global_optimizer_post_hooks:
        return False
    if getattr(opt, "grad_scale", None) is not None or getattr(opt, "found_inf", None) is not None:
        return False
    state = opt.state
    for group in opt.param_groups:
        if not group.get("fused") or group["amsgrad"] or group["maximize"] or group["capturable"]:
            return False
        if (
            group["differentiable"]
            or group.get("decoupled_weight_decay")
            or isinstance(group["lr"], torch.Tensor)
        ):
            return False
        for p in group["params"]:
            if p.grad is not None and (
                p.device.type != "cpu" or not state.get(p) or p.grad.is_sparse
            ):
                return (
                    False  # first step (Adam creates the state) or anything unusual: the stock path
                )
    return True


def adam_step(opt: torch.optim.Optimizer) -> None:
    """``opt.step()`` of a fused CPU ``torch.optim.Adam``, bit for bit, without its Python layers.

    Once every parameter has its state, the stock step gathers the same lists and calls
    ``torch._foreach_add_(steps, 1)`` and ``torch._fused_adam_`` with the group's floats; the
    wrappers around it (profiler record, hooks, grouping by device and dtype, ``_init_group``)
    cost about 0.1 ms a call at these sizes, a third of the kernel. Anything the fast path does
    not cover (hooks, amsgrad, a tensor lr, GPU parameters, the first step) goes through
    ``opt.step()``. The optimizer and its ``state_dict`` are the stock ones.
    """
    if not _fast_adam_ok(opt):
        opt.step()
        return
    state = opt.state
    with torch.no_grad():
        for group in opt.param_groups:
            params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                st = state[p]
                params.append(p)
                grads.append(p.grad)
                exp_avgs.append(st["exp_avg"])
                exp_avg_sqs.append(st["exp_avg_sq"])
                steps.append(st["step"])
            if not params:
                continue
            beta1, beta2 = group["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(
                params,
                grads,
                exp_avgs,
                exp_avg_sqs,
                [],
                steps,
                amsgrad=False,
                lr=group["lr"],
                beta1=float(beta1),
                beta2=float(beta2),
                weight_decay=group["weight_decay"],
                eps=group["eps"],
                maximize=False,
                grad_scale=None,
                found_inf=None,
            )


def zero_grads(opt: torch.optim.Optimizer) -> None:
    """``opt.zero_grad(set_to_none=True)`` without its profiler record and foreach grouping."""
    for group in opt.param_groups:
        for p in group["params"]:
            p.grad = None


@torch.no_grad()
def polyak_update(
    source: nn.Module | list[torch.Tensor], target: nn.Module | list[torch.Tensor], tau: float
) -> None:
    """target <- (1 - tau) * target + tau * source, all parameters in one foreach call.

    Either modules or their parameter lists (an agent caches them: ``Module.parameters()`` walks
    the module tree each call).
    """
    if isinstance(target, nn.Module):
        target = list(target.parameters())
    if isinstance(source, nn.Module):
        source = list(source.parameters())
    torch._foreach_lerp_(target, source, tau)


class no_param_grads:
    """Within the block, ``params`` do not require grad (restored after, also on an exception).

    For an actor loss that goes through a critic: autograd then computes only the gradient of
    the critic's input, not the critic weight gradients that the next critic step would throw
    away (``zero_grad(set_to_none=True)``). The actor's gradients are bit for bit the same.
    """

    def __init__(self, params: list[nn.Parameter]):
        self.params = params

    def __enter__(self) -> None:
        for p in self.params:
            p.requires_grad_(False)

    def __exit__(self, *exc) -> None:
        for p in self.params:
            p.requires_grad_(True)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A target network: same weights, no gradients."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


def clip_grads(module: nn.Module, max_norm: float | None) -> None:
    if max_norm is not None:
        nn.utils.clip_grad_norm_(module.parameters(), max_norm)


class AgentBase:
    """Shared plumbing: device, noise generator, checkpointing, device moves, input conversion.

    Subclasses fill ``self._nets`` (name -> nn.Module), ``self._optims`` (name -> Optimizer) and
    list their scalar counters in ``_counters``; ``state_dict`` covers all three plus the noise
    generator.
    """

    _counters: tuple[str, ...] = ()
    _nets: dict[str, nn.Module]
    _optims: dict[str, torch.optim.Optimizer]

    def _setup_rng(self, device: str | torch.device, generator: torch.Generator) -> None:
        if generator.device.type != "cpu":
            raise ValueError("pass a CPU torch.Generator (e.g. RunRNG.torch)")
        self.device = torch.device(device)
        seed = int(torch.randint(0, 2**62, (1,), generator=generator).item())
        self.gen = torch.Generator(device=self.device).manual_seed(seed)

    def _tensor(self, a: np.ndarray | torch.Tensor) -> torch.Tensor:
        """One state (no batch dim) -> a (1, ...) tensor on the device; float64 -> float32."""
        t = torch.as_tensor(a)
        if t.dtype == torch.float64:
            t = t.float()
        return t.to(self.device).unsqueeze(0)

    def _finish(
        self, metrics: Mapping[str, torch.Tensor | float], priorities: torch.Tensor
    ) -> tuple[dict[str, float], np.ndarray]:
        """The update's one host transfer: tensor metrics and priorities in a single copy."""
        names = [k for k, v in metrics.items() if isinstance(v, torch.Tensor)]
        parts = [priorities.detach().float().reshape(-1)] + [
            metrics[k].detach().float().reshape(1) for k in names
        ]
        flat = torch.cat(parts).cpu().numpy()
        n = priorities.numel()
        out = {k: float(v) for k, v in metrics.items() if not isinstance(v, torch.Tensor)}
        out.update({k: float(v) for k, v in zip(names, flat[n:], strict=True)})
        return {k: out[k] for k in metrics}, flat[:n].copy()

    def behaviour_log_density(
        self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> torch.Tensor:
        """SAC's and SQL's log q is the density of the policy they sample from (no update since)."""
        return self.log_q(x, z, a)

    def end_episode(self) -> None:
        return None

    def state_dict(self) -> dict[str, Any]:
        return {
            "nets": {k: m.state_dict() for k, m in self._nets.items()},
            "optims": {k: o.state_dict() for k, o in self._optims.items()},
            "counters": {k: getattr(self, k) for k in self._counters},
            "generator": self.gen.get_state(),
            "generator_device": self.device.type,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for k, m in self._nets.items():
            m.load_state_dict(state["nets"][k])
        for k, o in self._optims.items():
            o.load_state_dict(state["optims"][k])
        self._move_optim_state(self.device)
        for k in self._counters:
            setattr(self, k, state["counters"][k])
        if state["generator_device"] == self.device.type:
            self.gen.set_state(state["generator"])
        else:  # generator states do not carry across device types: reseed from the saved state
            self.gen = torch.Generator(device=self.device).manual_seed(
                _seed_from_state(state["generator"], state["generator_device"])
            )

    def _move_optim_state(self, device: torch.device) -> None:
        for o in self._optims.values():
            # Adam keeps its step count on the CPU unless fused / capturable
            step_on_device = bool(o.defaults.get("fused") or o.defaults.get("capturable"))
            for st in o.state.values():
                for k, v in st.items():
                    if isinstance(v, torch.Tensor) and (k != "step" or step_on_device):
                        st[k] = v.to(device)

    def _move_extra(self, device: torch.device) -> None:
        """Subclasses move their non-module tensors (action bounds) here."""

    def to(self, device: str | torch.device):
        device = torch.device(device)
        for m in self._nets.values():
            m.to(device)
        self._move_optim_state(device)
        self._move_extra(device)
        if device.type != self.device.type:
            self.gen = torch.Generator(device=device).manual_seed(
                _seed_from_state(self.gen.get_state(), self.device.type)
            )
        self.device = device
        return self


def _seed_from_state(state: torch.Tensor, device_type: str) -> int:
    """A deterministic seed drawn from a saved generator state (to change the generator's device)."""
    g = torch.Generator(device=device_type)
    g.set_state(state)
    return int(torch.randint(0, 2**62, (1,), generator=g, device=device_type).item())
