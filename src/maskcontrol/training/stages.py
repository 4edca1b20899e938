"""The training stages as `TrainingTask`s for `loop.fit`: tokenizer, transformer, residual, control (and
the decoder stage of `training.decoder_stage`).

Each stage adds its component to one model folder (the layout is `models.checkpoint`'s) and reads the
components trained before it from the same folder. The losses are `training.losses`'.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.utils.data import default_collate

from maskcontrol.data.control_masks import sample_training_mask
from maskcontrol.data.dataset import MotionWindowDataset, TextMotionDataset, load_normalizer
from maskcontrol.errors import InputError
from maskcontrol.generation.logits_optimization import des_embedding
from maskcontrol.models.checkpoint import (
    NORMALIZER_FILE,
    load_component,
    load_model_normalizer,
    read_pipeline_info,
    write_pipeline_info,
)
from maskcontrol.models.config import ResidualTransformerConfig, TokenizerConfig, TransformerConfig, preset
from maskcontrol.models.control_branch import ControlBranch, ControlConfig, with_velocity_channels
from maskcontrol.models.gumbel import gumbel_noise
from maskcontrol.models.text_encoders import CachedTextEncoder, load_text_encoder
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import Normalizer, features_to_joints
from maskcontrol.training.decoder_stage import DecoderStage
from maskcontrol.training.losses import (
    masked_lm_loss,
    masked_transformer_loss,
    prepare_masked_inputs,
    residual_transformer_loss,
)
from maskcontrol.training.token_cache import TokenCache

FEATURE_BIAS = 5.0  # MoMask: root and foot-contact features weigh 5x in the tokenizer's loss
VALIDATION_SAMPLES = 128  # validation uses at most this many samples, for speed


def _frozen(module: nn.Module) -> nn.Module:
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def _validation_items(dataset: TextMotionDataset, batch_size: int) -> Iterator[dict]:
    count = min(len(dataset), VALIDATION_SAMPLES)
    for start in range(0, count, batch_size):
        batch = default_collate([dataset[i] for i in range(start, min(count, start + batch_size))])
        yield {**batch, "split": "val"}  # the token cache of the validation split


class _TextStage:
    """Shared by the stages that read (motion, caption) samples and a frozen tokenizer."""

    def __init__(self, data_dir: Path, model_dir: Path, *, with_joints: bool = False, batch_size: int = 64):
        self.model_dir = Path(model_dir)
        self.normalizer = load_model_normalizer(self.model_dir)
        info = read_pipeline_info(self.model_dir)
        self.tokenizer = _frozen(load_component(MotionTokenizer, self.model_dir / "tokenizer"))
        self.dataset = TextMotionDataset(
            data_dir, "train", normalizer=self.normalizer, with_joints=with_joints
        )
        self.val_dataset = TextMotionDataset(
            data_dir, "val", normalizer=self.normalizer, with_joints=with_joints
        )
        self.text = CachedTextEncoder(load_text_encoder(info.get("text_encoder", "minilm")))
        # Encoding every caption takes minutes on a CPU: keep the vectors beside the training state.
        cache = (
            self.model_dir
            / "training_state"
            / f"text_cache_{info.get('text_encoder', 'minilm').split(':')[0]}.pt"
        )
        if cache.is_file():
            self.text.load(cache)
        before = len(self.text)
        self.text.precompute(self.dataset.captions() + self.val_dataset.captions())
        if len(self.text) > before:
            self.text.save(cache)
        # Every clip's token ids, encoded once (minutes) instead of in every batch.
        state = self.model_dir / "training_state"
        self.tokens = {
            "train": TokenCache.build(
                self.tokenizer, self.normalizer, self.dataset.records, path=state / "token_cache_train.pt"
            ),
            "val": TokenCache.build(
                self.tokenizer, self.normalizer, self.val_dataset.records, path=state / "token_cache_val.pt"
            ),
        }
        self.batch_size = batch_size

    def cond(self, captions: list[str], device: torch.device) -> Tensor:
        return self.text.encode(list(captions)).to(device)  # (B, C)

    def codes(self, batch: dict, device: torch.device) -> tuple[Tensor, Tensor]:
        """Token ids (B, N, Q) of a batch's crops with -1 at pads (N = the padded frames / 4), and token
        lengths (B,), from the token cache of the batch's split (training batches hold train records,
        validation ones val records)."""
        split = "val" if batch.get("split") == "val" else "train"
        num_tokens = batch["features"].shape[1] // sk.UNIT_LENGTH
        codes, tokens = self.tokens[split].codes(batch["record"], batch["start"], batch["length"], num_tokens)
        return codes.to(device), tokens.to(device)


# ----------------------------------------------------------------------------------------------- tokenizer


class TokenizerStage:
    """Residual VQ-VAE on 64-frame windows; validation: MPJPE (mm) of reconstructed val motions."""

    def __init__(
        self,
        data_dir: Path,
        model_dir: Path,
        config: TokenizerConfig,
        *,
        text_encoder: str = "minilm",
        window: int = 64,
    ):
        self.model_dir = Path(model_dir)
        norm_path = self.model_dir / NORMALIZER_FILE
        if norm_path.is_file():
            self.normalizer = Normalizer.load(norm_path)
        else:
            self.normalizer = load_normalizer(Path(data_dir)).with_feature_bias(FEATURE_BIAS)
            self.model_dir.mkdir(parents=True, exist_ok=True)
            self.normalizer.save(norm_path)
        write_pipeline_info(self.model_dir, {"format": 1, "text_encoder": text_encoder})
        self.config = config
        self.module = MotionTokenizer(config)
        self.dataset = MotionWindowDataset(data_dir, "train", normalizer=self.normalizer, window=window)
        self.val_dataset = TextMotionDataset(data_dir, "val", normalizer=self.normalizer)

    def parameters(self):
        return self.module.parameters()

    def training_step(self, module: nn.Module, batch: Tensor, generator: torch.Generator):
        out = module(batch)
        loss = self.module.reconstruction_loss(out.reconstruction, batch, commit_loss=out.commit_loss)
        return loss, {"commit": out.commit_loss.item(), "perplexity": out.perplexity.item()}

    def validate(self) -> dict[str, float]:
        errors, root_aligned, count = 0.0, 0.0, 0
        device = next(self.module.parameters()).device
        for batch in _validation_items(self.val_dataset, 32):
            features, lengths = batch["features"].to(device), batch["length"].to(device)
            recon = self.module.decode(self.module.encode(features))
            real = features_to_joints(self.normalizer.denormalize(features), lengths)
            fake = features_to_joints(self.normalizer.denormalize(recon), lengths)
            valid = (torch.arange(features.shape[1], device=device)[None] < lengths[:, None]).float()
            distance = (real - fake).norm(dim=-1).mean(-1)  # (B, T)
            aligned = ((real - real[:, :, :1]) - (fake - fake[:, :, :1])).norm(dim=-1).mean(-1)
            errors += float((distance * valid).sum())
            root_aligned += float((aligned * valid).sum())
            count += float(valid.sum())
        return {"mpjpe_mm": 1000 * root_aligned / count, "global_mpjpe_mm": 1000 * errors / count}


# ----------------------------------------------------------------------------------------------- transformers


class _TokenModelStage(_TextStage):
    """A transformer stage: `_loss(module, batch, generator) -> LossOutput`; validation: CE and accuracy."""

    def parameters(self):
        return self.module.parameters()

    def training_step(self, module: nn.Module, batch: dict, generator: torch.Generator):
        out = self._loss(module, batch, generator)
        return out.loss, {"acc": out.accuracy.item()}

    def validate(self) -> dict[str, float]:
        generator = torch.Generator().manual_seed(0)
        losses = [self._loss(self.module, b, generator) for b in _validation_items(self.val_dataset, 32)]
        return {
            "val_ce": sum(x.loss.item() for x in losses) / len(losses),
            "val_acc": sum(x.accuracy.item() for x in losses) / len(losses),
        }


class TransformerStage(_TokenModelStage):
    """Base-layer masked transformer; validation: masked-token cross-entropy and accuracy."""

    def __init__(
        self, data_dir: Path, model_dir: Path, config: TransformerConfig, *, loss_on: str = "masked"
    ):
        super().__init__(data_dir, model_dir)
        if config.num_codes != self.tokenizer.num_codes:
            raise InputError(
                f"transformer num_codes {config.num_codes} != tokenizer's {self.tokenizer.num_codes}"
            )
        self.config = config
        self.module = MaskedTransformer(config)
        self.loss_on = loss_on

    def _loss(self, module: nn.Module, batch: dict, generator: torch.Generator):
        device = next(self.module.parameters()).device
        codes, tokens = self.codes(batch, device)
        return masked_transformer_loss(
            self.module,
            codes[..., 0],
            self.cond(batch["caption"], device),
            tokens,
            loss_on=self.loss_on,
            generator=generator,
            network=module,
        )


class ResidualStage(_TokenModelStage):
    """Residual transformer for quantizer layers 1..Q-1; validation: cross-entropy and accuracy."""

    def __init__(self, data_dir: Path, model_dir: Path, config: ResidualTransformerConfig):
        super().__init__(data_dir, model_dir)
        if config.num_quantizers != self.tokenizer.num_quantizers:
            raise InputError(
                f"residual num_quantizers {config.num_quantizers} != "
                f"tokenizer's {self.tokenizer.num_quantizers}"
            )
        self.config = config
        self.module = ResidualTransformer(config)

    def _loss(self, module: nn.Module, batch: dict, generator: torch.Generator):
        device = next(self.module.parameters()).device
        codes, tokens = self.codes(batch, device)
        return residual_transformer_loss(
            self.module,
            codes,
            self.cond(batch["caption"], device),
            tokens,
            generator=generator,
            network=module,
        )


# ----------------------------------------------------------------------------------------------- control


MOTION_DECODES = ("expected", "sampled")


def motion_latent(
    logits: Tensor, codebook: Tensor, motion_decode: str, *, generator: torch.Generator | None = None
) -> Tensor:
    """The latent (B, N, D) whose motion the consistency loss measures, from logits (B, N, K) over a (K, D)
    codebook: the softmax expectation ("expected", DES) or one Gumbel-argmax draw per position ("sampled"),
    exact code vectors in the forward pass with the expectation's gradient (straight-through)."""
    if motion_decode not in MOTION_DECODES:
        raise ValueError(f"motion_decode must be one of {', '.join(MOTION_DECODES)}, got {motion_decode!r}")
    expected = des_embedding(logits, codebook)  # (B, N, D)
    if motion_decode == "expected":
        return expected
    noise = gumbel_noise(logits.detach().cpu(), generator).to(logits.device)  # the CPU generator's draw
    drawn = codebook[(logits.detach() + noise).argmax(-1)]  # (B, N, D)
    return drawn + expected - expected.detach()  # the drawn codes forward, DES's gradient backward


class ControlStage(_TextStage):
    """The Logits Regularizer: logits consistency (CE on every real token) + motion consistency (masked L1
    between the targets and the decoded joints). Validation: both losses on the val split.

    motion_decode: which motion the consistency loss measures. "expected" (the paper's DES): the softmax
    expectation of the code embeddings, which a branch can move onto the targets by spreading probability over
    codes whose *average* lands there while no sampled sequence does. "sampled": one Gumbel-argmax token
    sequence per sample (what generation decodes), straight-through (its gradient is the expectation's), so
    the loss is the error of the motion the branch actually produces.
    """

    def __init__(
        self,
        data_dir: Path,
        model_dir: Path,
        config: ControlConfig,
        *,
        mode: str = "mixed",
        logits_weight: float = 0.5,
        motion_weight: float = 0.5,
        motion_decode: str = "expected",
    ):
        if motion_decode not in MOTION_DECODES:
            choices = ", ".join(MOTION_DECODES)
            raise InputError(f"motion_decode must be one of {choices}, got {motion_decode!r}")
        super().__init__(data_dir, model_dir, with_joints=True)
        self.transformer = _frozen(load_component(MaskedTransformer, self.model_dir / "transformer"))
        if config.transformer != self.transformer.config:
            raise InputError("the control config's transformer does not match the trained transformer")
        self.config = config
        self.module = ControlBranch(config, base=self.transformer)
        self.mode = mode
        self.logits_weight = logits_weight
        self.motion_weight = motion_weight
        self.motion_decode = motion_decode

    def parameters(self):
        return self.module.parameters()

    def adapt_initial_weights(self, source: ControlBranch) -> ControlBranch:
        """`--init-from` a branch without velocity channels when this one reads them: widened, unchanged."""
        if self.config.velocity_channels and not source.config.velocity_channels:
            return with_velocity_channels(source)
        return source

    def _decode(self, latent: Tensor, lengths: Tensor) -> Tensor:
        return features_to_joints(
            self.normalizer.denormalize(self.tokenizer.decode_embedding(latent)), lengths
        )

    def _losses(
        self, module: nn.Module, batch: dict, generator: torch.Generator
    ) -> tuple[Tensor, Tensor, Tensor]:
        device = next(self.module.parameters()).device
        lengths = batch["length"].to(device)
        targets = batch["joints"].to(device)  # (B, T, 22, 3)
        codes, tokens = self.codes(batch, device)
        inputs = prepare_masked_inputs(self.transformer, codes[..., 0], tokens, generator=generator)
        pad = ~inputs.valid
        codebook = self.tokenizer.codebook(0)  # (K, D)
        with torch.no_grad():
            # The motion of the current (corrupted) tokens; [MASK] decodes as the codebook mean.
            known = inputs.input_ids.clamp(max=codebook.shape[0] - 1)
            current = codebook[known]
            current = torch.where(
                (inputs.input_ids == self.transformer.mask_id)[..., None], codebook.mean(0), current
            )
            current = self._decode(current.masked_fill(pad[..., None], 0.0), lengths)
        mask = sample_training_mask(
            lengths.tolist(), targets.shape[1], mode=self.mode, joints=self.config.joints, generator=generator
        ).to(device)
        signal = self.module.signal(targets, mask, current)
        cond = self.cond(batch["caption"], device)
        offsets = module(self.transformer, inputs.input_ids, cond, tokens, signal)
        logits = self.transformer(inputs.input_ids, cond, tokens, layer_offsets=offsets)
        ce = masked_lm_loss(logits, inputs.targets, is_masked=inputs.valid, valid=inputs.valid, loss_on="all")
        latent = motion_latent(logits, codebook, self.motion_decode, generator=generator)
        latent = latent.masked_fill(pad[..., None], 0.0)  # (B, N, D)
        joints = self._decode(latent, lengths)
        l1 = (joints - targets).abs()[mask].mean()
        return ce.loss, l1, ce.accuracy

    def training_step(self, module: nn.Module, batch: dict, generator: torch.Generator):
        ce, l1, acc = self._losses(module, batch, generator)
        return self.logits_weight * ce + self.motion_weight * l1, {
            "ce": float(ce.detach()),
            "l1_m": float(l1.detach()),
            "acc": float(acc),
        }

    def validate(self) -> dict[str, float]:
        generator = torch.Generator().manual_seed(0)
        results = [self._losses(self.module, b, generator) for b in _validation_items(self.val_dataset, 32)]
        return {
            "val_l1_m": sum(float(r[1]) for r in results) / len(results),
            "val_ce": sum(float(r[0]) for r in results) / len(results),
        }


# ----------------------------------------------------------------------------------------------- entry point

# Default optimisation settings per stage for the `small` preset on 2 CPU cores (override any of them).
STAGE_DEFAULTS: dict[str, dict] = {
    "tokenizer": {"steps": 6000, "batch_size": 64, "lr": 2e-4, "warmup_steps": 500},
    "transformer": {"steps": 6000, "batch_size": 64, "lr": 2e-4, "warmup_steps": 500},
    "residual": {"steps": 4000, "batch_size": 64, "lr": 2e-4, "warmup_steps": 500},
    "control": {"steps": 2000, "batch_size": 32, "lr": 2e-4, "warmup_steps": 200},
    "evaluator": {"steps": 4000, "batch_size": 32, "lr": 1e-4, "warmup_steps": 200},
    "decoder": {"steps": 1200, "batch_size": 16, "lr": 1e-4, "warmup_steps": 50},  # round 5
}


def parse_joint_list(spec: str) -> tuple[int, ...]:
    """'all', 'standard', a body part name, or comma-separated joint names/ids."""
    spec = spec.strip().lower()
    if spec == "all":
        return sk.ALL_JOINTS
    if spec == "standard":
        return sk.STANDARD_CONTROL_JOINTS
    if spec in sk.BODY_PARTS:
        return sk.BODY_PARTS[spec]
    try:
        return tuple(sk.joint_id(j) for j in spec.split(","))
    except ValueError as error:
        raise InputError(str(error)) from None


def check_num_layers(stage: str, num_layers: int | None) -> None:
    """`--layers` (an encoder-layer count) only for the transformer and residual stages, and at least 1."""
    if num_layers is not None and stage not in ("transformer", "residual"):
        raise InputError(f"--layers applies to the transformer and residual stages, not {stage!r}")
    if num_layers is not None and num_layers < 1:
        raise InputError(f"--layers must be at least 1, got {num_layers}")


def build_stage(
    stage: str,
    data_dir: Path,
    model_dir: Path,
    *,
    preset_name: str = "small",
    text_encoder: str = "minilm",
    control_mode: str = "mixed",
    control_joints: tuple[int, ...] = sk.ALL_JOINTS,
    logits_weight: float = 0.5,
    motion_weight: float = 0.5,
    motion_decode: str = "expected",
    control_velocity_channels: bool = False,
    loss_on: str = "masked",
    num_layers: int | None = None,
    generated: int = 1536,
):
    """The TrainingTask of one stage, with the preset's architecture (or the one already in model_dir).

    generated: the decoder stage's count of generated token sequences to train on.

    num_layers overrides the preset's encoder layers of the transformer or residual stage (e.g. a 2-layer
    residual transformer that fits the bundle); the other stages take their architecture from elsewhere.
    """
    data_dir, model_dir = Path(data_dir), Path(model_dir)
    check_num_layers(stage, num_layers)
    if stage == "decoder" and generated < 1:
        raise InputError(f"--generated must be at least 1, got {generated}")
    text_dim = load_text_encoder(text_encoder).dim if stage == "tokenizer" else None
    if stage == "tokenizer":
        config = preset(preset_name, cond_dim=text_dim)
        return TokenizerStage(data_dir, model_dir, config.tokenizer, text_encoder=text_encoder)
    info = read_pipeline_info(model_dir)
    cond_dim = load_text_encoder(info.get("text_encoder", "minilm")).dim
    config = preset(preset_name, cond_dim=cond_dim)
    tokenizer_config = load_component(MotionTokenizer, model_dir / "tokenizer").config
    # The transformers must match the tokenizer actually trained (its codes and layers).
    shared = {"num_codes": tokenizer_config.num_codes, "code_dim": tokenizer_config.code_dim}
    if num_layers is not None:
        shared["num_layers"] = num_layers
    if stage == "transformer":
        return TransformerStage(
            data_dir, model_dir, dataclasses.replace(config.transformer, **shared), loss_on=loss_on
        )
    if stage == "residual":
        residual = dataclasses.replace(
            config.residual, **shared, num_quantizers=tokenizer_config.num_quantizers
        )
        return ResidualStage(data_dir, model_dir, residual)
    if stage == "control":
        transformer = load_component(MaskedTransformer, model_dir / "transformer").config
        return ControlStage(
            data_dir,
            model_dir,
            ControlConfig(
                transformer=transformer, joints=control_joints, velocity_channels=control_velocity_channels
            ),
            mode=control_mode,
            logits_weight=logits_weight,
            motion_weight=motion_weight,
            motion_decode=motion_decode,
        )
    if stage == "decoder":
        return DecoderStage(data_dir, model_dir, generated=generated)
    raise InputError(f"unknown stage {stage!r} (the evaluator's stage is maskcontrol.eval's)")
