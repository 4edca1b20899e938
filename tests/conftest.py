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
    from maskcontrol.motion.features import features_to_joints

    return features_to_joints(torch.as_tensor(real_features)).numpy()


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    """The CI machine has 2 cores; tiny models run fastest (and steadiest) on one thread."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def build_tiny_pipeline(real_features, *, seed: int = 0, with_control: bool = True, train_steps: int = 150):
    """A randomly initialised `tiny` pipeline (all components) with the real clip's feature statistics."""
    from maskcontrol.generation.pipeline import MaskControlPipeline
    from maskcontrol.models.config import preset
    from maskcontrol.models.control_branch import ControlBranch, ControlConfig
    from maskcontrol.models.tokenizer import MotionTokenizer
    from maskcontrol.models.transformer import MaskedTransformer, ResidualTransformer
    from maskcontrol.motion.features import Normalizer

    torch.manual_seed(seed)
    config = preset("tiny")
    normalizer = Normalizer.fit(real_features).with_feature_bias(5.0)
    tokenizer = MotionTokenizer(config.tokenizer)
    windows = torch.as_tensor(normalizer.normalize(real_features[:192]), dtype=torch.float32).reshape(
        3, 64, -1
    )
    tokenizer.train()
    optimizer = torch.optim.Adam(tokenizer.parameters(), lr=3e-3)
    for _ in range(train_steps):  # a short overfit on the real clip, so decoding means something
        out = tokenizer(windows)
        loss = tokenizer.reconstruction_loss(out.reconstruction, windows, commit_loss=out.commit_loss)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    tokenizer.eval()
    transformer = MaskedTransformer(config.transformer)
    branch = (
        ControlBranch(ControlConfig(transformer=config.transformer), base=transformer)
        if with_control
        else None
    )
    return MaskControlPipeline(
        tokenizer,
        transformer,
        ResidualTransformer(config.residual),
        normalizer,
        control_branch=branch,
    )


@pytest.fixture(scope="session")
def tiny_pipeline(real_features):
    return build_tiny_pipeline(real_features)


@pytest.fixture(scope="session")
def tiny_model_dir(tmp_path_factory, tiny_pipeline):
    path = tmp_path_factory.mktemp("tiny_model")
    tiny_pipeline.save_pretrained(path)
    return path
