"""What the tokenizer's residual quantizer layers hold: codebook use per layer and reconstruction error with
the first 1, 2, ..., Q layers, on a dataset split's clips (the evidence behind shipping the residual
transformer).

usage: python scripts/experiments/residual_layers.py DATA_DIR [--model DIR] [--split val] [--clips 150]
Prints, per layer, the codes in use and the perplexity of their distribution (256 codes: at most 256), then
the root-aligned MPJPE (mm) of the decoded motion against the clip's own joints for 1..Q layers.
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from maskcontrol.data.dataset import read_split
from maskcontrol.generation.pipeline import MaskControlPipeline, default_model_dir
from maskcontrol.motion.features import features_to_joints
from maskcontrol.motion.skeleton import PELVIS, UNIT_LENGTH


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="a dataset folder in the HumanML3D layout")
    parser.add_argument("--model", default=None, help="model folder (default: the bundled model)")
    parser.add_argument("--split", default="val")
    parser.add_argument("--clips", type=int, default=150)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    pipe = MaskControlPipeline.from_pretrained(args.model or default_model_dir())
    tokenizer, normalizer = pipe.tokenizer, pipe.normalizer
    layers = tokenizer.num_quantizers
    counts = np.zeros((layers, tokenizer.num_codes))
    errors = []  # per clip: MPJPE (mm) with 1..Q layers
    with torch.no_grad():
        for record in read_split(Path(args.data), args.split)[: args.clips]:
            frames = len(record.features) // UNIT_LENGTH * UNIT_LENGTH
            features = torch.as_tensor(record.features[:frames], dtype=torch.float32)
            codes = tokenizer.encode(normalizer.normalize(features)[None])[0]  # (N, Q)
            for layer in range(layers):
                counts[layer] += np.bincount(codes[:, layer].numpy(), minlength=tokenizer.num_codes)
            real = features_to_joints(features)  # (T, 22, 3)
            real = real - real[:, PELVIS : PELVIS + 1]
            per_count = []
            for kept in range(1, layers + 1):
                partial = codes.clone()
                partial[:, kept:] = -1  # -1: the layer is left out of the sum
                decoded = features_to_joints(normalizer.denormalize(tokenizer.decode(partial[None]))[0])
                decoded = decoded - decoded[:, PELVIS : PELVIS + 1]
                per_count.append(float((real - decoded).norm(dim=-1).mean()) * 1000)
            errors.append(per_count)
    for layer, layer_counts in enumerate(counts):
        p = layer_counts / layer_counts.sum()
        perplexity = float(np.exp(-(p[p > 0] * np.log(p[p > 0])).sum()))
        print(f"layer {layer}: {int((layer_counts > 0).sum())} codes in use, perplexity {perplexity:.0f}")
    mpjpe = np.mean(errors, axis=0)
    print(f"{len(errors)} {args.split} clips; root-aligned MPJPE (mm) with 1..{layers} layers:")
    print("  " + ", ".join(f"{kept}: {value:.1f}" for kept, value in enumerate(mpjpe, start=1)))


if __name__ == "__main__":
    main()
