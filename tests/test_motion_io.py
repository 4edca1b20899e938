"""motion_io: joints vs features by shape, BVH, conversions, validation, and atomic saves."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from maskcontrol import files
from maskcontrol.errors import InputError
from maskcontrol.motion import bvh
from maskcontrol.motion.features import features_to_joints, joints_to_features
from maskcontrol.motion.io import convert_motion, load_motion, save_motion

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "000612.npy"
MM = 1e-3


@pytest.fixture(scope="module")
def features() -> np.ndarray:
    return np.load(EXAMPLE).astype(np.float32)  # (199, 263)


@pytest.fixture(scope="module")
def joints(features) -> np.ndarray:
    return features_to_joints(torch.as_tensor(features, dtype=torch.float64)).numpy().astype(np.float32)


def max_error(a: np.ndarray, b: np.ndarray) -> float:
    assert a.shape == b.shape
    return float(np.linalg.norm(a.astype(np.float64) - b, axis=-1).max())


def test_tells_joints_from_features(tmp_path, joints, features):
    np.save(tmp_path / "j.npy", joints)
    np.save(tmp_path / "f.npy", features)
    from_joints = load_motion(tmp_path / "j.npy")
    assert from_joints.kind == "joints" and from_joints.joints.dtype == np.float32
    np.testing.assert_array_equal(from_joints.joints, joints)
    assert from_joints.features.shape == (len(joints) - 1, 263)
    np.testing.assert_allclose(from_joints.features, joints_to_features(joints)[0], atol=1e-6)
    from_features = load_motion(tmp_path / "f.npy")
    assert from_features.kind == "features"
    np.testing.assert_array_equal(from_features.features, features)
    assert from_features.joints.shape == (len(features), 22, 3)
    assert max_error(from_features.joints, joints) < 0.01 * MM


def test_batch_axis_of_one_is_accepted(tmp_path, joints, features):
    np.save(tmp_path / "j.npy", joints[None])
    np.save(tmp_path / "f.npy", features[None])
    assert load_motion(tmp_path / "j.npy").kind == "joints"
    assert load_motion(tmp_path / "f.npy").kind == "features"


def test_save_and_load_round_trips(tmp_path, joints):
    save_motion(tmp_path / "j.npy", joints, "joints")
    np.testing.assert_array_equal(np.load(tmp_path / "j.npy"), joints)
    save_motion(tmp_path / "f.npy", joints, "features")
    assert np.load(tmp_path / "f.npy").shape == (len(joints) - 1, 263)
    save_motion(tmp_path / "m.bvh", joints, "bvh")
    loaded = load_motion(tmp_path / "m.bvh")
    assert loaded.kind == "bvh" and loaded.joints.dtype == np.float32
    assert max_error(loaded.joints, joints) < 0.01 * MM
    assert loaded.features.shape == (len(joints) - 1, 263)


def test_save_at_other_rates(tmp_path, joints):
    save_motion(tmp_path / "j.npy", joints, "joints", fps=40)  # 40 fps in, 20 fps out: every other frame
    np.testing.assert_allclose(np.load(tmp_path / "j.npy"), joints[::2], atol=1e-6)
    save_motion(tmp_path / "m.bvh", joints, "bvh", fps=40)  # BVH keeps its own rate
    assert "Frame Time: 0.02500000" in (tmp_path / "m.bvh").read_text()
    assert max_error(bvh.read_bvh(tmp_path / "m.bvh", fps=None), joints) < 0.01 * MM


def test_convert_between_all_formats(tmp_path, joints, features):
    np.save(tmp_path / "f.npy", features)
    convert_motion(tmp_path / "f.npy", "features", tmp_path / "f2.npy")
    np.testing.assert_array_equal(np.load(tmp_path / "f2.npy"), features)  # copied, not re-canonicalised
    assert convert_motion(tmp_path / "f.npy", "joints", tmp_path / "j.npy") == tmp_path / "j.npy"
    assert max_error(np.load(tmp_path / "j.npy"), joints) < 0.01 * MM
    convert_motion(tmp_path / "j.npy", "bvh", tmp_path / "m.bvh")
    convert_motion(tmp_path / "m.bvh", "joints", tmp_path / "back.npy")
    assert max_error(np.load(tmp_path / "back.npy"), joints) < 1 * MM
    convert_motion(tmp_path / "m.bvh", "features", tmp_path / "back_f.npy")
    # Our features are canonical already, so joints -> features returns them (up to float32 precision).
    assert (
        max_error(features_to_joints(torch.as_tensor(np.load(tmp_path / "back_f.npy"))).numpy(), joints[:-1])
        < 1 * MM
    )


def test_convert_resamples_npy_inputs(tmp_path, joints):
    np.save(tmp_path / "j60.npy", joints)
    convert_motion(tmp_path / "j60.npy", "joints", tmp_path / "j20.npy", fps=60)
    np.testing.assert_allclose(np.load(tmp_path / "j20.npy"), joints[::3], atol=1e-6)
    convert_motion(tmp_path / "j60.npy", "bvh", tmp_path / "m.bvh", fps=60)
    assert "Frame Time: 0.05000000" in (tmp_path / "m.bvh").read_text()
    with pytest.raises(InputError, match="fps applies to .npy inputs only"):
        convert_motion(tmp_path / "m.bvh", "joints", tmp_path / "x.npy", fps=30)
    with pytest.raises(InputError, match="positive"):
        convert_motion(tmp_path / "j60.npy", "joints", tmp_path / "x.npy", fps=0)


def _write(path: Path, content: bytes) -> Path:
    path.write_bytes(content)
    return path


def _npy(array: np.ndarray, **kwargs) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, **kwargs)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        (
            "wrong.npy",
            _npy(np.zeros((10, 21, 3))),
            "expected joints of shape (T, 22, 3) or features of shape (T, 263)",
        ),
        ("wrong.npy", _npy(np.zeros((10, 262))), "got (10, 262)"),
        ("one.npy", _npy(np.zeros((1, 22, 3))), "at least 2 frames"),
        ("one.npy", _npy(np.zeros((1, 263))), "at least 2 frames"),
        ("nan.npy", _npy(np.full((5, 22, 3), np.nan)), "NaN or infinite"),
        ("inf.npy", _npy(np.full((5, 263), np.inf)), "NaN or infinite"),
        ("empty.npy", b"", "empty"),
        ("trunc.npy", _npy(np.zeros((50, 22, 3)))[:300], "truncated or corrupt"),
        ("junk.npy", b"this is not numpy", "not a readable .npy"),
        ("pickle.npy", _npy(np.array([{"a": 1}, None], dtype=object), allow_pickle=True), "pickled"),
        ("text.npy", _npy(np.full((5, 22, 3), "a")), "numeric"),
        ("motion.txt", b"1 2 3", "unknown motion file type '.txt'"),
        ("motion", b"1 2 3", "unknown motion file type '(none)'"),
        ("bad.bvh", b"nothing here", "not a BVH"),
    ],
)
def test_bad_inputs_raise_one_line_errors(tmp_path, name, content, message):
    path = _write(tmp_path / name, content)
    with pytest.raises(InputError, match=re.escape(message)) as info:
        load_motion(path)
    assert "\n" not in str(info.value)


def test_missing_input(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_motion(tmp_path / "absent.npy")
    folder = tmp_path / "folder.npy"
    folder.mkdir()
    with pytest.raises(InputError, match="not a file"):
        load_motion(folder)


def test_bad_save_requests(tmp_path, joints):
    with pytest.raises(InputError, match="unknown output format 'video'"):
        save_motion(tmp_path / "x.mp4", joints, "video")
    with pytest.raises(InputError, match=r"must end in \.bvh"):
        save_motion(tmp_path / "x.npy", joints, "bvh")
    with pytest.raises(InputError, match=r"must end in \.npy"):
        convert_motion(EXAMPLE, "features", tmp_path / "x.bvh")
    with pytest.raises(InputError, match="shape"):
        save_motion(tmp_path / "x.npy", joints[:, :5], "joints")
    with pytest.raises(InputError, match="does not exist"):
        save_motion(tmp_path / "no" / "x.npy", joints, "joints")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("to", "name"), [("joints", "out.npy"), ("features", "out.npy"), ("bvh", "out.bvh")])
def test_no_partial_file_after_failing_save(tmp_path, joints, monkeypatch, to, name):
    target = tmp_path / name
    bad = joints.copy()
    bad[7] = np.inf
    with pytest.raises(InputError):
        save_motion(target, bad, to)
    assert list(tmp_path.iterdir()) == []

    target.write_bytes(b"previous")

    def fail(*args, **kwargs):
        raise OSError("no space left on device")

    monkeypatch.setattr(files.os, "replace", fail)  # the one atomic writer every module uses
    with pytest.raises(OSError, match="no space"):
        save_motion(target, joints, to)
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == [name]
