"""The command line end to end on a tiny random model: files written, reports filled, exit codes."""

import json
import subprocess
import sys

import numpy as np

from maskcontrol.apps.cli import main


def test_generate_with_control_writes_every_output(tmp_path, tiny_model_dir):
    out = tmp_path / "out"
    code = main(
        [
            "generate",
            "a person walks in a zigzag",
            "--control",
            "examples/hand_keyframe.json",
            "--model",
            str(tiny_model_dir),
            "--out",
            str(out),
            "--seed",
            "3",
            "--schedule",
            "none",
        ]
    )
    assert code == 0
    names = {p.name for p in out.iterdir()}
    assert {"joints.npy", "features.npy", "motion.bvh", "motion.mp4", "top_view.png", "report.json"} <= names
    joints = np.load(out / "joints.npy")
    assert joints.shape == (120, 22, 3) and np.isfinite(joints).all()
    report = json.loads((out / "report.json").read_text())
    assert report["control_error"]["targets"] == 1
    assert set(report["control_error"]["per_joint"]) == {"right_wrist"}


def test_generate_is_reproducible_and_batched(tmp_path, tiny_model_dir):
    args = [
        "generate",
        "a person jumps",
        "--length",
        "64",
        "--model",
        str(tiny_model_dir),
        "--no-video",
        "--num-samples",
        "2",
        "--seed",
        "7",
    ]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    a0, b0 = np.load(tmp_path / "a" / "sample0_joints.npy"), np.load(tmp_path / "b" / "sample0_joints.npy")
    assert np.array_equal(a0, b0)
    assert not np.array_equal(a0, np.load(tmp_path / "a" / "sample1_joints.npy"))


def test_demo_with_a_model_generates_the_example(tmp_path, tiny_model_dir):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--model", str(tiny_model_dir)]) == 0
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["control_error"]["targets"] > 0 and (tmp_path / "demo" / "motion.mp4").stat().st_size > 0


def test_convert_round_trip(tmp_path):
    joints = tmp_path / "j.npy"
    assert main(["convert", "examples/000612.npy", "--to", "joints", "-o", str(joints)]) == 0
    assert main(["convert", str(joints), "--to", "bvh", "-o", str(tmp_path / "m.bvh")]) == 0
    assert main(["convert", str(tmp_path / "m.bvh"), "--to", "joints", "-o", str(tmp_path / "back.npy")]) == 0
    assert np.linalg.norm(np.load(tmp_path / "back.npy") - np.load(joints), axis=-1).max() < 1e-3


def test_bad_input_exits_2_with_one_line_and_no_files(tmp_path, tiny_model_dir):
    bad = tmp_path / "bad.json"
    bad.write_text('{"length": 120, "targets": [{"joint": "tail", "frame": 3, "position": [0, 1, 0]}]}')
    out = tmp_path / "out"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "maskcontrol.apps.cli",
            "generate",
            "walk",
            "--control",
            str(bad),
            "--model",
            str(tiny_model_dir),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2
    assert (
        result.stderr.count("\n") == 1
        and result.stderr.startswith("error:")
        and "unknown joint" in result.stderr
    )
    assert "Traceback" not in result.stderr and not out.exists()


def test_progress_stays_off_a_pipe_and_with_quiet(tmp_path, tiny_model_dir):
    """Progress bars go to a terminal only: stderr of a piped run holds no bar, with or without -q."""
    for quiet in ([], ["-q"]):
        result = subprocess.run(
            [sys.executable, "-m", "maskcontrol", *quiet, "generate", "a person walks", "--length", "48",
             "--model", str(tiny_model_dir), "--out", str(tmp_path / f"out{len(quiet)}"), "--no-video"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert "generating" not in result.stderr and "%|" not in result.stderr, result.stderr[-500:]
