"""Gumbel noise: the one sampler used by the tokenizer's stochastic code assignment, token sampling
and DES."""

from __future__ import annotations

import torch
from torch import Tensor

TINY = 1e-20  # keeps both logarithms finite (u = 0 and u = 1 would give +-inf)


def gumbel_noise(like: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Standard Gumbel(0, 1) noise shaped like `like`: -log(-log u), u ~ U(0, 1), on its device and dtype."""
    u = torch.rand(like.shape, generator=generator, device=like.device, dtype=like.dtype)
    return -torch.log((-torch.log(u.clamp(TINY, 1.0))).clamp(min=TINY))
