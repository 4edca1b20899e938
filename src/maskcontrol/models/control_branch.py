"""The Logits Regularizer: a ControlNet-style trainable copy of the base transformer's layers.

A control encoder (1-D convs, 4x down to the token rate) reads, for every controllable joint, the target, the
residual (target - the motion decoded from the current tokens) and an explicit mask channel, so a target at
the origin is never confused with "no target"; with `velocity_channels`, also the targets' velocity and the
residual's, in m/s, where two consecutive frames are controlled (and that mask), the quantities the motion
tokens encode (root velocity) rather than their integral. Its output enters the copied layers through a
zero-initialised linear; each copied layer's output enters the frozen base layer of the same depth through
another zero-initialised linear. At initialisation the controlled model's logits are therefore exactly the
base model's.

Unlike the authors' code (which also feeds the control embedding to the frozen branch), the frozen branch sees
only its own input, as in the paper's Fig. 2(c) and in ControlNet.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from maskcontrol.models.config import Config, TokenizerConfig, TransformerConfig
from maskcontrol.models.tokenizer import Encoder
from maskcontrol.models.transformer import MaskedTransformer
from maskcontrol.motion import skeleton as sk

CHANNELS_PER_JOINT = 7  # target xyz, residual xyz, mask
VELOCITY_CHANNELS_PER_JOINT = 7  # target velocity xyz, residual velocity xyz, mask of consecutive frames


@dataclass(frozen=True)
class ControlConfig(Config):
    """Architecture of the control branch (its transformer layers copy the base transformer's config)."""

    transformer: TransformerConfig  # the base transformer it attaches to
    joints: tuple[int, ...] = sk.ALL_JOINTS  # controllable joints (input channels), any of the 22
    encoder_width: int = 256  # conv channels of the control encoder
    encoder_depth: int = 2  # dilated ResNet blocks per resolution level of the control encoder
    encoder_dropout: float = 0.1  # dropout inside the control encoder
    velocity_channels: bool = False  # also the velocities of the targets and residuals (`control_input`)

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(int(j) for j in self.joints))
        if not self.joints or len(set(self.joints)) != len(self.joints):
            raise ValueError("joints must be a non-empty list of distinct joint ids")
        if not all(0 <= j < sk.NUM_JOINTS for j in self.joints):
            raise ValueError(f"joint ids must be in 0..{sk.NUM_JOINTS - 1}")
        if self.encoder_width <= 0 or self.encoder_depth <= 0:
            raise ValueError("encoder_width and encoder_depth must be positive")

    @classmethod
    def from_dict(cls, data: dict) -> ControlConfig:
        data = dict(data)
        data["transformer"] = TransformerConfig.from_dict(data["transformer"])
        data["joints"] = tuple(data.get("joints", sk.ALL_JOINTS))
        return cls(**data)

    @property
    def channels_per_joint(self) -> int:
        return CHANNELS_PER_JOINT + (VELOCITY_CHANNELS_PER_JOINT if self.velocity_channels else 0)


def _zero_linear(dim: int) -> nn.Linear:
    layer = nn.Linear(dim, dim)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def control_input(
    targets: Tensor, mask: Tensor, current: Tensor, joints: Sequence[int], *, velocities: bool = False
) -> Tensor:
    """The control encoder's input (B, T, C J) for the controllable `joints` (C = 7, 14 with velocities).

    targets: (B, T, 22, 3) metres; mask: (B, T, 22) bool; current: (B, T, 22, 3) joints decoded from the
    current tokens. Per joint: [target * m, (target - current) * m, m]; with `velocities`, then
    [d target * v, d (target - current) * v, v] where d is the forward difference times the frame rate (m/s)
    and v marks frames whose next frame is controlled too (0 at the last frame).
    """
    index = torch.as_tensor(list(joints), device=targets.device)
    m = mask[:, :, index].to(targets.dtype)[..., None]  # (B, T, J, 1)
    target = targets[:, :, index] * m
    residual = (targets[:, :, index] - current[:, :, index]) * m
    channels = [target, residual, m]
    if velocities:
        v = torch.cat([m[:, :-1] * m[:, 1:], torch.zeros_like(m[:, :1])], dim=1)  # (B, T, J, 1)
        channels += [_forward_difference(target) * v, _forward_difference(residual) * v, v]
    return torch.cat(channels, dim=-1).flatten(2)  # (B, T, C J)


def _forward_difference(x: Tensor) -> Tensor:
    """(x[t + 1] - x[t]) * FPS along the frames of x (B, T, ...), 0 at the last frame."""
    return torch.cat([x[:, 1:] - x[:, :-1], torch.zeros_like(x[:, :1])], dim=1) * sk.FPS


def with_velocity_channels(branch: ControlBranch) -> ControlBranch:
    """A copy of `branch` that also reads the velocity channels, computing exactly what `branch` computes:
    the encoder's first convolution gets zero weights for the new channels (fine-tuning starts from it)."""
    if branch.config.velocity_channels:
        raise ValueError("the branch already reads velocity channels")
    config = dataclasses.replace(branch.config, velocity_channels=True)
    widened = ControlBranch(config)
    state = branch.state_dict()
    first = "encoder.net.0.weight"
    weight = state[first]  # (W, 7 J, 3): channels grouped per joint
    joints = len(config.joints)
    grouped = weight.reshape(weight.shape[0], joints, CHANNELS_PER_JOINT, weight.shape[-1])
    padding = grouped.new_zeros(weight.shape[0], joints, VELOCITY_CHANNELS_PER_JOINT, weight.shape[-1])
    state[first] = torch.cat([grouped, padding], dim=2).flatten(1, 2)  # (W, 14 J, 3)
    widened.load_state_dict(state, strict=True)
    return widened


class ControlBranch(nn.Module):
    """Trainable copy of a `MaskedTransformer`'s layers, fed by a control encoder, joined by zero linears."""

    config_class = ControlConfig

    def __init__(self, config: ControlConfig, base: MaskedTransformer | None = None):
        super().__init__()
        self.config = config
        d = config.transformer.latent_dim
        encoder_config = TokenizerConfig(
            feature_dim=len(config.joints) * config.channels_per_joint,
            width=config.encoder_width,
            depth=config.encoder_depth,
            code_dim=d,
            dropout=config.encoder_dropout,
            pos_loss_weight=0.0,
        )
        self.encoder = Encoder(encoder_config)  # (B, T, C J) -> (B, d, T / 4)
        self.input_zero = _zero_linear(d)
        if base is not None:
            self.layers = copy.deepcopy(base.layers)  # start from the base weights (ControlNet)
        else:
            self.layers = MaskedTransformer(config.transformer).layers
        self.layer_zero = nn.ModuleList(_zero_linear(d) for _ in self.layers)

    def signal(self, targets: Tensor, mask: Tensor, current: Tensor) -> Tensor:
        """This branch's `control_input` (B, T, C J): its joints, with velocities when it reads them."""
        config = self.config
        return control_input(targets, mask, current, config.joints, velocities=config.velocity_channels)

    def encode(self, signal: Tensor) -> Tensor:
        """The control encoder's contribution (B, N, D) to the motion positions, from a
        signal (B, 4 N, C J)."""
        return self.input_zero(self.encoder(signal).transpose(1, 2))  # (B, N, D)

    def forward(
        self,
        base: MaskedTransformer,
        ids: Tensor,
        cond: Tensor,
        lengths: Tensor | Sequence[int] | None,
        signal: Tensor | None = None,
        *,
        force_uncond: bool = False,
        encoded: Tensor | None = None,
    ) -> list[Tensor]:
        """Per-layer offsets (each (B, N + 1, D)) for `base.forward(..., layer_offsets=...)`.

        signal: (B, 4 N, C J) from `control_input`; or `encoded` = `self.encode(signal)` (B, N, D), computed
        once and reused (both CFG passes of a sampling step see the same signal).
        """
        if encoded is None:
            if signal is None:
                raise ValueError("give the control signal or its encoding")
            encoded = self.encode(signal)
        x = base.embed(ids, cond, force_uncond=force_uncond)  # (B, N + 1, D)
        if encoded.shape[1] != ids.shape[1]:
            raise ValueError(f"control signal gives {encoded.shape[1]} tokens, ids have {ids.shape[1]}")
        h = torch.cat([x[:, :1], x[:, 1:] + encoded], dim=1)
        key_padding_mask = base.padding_mask(ids, lengths)
        offsets = []
        for layer, zero in zip(self.layers, self.layer_zero, strict=True):
            h = layer(h, src_key_padding_mask=key_padding_mask)
            offsets.append(zero(h))
        return offsets


class ControlledTransformer(nn.Module):
    """Base transformer + control branch behind the base's forward signature, for the one unmasking loop.

    `forward(..., control=encoding)` runs the base with the branch's per-layer offsets for the control
    encoding (B, N, D) from `ControlBranch.encode` (computed once per signal, reused by both CFG passes).
    """

    def __init__(self, base: MaskedTransformer, branch: ControlBranch):
        super().__init__()
        self.base = base
        self.branch = branch

    @property
    def config(self) -> TransformerConfig:
        return self.base.config

    @property
    def num_codes(self) -> int:
        return self.base.num_codes

    @property
    def mask_id(self) -> int:
        return self.base.mask_id

    @property
    def pad_id(self) -> int:
        return self.base.pad_id

    def forward(
        self, ids: Tensor, cond: Tensor, lengths=None, *, control: Tensor, force_uncond: bool = False
    ) -> Tensor:
        """Logits (B, N, K) of the base steered by the control encoding `control` (B, N, D)."""
        offsets = self.branch(self.base, ids, cond, lengths, force_uncond=force_uncond, encoded=control)
        return self.base(ids, cond, lengths, layer_offsets=offsets, force_uncond=force_uncond)
