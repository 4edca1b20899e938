"""`MaskControlPipeline`: the one public way to generate (text, joint control, objectives), and its folders.

pipe = MaskControlPipeline.from_pretrained()            # the bundled model
out = pipe(["a person walks in a circle"], [120], control=[signal], seed=0)
out.joints  # (B, T, 22, 3) metres
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal, check_reachable, stack_controls
from maskcontrol.generation.generate import MotionModels, Objective, decode_latent, generate_motion
from maskcontrol.generation.rig_solve import RigSolveConfig
from maskcontrol.generation.schedule import OptimizationSchedule
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.generation.unmasking import SamplingConfig
from maskcontrol.models.checkpoint import (
    NORMALIZER_FILE,
    load_component,
    load_model_normalizer,
    read_pipeline_info,
    save_component,
    write_pipeline_info,
)
from maskcontrol.models.control_branch import ControlBranch
from maskcontrol.models.text_encoders import load_text_encoder
from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import Normalizer
from maskcontrol.motion.rig import Rig, RigMotion, canonical_rig

MAX_TEXT_CHARS = 2000  # longer prompts are refused (the encoder truncates at 256 tokens anyway)


def default_model_dir() -> Path:
    """The bundled model shipped inside the package."""
    return Path(str(resources.files("maskcontrol") / "pretrained" / "default"))


@dataclass
class MotionOutput:
    texts: list[str]
    lengths: list[int]  # frames
    features: np.ndarray  # (B, T, 263) the decoder's de-normalised features, zero after each length
    joints: np.ndarray  # (B, T, 22, 3) metres, zero after each length: the rig's motion when it was solved
    decoded_joints: np.ndarray  # (B, T, 22, 3) the decoder's joints before the rig solve (canonical size)
    # (B, N, Q) token ids sampled before the final-latent optimisation (-1 at pads); decoding them gives the
    # motion before that optimisation, not `joints`.
    sampled_codes: np.ndarray
    rig: Rig | None = None  # the skeleton of the rig solve, None when it did not run
    root: np.ndarray | None = None  # (B, T, 3) root translations of the rig motion
    rotations: np.ndarray | None = None  # (B, T, 22, 3, 3) local rotations of the rig motion
    contacts: np.ndarray | None = (
        None  # (B, T, 4) bool foot contacts [left ankle, left foot, right ankle, right foot]
    )

    def motion(self, i: int) -> np.ndarray:
        """Joints (length_i, 22, 3) of sample i."""
        return self.joints[i, : self.lengths[i]]

    def sample(self, i: int) -> MotionSample:
        """Sample i cut to its length."""
        n = self.lengths[i]
        rig_motion = None
        if self.rig is not None and self.root is not None and self.rotations is not None:
            rig_motion = RigMotion(self.rig, self.root[i, :n], self.rotations[i, :n])
        return MotionSample(
            self.texts[i],
            self.joints[i, :n],
            self.features[i, :n],
            self.decoded_joints[i, :n] * self.scale,
            rig_motion,
            None if self.contacts is None else self.contacts[i, :n],
        )

    @property
    def scale(self) -> float:
        """The rig's size relative to the canonical skeleton (1 without a rig)."""
        return 1.0 if self.rig is None else self.rig.scale


@dataclass
class MotionSample:
    """One generated motion, cut to its length."""

    text: str
    joints: np.ndarray  # (T, 22, 3) metres: the rig's motion when the rig solve ran
    features: np.ndarray  # (T, 263) the decoder's features
    decoded_joints: np.ndarray  # (T, 22, 3) the decoder's joints at the rig's size (before the rig solve)
    rig_motion: RigMotion | None = None  # root translations and local rotations, when the rig solve ran
    contacts: np.ndarray | None = None  # (T, 4) bool foot contacts the rig solve kept planted


def validate_text(text: object, what: str = "a text prompt") -> str:
    """`text` stripped; InputError naming `what` unless it is a non-empty string of at most MAX_TEXT_CHARS
    characters without control characters."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"{what} must be a non-empty string")
    if len(text) > MAX_TEXT_CHARS:
        raise InputError(f"{what} must be at most {MAX_TEXT_CHARS} characters, got {len(text)}")
    check_text_characters(text, what)
    return text.strip()


def validate_texts(texts: Sequence[str] | str) -> list[str]:
    """One prompt or a list of prompts, each checked by `validate_text`."""
    return [validate_text(text) for text in ([texts] if isinstance(texts, str) else texts)]


def check_text_characters(text: str, what: str = "a text prompt") -> None:
    """InputError for control characters (other than tab / newline / carriage return) and for lone surrogates
    (undecodable bytes on the command line). Any other Unicode text (accents, CJK, emoji) is fine."""
    for index, char in enumerate(text):
        code = ord(char)
        if 0xD800 <= code <= 0xDFFF:
            raise InputError(f"{what} is not valid UTF-8 (an undecodable byte at character {index})")
        if (code < 0x20 and char not in "\t\n\r") or 0x7F <= code <= 0x9F:
            raise InputError(f"{what} contains the control character U+{code:04X} at character {index}")


def validate_lengths(lengths: Sequence[int], count: int) -> list[int]:
    if isinstance(lengths, int | np.integer):
        lengths = [int(lengths)] * count
    lengths = list(lengths)
    if len(lengths) != count:
        raise InputError(f"got {count} prompts but {len(lengths)} lengths")
    out = []
    for length in lengths:
        if isinstance(length, bool) or not isinstance(length, int | np.integer):  # no floats here, even 120.0
            raise InputError(f"length must be an integer number of frames, got {length!r}")
        out.append(sk.validate_length(int(length)))
    return out


def resolve_device(device: str | torch.device) -> torch.device:
    """A torch device that exists here: InputError for an unknown name or an absent GPU."""
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise InputError(f"unknown device {str(device)[:40]!r}; use cpu, cuda or cuda:N") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(f"device {str(device)!r} asked for, but no CUDA GPU is available here; use cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise InputError(f"device {str(device)!r}: only {torch.cuda.device_count()} CUDA GPU(s) here")
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise InputError("device 'mps' asked for, but MPS is not available here; use cpu")
    elif device.type != "cpu":
        raise InputError(f"unsupported device {str(device)!r}; use cpu, cuda or cuda:N")
    return device


class MaskControlPipeline:
    """Tokenizer + base/residual transformers + optional control branch + text encoder + normaliser."""

    def __init__(
        self,
        tokenizer: MotionTokenizer,
        transformer: MaskedTransformer,
        residual: ResidualTransformer | None,
        normalizer: Normalizer,
        *,
        control_branch: ControlBranch | None = None,
        text_encoder: str = "minilm",
        device: str | torch.device = "cpu",
    ):
        self.tokenizer = tokenizer
        self.transformer = transformer
        self.residual = residual
        self.control_branch = control_branch
        self.normalizer = normalizer
        self.text_encoder_spec = text_encoder
        self._text_encoder = None
        self.device = torch.device(device)
        for module in self._modules():
            module.eval().to(self.device)
            for p in module.parameters():
                p.requires_grad_(False)

    def _modules(self) -> list[nn.Module]:
        return [
            m for m in (self.tokenizer, self.transformer, self.residual, self.control_branch) if m is not None
        ]

    @property
    def text_encoder(self):
        if self._text_encoder is None:
            self._text_encoder = load_text_encoder(self.text_encoder_spec).to(self.device)
        return self._text_encoder

    # ---------------------------------------------------------------------------------------------- files

    @classmethod
    def from_pretrained(
        cls,
        model_dir: str | Path | None = None,
        *,
        device: str | torch.device = "cpu",
        text_encoder: str | None = None,
    ) -> MaskControlPipeline:
        """Load a model folder (default: the bundled model). Components that are absent stay None
        (residual, control); tokenizer and transformer are required."""
        model_dir = Path(model_dir) if model_dir is not None else default_model_dir()
        device = resolve_device(device)
        if not model_dir.is_dir():
            raise InputError(f"model folder not found: {model_dir}")
        info = read_pipeline_info(model_dir)
        normalizer = load_model_normalizer(model_dir)
        for required in ("tokenizer", "transformer"):
            if not (model_dir / required).is_dir():
                raise InputError(f"model folder {model_dir} has no {required}/ (train it first)")
        tokenizer = load_component(MotionTokenizer, model_dir / "tokenizer")
        transformer = load_component(MaskedTransformer, model_dir / "transformer")
        residual = (
            load_component(ResidualTransformer, model_dir / "residual")
            if (model_dir / "residual").is_dir()
            else None
        )
        control = (
            load_component(ControlBranch, model_dir / "control") if (model_dir / "control").is_dir() else None
        )
        return cls(
            tokenizer,
            transformer,
            residual,
            normalizer,
            control_branch=control,
            text_encoder=text_encoder or info.get("text_encoder", "minilm"),
            device=device,
        )

    def save_pretrained(self, model_dir: str | Path, *, dtype: torch.dtype | None = None) -> None:
        """Write the pipeline folder; `dtype=torch.float16` stores weights in half precision
        (loaded as fp32)."""
        model_dir = Path(model_dir)
        model_dir.mkdir(parents=True, exist_ok=True)
        self.normalizer.save(model_dir / NORMALIZER_FILE)
        write_pipeline_info(model_dir, {"format": 1, "text_encoder": self.text_encoder_spec})
        save_component(self.tokenizer, self.tokenizer.config, model_dir / "tokenizer", dtype=dtype)
        save_component(self.transformer, self.transformer.config, model_dir / "transformer", dtype=dtype)
        if self.residual is not None:
            save_component(self.residual, self.residual.config, model_dir / "residual", dtype=dtype)
        if self.control_branch is not None:
            save_component(
                self.control_branch, self.control_branch.config, model_dir / "control", dtype=dtype
            )

    # --------------------------------------------------------------------------------------------- generation

    @property
    def models(self) -> MotionModels:
        return MotionModels(
            self.tokenizer, self.transformer, self.residual, self.normalizer, self.control_branch
        )

    def decode_codes(self, codes: np.ndarray, lengths: Sequence[int]) -> np.ndarray:
        """Joints (B, T, 22, 3) of token ids (B, N, Q) (-1 at pads), e.g. `MotionOutput.sampled_codes`."""
        codes = torch.as_tensor(codes, device=self.device)
        lengths = torch.as_tensor(list(lengths), device=self.device)
        with torch.no_grad():
            latent = self.tokenizer.codes_to_embedding(codes)
            return decode_latent(self.models, latent, lengths)[1].cpu().numpy()

    def encode_text(self, texts: list[str]) -> Tensor:
        return self.text_encoder.encode(texts).to(self.device)  # (B, C)

    def __call__(
        self,
        texts: Sequence[str] | str,
        lengths: Sequence[int] | int,
        *,
        control: Sequence[ControlSignal | None] | ControlSignal | None = None,
        objective: Objective | None = None,
        schedule: OptimizationSchedule | str = "fast",
        sampling: SamplingConfig | None = None,
        use_control_branch: bool = True,
        finish: bool = True,
        rig: Rig | None = None,
        rig_solve: RigSolveConfig | None = None,
        seed: int | None = None,
        progress: bool = False,
    ) -> MotionOutput:
        """Generate one motion per text. lengths: frames per text (40..196, any number).

        control: one ControlSignal per text (or one for all, or None); its targets must lie within the length.
        objective: a differentiable (joints (B, T, 22, 3), lengths (B,)) -> (B,) loss (see `objectives`).
        finish: run the rig solve (a rigid, planted, on-target skeleton motion; the default) on `rig`
            (default: the canonical skeleton); False returns the decoder's joints (the ablation).
        """
        texts = validate_texts(texts)
        lengths = validate_lengths(lengths, len(texts))
        if seed is not None and (
            isinstance(seed, bool)
            or not isinstance(seed, int | np.integer)
            or not -(2**63) <= int(seed) < 2**63
        ):
            raise InputError(f"seed must be an integer in -2**63..2**63-1, got {str(seed)[:40]}")
        controls = self._controls(control, lengths)
        rig = (rig or canonical_rig()) if finish else None
        if rig is not None:
            for signal in controls:
                if signal is not None:
                    check_reachable(signal, rig)
        generator = torch.Generator(device=self.device)
        generator.manual_seed(int(seed) if seed is not None else int(torch.randint(2**31, (1,))))
        frames = -(-max(lengths) // sk.UNIT_LENGTH) * sk.UNIT_LENGTH  # the frames the tokens cover
        control_tensors = None
        if any(c is not None for c in controls):
            signals = [
                c if c is not None else ControlSignal.empty(n) for c, n in zip(controls, lengths, strict=True)
            ]
            targets, mask, weights = stack_controls(signals, frames)
            control_tensors = ControlTensors(targets, mask, weights)
        result = generate_motion(
            self.models,
            self.encode_text(texts),
            torch.tensor(lengths, device=self.device),
            control=control_tensors,
            objective=objective,
            sampling=sampling,
            schedule=schedule,
            use_control_branch=use_control_branch,
            rig=rig,
            rig_solve=rig_solve,
            generator=generator,
            progress=progress,
        )
        solution = result.rig_solution
        return MotionOutput(
            texts,
            lengths,
            result.features.cpu().numpy(),
            result.joints.cpu().numpy(),
            result.decoded_joints.cpu().numpy(),
            result.sampled_codes.cpu().numpy(),
            rig,
            None if solution is None else solution.root.cpu().numpy(),
            None if solution is None else solution.rotations.cpu().numpy(),
            None if solution is None else solution.contacts.cpu().numpy(),
        )

    @staticmethod
    def _controls(control, lengths: list[int]) -> list[ControlSignal | None]:
        if control is None:
            return [None] * len(lengths)
        if isinstance(control, ControlSignal):
            control = [control] * len(lengths)
        control = list(control)
        if len(control) != len(lengths):
            raise InputError(f"got {len(lengths)} prompts but {len(control)} control signals")
        out = []
        for signal, length in zip(control, lengths, strict=True):
            if signal is None:
                out.append(None)
                continue
            if signal.length < length:
                signal = signal.padded(length)
            elif signal.length > length:
                if signal.mask[length:].any():
                    raise InputError(f"control targets beyond frame {length - 1} of a {length}-frame motion")
                signal = ControlSignal(signal.targets[:length], signal.mask[:length], signal.weights[:length])
            out.append(signal)
        return out
