from pathlib import Path

import numpy as np
import pytest
import torch

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(scope="session")
def real_features() -> np.ndarray:
    """The real HumanML3D clip 000612: (199, 263) features."""
    return np.load(EXAMPLES / "000612.npy")


@pytest.fixture(scope="session")
def real_joints(real_features) -> np.ndarray:
    from maskcontrol.features import features_to_joints

    return features_to_joints(torch.as_tensor(real_features)).numpy()
