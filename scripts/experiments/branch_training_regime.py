"""Does the trained control branch steer in its own training regime? The control stage's validation losses
(pelvis targets, `trajectory` mode) with the branch and with its zero linears zeroed (the base alone), at the
training's random mask ratio and with every token masked, for the DES expectation and for sampled tokens.

usage: python branch_training_regime.py MODEL_DIR DATA_DIR [BATCHES of 32, default 8]
(MODEL_DIR's training_state/ caches are built when missing: minutes.)
"""

import sys

import torch

from maskcontrol.models.checkpoint import load_component
from maskcontrol.models.control_branch import ControlBranch
from maskcontrol.training import losses, stages

torch.set_num_threads(1)
model_dir, data = sys.argv[1], sys.argv[2]
batches = int(sys.argv[3]) if len(sys.argv) > 3 else 8
branch = load_component(ControlBranch, f"{model_dir}/control").eval()
stage = stages.ControlStage(data, model_dir, branch.config, mode="trajectory")
zeroed = load_component(ControlBranch, f"{model_dir}/control").eval()
with torch.no_grad():
    for layer in [zeroed.input_zero, *zeroed.layer_zero]:
        layer.weight.zero_()
        layer.bias.zero_()
random_mask = losses.random_mask


def every_token_masked(lengths, n, generator=None):
    return losses.valid_mask(lengths, n)


items = list(stages._validation_items(stage.val_dataset, 32))[:batches]
with torch.no_grad():
    for regime, masker in (("random ratio", random_mask), ("all masked", every_token_masked)):
        losses.random_mask = masker
        for decode in stages.MOTION_DECODES:
            stage.motion_decode = decode
            for name, module in (("branch", branch), ("base alone", zeroed)):
                generator = torch.Generator().manual_seed(0)
                results = [stage._losses(module, b, generator) for b in items]
                ce, l1, acc = (sum(float(r[i]) for r in results) / len(results) for i in range(3))
                line = f"{regime:12s} {decode:8s} {name:10s}: pelvis L1 {l1 * 100:.1f} cm"
                print(f"{line}, CE {ce:.3f}, acc {acc:.3f}", flush=True)
