"""``train.precision: bf16``: bfloat16 matmuls and convolutions where they pay, fp32 elsewhere.

Under ``bf16`` a chosen network runs its forward pass (and so its backward) inside
``torch.autocast(device, dtype=torch.bfloat16)``; its output is cast back to float32 at once,
so everything computed from it stays fp32: TD targets and losses, log q (SAC's density, SQL's
softmax of Q / alpha), the SE-Net's utilities, h and the discriminator's logit, the priorities.
Master weights, Adam's moments, the replay buffers and every target network's weights stay
fp32; the optimisers step in fp32. Convolutional networks also take channels-last inputs and
weights, where oneDNN's bf16 kernels are fastest.

Which networks, chosen from measurements on this machine (one thread, an Adam update, best of
4; ``make bench`` has the side-by-side line):

| network | rows | bf16 / fp32 time | chosen |
|---|---|---|---|
| [400, 300] MLP (TD3 and SAC actor and critics) | 64 | 1.06 (slower) | no |
| [400, 300] MLP (the SE-Net over an update's window states) | 128 to 1,024 | 0.93 to 0.53 | from 128 rows |
| Pacman CNN, channels-last (SQL's Q-network, the SE-Net) | 16 to 256 | 0.88 to 0.62 | from 16 rows |

A call with fewer rows (a single state when the agent acts, a small batch) stays in fp32
(``MIN_ROWS_MLP``, ``MIN_ROWS_CONV``), on the CPU; on CUDA every call runs in bf16.

``fp32`` (the default) installs no hook. Convolutional networks are channels-last under both
precisions (``apply_precision``): under fp32 that changes Pacman's last bits, never the robot's.
bf16 is emulated, and slower, on a CPU without bf16 units (AVX512-BF16 or AMX): such a run is
refused before it trains (``check_bf16``).
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from serlfd_cli.errors import SerlfdError
from serlfd_cli.system.numerics import CPU_FLAGS_ENV, cpu_flags  # noqa: F401  (the guard's CPU)

PRECISIONS = ("fp32", "bf16")
BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")
# Below these many rows a call stays in fp32: autocast's fixed cost (entering it, casting the
# weights) is more than bf16 saves. Measured here, one thread, forward of the SE-Net: the
# [400, 300] MLP is 0.17x at 1 row, 0.69x at 64, 1.08x at 128, 1.38x at 432, 1.87x at 1,024; the
# Pacman CNN 0.24x at 1, 0.88x at 4, 1.13x at 16, 1.29x at 64, 1.61x at 256.
MIN_ROWS_MLP = 128
MIN_ROWS_CONV = 16


def check_bf16(precision: str, device: str | torch.device) -> None:
    """One line and exit 2 when ``bf16`` would be emulated: a CPU without bf16 units, or a
    CUDA device without bf16 support."""
    if precision != "bf16":
        return
    kind = torch.device(device).type
    if kind == "cuda":
        if not torch.cuda.is_bf16_supported():
            raise SerlfdError(
                "this CUDA device has no bfloat16 support; use train.precision=fp32",
                field="train.precision",
            )
        return
    if not set(BF16_CPU_FLAGS) & cpu_flags():
        raise SerlfdError(
            "this CPU has no bfloat16 units (neither avx512_bf16 nor amx_bf16 in /proc/cpuinfo): "
            "bf16 would be emulated and slower than fp32; use train.precision=fp32",
            field="train.precision",
        )


def _to_fp32(out):
    if isinstance(out, torch.Tensor):
        return out.float() if out.is_floating_point() else out
    if isinstance(out, tuple):
        return tuple(_to_fp32(o) for o in out)
    if isinstance(out, list):
        return [_to_fp32(o) for o in out]
    return out


def _channels_last(arg):
    """A 4-d input (frames) in channels-last order; uint8 frames stay uint8 (a one-byte pass),
    and the encoder's own float conversion keeps the order (``ImageEncoder``, ``SENet``)."""
    if isinstance(arg, torch.Tensor) and arg.ndim == 4:
        return arg.contiguous(memory_format=torch.channels_last)
    return arg


def in_bf16(module: nn.Module, device: str | torch.device) -> nn.Module:
    """Run ``module``'s forward under bf16 autocast and hand back fp32 (see the module
    docstring); a network with convolutions also goes channels-last. Returns ``module``.

    Forward hooks, not a wrapper: the module keeps its attributes and its state-dict keys, and a
    ``deepcopy`` (a target network) carries the hooks with it."""
    kind = torch.device(device).type
    convolutional = has_conv(module)
    min_rows = MIN_ROWS_CONV if convolutional else MIN_ROWS_MLP
    if convolutional:
        module.to(memory_format=torch.channels_last)
    stack: list = []

    def enter(mod, args):
        rows = args[0].shape[0] if args and isinstance(args[0], torch.Tensor) else 0
        if kind == "cpu" and rows < min_rows:  # too few rows to pay: this call stays fp32
            stack.append(None)
            return None
        context = torch.autocast(kind, dtype=torch.bfloat16)
        context.__enter__()
        stack.append(context)
        if convolutional:
            return tuple(_channels_last(a) for a in args)
        return None

    def leave(mod, args, out):
        context = stack.pop()
        if context is None:
            return None
        context.__exit__(None, None, None)
        return _to_fp32(out)

    module.register_forward_pre_hook(enter)
    module.register_forward_hook(leave, always_call=True)
    return module


def has_conv(module: nn.Module) -> bool:
    return any(isinstance(m, nn.Conv2d) for m in module.modules())


def apply_precision(precision: str, modules: Iterable[nn.Module], device) -> None:
    """Every convolutional network of ``modules`` goes channels-last (weights here, frames in
    its encoder), whatever the precision; ``in_bf16`` on each under ``bf16``.

    Channels-last is oneDNN's fast layout for Pacman's first convolution (8 x 8, stride 4, over
    9 channels): 2 to 3 times faster than NCHW at 64 to 320 frames, in fp32 too (an AMD EPYC, AVX2).
    Its sums run in another order, so fp32 Pacman numbers differ in the last bits from NCHW's;
    a network without convolutions (the robot's) is untouched and keeps every bit."""
    for module in modules:
        if has_conv(module):
            module.to(memory_format=torch.channels_last)
        if precision != "fp32":
            in_bf16(module, device)


def optimizer_state_like_params(optimizers: Iterable[torch.optim.Optimizer]) -> None:
    """Each optimizer's per-parameter tensors (Adam's moments) in their parameter's memory layout.

    ``Optimizer.load_state_dict`` keeps the strides it was saved with, so a checkpoint written
    while the convolutions were NCHW holds NCHW moments for what are now channels-last weights;
    fused Adam pairs a weight and its moments by memory position, and would mix them up."""
    for opt in optimizers:
        for param, state in opt.state.items():
            for key, value in state.items():
                if (
                    isinstance(value, torch.Tensor)
                    and value.shape == param.shape
                    and value.stride() != param.stride()
                ):
                    state[key] = torch.empty_like(param, dtype=value.dtype).copy_(value)
