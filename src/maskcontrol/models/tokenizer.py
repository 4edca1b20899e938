"""The motion tokenizer: MoMask's residual VQ-VAE over normalised 263-d HumanML3D features.

features (B, T, F) --encoder--> z (B, N, D), N = T / 4
z --Q residual EMA quantizers--> codes (B, N, Q), each code a row of that layer's (K, D) codebook
sum of the Q code vectors (B, N, D) --decoder--> features (B, T, F)

Codebooks are buffers updated by EMA (no codebook loss); dead codes are reset to encoder vectors of the
current batch. In training the code assignment is stochastic (Gumbel, temperature 0.5) and a random tail of
quantizer layers is dropped; in eval mode the assignment is the nearest code. A code id of -1 (padding, a
dropped layer) stands for the zero vector everywhere.

Data parallel training: when `torch.distributed` is initialised with more than one process, every training
forward keeps the quantizers identical on all ranks, as if one process saw the global batch: the EMA batch
statistics are summed across ranks (all_reduce), the first-batch codebook init and the dead-code replacements
are drawn on rank 0 from the vectors of all ranks (all_gather) and broadcast, and the number of layers kept by
quantize dropout is rank 0's. Every rank must therefore run the same training forwards (as under DDP); to
train one alone inside a process group, set `sync_distributed = False` on the `ResidualQuantizer` and its
layers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn.functional as F
from einops import rearrange
from torch import Tensor, nn

from maskcontrol.models.config import TokenizerConfig
from maskcontrol.models.gumbel import gumbel_noise
from maskcontrol.motion.feature_layout import RIC


@dataclass
class TokenizerOutput:
    reconstruction: Tensor  # (B, T, F) decoded features
    commit_loss: Tensor  # () mean commitment loss over the quantizer layers that ran
    perplexity: Tensor  # () mean codebook perplexity over those layers (for logging)
    codes: Tensor  # (B, N, Q) long code ids, -1 for dropped layers


@dataclass
class QuantizerOutput:
    quantized: Tensor  # (B, N, D) sum of the layers' code vectors (straight-through in training)
    codes: Tensor  # (B, N, Q) long, -1 for dropped layers
    commit_loss: Tensor  # ()
    perplexity: Tensor  # ()


# ----------------------------------------------------------------------------------------- conv blocks


class ResConvBlock(nn.Module):
    """x + Dropout(Conv1x1(ReLU(DilatedConv3(ReLU(x)))))."""

    def __init__(self, width: int, dilation: int, dropout: float):
        super().__init__()
        self.conv1 = nn.Conv1d(width, width, kernel_size=3, padding=dilation, dilation=dilation)
        self.conv2 = nn.Conv1d(width, width, kernel_size=1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:  # (B, C, T)
        return x + self.dropout(self.conv2(F.relu(self.conv1(F.relu(x)))))


def _resnet(width: int, depth: int, growth: int, dropout: float) -> nn.Sequential:
    # Dilations growth^0 .. growth^(depth-1), largest first (MoMask's reverse_dilation, in both directions).
    dilations = [growth**i for i in range(depth)][::-1]
    return nn.Sequential(*(ResConvBlock(width, d, dropout) for d in dilations))


class Encoder(nn.Module):
    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        w = cfg.width
        layers: list[nn.Module] = [nn.Conv1d(cfg.feature_dim, w, 3, padding=1), nn.ReLU()]
        for _ in range(cfg.down_t):
            layers += [
                nn.Conv1d(w, w, 4, stride=2, padding=1),
                _resnet(w, cfg.depth, cfg.dilation_growth, cfg.dropout),
            ]
        layers.append(nn.Conv1d(w, cfg.code_dim, 3, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, features: Tensor) -> Tensor:
        return self.net(rearrange(features, "b t f -> b f t"))  # (B, D, N)


class Decoder(nn.Module):
    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        w = cfg.width
        layers: list[nn.Module] = [nn.Conv1d(cfg.code_dim, w, 3, padding=1), nn.ReLU()]
        for _ in range(cfg.down_t):
            layers += [
                _resnet(w, cfg.depth, cfg.dilation_growth, cfg.dropout),
                nn.Upsample(scale_factor=2, mode="nearest"),
                nn.Conv1d(w, w, 3, padding=1),
            ]
        layers += [nn.Conv1d(w, w, 3, padding=1), nn.ReLU(), nn.Conv1d(w, cfg.feature_dim, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: Tensor) -> Tensor:  # (B, D, N)
        return rearrange(self.net(z), "b f t -> b t f")  # (B, T, F)


# ----------------------------------------------------------------------------------------- quantizers


def _tile(x: Tensor, rows: int) -> Tensor:
    """At least `rows` rows: repeat x (M, D) with a little noise when M < rows (MoMask `_tile`)."""
    m, d = x.shape
    if m >= rows:
        return x
    out = x.repeat(math.ceil(rows / m), 1)
    return out + torch.randn_like(out) * (0.01 / math.sqrt(d))


def _sync_world_size(enabled: bool) -> int:
    """Processes to keep a quantizer in sync across: the default group's size if initialised, else 1."""
    if enabled and dist.is_available() and dist.is_initialized():
        return dist.get_world_size()
    return 1


def _gather_rows(x: Tensor, world_size: int) -> Tensor:
    """The rows of x (M_r, D) of every rank, concatenated in rank order: the same
    (sum M_r, D) on each rank."""
    size = torch.tensor([x.shape[0]], device=x.device)
    sizes = [torch.zeros_like(size) for _ in range(world_size)]
    dist.all_gather(sizes, size)
    counts = [int(s) for s in sizes]
    padded = x.new_zeros(max(counts), x.shape[1])
    padded[: x.shape[0]] = x
    chunks = [torch.empty_like(padded) for _ in range(world_size)]
    dist.all_gather(chunks, padded.contiguous())
    return torch.cat([chunk[:count] for chunk, count in zip(chunks, counts, strict=True)])


def _perplexity(counts: Tensor) -> Tensor:
    prob = counts / counts.sum().clamp(min=1.0)
    return torch.exp(-(prob * torch.log(prob + 1e-7)).sum())


class EMAQuantizer(nn.Module):
    """One VQ layer with an EMA codebook and dead-code reset (MoMask `QuantizeEMAReset`).

    The codebook and its EMA statistics are buffers: they are saved with the model and never get gradients.
    Under torch.distributed the training updates are synchronised across ranks (see the module docstring).
    """

    def __init__(self, num_codes: int, code_dim: int, ema_decay: float):
        super().__init__()
        self.num_codes = num_codes
        self.ema_decay = ema_decay
        self.sync_distributed = True  # share EMA statistics, init and resets across torch.distributed ranks
        self.register_buffer("codebook", torch.zeros(num_codes, code_dim))  # (K, D)
        self.register_buffer("code_sum", torch.zeros(num_codes, code_dim))  # (K, D) EMA of summed assignees
        self.register_buffer("code_count", torch.zeros(num_codes))  # (K,) EMA of assignment counts
        self.register_buffer("initialized", torch.tensor(False))

    def distances(self, x: Tensor) -> Tensor:
        """Squared distances (M, K) from each row of x (M, D) to each code."""
        c = self.codebook
        return x.pow(2).sum(-1, keepdim=True) - 2 * x @ c.t() + c.pow(2).sum(-1)[None]

    def assign(self, x: Tensor, temperature: float = 0.0) -> Tensor:
        """Code ids (M,) of x (M, D): the nearest code, or Gumbel-argmax of -dist / temperature if > 0."""
        scores = -self.distances(x)
        if temperature > 0:
            scores = scores / temperature + gumbel_noise(scores)
        return scores.argmax(-1)

    @torch.no_grad()
    def init_codebook(self, x: Tensor) -> None:
        world_size = _sync_world_size(self.sync_distributed)
        if world_size > 1:
            # Rank 0's pick among the vectors of all ranks (_tile's noise is drawn per rank).
            pool = _gather_rows(x.to(self.codebook.dtype), world_size)
            codes = _tile(pool, self.num_codes)[: self.num_codes].contiguous()
            dist.broadcast(codes, src=0)
        else:
            codes = _tile(x, self.num_codes)[: self.num_codes]
        self.codebook.copy_(codes)
        self.code_sum.copy_(codes)
        self.code_count.fill_(1.0)
        self.initialized.fill_(True)

    @torch.no_grad()
    def update(self, x: Tensor, ids: Tensor) -> Tensor:
        """One EMA step with the batch x (M, D) assigned to ids (M,); returns the batch perplexity."""
        onehot = F.one_hot(ids, self.num_codes).type_as(x)  # (M, K)
        batch_sum = onehot.t() @ x  # (K, D)
        batch_count = onehot.sum(0)  # (K,)
        world_size = _sync_world_size(self.sync_distributed)
        if world_size > 1:  # the statistics of the global batch, identical on every rank
            stats = torch.cat([batch_sum, batch_count[:, None]], dim=1).to(self.code_sum.dtype)
            dist.all_reduce(stats, op=dist.ReduceOp.SUM)
            batch_sum, batch_count = stats[:, :-1], stats[:, -1]
        mu = self.ema_decay
        self.code_sum.mul_(mu).add_(batch_sum, alpha=1 - mu)
        self.code_count.mul_(mu).add_(batch_count, alpha=1 - mu)
        alive = (self.code_count >= 1.0)[:, None]
        if world_size == 1:
            pool = _tile(x, self.num_codes)
            replacement = pool[torch.randperm(pool.shape[0], device=x.device)[: self.num_codes]]  # (K, D)
        elif bool(alive.all()):  # code_count is the same on every rank, so is this branch
            replacement = self.codebook
        else:  # rank 0's draw among the vectors of all ranks
            pool = _tile(_gather_rows(x.to(self.codebook.dtype), world_size), self.num_codes)
            replacement = pool[torch.randperm(pool.shape[0], device=x.device)[: self.num_codes]].contiguous()
            dist.broadcast(replacement, src=0)
        mean = self.code_sum / self.code_count.clamp(min=1e-12)[:, None]
        self.codebook.copy_(torch.where(alive, mean, replacement))
        return _perplexity(batch_count)

    def forward(self, x: Tensor, temperature: float = 0.0) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Quantize x (M, D). Returns (straight-through x_q (M, D), ids (M,), commit loss, perplexity).

        In training mode the first call initialises the codebook from x and every call updates it by EMA.
        """
        if self.training and not bool(self.initialized):
            self.init_codebook(x.detach())
        ids = self.assign(x.detach(), temperature if self.training else 0.0)
        x_q = F.embedding(ids, self.codebook)
        if self.training:
            perplexity = self.update(x.detach(), ids)
        else:
            perplexity = _perplexity(torch.bincount(ids, minlength=self.num_codes).type_as(x))
        commit = F.mse_loss(x, x_q.detach())
        return x + (x_q - x).detach(), ids, commit, perplexity


class ResidualQuantizer(nn.Module):
    """Q `EMAQuantizer` layers, each quantizing what the layers before it left over."""

    def __init__(self, cfg: TokenizerConfig):
        super().__init__()
        self.num_codes = cfg.num_codes
        self.quantize_dropout_prob = cfg.quantize_dropout_prob
        self.sample_temperature = cfg.sample_temperature
        self.sync_distributed = True  # every torch.distributed rank drops the same layers (rank 0's draw)
        self.layers = nn.ModuleList(
            EMAQuantizer(cfg.num_codes, cfg.code_dim, cfg.ema_decay) for _ in range(cfg.num_quantizers)
        )

    @property
    def codebooks(self) -> Tensor:
        return torch.stack([layer.codebook for layer in self.layers])  # (Q, K, D)

    def forward(self, z: Tensor) -> QuantizerOutput:  # z: (B, N, D)
        b, n, d = z.shape
        num_layers = len(self.layers)
        keep = num_layers
        if self.training and self.quantize_dropout_prob > 0:
            if torch.rand(()) < self.quantize_dropout_prob:
                keep = int(torch.randint(0, num_layers, ())) + 1  # layers 0..s run, s ~ U{0..Q-1}
            if _sync_world_size(self.sync_distributed) > 1:  # every rank must run the same layers
                shared = torch.tensor([keep], device=z.device)
                dist.broadcast(shared, src=0)
                keep = int(shared)
        residual = z.reshape(b * n, d)
        quantized = torch.zeros_like(residual)
        codes = torch.full((b * n, num_layers), -1, dtype=torch.long, device=z.device)
        commits, perplexities = [], []
        for q, layer in enumerate(self.layers[:keep]):
            x_q, ids, commit, perplexity = layer(residual, self.sample_temperature)
            residual = residual - x_q.detach()
            quantized = quantized + x_q
            codes[:, q] = ids
            commits.append(commit)
            perplexities.append(perplexity)
        return QuantizerOutput(
            quantized=quantized.reshape(b, n, d),
            codes=codes.reshape(b, n, num_layers),
            commit_loss=torch.stack(commits).mean(),
            perplexity=torch.stack(perplexities).mean(),
        )

    @torch.no_grad()
    def quantize(self, z: Tensor) -> Tensor:
        """Deterministic nearest-code ids (B, N, Q) of z (B, N, D); never updates the codebooks."""
        b, n, d = z.shape
        residual = z.reshape(b * n, d)
        codes = []
        for layer in self.layers:
            ids = layer.assign(residual)
            residual = residual - F.embedding(ids, layer.codebook)
            codes.append(ids)
        return torch.stack(codes, dim=-1).reshape(b, n, len(self.layers))

    def embed(self, codes: Tensor) -> Tensor:
        """Sum of the code vectors (B, N, D) of codes (B, N, Q'), Q' <= Q; id -1 gives a zero vector."""
        if codes.dim() != 3 or codes.shape[-1] > len(self.layers):
            raise ValueError(
                f"codes must be (B, N, Q') with Q' <= {len(self.layers)} layers, got {tuple(codes.shape)}"
            )
        out = 0
        for q in range(codes.shape[-1]):
            ids = codes[..., q]
            vectors = F.embedding(ids.clamp(min=0), self.layers[q].codebook)  # (B, N, D)
            out = out + vectors * (ids >= 0).unsqueeze(-1).type_as(vectors)
        return out


# ----------------------------------------------------------------------------------------- the model


def _smooth_l1(pred: Tensor, target: Tensor, frame_mask: Tensor | None) -> Tensor:
    if frame_mask is None:
        return F.smooth_l1_loss(pred, target)
    err = F.smooth_l1_loss(pred, target, reduction="none")  # (B, T, C)
    weights = frame_mask.unsqueeze(-1).type_as(err)
    return (err * weights).sum() / (weights.sum() * err.shape[-1]).clamp(min=1.0)


class MotionTokenizer(nn.Module):
    """Residual VQ-VAE. Input and output are normalised features (B, T, F) with T a multiple of 4.

    Codes are long tensors (B, T/4, Q); -1 marks padding or a dropped layer and decodes as a zero vector.
    """

    config_class = TokenizerConfig

    def __init__(self, config: TokenizerConfig):
        super().__init__()
        self.config = config
        self.encoder = Encoder(config)
        self.quantizer = ResidualQuantizer(config)
        self.decoder = Decoder(config)

    @property
    def num_quantizers(self) -> int:
        return self.config.num_quantizers

    @property
    def num_codes(self) -> int:
        return self.config.num_codes

    def encode_latent(self, features: Tensor) -> Tensor:
        """The encoder's continuous latent (B, T/4, D) of normalised features (B, T, F), before
        quantization."""
        step = self.config.frames_per_token
        if features.dim() != 3 or features.shape[-1] != self.config.feature_dim or features.shape[1] % step:
            raise ValueError(
                f"features must be (B, T, {self.config.feature_dim}) with T a multiple of {step}, "
                f"got shape {tuple(features.shape)}"
            )
        return rearrange(self.encoder(features), "b d n -> b n d")  # (B, N, D)

    def forward(self, features: Tensor) -> TokenizerOutput:
        """Training pass: encode, quantize (EMA updates in training mode), decode."""
        q = self.quantizer(self.encode_latent(features))
        return TokenizerOutput(
            reconstruction=self.decode_embedding(q.quantized),
            commit_loss=q.commit_loss,
            perplexity=q.perplexity,
            codes=q.codes,
        )

    def encode(self, features: Tensor) -> Tensor:
        """Code ids (B, T/4, Q) of features (B, T, F), by nearest code; the codebooks are not updated.

        Dropout follows the module's mode: call `.eval()` for deterministic codes.
        """
        return self.quantizer.quantize(self.encode_latent(features))

    def codebook(self, q: int) -> Tensor:
        """The (K, D) codebook of quantizer layer q (a buffer, no gradient)."""
        return self.quantizer.layers[q].codebook

    def codes_to_embedding(self, codes: Tensor) -> Tensor:
        """Latent (B, N, D): the sum of the code vectors of codes (B, N, Q'), Q' <= Q; -1 adds nothing."""
        return self.quantizer.embed(codes)

    def decode_embedding(self, embedding: Tensor) -> Tensor:
        """Features (B, 4N, F) from a continuous latent (B, N, D); differentiable in the latent."""
        return self.decoder(rearrange(embedding, "b n d -> b d n"))

    def decode(self, codes: Tensor) -> Tensor:
        """Features (B, 4N, F) from codes (B, N, Q'), Q' <= Q (missing layers count as -1)."""
        return self.decode_embedding(self.codes_to_embedding(codes))

    def reconstruction_loss(
        self,
        reconstruction: Tensor,
        target: Tensor,
        *,
        commit_loss: Tensor | None = None,
        lengths: Tensor | None = None,
    ) -> Tensor:
        """MoMask's VQ loss: SmoothL1(all) + pos_loss_weight * SmoothL1(ric [4:67]) + commit_weight * commit.

        Args:
            reconstruction, target: (B, T, F) normalised features.
            commit_loss: the `TokenizerOutput.commit_loss` to add, or None.
            lengths: (B,) valid frames per sample; frames beyond are left out of the mean. None: all frames.
        """
        frame_mask = None
        if lengths is not None:
            t = target.shape[1]
            frames = torch.arange(t, device=target.device)
            frame_mask = frames[None] < lengths.to(target.device)[:, None]  # (B, T)
        loss = _smooth_l1(reconstruction, target, frame_mask)
        if self.config.pos_loss_weight > 0:
            loss = loss + self.config.pos_loss_weight * _smooth_l1(
                reconstruction[..., RIC], target[..., RIC], frame_mask
            )
        if commit_loss is not None:
            loss = loss + self.config.commit_weight * commit_loss
        return loss
