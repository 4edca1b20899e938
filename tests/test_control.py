import json

import numpy as np
import pytest

from maskcontrol.errors import InputError
from maskcontrol.generation.control import (
    ControlSignal,
    control_from_spec,
    control_to_spec,
    load_control,
    stack_controls,
)
from maskcontrol.motion import skeleton as sk


def write(tmp_path, obj, name="c.json"):
    path = tmp_path / name
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return path


def test_json_spec_by_name_and_id_with_weights_and_paths(tmp_path):
    spec = {
        "length": 120,
        "targets": [
            {"joint": "right_wrist", "frame": 60, "position": [0.3, 1.4, 0.5], "weight": 2.0},
            {"joint": 0, "frame": 0, "position": [0.0, 0.0, 0.0]},  # a target at the origin is still a target
            {"joint": "pelvis", "frames": [10, 20], "positions": [[0, 0.9, 0.5], [0, 0.9, 1.0]]},
        ],
    }
    signal = load_control(write(tmp_path, spec))
    assert signal.length == 120 and signal.num_targets == 4
    assert signal.mask[60, sk.RIGHT_WRIST] and signal.weights[60, sk.RIGHT_WRIST] == 2.0
    assert signal.mask[0, sk.PELVIS] and np.array_equal(signal.targets[0, sk.PELVIS], [0, 0, 0])
    assert np.allclose(signal.targets[20, sk.PELVIS], [0, 0.9, 1.0])
    assert signal.controlled_joints() == [sk.PELVIS, sk.RIGHT_WRIST]
    # spec -> signal -> spec -> signal is lossless
    again = control_from_spec(control_to_spec(signal))
    assert np.array_equal(again.mask, signal.mask) and np.allclose(again.targets, signal.targets)
    assert np.array_equal(again.weights, signal.weights)


def test_npy_with_nan_where_free(tmp_path):
    dense = np.full((80, 22, 3), np.nan, dtype=np.float32)
    dense[:, sk.PELVIS] = np.stack([np.zeros(80), np.full(80, 0.9), np.linspace(0, 2, 80)], -1)
    dense[40, sk.HEAD] = [0.0, 1.6, 1.0]
    np.save(tmp_path / "c.npy", dense)
    signal = load_control(tmp_path / "c.npy")
    assert signal.num_targets == 81
    assert np.allclose(signal.as_dense(), dense, equal_nan=True)
    targets, mask, weights = stack_controls([signal, ControlSignal.empty(60)], frames=96)
    assert targets.shape == (2, 96, 22, 3) and mask.shape == (2, 96, 22)
    assert mask[0].sum() == 81 and mask[1].sum() == 0 and weights[0, 40, sk.HEAD] == 1.0


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"length": 120, "targets": [{"joint": "tail", "frame": 1, "position": [0, 0, 0]}]}, "unknown joint"),
        ({"length": 120, "targets": [{"joint": 22, "frame": 1, "position": [0, 0, 0]}]}, "out of range"),
        (
            {"length": 120, "targets": [{"joint": 0, "frame": 120, "position": [0, 0, 0]}]},
            "outside the motion",
        ),
        (
            {"length": 120, "targets": [{"joint": 0, "frame": -1, "position": [0, 0, 0]}]},
            "outside the motion",
        ),
        ({"length": 120, "targets": [{"joint": 0, "frame": 1.5, "position": [0, 0, 0]}]}, "integer frame"),
        ({"length": 120, "targets": [{"joint": 0, "frame": 1, "position": [0, 0]}]}, "3 numbers"),
        ({"length": 120, "targets": [{"joint": 0, "frame": 1, "position": [0, "a", 0]}]}, "must be a number"),
        ({"length": 120, "targets": [{"joint": 0, "frame": 1, "position": [0, 1e9, 0]}]}, "within"),
        ({"length": 30, "targets": [{"joint": 0, "frame": 1, "position": [0, 0, 0]}]}, "outside 40..196"),
        ({"length": 400, "targets": []}, "outside 40..196"),
        ({"length": -5, "targets": []}, "outside 40..196"),
        ({"length": 120, "targets": []}, "no targets"),
        ({"length": 120, "targets": "all"}, "must be a list"),
        ({"length": 120, "targets": [5]}, "must be an object"),
        (
            {"length": 120, "targets": [{"joint": 0, "frame": 1, "position": [0, 0, 0], "wieght": 1}]},
            "unknown field",
        ),
        (
            {"length": 120, "targets": [{"joint": 0, "frame": 1, "position": [0, 0, 0], "weight": -1}]},
            "positive",
        ),
        ([1, 2, 3], "JSON object"),
    ],
)
def test_bad_specs_give_one_line_errors(tmp_path, spec, message):
    with pytest.raises(InputError, match=message) as info:
        load_control(write(tmp_path, spec))
    assert "\n" not in str(info.value)


def test_non_finite_json_and_files(tmp_path):
    with pytest.raises(InputError, match="finite"):
        load_control(
            write(tmp_path, '{"length": 120, "targets": [{"joint": 0, "frame": 1, "position": [NaN, 0, 0]}]}')
        )
    with pytest.raises(InputError, match="not valid JSON"):
        load_control(write(tmp_path, "{not json"))
    with pytest.raises(InputError, match="nested too deeply"):
        load_control(write(tmp_path, "[" * 100000 + "]" * 100000))
    with pytest.raises(InputError, match="not found"):
        load_control(tmp_path / "missing.json")
    with pytest.raises(InputError, match=".json or .npy"):
        load_control(write(tmp_path, "x", name="c.txt"))
    bad = np.full((80, 22, 3), np.nan)
    bad[3, 2, 1] = 1.0  # partly NaN target
    np.save(tmp_path / "p.npy", bad)
    with pytest.raises(InputError, match="partly NaN"):
        load_control(tmp_path / "p.npy")
    np.save(tmp_path / "s.npy", np.zeros((80, 21, 3)))
    with pytest.raises(InputError, match="shape"):
        load_control(tmp_path / "s.npy")
    (tmp_path / "t.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(InputError, match="cannot read"):
        load_control(tmp_path / "t.npy")


@pytest.mark.parametrize("frame", [float("nan"), float("inf"), 1e300])
def test_non_finite_or_huge_frames_and_lengths(frame):
    with pytest.raises(InputError):
        control_from_spec({"length": 120, "targets": [{"joint": 0, "frame": frame, "position": [0, 0, 0]}]})
    with pytest.raises(InputError):
        control_from_spec({"length": frame, "targets": [{"joint": 0, "frame": 1, "position": [0, 0, 0]}]})


def test_field_names_with_newlines_stay_on_one_line():
    with pytest.raises(InputError) as info:
        control_from_spec({"length": 120, "targets": [], "bad\nname": 1})
    assert "\n" not in str(info.value)
