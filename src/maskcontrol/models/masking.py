"""The masking schedule of the masked transformer, shared by training (which tokens to hide) and sampling
(which tokens to re-mask at each unmasking step), so the two cannot drift apart (MaskGIT / MoMask)."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def cosine_schedule(t: Tensor) -> Tensor:
    """Mask ratio gamma(t) = cos(pi t / 2): 1 at t = 0 (all masked), 0 at t = 1."""
    return torch.cos(t * math.pi / 2)


def mask_lowest_confidence(scores: Tensor, counts: Tensor) -> Tensor:
    """(B, N) bool: per row, the counts[b] positions of lowest score (ties: leftmost first)."""
    ranks = scores.argsort(dim=1, stable=True).argsort(dim=1)
    return ranks < counts[:, None]
