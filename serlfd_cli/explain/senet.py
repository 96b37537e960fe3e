"""The Self-Explanation Network: predicate utility weights from a raw state.

.. math::

    u = \\langle u_1, \\dots, u_N \\rangle = \\text{SE-Net}(x)

``x`` is the raw state only; the predicate values ``p`` are *not* an input (the authors' code): the net
says how much each predicate matters in this state, and ``p`` says whether it holds. The output is
linear (no squashing), one utility per predicate.

* vector states (robot domains): an MLP over ``x``, ReLU hidden layers ``config.hidden``;
* frames (Pacman, ``uint8`` of shape ``(9, 36, 100)``): ``x / 255`` through a CNN (32/64/64 channels,
  kernels 8/4/3, strides 4/2/1, ReLU; the Nature-DQN stack the authors use), then the same MLP head.

Every parameter is drawn from the ``torch.Generator`` passed in (PyTorch's default initialisation
scheme, but from that stream instead of the global one), so the same generator state gives the
same net.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, PositiveInt, field_validator
from torch import nn

# (out_channels, kernel, stride) of the frame encoder.
CONV_LAYERS: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (64, 3, 1))


class SENetNetworkConfig(BaseModel):
    """The network u = SE-Net(x) and how p meets u in h (``SENet``, ``SelfExplainer.h``)."""

    model_config = ConfigDict(extra="forbid")

    hidden: tuple[PositiveInt, ...] = Field(
        (400, 300),
        description="Hidden layer widths of the MLP (over x for vectors, after the CNN for frames).",
    )
    encoding: Literal["signed", "onehot"] = Field(
        "signed",
        description="Predicate vector inside h: signed, p in {-1,+1} with one utility each (the "
        "paper); onehot, [p false, p true] per predicate plus a constant 1, so 2N+1 utilities "
        "(the authors' code).",
    )


class SENetTrainingConfig(BaseModel):
    """Its optimiser and its updates (``SelfExplainer.update``, once per episode)."""

    model_config = ConfigDict(extra="forbid")

    lr: float = Field(1e-3, gt=0, description="Adam learning rate of the SE-Net.")
    weight_decay: float = Field(1e-5, ge=0, description="Adam (L2) weight decay of the SE-Net.")
    grad_clip: float = Field(
        10.0, gt=0, description="Maximum global L2 norm of the SE-Net gradient per update."
    )
    batch_size: int = Field(
        64,
        ge=1,
        description="Transitions per class per update: this many success and as many failure.",
    )
    updates_per_episode: int = Field(
        2, ge=0, description="SE-Net gradient steps at the start of every episode."
    )


class OutcomeBuffersConfig(BaseModel):
    """D_success, D_failure and the held-out slice it is judged on (``algorithm.buffers``)."""

    model_config = ConfigDict(extra="forbid")

    success_capacity: int = Field(
        200_000, ge=1, description="Capacity of the success buffer D_success (transitions)."
    )
    failure_capacity: int = Field(
        200_000, ge=1, description="Capacity of the failure buffer D_failure (transitions)."
    )
    holdout_every: int = Field(
        5,
        ge=0,
        description="Every k-th episode filed into D_success or D_failure (demonstrations included) "
        "goes to a held-out buffer the SE-Net never trains on, for its diagnostics; 0: none.",
    )


class LogitConfig(BaseModel):
    """The discriminator's logit that the SE loss (Eq. 6) trains through (``explain.discriminator``)."""

    model_config = ConfigDict(extra="forbid")

    reward_weight: float = Field(
        1.0,
        ge=0,
        description="Weight of the environment reward r inside the discriminator's logit: the "
        "paper's Eq. 5 and the authors' code put r in with weight 1 (name: paper); 0 leaves only "
        "h (name: r-free). The variants se-rfree, se-nu-rfree and se-nrs-rfree set r-free.",
    )

    @field_validator("reward_weight", mode="before")
    @classmethod
    def _named_logit(cls, value):
        """``paper`` and ``r-free`` stand for 1 and 0 (``serlfd_cli.variants``)."""
        from serlfd_cli.variants import LOGIT_REWARD_WEIGHT

        return LOGIT_REWARD_WEIGHT.get(value, value) if isinstance(value, str) else value

    log_p_clamp: float | None = Field(
        None,
        description="Upper clamp of f = log p inside the logit; null: none (the paper); the "
        "authors' code clamps at 50 (MAX_ENERGY).",
    )


class UtilityStateConfig(BaseModel):
    """How u enters the agent's state <s,p,u> (``explain.agent_state.UtilityState``)."""

    model_config = ConfigDict(extra="forbid")

    u_in_state: Literal["raw", "clip", "normalise"] = Field(
        "raw",
        description="How u enters the agent's state <s,p,u>: raw (the paper), clip to "
        "+-u_clip (the authors' code, 100), or normalise (u over its L2 norm, times sqrt(N)).",
    )
    u_clip: float = Field(
        100.0, gt=0, description="The bound of u_in_state: clip (the authors' 100)."
    )


class SENetConfig(
    SENetNetworkConfig,
    SENetTrainingConfig,
    OutcomeBuffersConfig,
    LogitConfig,
    UtilityStateConfig,
):
    """The recipe's ``senet:`` section: its parts above, one flat section in the YAML (the
    paper's hyperparameter table, else the authors' code). Each reader takes the part it uses."""

    model_config = ConfigDict(extra="forbid")


def conv_output_hw(height: int, width: int) -> tuple[int, int]:
    """Spatial size after the frame encoder (no padding): ``(n - kernel) // stride + 1`` per layer."""
    for _, kernel, stride in CONV_LAYERS:
        height, width = (height - kernel) // stride + 1, (width - kernel) // stride + 1
    if height < 1 or width < 1:
        raise ValueError("frames too small for the SE-Net's CNN")
    return height, width


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """ReLU MLP with a linear output layer."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width, device="meta"), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim, device="meta"))
    return nn.Sequential(*layers)


def in_encoder_layout(frames: torch.Tensor, encoder: nn.Sequential) -> torch.Tensor:
    """``frames`` in the memory order of a ``frame_encoder``'s first convolution: channels-last
    when its weights are (``algorithm.precision`` puts every convolutional network there), else
    as given. Reordering the uint8 frames is a one-byte pass; their float copy keeps the order."""
    if encoder[0].weight.is_contiguous(memory_format=torch.channels_last):
        return frames.contiguous(memory_format=torch.channels_last)
    return frames


def frame_encoder(in_channels: int) -> nn.Sequential:
    """The 32/64/64 CNN, flattened."""
    layers: list[nn.Module] = []
    for out_channels, kernel, stride in CONV_LAYERS:
        layers += [nn.Conv2d(in_channels, out_channels, kernel, stride, device="meta"), nn.ReLU()]
        in_channels = out_channels
    layers.append(nn.Flatten())
    return nn.Sequential(*layers)


def init_from_generator_(module: nn.Module, generator: torch.Generator) -> nn.Module:
    """Materialise ``module`` on the CPU and draw its parameters from ``generator``.

    Same scheme as ``nn.Linear`` / ``nn.Conv2d``'s own ``reset_parameters`` (weight Kaiming-uniform
    with ``a = sqrt(5)``, bias ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``), in module order.
    """
    module.to_empty(device="cpu")
    for layer in module.modules():
        if isinstance(layer, nn.Linear | nn.Conv2d):
            nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
            fan_in = layer.weight[0].numel()
            bound = 1.0 / math.sqrt(fan_in)
            nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
    return module


def vector_encoder(x_shape: tuple[int, ...]) -> tuple[nn.Module, int, bool]:
    """A vector state goes to the MLP head as it is."""
    return nn.Identity(), x_shape[0], False


def frames_encoder(x_shape: tuple[int, ...]) -> tuple[nn.Module, int, bool]:
    """uint8 frames ``(C, H, W)`` go through the 32/64/64 CNN first."""
    height, width = conv_output_hw(*x_shape[1:])
    return frame_encoder(x_shape[0]), CONV_LAYERS[-1][0] * height * width, True


# What the SE-Net puts before its MLP head, by the rank of the raw state: (encoder, its output
# features, whether x is frames). A new kind of observation registers its own here.
ENCODERS: dict[int, Callable[[tuple[int, ...]], tuple[nn.Module, int, bool]]] = {
    1: vector_encoder,
    3: frames_encoder,
}


class SENet(nn.Module):
    """``u = SE-Net(x)``: raw state ``x`` (batch first) to ``n_predicates`` linear utilities.

    Args:
        x_shape: shape of one raw state: ``(d,)`` for vectors, ``(C, H, W)`` for ``uint8`` frames.
        n_predicates: N, the number of utilities.
        config: widths (``config.hidden``); the training fields are read by ``SelfExplainer``.
        generator: the run's torch generator; all initial weights come from it.
    """

    def __init__(
        self,
        x_shape: Sequence[int],
        n_predicates: int,
        config: SENetConfig,
        generator: torch.Generator,
    ):
        super().__init__()
        self.x_shape = tuple(int(n) for n in x_shape)
        self.n_predicates = int(n_predicates)
        if self.n_predicates < 1:
            raise ValueError("the SE-Net needs at least one predicate")
        build = ENCODERS.get(len(self.x_shape))
        if build is None:
            raise ValueError(f"x_shape must be (d,) or (C, H, W), got {self.x_shape}")
        self.encoder, features, self.is_frames = build(self.x_shape)
        self.head = mlp(features, config.hidden, self.n_predicates)
        init_from_generator_(self, generator)
        # the head's layers as a plain tuple: ``forward`` calls them without nn.Module.__call__
        self._linears: tuple[nn.Linear, ...] = tuple(
            m for m in self.head if isinstance(m, nn.Linear)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, *x_shape) -> (B, N)``. Frames are scaled by 1/255 here.

        The head runs as ``F.linear`` / ``relu_`` on its layers: the same operations as
        ``self.head(h)``, without the module-call overhead (the trainer runs the SE-Net on every
        batch, twice per env step). uint8 frames are divided in place in their new float copy:
        the same bits as ``x.float() / 255.0``, in one pass and one allocation instead of two (a
        window batch of 256 frames is 33 MB; the second copy cost more than the CNN's first conv).
        Frames go channels-last first where the encoder is (``in_encoder_layout``).
        """
        if not self.is_frames:
            h = x.float()
        else:
            x = in_encoder_layout(x, self.encoder)
            if x.dtype == torch.float32:
                h = self.encoder(x / 255.0)  # never in place: the caller's tensor
            else:
                h = self.encoder(x.to(torch.float32).div_(255.0))
        last = len(self._linears) - 1
        for i, layer in enumerate(self._linears):
            h = F.linear(h, layer.weight, layer.bias)
            if i < last:
                h = torch.relu_(h)
        return h
