"""The agent contract the trainer relies on: ``AgentBatch`` in, metrics and PER priorities out.

Speed notes (SPEC section 10): the trainer, not the agent, should call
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
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn


@dataclass
class AgentBatch:
    """One PER batch as torch tensors on the agent's device.

    x, x1, xn: raw states (float (B, d) or uint8 frames (B, 9, 36, 100)) at t, t+1 and after the
    n-step window; z, z1, zn: the matching extra vectors (p, or [p, u]), (B, k).
    a: the stored action, float (B, action_dim) or int64 (B,).
    r1: 1-step reward (already shaped by the trainer if the variant shapes); done1: terminated
    flag of the 1-step transition (float 0/1). rn: n-step discounted return; donen: terminated
    flag at the window's end; gamma_n: gamma ** (steps in the window), per sample.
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

    def end_episode(self) -> None:
        """Per-episode schedules (SQLfD's alpha and margin weight); a no-op for TD3fD / SACfD."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...

    def to(self, device: str | torch.device) -> Agent: ...


def make_adam(
    params: Iterable[nn.Parameter], lr: float, weight_decay: float = 0.0, eps: float = 1e-8
) -> torch.optim.Adam:
    """Adam with L2 weight decay (as the authors' code), fused where supported, else foreach."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, eps=eps, foreach=True)


@torch.no_grad()
def polyak_update(source: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, all parameters in one foreach call."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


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
