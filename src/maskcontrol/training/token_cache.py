"""Token ids of a dataset split under a frozen tokenizer, encoded once instead of in every training batch.

The transformer, residual and control stages train on the token ids of (cropped) dataset motions. A crop
starts at any frame, so every clip is encoded in its four phases (frames 0.., 1.., 2.., 3.. onward): a crop
starting at frame s = 4 k + p of `length` frames takes tokens k .. k + length / 4 of phase p. (A crop's tokens
then see the clip around the crop, where encoding the crop alone sees zero padding: the edge tokens may
differ, the rest are the same.) The cache lives beside the training state, keyed by a fingerprint of the
tokenizer's weights, the normaliser and the clips, and is rebuilt when any of them changes.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from maskcontrol.data.dataset import MotionRecord
from maskcontrol.files import atomic_output
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import Normalizer

logger = logging.getLogger(__name__)

ENCODE_BATCH = 64  # clips encoded per tokenizer call while building the cache


def fingerprint(tokenizer: MotionTokenizer, normalizer: Normalizer, records: list[MotionRecord]) -> str:
    """A short hash of the tokenizer's encoder and codebooks, the normaliser and the clips' names and lengths
    (the ids do not depend on the decoder, which the decoder stage fine-tunes)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(tokenizer.state_dict().items()):
        if name.startswith("decoder."):
            continue
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    digest.update(np.asarray(normalizer.mean, dtype=np.float64).tobytes())
    digest.update(np.asarray(normalizer.std, dtype=np.float64).tobytes())
    for record in records:
        digest.update(f"{record.name}:{len(record.features)};".encode())
    return digest.hexdigest()[:16]


class TokenCache:
    """Token ids (4 phases x tokens x quantizers) of every record of one split."""

    def __init__(self, phases: list[list[Tensor]], key: str):
        self.phases = phases  # phases[p][i]: (N_i, Q) int16 ids of record i encoded from frame p on
        self.key = key

    @classmethod
    def build(
        cls,
        tokenizer: MotionTokenizer,
        normalizer: Normalizer,
        records: list[MotionRecord],
        *,
        path: Path | None = None,
    ) -> TokenCache:
        """Load the cache at `path` if its fingerprint matches, else encode every record and save it there."""
        key = fingerprint(tokenizer, normalizer, records)
        if path is not None and path.is_file():
            stored = torch.load(path, map_location="cpu", weights_only=True)
            if isinstance(stored, dict) and stored.get("key") == key:
                return cls(stored["phases"], key)
        logger.info("encoding %d clips in 4 phases for the token cache", len(records))
        device = next(tokenizer.parameters()).device
        phases: list[list[Tensor]] = []
        with torch.no_grad():
            for phase in range(sk.UNIT_LENGTH):
                encoded: list[Tensor] = []
                for start in range(0, len(records), ENCODE_BATCH):
                    # Normalised a batch at a time: a split's clips at once would double its memory.
                    chunk = [
                        normalizer.normalize(r.features[phase:]).astype(np.float32)
                        for r in records[start : start + ENCODE_BATCH]
                    ]
                    frames = max(len(c) for c in chunk) // sk.UNIT_LENGTH * sk.UNIT_LENGTH
                    batch = torch.zeros(len(chunk), frames, chunk[0].shape[1])
                    for i, clip in enumerate(chunk):
                        usable = len(clip) // sk.UNIT_LENGTH * sk.UNIT_LENGTH
                        batch[i, :usable] = torch.from_numpy(clip[:usable])
                    codes = tokenizer.encode(batch.to(device)).cpu()  # (b, N, Q)
                    for i, clip in enumerate(chunk):
                        encoded.append(codes[i, : len(clip) // sk.UNIT_LENGTH].to(torch.int16).clone())
                phases.append(encoded)
        cache = cls(phases, key)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_output(path) as partial:
                torch.save({"key": key, "phases": phases}, partial)
        return cache

    def codes(
        self, records: Tensor, starts: Tensor, lengths: Tensor, num_tokens: int
    ) -> tuple[Tensor, Tensor]:
        """Token ids (B, num_tokens, Q) long, -1 at pads, of crops (record index, start frame, length in
        frames, a multiple of 4) and their token lengths (B,)."""
        tokens = lengths // sk.UNIT_LENGTH  # (B,)
        quantizers = self.phases[0][0].shape[1]
        out = torch.full((len(records), num_tokens, quantizers), -1, dtype=torch.long)
        for b, (record, start, count) in enumerate(
            zip(records.tolist(), starts.tolist(), tokens.tolist(), strict=True)
        ):
            first = start // sk.UNIT_LENGTH
            out[b, :count] = self.phases[start % sk.UNIT_LENGTH][record][first : first + count].long()
        return out, tokens
