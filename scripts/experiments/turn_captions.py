"""Which way the dataset's single-action turning clips turn: the yaw change of the first clips whose captions
say "turns left" / "turns right" (without "then", "and" or a comma), with the text probes' facing angle.

usage: python scripts/experiments/turn_captions.py DATA_DIR [SPLIT] [COUNT]   e.g. runs/synth20k_v11 train 40
"""

import re
import sys
from pathlib import Path

import numpy as np
import torch

from maskcontrol.data.dataset import read_split
from maskcontrol.eval.probes import _yaw
from maskcontrol.motion.features import features_to_joints


def main(data: str, split: str, count: int) -> None:
    turns: dict[str, list[float]] = {"left": [], "right": []}
    for record in read_split(Path(data), split):
        captions = " ".join(c.text for c in record.captions).lower()
        if "then" in captions or "," in captions or " and " in captions:
            continue
        for side, found in turns.items():
            if len(found) < count and re.search(rf"\bturns? (to the )?{side}\b", captions):
                joints = features_to_joints(torch.as_tensor(record.features, dtype=torch.float32)).numpy()
                yaw = _yaw(joints)
                found.append(float(np.degrees(yaw[-1] - yaw[0])))
        if all(len(found) >= count for found in turns.values()):
            break
    for side, found in turns.items():
        values = np.array(found)
        share = np.mean(values > 0)
        print(f"turns {side}: {len(values)} clips, mean {values.mean():+.1f} degrees, {share:.0%} positive")


if __name__ == "__main__":
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    main(args[0], args[1] if len(args) > 1 else "train", int(args[2]) if len(args) > 2 else 40)
