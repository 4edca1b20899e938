"""The procedural dataset: layout, round trips, determinism, plausibility, captions that match the motion."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from maskcontrol.data.synth import captions as cap
from maskcontrol.data.synth import programs, rig, writer
from maskcontrol.data.synth.compose import program_to_joints
from maskcontrol.data.synth.programs import Action, Program, Segment, Style
from maskcontrol.data.synth.stats import dataset_stats, format_stats
from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.feature_layout import FEATURE_DIM
from maskcontrol.motion.features import Normalizer, features_to_joints
from maskcontrol.motion.kinematics import facing_forward
from maskcontrol.motion.quality import foot_skating_ratio

N_CLIPS = 8
SEED = 11


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    info = writer.synthesize_dataset(root, N_CLIPS, seed=SEED, workers=1)
    return root, info


def _style(seed: int = 0) -> Style:
    return Style.sample(np.random.default_rng(seed))


def _clip(*segments: Segment, seed: int = 0) -> writer.SynthClip:
    return writer.synthesize_clip(seed, 0, Program(tuple(segments), _style(seed)))


def _facing_yaw(joints: np.ndarray) -> float:
    """Heading (rad, + left / counter-clockwise from above) of one pose (22, 3): 0 faces +Z, pi/2 faces +X."""
    forward = facing_forward(torch.as_tensor(joints, dtype=torch.float64)).numpy()
    return math.atan2(forward[0], forward[2])


# ------------------------------------------------------------------------------------------------------------
# Layout and files


def test_layout_has_every_file(dataset):
    root, info = dataset
    names = [f"{i:06d}" for i in range(N_CLIPS)]
    for name in names:
        for folder, suffix in (("new_joint_vecs", ".npy"), ("new_joints", ".npy"), ("texts", ".txt")):
            assert (root / folder / f"{name}{suffix}").is_file()
    splits = {split: (root / f"{split}.txt").read_text().split() for split in ("train", "val", "test")}
    assert sorted(sum(splits.values(), [])) == names  # every clip in exactly one split
    assert len(splits["train"]) == N_CLIPS - 2 * (N_CLIPS // 10)
    mean, std = np.load(root / "Mean.npy"), np.load(root / "Std.npy")
    assert mean.shape == std.shape == (FEATURE_DIM,) and mean.dtype == np.float32
    assert np.isfinite(mean).all() and (std > 0).all()
    stored = json.loads((root / "synth_info.json").read_text())
    assert stored == info and stored["n"] == N_CLIPS and stored["seed"] == SEED
    assert sum(stored["segments_per_clip"].values()) == N_CLIPS


def test_features_round_trip_to_saved_joints(dataset):
    root, _ = dataset
    for i in range(N_CLIPS):
        features = np.load(root / "new_joint_vecs" / f"{i:06d}.npy")
        joints = np.load(root / "new_joints" / f"{i:06d}.npy")
        assert features.dtype == np.float32 and features.shape[1] == FEATURE_DIM
        assert sk.MIN_FRAMES <= len(features) <= sk.MAX_FRAMES
        assert joints.shape == (len(features), sk.NUM_JOINTS, 3)
        recovered = features_to_joints(torch.from_numpy(features)).numpy()
        np.testing.assert_allclose(recovered, joints, atol=1e-4)


def test_mean_std_follow_the_train_split(dataset):
    root, _ = dataset
    train = (root / "train.txt").read_text().split()
    stacked = np.concatenate([np.load(root / "new_joint_vecs" / f"{name}.npy") for name in train])
    stacked = stacked.astype(np.float64)
    expected = Normalizer.fit(stacked)
    np.testing.assert_allclose(np.load(root / "Mean.npy"), expected.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.load(root / "Std.npy"), expected.std, rtol=1e-4, atol=1e-6)


def test_text_lines_are_humanml3d(dataset):
    root, _ = dataset
    for i in range(N_CLIPS):
        lines = (root / "texts" / f"{i:06d}.txt").read_text(encoding="utf-8").splitlines()
        whole = [line for line in lines if line.endswith("#0.0#0.0")]
        assert len(whole) >= 3
        for line in lines:
            caption, tokens, start, end = line.split("#")
            assert caption and tokens
            assert all("/" in token and token.split("/")[1].isupper() for token in tokens.split())
            start_s, end_s = float(start), float(end)
            if (start_s, end_s) != (0.0, 0.0):  # a timed segment of at least 40 frames inside the clip
                frames = len(np.load(root / "new_joint_vecs" / f"{i:06d}.npy"))
                assert int(end_s * sk.FPS) - int(start_s * sk.FPS) >= sk.MIN_FRAMES
                assert int(end_s * sk.FPS) <= frames


def test_same_seed_gives_identical_files(tmp_path, dataset):
    root, _ = dataset
    again = tmp_path / "again"
    writer.synthesize_dataset(again, N_CLIPS, seed=SEED, workers=2)
    files = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for path in files:
        assert (root / path).read_bytes() == (again / path).read_bytes(), path


def test_dataset_stats(dataset):
    root, _ = dataset
    stats = dataset_stats(root)
    assert stats["clips"] == N_CLIPS
    assert sum(stats["length_frames"]["histogram"].values()) == N_CLIPS
    assert stats["captions"]["vocabulary_words"] > 10
    assert stats["skating_ratio"]["all"]["max"] <= 0.02
    text = format_stats(stats)
    assert "foot skating" in text and str(N_CLIPS) in text


def test_bad_arguments():
    with pytest.raises(InputError):
        writer.synthesize_dataset("unused", 0)
    with pytest.raises(InputError):
        dataset_stats("/nonexistent/folder")


# ------------------------------------------------------------------------------------------------------------
# Physical plausibility

LOCOMOTION = [
    Segment(Action("walk", {"speed": 1.3}), 100),
    Segment(Action("walk", {"speed": 0.8, "path": "curve", "angle": 1.5}), 100),
    Segment(Action("jog", {"speed": 2.5}), 80),
    Segment(Action("run", {"speed": 4.5}), 80),
    Segment(Action("walk_backward", {"speed": 0.8}), 100),
    Segment(Action("sidestep", {"side": -1.0, "speed": 0.4}), 100),
]


@pytest.mark.parametrize("segment", LOCOMOTION, ids=lambda s: s.action.kind)
def test_locomotion_does_not_skate(segment):
    clip = _clip(segment)
    assert foot_skating_ratio(clip.joints[None]) <= 0.02


def test_random_clips_are_plausible():
    for index in range(6):
        rng = writer.clip_rng(3, index)
        program = programs.sample_program(rng)
        assert programs.MIN_CLIP_FRAMES <= program.frames <= programs.MAX_CLIP_FRAMES
        joints = program_to_joints(program, rng)  # before canonical placement: floor at y = 0
        assert joints.shape == (program.frames, sk.NUM_JOINTS, 3)
        assert joints[..., 1].min() >= -0.01  # nothing through the floor
        feet = joints[:, list(sk.FEET), 1]
        assert abs(feet.min() - rig.TOE_HEIGHT) < 0.01  # the lowest foot stands on the floor
        lengths = sk.bone_lengths(joints)[:, 1:]
        np.testing.assert_allclose(lengths, np.broadcast_to(sk.BONE_LENGTHS[1:], lengths.shape), atol=2e-3)
        step = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max() * sk.FPS
        assert step < 12.0  # m/s: no joint jumps between frames


def test_speeds_match_the_gait():
    for kind, speed, low, high in (("walk", 1.3, 1.1, 1.5), ("jog", 2.5, 2.2, 2.8), ("run", 4.0, 3.6, 4.4)):
        joints = _clip(Segment(Action(kind, {"speed": speed}), 120)).joints
        pelvis = joints[20:-20, sk.PELVIS, [0, 2]]
        mean_speed = np.linalg.norm(np.diff(pelvis, axis=0), axis=-1).mean() * sk.FPS
        assert low < mean_speed < high, (kind, mean_speed)


# ------------------------------------------------------------------------------------------------------------
# Directions and handedness agree with the captions


def test_backward_walk_moves_behind_the_start_facing():
    clip = _clip(Segment(Action("walk_backward", {"speed": 0.8}), 100))
    assert abs(_facing_yaw(clip.joints[0])) < 0.05  # canonical start: facing +Z
    displacement = clip.joints[-1, sk.PELVIS] - clip.joints[0, sk.PELVIS]
    assert displacement[2] < -1.5 and abs(displacement[0]) < 0.3
    assert all("back" in line.text for line in clip.captions)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_sidestep_direction(side):
    clip = _clip(Segment(Action("sidestep", {"side": side, "speed": 0.4}), 100))
    displacement = clip.joints[-1, sk.PELVIS] - clip.joints[0, sk.PELVIS]
    assert side * displacement[0] > 0.8  # left is +X
    assert abs(displacement[2]) < 0.3
    word = "left" if side > 0 else "right"
    other = "right" if side > 0 else "left"
    assert all(word in line.text and other not in line.text for line in clip.captions)


@pytest.mark.parametrize("angle", [math.pi / 2, -math.pi / 2, math.pi])
def test_turn_in_place_direction(angle):
    still = Segment(Action("stand"), 20)
    clip = _clip(still, Segment(Action("turn_in_place", {"angle": angle}), 50), still)
    turned = _facing_yaw(clip.joints[-1])
    assert abs(float(rig.wrap_angle(turned - angle))) < 0.15  # + angle: counter-clockwise seen from above
    pelvis = clip.joints[:, sk.PELVIS, [0, 2]]
    assert np.linalg.norm(pelvis - pelvis[0], axis=-1).max() < 0.3  # in place
    if abs(angle) < 2:
        word, other = ("left", "right") if angle > 0 else ("right", "left")
        turning = [line for line in clip.captions if "turn" in line.text]
        assert all(word in line.text and other not in line.text for line in turning)


def test_turning_left_while_walking_faces_plus_x():
    walk = Segment(Action("walk", {"speed": 1.2}), 40)
    clip = _clip(walk, Segment(Action("walk_turn", {"angle": math.pi / 2, "speed": 1.0}), 50), walk)
    assert abs(float(rig.wrap_angle(_facing_yaw(clip.joints[-1]) - math.pi / 2))) < 0.2
    displacement = clip.joints[-1, sk.PELVIS] - clip.joints[0, sk.PELVIS]
    assert displacement[0] > 1.0  # it went off toward +X, the left of its starting facing


@pytest.mark.parametrize("hand", ["left", "right"])
def test_waving_hand(hand):
    clip = _clip(Segment(Action("wave", {"hand": hand}), 80))
    travel = {
        arm: np.linalg.norm(np.diff(clip.joints[:, wrist], axis=0), axis=-1).sum()
        for arm, wrist in (("left", sk.LEFT_WRIST), ("right", sk.RIGHT_WRIST))
    }
    other = "right" if hand == "left" else "left"
    assert travel[hand] > 5 * travel[other]
    top = clip.joints[:, (sk.LEFT_WRIST if hand == "left" else sk.RIGHT_WRIST), 1].max()
    assert top > clip.joints[:, sk.NECK, 1].max()  # waved above the shoulders
    assert all(hand in line.text and other not in line.text for line in clip.captions)


@pytest.mark.parametrize("side", ["left", "right"])
def test_kicking_leg(side):
    clip = _clip(Segment(Action("kick", {"side": side, "height": 0.6}), 60))
    left, right = clip.joints[:, sk.LEFT_ANKLE, 1].max(), clip.joints[:, sk.RIGHT_ANKLE, 1].max()
    kicked, support = (left, right) if side == "left" else (right, left)
    assert kicked > 0.45 and support < 0.15
    assert all(side in line.text for line in clip.captions)


def test_walking_while_waving_keeps_the_gait():
    clip = _clip(Segment(Action("walk", {"speed": 1.2}), 100, Action("wave", {"hand": "right"})))
    assert foot_skating_ratio(clip.joints[None]) <= 0.02
    right, left = clip.joints[:, sk.RIGHT_WRIST, 1], clip.joints[:, sk.LEFT_WRIST, 1]
    assert right[30:70].min() > left[30:70].max()  # the right hand is up while the left arm swings
    assert all("right" in line.text and "wav" in line.text for line in clip.captions)


def test_jump_leaves_the_ground():
    clip = _clip(Segment(Action("jump", {"count": 1, "height": 0.3}), 60))
    feet = clip.joints[:, list(sk.FEET), 1]
    assert feet.min(axis=1).max() > 0.2  # both feet in the air at once


# ------------------------------------------------------------------------------------------------------------
# Captions


def test_caption_tokens_follow_humanml3d():
    line = cap.build_line([("a man", "base"), ("<kick> something with {poss} left leg", "3sg")], "his")
    assert line.text == "a man kicks something with his left leg"
    assert line.tokens == (
        "a/DET",
        "man/NOUN",
        "kick/VERB",
        "something/PRON",
        "with/ADP",
        "his/DET",
        "left/ADJ",
        "leg/NOUN",
    )
    turn = cap.build_line([("someone", "base"), ("<turn> left and <walk> to the right", "3sg")], "their")
    assert turn.tokens == (
        "someone/PRON",
        "turn/VERB",
        "left/ADV",
        "and/CCONJ",
        "walk/VERB",
        "to/ADP",
        "the/DET",
        "right/NOUN",
    )
    assert cap.third_person("punch") == "punches" and cap.third_person("hurry") == "hurries"
    assert cap.gerund("jog") == "jogging" and cap.gerund("wave") == "waving"
    assert line.line().endswith("#0.0#0.0")


def test_every_sampled_caption_is_tagged():
    words: set[str] = set()
    for index in range(150):
        rng = writer.clip_rng(5, index)
        program = programs.sample_program(rng)
        for line in cap.describe(program, rng):  # raises KeyError for a word outside the lexicon
            assert len(line.tokens) >= 2
            words.update(token.split("/")[0] for token in line.tokens)
    assert {"walk", "left", "right", "hand", "jump"} <= words


def test_clip_generation_is_deterministic_and_independent():
    a = writer.synthesize_clip(4, 17)
    b = writer.synthesize_clip(4, 17)
    c = writer.synthesize_clip(4, 18)
    assert np.array_equal(a.features, b.features) and a.text() == b.text()
    assert a.features.shape != c.features.shape or not np.array_equal(a.features, c.features)
