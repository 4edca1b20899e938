"""Padding of batched sequences: the one owner of the valid-positions mask.

A batch holds sequences of different lengths padded to a common size; position t of sample b is real when
t < lengths[b]. Frames (T) and motion tokens (N = T / 4) are both padded this way.
"""

from __future__ import annotations

import torch
from torch import Tensor


def valid_mask(lengths: Tensor, size: int) -> Tensor:
    """(B, size) bool, True at real positions (position < length) of samples with `lengths` (B,)."""
    return torch.arange(size, device=lengths.device)[None] < lengths[:, None]
