"""Warm start of the final-latent optimisation: edit the decoded motion in feature space, encode the change.

The joints are read from a few feature channels only (root velocity and height, and the root-relative joint
positions `ric`), and with the root's yaw rate left alone they are linear in those channels. So the smooth
edit of those channels that brings the controlled joints to their targets (Gaussian bumps centred at the token
rate, one per token, `width` frames wide, ridge-regularised) is a linear least-squares problem, solved exactly
and without the decoder in a few milliseconds (`solve_edit`). The edited motion's local-velocity channels are
made to agree with its joints, and the start of the final latent is the sampled latent plus the change the
tokenizer's encoder sees between the edited and the unedited motion (encoding the edited motion outright loses
detail that the sampled tokens had; BENCHMARKS.md, "What was tried"). The edit is not kept as such (the
encoder does not reproduce it exactly: the root path drifts); it is where the
final-latent optimisation starts.
"""

from __future__ import annotations

import torch
from torch import Tensor

from maskcontrol.models.tokenizer import MotionTokenizer
from maskcontrol.motion import feature_layout as layout
from maskcontrol.motion import features as F
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import Normalizer

BUMP_WIDTH_FRAMES = 3.0  # std of the Gaussian bumps of the edit, in frames (a token is 4 frames)
RIDGE = 1e-2  # penalty per unit squared bump weight (m^2); 1e-6 overfits the targets with wild edits

# Channels the kinematics (`features_to_joints`) read besides the root's yaw rate, which the edit leaves alone
# (the edit writes exactly these).
EDITABLE_CHANNELS = torch.cat(
    [torch.arange(group.start, group.stop) for group in (layout.ROOT_LIN_VEL, layout.ROOT_HEIGHT, layout.RIC)]
)


def bump_basis(frames: int, centres: int, width: float) -> Tensor:
    """(frames, centres) Gaussian bumps of std `width` frames, centres evenly spread over the frames."""
    t = torch.arange(frames, dtype=torch.float32)[:, None]
    centre = torch.linspace(0, frames - 1, centres)[None]
    return torch.exp(-0.5 * ((t - centre) / width) ** 2)


def solve_edit(
    features: Tensor,
    targets: Tensor,
    weights: Tensor,
    *,
    centres: int,
    width: float,
    ridge: float,
) -> Tensor:
    """Features (B, T, 263) plus the ridge-regularised least-squares edit of the root and ric channels that
    brings the joints to `targets` (B, T, 22, 3) where `weights` (B, T, 22) > 0 (zero elsewhere),
    solved exactly.

    With the yaw rate left alone the joints are linear in the edited channels: root x, z integrate the root
    velocities of the earlier frames turned to the world, a joint adds its ric offset turned the same way,
    heights are read directly. The edit is a sum of `centres` Gaussian bumps per channel (`bump_basis`), and
    the normal equations split: a joint's ric bumps only meet the root's velocity bumps and its own targets,
    so a Schur complement on the root (2 M unknowns) leaves one small M x M system per joint and axis. `ridge`
    is the penalty per unit squared bump weight (metres^2, float64 solve).
    """
    batch, frames = features.shape[:2]
    dtype = torch.float64
    b = bump_basis(frames, centres, width).to(features.device, dtype)  # (T, M)
    cos, sin = (x.to(dtype) for x in F.facing_turn(features))  # (B, T)
    used = torch.nonzero(weights.flatten(0, 1).sum(0) > 0).flatten()  # (J,) joints with a target in the batch
    w = weights[..., used].to(dtype)  # (B, T, J)
    with torch.no_grad():
        joints = F.features_to_joints(features)[:, :, used].to(dtype)
    residual = (targets[:, :, used].to(dtype) - joints) * (w > 0)[..., None]  # (B, T, J, 3)
    planar, height = residual[..., [0, 2]], residual[..., 1]  # (B, T, J, 2), (B, T, J)

    # Root path: d root_{x,z}(t) / d (vx, vz) bump weights, R (B, T, axis, 2M); frame t moves by the velocity
    # of frame t-1 turned by frame t's yaw.
    def integrated(c: Tensor) -> Tensor:
        steps = c[:, 1:, None] * b[None, :-1]  # (B, T-1, M)
        return torch.cat([torch.zeros_like(steps[:, :1]), steps.cumsum(1)], dim=1)  # (B, T, M)

    x_vx, x_vz, z_vx, z_vz = integrated(cos), -integrated(sin), integrated(sin), integrated(cos)
    root = torch.stack([torch.cat([x_vx, x_vz], -1), torch.cat([z_vx, z_vz], -1)], dim=2)  # (B, T, 2, 2M)
    # A joint's ric offset turned to the world: d {x,z}(t) / d (ric_x, ric_z) bump weights, D (B, T, 2, 2M).
    bc, bs = cos[..., None] * b, sin[..., None] * b  # (B, T, M)
    offset = torch.stack([torch.cat([bc, -bs], -1), torch.cat([bs, bc], -1)], dim=2)

    w_body = w * (used != sk.PELVIS).to(dtype)  # the pelvis is the root: no ric offset of its own
    count = w.sum(-1)  # (B, T): every controlled joint of a frame moves with the root
    eye_m = torch.eye(centres, dtype=dtype, device=b.device)
    eye_2m = torch.eye(2 * centres, dtype=dtype, device=b.device)
    h_root = torch.einsum("bt,btai,btak->bik", count, root, root) + ridge * eye_2m  # (B, 2M, 2M)
    g_root = torch.einsum("btj,btai,btja->bi", w, root, planar)  # (B, 2M)
    gram = torch.einsum("btj,tm,tn->bjmn", w, b, b)  # (B, J, M, M): sum of w b b^T per joint
    cross = torch.einsum("btj,btai,btak->bjik", w_body, root, offset)  # (B, J, 2M, 2M) root x ric
    g_offset = torch.einsum("btj,btak,btja->bjk", w_body, offset, planar)  # (B, J, 2M)
    # The ric x, z block of a joint is blockdiag(G, G) with G = gram + ridge (the turn is orthogonal).
    chol = torch.linalg.cholesky(gram + ridge * eye_m)  # (B, J, M, M)

    def ric_solve(rhs: Tensor) -> Tensor:  # blockdiag(G, G)^-1 rhs, rhs (B, J, 2M, K)
        halves = rhs.reshape(*rhs.shape[:2], 2, centres, rhs.shape[-1]).transpose(2, 3)  # (B, J, M, 2, K)
        solved = torch.cholesky_solve(halves.reshape(*rhs.shape[:2], centres, -1), chol)
        return solved.reshape(*halves.shape).transpose(2, 3).reshape(rhs.shape)

    inv_cross_t = ric_solve(cross.transpose(2, 3))  # (B, J, 2M, 2M)  G^-1 H_rj^T
    inv_g = ric_solve(g_offset[..., None])[..., 0]  # (B, J, 2M)
    schur = h_root - torch.einsum("bjik,bjkl->bil", cross, inv_cross_t)
    c_root = torch.linalg.solve(schur, g_root - torch.einsum("bjik,bjk->bi", cross, inv_g))  # (B, 2M)
    c_offset = inv_g - torch.einsum("bjki,bi->bjk", inv_cross_t, c_root)  # (B, J, 2M)
    g_height = torch.einsum("btj,tm,btj->bjm", w, b, height)  # (B, J, M)
    c_height = torch.cholesky_solve(g_height[..., None], chol)[..., 0]  # (B, J, M): root height or ric y

    # Bump weights per feature channel (B, M, 263); joints without a target keep theirs at zero.
    coefficients = torch.zeros(batch, centres, layout.FEATURE_DIM, dtype=dtype, device=b.device)
    coefficients[..., layout.ROOT_LIN_VEL.start] = c_root[:, :centres]
    coefficients[..., layout.ROOT_LIN_VEL.start + 1] = c_root[:, centres:]
    for index, joint in enumerate(used.tolist()):
        if joint == sk.PELVIS:
            coefficients[..., layout.ROOT_HEIGHT.start] = c_height[:, index]
            continue
        x, y, z = (layout.RIC.start + 3 * (joint - 1) + axis for axis in range(3))
        coefficients[..., x] = c_offset[:, index, :centres]
        coefficients[..., y] = c_height[:, index]
        coefficients[..., z] = c_offset[:, index, centres:]
    return features + torch.einsum("tm,bmf->btf", b, coefficients).to(features.dtype)


def warm_start_latent(
    tokenizer: MotionTokenizer,
    normalizer: Normalizer,
    latent: Tensor,
    *,
    targets: Tensor,
    weights: Tensor,
    pad: Tensor | None = None,
) -> Tensor:
    """A start (B, N, D) for the final-latent optimisation: `latent` (B, N, D) plus the encoder's view of the
    feature-space edit (`solve_edit`) of its decoded motion toward the joint `targets` (B, T, 22, 3), weighted
    by `weights` (B, T, 22) (zero: free); zero at `pad` (B, N)."""
    with torch.no_grad():
        decoded = normalizer.denormalize(tokenizer.decode_embedding(latent))  # (B, T, 263)
        edited = solve_edit(
            decoded, targets, weights, centres=latent.shape[1], width=BUMP_WIDTH_FRAMES, ridge=RIDGE
        )
        # The edit as the encoder sees it, added to the sampled latent: a zero edit leaves the latent
        # as it is.
        both = torch.cat(
            [F.with_consistent_velocities(edited), F.with_consistent_velocities(decoded)]
        )  # (2B, T, 263)
        encoded_edit, encoded_base = tokenizer.encode_latent(normalizer.normalize(both)).chunk(
            2
        )  # (B, N, D) each
        start = latent + encoded_edit - encoded_base
    return start if pad is None else start.masked_fill(pad[..., None], 0.0)
