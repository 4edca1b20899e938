"""The decoder stage: the tokenizer's decoder fine-tuned to plant the feet of generated motion.

Round 4's tokenizer reconstructs real motion with planted feet (foot skating 0.012 on 128 test clips, the
data 0.000), but the token sequences its transformers generate decode to feet that slide (0.149 on 256 test
captions): their root velocities and leg motions disagree. The encoder and the codebooks stay frozen, so
every token id, token cache and transformer trained on them stays valid; only the decoder learns, on three
terms:
  - reconstruction of real 64-frame windows (the tokenizer's own loss, through the frozen encoder),
  - closeness to the frozen original decoder on generated token sequences (all channels, the root
    channels `ROOT` `root_weight` times more: without it a prototype planted the feet by slowing the whole
    body down, its joints 71 cm from the original's on average after 600 steps, at FID 5.2 against 2.8),
  - the horizontal speed of each foot joint between frames where the original decoder has it on the
    ground (`training.losses.contact_slip_loss`): the contacts come from the frozen original, so lifting
    a foot off the ground does not lower the loss.
The generated token sequences (`generated_codes`) are sampled once per model folder from the folder's own
transformer and residual transformer on training captions, and cached beside the training state, as is the
original decoder (`REFERENCE_FILE`; the tokenizer folder holds the fine-tuned one after each checkpoint).
"""

from __future__ import annotations

import copy
import hashlib
import logging
from pathlib import Path

import numpy as np
import safetensors.torch
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.data import Dataset

from maskcontrol.data.dataset import MotionWindowDataset, TextMotionDataset
from maskcontrol.errors import InputError
from maskcontrol.files import atomic_output
from maskcontrol.generation.generate import generate_motion
from maskcontrol.generation.pipeline import MaskControlPipeline
from maskcontrol.models.checkpoint import NORMALIZER_FILE, load_component, load_model_normalizer
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import ROOT
from maskcontrol.motion.features import features_to_joints
from maskcontrol.motion.quality import foot_contact_pairs, foot_skating_ratios
from maskcontrol.training.losses import contact_slip_loss

logger = logging.getLogger(__name__)

GENERATION_BATCH = 32  # token sequences sampled per generation call while building the cache
VALIDATION_CODES = 128  # generated validation sequences (val captions) for the skating metric
REFERENCE_FILE = "decoder_reference.safetensors"  # the original decoder, in the model's training_state/


def generated_codes(model_dir: Path, data_dir: Path, split: str, count: int, seed: int) -> dict:
    """Token ids (count, N, Q) (-1 at pads) and lengths (count,) sampled by `model_dir`'s transformers (no
    control, schedule "none") for `count` captions of `split`, with their crops' lengths rounded down to
    whole tokens; cached in `model_dir/training_state/generated_<split>_<count>_<seed>.pt` and sampled again
    when the transformers or the normaliser change (`_sampler_fingerprint`)."""
    path = Path(model_dir) / "training_state" / f"generated_{split}_{count}_{seed}.pt"
    key = _sampler_fingerprint(Path(model_dir))
    if path.is_file():
        cached = torch.load(path)
        if cached.get("key") == key:
            return cached
    pipeline = MaskControlPipeline.from_pretrained(model_dir)
    dataset = TextMotionDataset(data_dir, split, normalizer=pipeline.normalizer)
    if len(dataset) < 1:
        raise InputError(f"{data_dir} has no {split} clips to caption the generated motions")
    picks = np.random.default_rng(seed).choice(len(dataset), size=count, replace=count > len(dataset))
    generator = torch.Generator().manual_seed(seed)
    max_tokens = sk.MAX_FRAMES // sk.UNIT_LENGTH
    codes, lengths = [], []
    logger.info("sampling %d token sequences of %s captions for the decoder stage", count, split)
    for start in range(0, count, GENERATION_BATCH):
        items = [dataset[int(i)] for i in picks[start : start + GENERATION_BATCH]]
        frames = torch.tensor(
            [max(sk.UNIT_LENGTH, int(x["length"]) // sk.UNIT_LENGTH * sk.UNIT_LENGTH) for x in items]
        )
        with torch.no_grad():
            cond = pipeline.encode_text([x["caption"] for x in items])
            motion = generate_motion(pipeline.models, cond, frames, schedule="none", generator=generator)
        batch = torch.full((len(items), max_tokens, motion.sampled_codes.shape[-1]), -1, dtype=torch.long)
        batch[:, : motion.sampled_codes.shape[1]] = motion.sampled_codes  # (b, N, Q)
        codes.append(batch)
        lengths.append(frames)
    result = {"codes": torch.cat(codes).to(torch.int16), "lengths": torch.cat(lengths), "key": key}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:
        torch.save(result, tmp)
    return result


def _sampler_fingerprint(model_dir: Path) -> str:
    """A short hash of the files that decide the sampled tokens: the transformers' weights, the normaliser and
    the pipeline settings (not the tokenizer: the decoder stage changes its decoder, never its codes)."""
    digest = hashlib.sha256()
    for name in (
        "transformer/model.safetensors",
        "residual/model.safetensors",
        NORMALIZER_FILE,
        "pipeline.json",
    ):
        path = model_dir / name
        digest.update(name.encode())
        digest.update(path.read_bytes() if path.is_file() else b"absent")
    return digest.hexdigest()[:16]


class _CodesAndWindows(Dataset):
    """Item i: generated sequence i (codes (N, Q), length) and a real training window (64, 263)."""

    def __init__(self, generated: dict, windows: MotionWindowDataset):
        self.codes, self.lengths, self.windows = generated["codes"], generated["lengths"], windows

    def __len__(self) -> int:
        return len(self.codes)

    def __getitem__(self, index: int) -> dict:
        window = self.windows[(index * 7919) % len(self.windows)]  # a fixed spread over the windows
        return {"codes": self.codes[index].long(), "length": self.lengths[index], "window": window}


class DecoderStage:
    """Fine-tunes `model_dir/tokenizer`'s decoder in place (see the module docstring); validation: foot
    skating of generated validation sequences and their distance to the original decoder's joints."""

    component = "tokenizer"  # the model folder's component this stage writes (not a folder of its own)

    def __init__(
        self,
        data_dir: Path,
        model_dir: Path,
        *,
        generated: int = 1536,
        slip_weight: float = 1.5,
        reference_weight: float = 1.0,
        root_weight: float = 5.0,
        seed: int = 0,
    ):
        self.model_dir = Path(model_dir)
        if not (self.model_dir / "tokenizer").is_dir():
            raise InputError(f"model folder {model_dir} has no tokenizer/ to fine-tune")
        self.normalizer = load_model_normalizer(self.model_dir)
        self.module = load_component(MotionTokenizer, self.model_dir / "tokenizer")
        self.config = self.module.config
        self.reference = copy.deepcopy(self.module.decoder).eval()  # the frozen original decoder ...
        # ... kept beside the training state (the tokenizer folder holds the fine-tuned one after a save).
        reference_path = self.model_dir / "training_state" / REFERENCE_FILE
        if reference_path.is_file():
            self.reference.load_state_dict(safetensors.torch.load_file(str(reference_path)))
        else:
            reference_path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_output(reference_path) as tmp:
                safetensors.torch.save_file(
                    {k: v.contiguous() for k, v in self.reference.state_dict().items()}, str(tmp)
                )
        for p in [*self.module.parameters(), *self.reference.parameters()]:
            p.requires_grad_(False)
        for p in self.module.decoder.parameters():
            p.requires_grad_(True)
        self.weights = (slip_weight, reference_weight, root_weight)
        windows = MotionWindowDataset(data_dir, "train", normalizer=self.normalizer, window=64)
        self.dataset = _CodesAndWindows(
            generated_codes(model_dir, data_dir, "train", generated, seed), windows
        )
        self._validation: list[tuple[Tensor, Tensor, Tensor]] | None = None
        self.val_codes = generated_codes(
            model_dir, data_dir, "val", min(VALIDATION_CODES, generated), seed + 1
        )

    def parameters(self):
        return self.module.decoder.parameters()

    def _joints(self, features: Tensor, lengths: Tensor) -> Tensor:
        return features_to_joints(self.normalizer.denormalize(features), lengths)  # (B, T, 22, 3)

    def _decode(self, decoder: nn.Module, codes: Tensor) -> Tensor:
        """Normalised features (B, 4N, 263) of codes (B, N, Q) through `decoder`."""
        return decoder(self.module.codes_to_embedding(codes).transpose(1, 2))

    def training_step(self, module: nn.Module, batch: dict, generator: torch.Generator):
        slip_weight, reference_weight, root_weight = self.weights
        self.module.encoder.eval()  # frozen: deterministic codes of the real windows (`fit` sets train mode)
        lengths = batch["length"]
        frames = int(lengths.max())
        codes = batch["codes"][:, : frames // sk.UNIT_LENGTH]  # (B, N, Q)
        decoded = self._decode(self.module.decoder, codes)  # (B, T, 263)
        with torch.no_grad():
            original = self._decode(self.reference, codes)
            contacts = torch.from_numpy(foot_contact_pairs(self._joints(original, lengths), lengths))
            real_codes = self.module.encode(batch["window"])
        valid = torch.arange(frames)[None] < lengths[:, None]  # (B, T)
        decoded_frames, original_frames = decoded[valid], original[valid]  # (frames in the lengths, 263)
        closeness = F.smooth_l1_loss(decoded_frames, original_frames)
        closeness = closeness + root_weight * F.smooth_l1_loss(
            decoded_frames[:, ROOT], original_frames[:, ROOT]
        )
        slip = contact_slip_loss(self._joints(decoded, lengths), contacts)
        reconstruction = self.module.reconstruction_loss(module.decode(real_codes), batch["window"])
        loss = reconstruction + reference_weight * closeness + slip_weight * slip
        return loss, {"slip": slip.item(), "reference": closeness.item(), "recon": reconstruction.item()}

    def _validation_batches(self) -> list[tuple[Tensor, Tensor, Tensor]]:
        """(codes, lengths, the original decoder's joints) per batch of validation sequences, decoded once."""
        if self._validation is None:
            self._validation = []
            with torch.no_grad():
                for start in range(0, len(self.val_codes["codes"]), 32):
                    codes = self.val_codes["codes"][start : start + 32].long()
                    lengths = self.val_codes["lengths"][start : start + 32]
                    original = self._joints(self._decode(self.reference, codes), lengths)
                    self._validation.append((codes, lengths, original))
        return self._validation

    def validate(self) -> dict[str, float]:
        skating, distance = [], []
        with torch.no_grad():
            for codes, lengths, original in self._validation_batches():
                joints = self._joints(self._decode(self.module.decoder, codes), lengths)
                skating.append(foot_skating_ratios(joints.numpy(), lengths.numpy()))
                valid = torch.arange(joints.shape[1])[None] < lengths[:, None]
                distance.append((joints - original).norm(dim=-1).mean(-1)[valid].numpy())
        return {
            "val_foot_skating": float(np.concatenate(skating).mean()),
            "val_distance_to_original_cm": 100 * float(np.concatenate(distance).mean()),
        }
