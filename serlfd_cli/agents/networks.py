"""Networks shared by the three agents: MLP, the Pacman CNN, and the (x, z) input composition.

An agent's input is a pair ``(x, z)`` (docs/ARCHITECTURE.md, "Agents see (x, z)"): ``x`` the raw
state, a float vector ``(B, d)`` or uint8 frames ``(B, 9, 36, 100)``, and ``z`` a float vector
``(B, k)`` (``p`` or ``[p, u]``). A vector ``x`` is concatenated with ``z``; frames go through the
CNN first and ``z`` is concatenated after it (the authors' code).

Parameters are initialised from an explicit ``torch.Generator`` (``init_from_generator``), never
from torch's global RNG, so the same generator state gives the same networks. The scheme is
PyTorch's own default for ``nn.Linear`` / ``nn.Conv2d`` (Kaiming-uniform weights with a=sqrt(5),
uniform biases in +-1/sqrt(fan_in)), drawn from the given generator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

# The Pacman CNN (the authors' DQN-style encoder).
CNN_CHANNELS = (32, 64, 64)
CNN_KERNELS = (8, 4, 3)
CNN_STRIDES = (4, 2, 1)


def init_from_generator(module: nn.Module, generator: torch.Generator) -> nn.Module:
    """Re-initialise every Linear and Conv2d in ``module`` from ``generator``, in module order."""
    for m in module.modules():
        if isinstance(m, nn.Linear | nn.Conv2d):
            nn.init.kaiming_uniform_(m.weight, a=math.sqrt(5), generator=generator)
            if m.bias is not None:
                fan_in = m.weight[0].numel()
                bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
                nn.init.uniform_(m.bias, -bound, bound, generator=generator)
    return module


class MLP(nn.Module):
    """Linear layers with ReLU between them; no activation after the last layer.

    The layers live in ``self.net`` (an ``nn.Sequential``, so checkpoints keep their keys), but
    ``forward`` calls ``F.linear`` / ``relu_`` on them directly: the same operations as the
    Sequential, without three ``nn.Module.__call__`` per layer, which at batch 64 on one CPU thread
    cost about as much as the smaller matmuls (the ReLU runs in place on the fresh linear output,
    which autograd allows: ``addmm`` does not save its output).
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: Sequence[int]):
        super().__init__()
        dims = [in_dim, *hidden, out_dim]
        layers: list[nn.Module] = []
        for i in range(len(dims) - 1):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < len(dims) - 2:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)
        # a plain tuple (not registered twice); deepcopy maps it to the copied layers
        self._linears: tuple[nn.Linear, ...] = tuple(m for m in layers if isinstance(m, nn.Linear))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self._linears) - 1
        for i, layer in enumerate(self._linears):
            x = F.linear(x, layer.weight, layer.bias)
            if i < last:
                x = torch.relu_(x)
        return x


class ImageEncoder(nn.Module):
    """The Pacman CNN over stacked frames: conv 32/64/64, kernels 8/4/3, strides 4/2/1, ReLU, flatten.

    Input: frames ``(B, C, H, W)`` on the 0..255 scale (uint8, divided by 255 inside; a float input
    is taken on the same scale). ``out_dim`` is found by a dummy forward, so any frame size the
    kernels fit works, e.g. (9, 36, 100) -> 64 x 1 x 9 = 576 features.
    """

    def __init__(
        self,
        frame_shape: Sequence[int],
        channels: Sequence[int] = CNN_CHANNELS,
        kernels: Sequence[int] = CNN_KERNELS,
        strides: Sequence[int] = CNN_STRIDES,
    ):
        super().__init__()
        if not (len(channels) == len(kernels) == len(strides)):
            raise ValueError("channels, kernels and strides must have the same length")
        layers: list[nn.Module] = []
        c_in = int(frame_shape[0])
        for c, k, s in zip(channels, kernels, strides, strict=True):
            layers += [nn.Conv2d(c_in, c, kernel_size=k, stride=s), nn.ReLU()]
            c_in = c
        layers.append(nn.Flatten())
        self.net = nn.Sequential(*layers)
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, *frame_shape)).shape[1])

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        # channels-last frames where the convolutions are (algorithm.precision puts them there):
        # reordering the uint8 frames is a one-byte pass, and their float copy keeps the order
        if self.net[0].weight.is_contiguous(memory_format=torch.channels_last):
            frames = frames.contiguous(memory_format=torch.channels_last)
        if frames.dtype == torch.uint8:
            x = frames.to(torch.float32).mul_(1.0 / 255.0)  # one pass over the new float copy
        else:
            x = frames.float() / 255.0
        return self.net(x)


class InputEncoder(nn.Module):
    """(x, z, *extra) -> one feature vector: concat(x, z, *extra) or concat(CNN(x), z, *extra).

    ``extra`` lets a critic append the action in the same concatenation.
    """

    def __init__(
        self,
        x_shape: Sequence[int],
        z_dim: int,
        channels: Sequence[int] = CNN_CHANNELS,
        kernels: Sequence[int] = CNN_KERNELS,
        strides: Sequence[int] = CNN_STRIDES,
    ):
        super().__init__()
        self.x_shape = tuple(int(s) for s in x_shape)
        if len(self.x_shape) == 1:
            self.cnn: ImageEncoder | None = None
            x_dim = self.x_shape[0]
        elif len(self.x_shape) == 3:
            self.cnn = ImageEncoder(self.x_shape, channels, kernels, strides)
            x_dim = self.cnn.out_dim
        else:
            raise ValueError(f"x_shape must be (d,) or (C, H, W), got {self.x_shape}")
        self.out_dim = x_dim + int(z_dim)

    def forward(self, x: torch.Tensor, z: torch.Tensor, *extra: torch.Tensor) -> torch.Tensor:
        feats = x.float() if self.cnn is None else self.cnn(x)
        return torch.cat([feats, z.float(), *extra], dim=-1)


class DeterministicActor(nn.Module):
    """TD3 actor: tanh output in [-1, 1] per action dimension (the agent rescales to the Box)."""

    def __init__(self, x_shape: Sequence[int], z_dim: int, action_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.encoder = InputEncoder(x_shape, z_dim)
        self.mlp = MLP(self.encoder.out_dim, action_dim, hidden)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mlp(self.encoder(x, z)))


class SquashedGaussianActor(nn.Module):
    """SAC actor: a Gaussian over pre-tanh actions u, squashed by tanh into (-1, 1).

    Log-probabilities use the change of variables a = tanh(u):
    log pi(a) = log N(u; mu, sigma) - sum log(1 - tanh(u)^2), with the stable form
    log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) (as in SpinningUp / CleanRL).
    """

    def __init__(
        self,
        x_shape: Sequence[int],
        z_dim: int,
        action_dim: int,
        hidden: Sequence[int],
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
    ):
        super().__init__()
        self.encoder = InputEncoder(x_shape, z_dim)
        self.mlp = MLP(self.encoder.out_dim, 2 * action_dim, hidden)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, log_std) of the pre-tanh Gaussian."""
        mean, log_std = self.mlp(self.encoder(x, z)).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    @staticmethod
    def log_prob_pre_tanh(
        mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor
    ) -> torch.Tensor:
        """log pi(tanh(u)) in the squashed (-1, 1) space, summed over action dims: (B,)."""
        gauss = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        return (gauss - log_det).sum(dim=-1)

    def sample(
        self, x: torch.Tensor, z: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised sample: (a in (-1, 1), log pi(a)) with the noise from ``generator``."""
        mean, log_std = self(x, z)
        eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        u = mean + log_std.exp() * eps
        return torch.tanh(u), self.log_prob_pre_tanh(mean, log_std, u)


class Critic(nn.Module):
    """Q(x, z, a) -> (B,)."""

    def __init__(self, x_shape: Sequence[int], z_dim: int, action_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.encoder = InputEncoder(x_shape, z_dim)
        self.mlp = MLP(self.encoder.out_dim + action_dim, 1, hidden)

    def forward(self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.encoder(x, z, a)).squeeze(-1)


class TwinCritic(nn.Module):
    """The two Q heads of TD3 / SAC in one module (each with its own encoder and MLP)."""

    def __init__(self, x_shape: Sequence[int], z_dim: int, action_dim: int, hidden: Sequence[int]):
        super().__init__()
        self.q1 = Critic(x_shape, z_dim, action_dim, hidden)
        self.q2 = Critic(x_shape, z_dim, action_dim, hidden)

    def forward(
        self, x: torch.Tensor, z: torch.Tensor, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.q1.encoder.cnn is None:  # vector states: the encoders hold no weights, concat once
            h = self.q1.encoder(x, z, a)
            return self.q1.mlp(h).squeeze(-1), self.q2.mlp(h).squeeze(-1)
        return self.q1(x, z, a), self.q2(x, z, a)


class QNetwork(nn.Module):
    """Discrete Q(x, z, .) -> (B, n_actions): InputEncoder (CNN for frames) then an MLP."""

    def __init__(
        self,
        x_shape: Sequence[int],
        z_dim: int,
        n_actions: int,
        hidden: Sequence[int],
        channels: Sequence[int] = CNN_CHANNELS,
        kernels: Sequence[int] = CNN_KERNELS,
        strides: Sequence[int] = CNN_STRIDES,
    ):
        super().__init__()
        self.encoder = InputEncoder(x_shape, z_dim, channels, kernels, strides)
        self.mlp = MLP(self.encoder.out_dim, n_actions, hidden)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.encoder(x, z))
