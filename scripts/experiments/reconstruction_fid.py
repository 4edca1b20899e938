"""FID / R-precision of the tokenizer's reconstructions of the split's real motions (encode -> decode with the
first Q layers): the floor the tokenizer and decoder set for text-to-motion FID.
usage: python reconstruction_fid.py DATA_DIR SPLIT LIMIT REPEATS MODEL QUANTIZERS   (MODEL: a folder or `-`;
QUANTIZERS: comma-separated layer counts, e.g. 1,6)"""

import sys

import torch

from maskcontrol.eval.evaluator_loading import load_evaluator
from maskcontrol.eval.generators import GeneratedBatch
from maskcontrol.eval.loop import evaluate
from maskcontrol.generation.pipeline import MaskControlPipeline, default_model_dir
from maskcontrol.motion.features import features_to_joints

torch.set_num_threads(1)
data, split, limit, repeats, model, qlist = sys.argv[1:]
model_dir = default_model_dir() if model == "-" else model
pipe = MaskControlPipeline.from_pretrained(model_dir)
models = pipe.models
evaluator, vectorizer = load_evaluator(model_dir, data_dir=data)


def reconstruction(q):
    def generate(request):
        raw = torch.as_tensor(request.reference_features, dtype=torch.float32)  # (B, 196, 263)
        with torch.no_grad():
            codes = models.tokenizer.encode(models.normalizer.normalize(raw))[..., :q]
            features = models.normalizer.denormalize(models.tokenizer.decode(codes))
            joints = features_to_joints(features, torch.tensor(request.lengths))
        return GeneratedBatch(features.numpy(), joints.numpy())

    return generate


for q in [int(x) for x in qlist.split(",")]:
    result = evaluate(
        None,
        "t2m",
        data,
        split=split,
        repeats=int(repeats),
        limit=int(limit),
        evaluator=evaluator,
        vectorizer=vectorizer,
        generator=reconstruction(q),
        progress=False,
    )
    print(f"reconstruction with {q} layers:", flush=True)
    for line in result.to_markdown().splitlines():
        if line.startswith("| MaskControl") or line.startswith("| Real"):
            print("   ", line, flush=True)
