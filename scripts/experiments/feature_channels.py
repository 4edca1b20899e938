"""Which features the evaluator reads, and what that does to text-to-motion FID and R-precision.

The same generations (protocol t2m or any other, the first LIMIT test captions, one repeat, bundled model)
evaluated as:
  decoder      the decoder's own 263 features (the "no rig solve" row of `evaluate --compare-finish`)
  joints       features recomputed from the decoder's joints by `joints_to_features` (as the dataset's are
               computed from its joints, and as `features.npy` is written)
  joints+GROUP the same, with one channel group (root, ric, rot, vel, contact) put back from the decoder
  rig          features recomputed from the rig solve's joints (the finished row)

usage: python scripts/experiments/feature_channels.py THREADS DATA_DIR LIMIT VARIANTS [PROTOCOL [DENSITY]]
       e.g. 1 runs/synth20k_v11 64 decoder,joints,joints+rot,joints+vel,rig
            1 runs/synth20k_v11 64 decoder,joints,joints+rot,rig,rig+rot random 1
"""

import sys

import numpy as np
import torch

from maskcontrol.eval.evaluator_loading import load_evaluator
from maskcontrol.eval.generators import GeneratedBatch
from maskcontrol.eval.loop import evaluate
from maskcontrol.generation.control import stack_controls
from maskcontrol.generation.generate import generate_motion
from maskcontrol.generation.pipeline import MaskControlPipeline, default_model_dir
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.motion import feature_layout as F
from maskcontrol.motion.features import joints_to_features
from maskcontrol.motion.rig import canonical_rig

GROUPS = {
    "root": slice(F.ROOT_ROT_VEL.start, F.ROOT_HEIGHT.stop),
    "ric": F.RIC,
    "rot": F.ROT6D,
    "vel": F.LOCAL_VEL,
    "contact": F.FOOT_CONTACT,
}
METRICS = ("fid", "r_precision_top3", "diversity", "foot_skating")


def features_of(joints: np.ndarray, lengths: list[int], like: np.ndarray) -> np.ndarray:
    """(B, T, 263) features of joints (B, T, 22, 3), the last frame repeated, zero after each length."""
    out = np.zeros_like(like)
    for i, n in enumerate(lengths):
        computed = joints_to_features(joints[i, :n])[0]  # (n - 1, 263)
        out[i, : n - 1], out[i, n - 1] = computed, computed[-1]
    return out


def generator_for(pipeline: MaskControlPipeline, variant: str):
    base, *kept = variant.split("+")

    def generate(request) -> GeneratedBatch:
        seed = torch.Generator()
        seed.manual_seed(int(request.seed))
        control = None
        if request.control is not None:
            control = ControlTensors(*stack_controls(list(request.control), int(max(request.lengths))))
        result = generate_motion(
            pipeline.models,
            pipeline.encode_text(list(request.texts)),
            torch.tensor(request.lengths),
            control=control,
            objective=request.objective,
            use_control_branch=request.use_control_branch,
            schedule=request.schedule,
            rig=canonical_rig() if base == "rig" else None,
            generator=seed,
        )
        decoded = result.features.numpy()
        if base == "decoder":
            return GeneratedBatch(decoded, result.decoded_joints.numpy())
        joints = result.joints.numpy()
        features = features_of(joints, list(request.lengths), decoded)
        for group in kept:
            features[..., GROUPS[group]] = decoded[..., GROUPS[group]]
        return GeneratedBatch(features, joints)

    return generate


def main() -> None:
    threads, data, limit, variants = sys.argv[1:5]
    protocol = sys.argv[5] if len(sys.argv) > 5 else "t2m"
    density = sys.argv[6] if len(sys.argv) > 6 else None
    torch.set_num_threads(int(threads))
    model_dir = default_model_dir()
    pipeline = MaskControlPipeline.from_pretrained(model_dir)
    evaluator, vectorizer = load_evaluator(model_dir, data_dir=data)
    for variant in variants.split(","):
        result = evaluate(
            None,
            protocol,
            data,
            density=density,
            limit=int(limit),
            repeats=1,
            finish=False,
            evaluator=evaluator,
            vectorizer=vectorizer,
            generator=generator_for(pipeline, variant),
            progress=False,
        )
        row = result.row("MaskControl")
        print(variant + ": " + ", ".join(f"{m} {row.values[m][0]:.3f}" for m in METRICS), flush=True)


if __name__ == "__main__":
    main()
