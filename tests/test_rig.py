"""Rig-ready motion: the rig, the rig solve and the files written from it all describe one rigid motion."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from maskcontrol.apps.cli import main
from maskcontrol.errors import InputError
from maskcontrol.generation.control import ControlSignal, check_reachable
from maskcontrol.generation.rig_solve import (
    CONTACT_JOINTS,
    LEVER_FLOOR,
    RigSolveConfig,
    foot_contacts,
    planted_reference,
    polish_targets,
    solve_rig,
    variable_scales,
)
from maskcontrol.generation.targets import ControlTensors
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.bvh import bvh_forward_kinematics, map_bvh_joints, parse_bvh
from maskcontrol.motion.features import features_to_joints, features_to_joints_fk
from maskcontrol.motion.rig import (
    Rig,
    RigMotion,
    canonical_rig,
    fit_rig,
    forward_kinematics,
    load_rig,
    rig_bvh_text,
)

EXAMPLES = "examples"


def bvh_joints(path) -> np.ndarray:
    """Joints (T, 22, 3) of a BVH file by an independent reading: rotations applied in channel order."""
    return text_joints(open(path).read())


def text_joints(text: str) -> np.ndarray:
    data = parse_bvh(text)
    return bvh_forward_kinematics(data)[:, map_bvh_joints(data.joints)]


def check_folder(folder, *, prefix="") -> dict:
    """Every file of an output folder is the same rigid motion; returns its report."""
    joints = np.load(folder / f"{prefix}joints.npy")
    from_bvh = bvh_joints(folder / f"{prefix}motion.bvh")
    assert from_bvh.shape == joints.shape
    assert np.linalg.norm(from_bvh - joints, axis=-1).max() < 1e-3  # FK(BVH) = joints.npy within 1 mm
    lengths = sk.bone_lengths(joints)[:, 1:]
    assert lengths.std(0).max() < 1e-4  # rigid
    features = torch.as_tensor(np.load(folder / f"{prefix}features.npy"))
    assert features.shape == (len(joints) - 1, 263)
    by_position, by_rotation = features_to_joints(features), features_to_joints_fk(features)
    assert (by_position - by_rotation).norm(dim=-1).max() < 1e-3  # the feature channels agree within 1 mm
    motion = np.load(folder / f"{prefix}motion.npz")
    np.testing.assert_allclose(motion["global_positions"], joints, atol=1e-5)
    assert motion["local_rotations"].shape == (len(joints), 22, 4) and motion["foot_contacts"].shape == (
        len(joints),
        4,
    )
    assert float(motion["fps"]) == sk.FPS and list(motion["parents"]) == list(sk.PARENTS)
    assert "Branch" not in (folder / f"{prefix}motion.bvh").read_text()  # one rotation per joint
    assert (folder / f"{prefix}motion.glb").read_bytes()[:4] == b"glTF"
    return json.loads((folder / f"{prefix}report.json").read_text())


# ------------------------------------------------------------------------------------------------ the rig


def test_canonical_rig_reproduces_the_real_clip(real_joints):
    rig = canonical_rig()
    root, rotations = fit_rig(rig, torch.as_tensor(real_joints))
    positions = forward_kinematics(torch.as_tensor(rig.offsets), root, rotations)
    assert (positions.numpy() - real_joints).max() < 2e-5 and np.abs(
        positions.numpy() - real_joints
    ).max() < 2e-5
    np.testing.assert_allclose(rig.bone_lengths[1:], sk.BONE_LENGTHS[1:], atol=1e-6)
    assert rig.scale == pytest.approx(1.0)


def test_rig_bvh_round_trip_and_resampling(real_joints):
    rig = canonical_rig()
    root, rotations = fit_rig(rig, torch.as_tensor(real_joints))
    motion = RigMotion(rig, root.numpy(), rotations.numpy())
    np.testing.assert_allclose(text_joints(rig_bvh_text(motion)), motion.joints(), atol=1e-5)
    np.testing.assert_allclose(
        text_joints(rig_bvh_text(motion, units="cm")) / 100, motion.joints(), atol=1e-5
    )
    at_30 = parse_bvh(rig_bvh_text(motion, fps=30))
    assert at_30.fps == 30 and len(at_30.values) == int((len(real_joints) - 1) / 20 * 30) + 1
    joints_30 = text_joints(rig_bvh_text(motion, fps=30))
    np.testing.assert_allclose(
        joints_30[::3], motion.joints()[::2][: len(joints_30[::3])], atol=1e-4
    )  # same times
    assert len(at_30.joints) == sk.NUM_JOINTS  # no helper bones


def test_user_skeleton_from_bvh(tmp_path, real_joints):
    """A Mixamo-style file in centimetres, 1.15 times the canonical size, Z up."""
    rig = canonical_rig("mixamo")
    big = Rig(rig.names, rig.offsets * 1.15, rig.end_sites * 1.15)
    root, rotations = fit_rig(big, torch.as_tensor(real_joints * 1.15))
    text = rig_bvh_text(RigMotion(big, root.numpy(), rotations.numpy()), units="cm")
    path = tmp_path / "rig.bvh"
    path.write_text(text)
    loaded = load_rig(path)
    assert loaded.names[sk.PELVIS] == "Hips" and loaded.scale == pytest.approx(1.15, rel=1e-5)
    np.testing.assert_allclose(loaded.offsets, big.offsets, atol=1e-5)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (
            "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n}\n"
            "MOTION\nFrames: 0\n"
            "Frame Time: 0.05\n",
            "no joint found",
        ),
        ("not a bvh", "is not a BVH file"),
        ("", "is not a BVH file"),
    ],
)
def test_bad_skeleton_files_get_one_line_errors(tmp_path, tiny_model_dir, content, message):
    path = tmp_path / "rig.bvh"
    path.write_text(content)
    with pytest.raises(InputError, match=message):
        load_rig(path)
    out = tmp_path / "out"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "maskcontrol",
            "generate",
            "a person walks",
            "--model",
            str(tiny_model_dir),
            "--skeleton",
            str(path),
            "--out",
            str(out),
            "--no-video",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert not out.exists()
    with pytest.raises(InputError, match="must be a .bvh"):
        load_rig(tmp_path / "rig.txt")


# ------------------------------------------------------------------------------------------------ the solve


def test_rig_solve_meets_targets_plants_feet_and_keeps_the_floor(real_joints):
    """A motion whose feet slide and sink: the solve keeps it rigid, on its targets, planted and
    above the floor."""
    rig = canonical_rig()
    frames = 80
    motion = torch.as_tensor(real_joints[:frames], dtype=torch.float32).clone()
    slide = torch.linspace(0, 0.3, frames)  # the whole body drifts 30 cm sideways...
    motion[..., 0] += slide[:, None]
    motion[:, :, 1] -= 0.03  # ... and sinks 3 cm into the floor
    features = torch.zeros(1, frames, 263)
    features[0, :, 259:263] = 1.0  # the model says: feet in contact throughout
    lengths = torch.tensor([frames])
    targets = torch.zeros(1, frames, 22, 3)
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, ::10, sk.RIGHT_WRIST] = True
    targets[0, :, sk.RIGHT_WRIST] = motion[:, sk.RIGHT_WRIST] + torch.tensor([0.0, 0.1, 0.05])
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    solution = solve_rig(
        rig, motion[None], features, lengths, control=control, config=RigSolveConfig(iterations=150)
    )
    joints = solution.joints[0]
    assert (joints - targets[0]).norm(dim=-1)[mask[0]].max() < 0.01  # on its targets
    assert float(joints[..., 1].min()) > -0.005  # not through the floor
    lengths_over_time = sk.bone_lengths(joints.numpy())[:, 1:]
    assert lengths_over_time.std(0).max() < 1e-5  # rigid
    contacts = solution.contacts[0]
    planted = contacts[1:] & contacts[:-1]
    slip = (
        joints[1:, list(CONTACT_JOINTS)][..., [0, 2]] - joints[:-1, list(CONTACT_JOINTS)][..., [0, 2]]
    ).norm(dim=-1)
    before = (
        motion[1:, list(CONTACT_JOINTS)][..., [0, 2]] - motion[:-1, list(CONTACT_JOINTS)][..., [0, 2]]
    ).norm(dim=-1)
    assert (
        planted.any() and slip[planted].mean() < 0.25 * before[planted].mean()
    )  # contact frames keep the foot still


def test_planted_reference_holds_each_contact_run_at_its_mean():
    generator = torch.Generator().manual_seed(0)
    joints = torch.randn(2, 10, 22, 3, generator=generator)
    contacts = torch.zeros(2, 10, 4, dtype=torch.bool)
    slot = CONTACT_JOINTS.index(sk.LEFT_ANKLE)
    contacts[0, 2:5, slot] = True  # two runs of the left ankle in sample 0
    contacts[0, 7:9, slot] = True
    reference = planted_reference(joints, contacts)
    for run in (slice(2, 5), slice(7, 9)):
        held = reference[0, run, sk.LEFT_ANKLE]
        mean = joints[0, run, sk.LEFT_ANKLE].mean(0)
        assert torch.allclose(held[:, [0, 2]], mean[[0, 2]].expand(len(held), 2), atol=1e-6)  # still
        assert torch.equal(held[:, 1], joints[0, run, sk.LEFT_ANKLE, 1])  # at its own heights
    others = torch.ones(2, 10, 22, dtype=torch.bool)
    others[0, 2:5, sk.LEFT_ANKLE] = others[0, 7:9, sk.LEFT_ANKLE] = False
    assert torch.equal(reference[others], joints[others])  # everything else untouched


def test_the_planted_reference_plants_a_sliding_foot_in_fewer_evaluations(real_joints):
    frames = 60
    motion = torch.as_tensor(real_joints[:frames], dtype=torch.float32).clone()
    motion[..., 0] += torch.linspace(0, 0.3, frames)[:, None]  # the whole body drifts 30 cm sideways
    features = torch.zeros(1, frames, 263)
    features[0, :, 259:263] = 1.0  # the model says: feet in contact throughout
    slips = []
    for planted in (False, True):
        solution = solve_rig(
            canonical_rig(),
            motion[None],
            features,
            torch.tensor([frames]),
            config=RigSolveConfig(iterations=20, planted_reference=planted),
        )
        joints, contacts = solution.joints[0], solution.contacts[0]
        both = contacts[1:] & contacts[:-1]
        step = (joints[1:, list(CONTACT_JOINTS)] - joints[:-1, list(CONTACT_JOINTS)])[..., [0, 2]]
        slips.append(float(step.norm(dim=-1)[both].mean()))
    assert slips[1] < 0.5 * slips[0]


def _rig_variable(rig, joints):
    """Rig-solve variables (1, T, 135) of the rig fitted to joints (T, 22, 3)."""
    from maskcontrol.motion.quaternion import matrix_to_cont6d

    root, rotations = fit_rig(rig, torch.as_tensor(joints, dtype=torch.float32)[None])
    return torch.cat([root, matrix_to_cont6d(rotations).flatten(2)], dim=-1)


def _posed(rig, variable):
    from maskcontrol.motion.quaternion import cont6d_to_matrix

    six = variable[..., 3:].unflatten(-1, (sk.NUM_JOINTS, 6))
    return forward_kinematics(torch.as_tensor(rig.offsets), variable[..., :3], cont6d_to_matrix(six))


def test_the_target_polish_meets_sparse_targets_holds_contacts_and_leaves_far_frames_alone(real_joints):
    rig = canonical_rig()
    frames = 40
    variable = _rig_variable(rig, real_joints[:frames])
    before = _posed(rig, variable)  # (1, T, 22, 3)
    targets = before.clone()
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, [10, 25], sk.PELVIS] = True
    mask[0, [10, 30], sk.RIGHT_WRIST] = True
    targets[0, 10, sk.PELVIS] += torch.tensor([0.01, -0.015, 0.01])  # 2 cm off: L-BFGS's leftover, larger
    targets[0, 25, sk.PELVIS] += torch.tensor([-0.01, 0.0, 0.015])
    targets[0, [10, 30], sk.RIGHT_WRIST] += torch.tensor([0.02, 0.02, -0.01])
    contacts = torch.zeros(1, frames, 4, dtype=torch.bool)
    contacts[..., CONTACT_JOINTS.index(sk.LEFT_FOOT)] = True  # the left toes planted throughout
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    after = _posed(rig, polish_targets(rig, variable, control, contacts, torch.tensor([frames]), radius=2))
    error = (after - targets).norm(dim=-1)[mask]
    assert error.max() < 1e-3  # on the targets (they were 1.8-3 cm away)
    moved = (after - before).norm(dim=-1)[0]  # (T, 22)
    assert moved[[10, 25], sk.LEFT_FOOT].max() < 1e-3  # the planted toes stay where they are
    assert moved[[10, 25], sk.PELVIS].min() > 0.015  # ... while the pelvis moved onto its targets
    assert moved[:8].max() < 1e-9 and moved[33:].max() < 1e-9  # beyond the blend radius nothing moves
    assert 0 < moved[8, sk.PELVIS] < moved[9, sk.PELVIS] < moved[10, sk.PELVIS]  # a fall-off, not a pop
    bones = sk.bone_lengths(after[0].numpy())[:, 1:]
    assert bones.std(0).max() < 1e-5  # still the rigid rig


def test_the_target_polish_meets_dense_targets_with_frame_to_frame_noise(real_joints):
    """Targets at every frame, each off by its own random centimetre: a targeted frame takes its own step, so
    neighbouring corrections do not average each other out."""
    rig = canonical_rig()
    frames = 30
    variable = _rig_variable(rig, real_joints[:frames])
    targets = _posed(rig, variable).clone()
    noise = torch.randn(frames, 3, generator=torch.Generator().manual_seed(0), dtype=targets.dtype)
    targets[0, :, sk.PELVIS] += 0.01 * noise
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, :, sk.PELVIS] = True
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    contacts = torch.zeros(1, frames, 4, dtype=torch.bool)
    after = _posed(rig, polish_targets(rig, variable, control, contacts, torch.tensor([frames])))
    assert (after - targets).norm(dim=-1)[mask].max() < 1e-4


def test_the_target_polish_stops_once_every_target_is_within_its_tolerance(real_joints, monkeypatch):
    """A budget of 8 or 40 steps gives the same variables bit for bit (the polish stopped once within
    tolerance, with the targets met); with no tolerance it spends the whole budget; in a batch, a motion on
    its targets takes no step."""
    rig = canonical_rig()
    frames = 30
    variable = _rig_variable(rig, real_joints[:frames])
    targets = _posed(rig, variable).clone()
    targets[0, 5:25, sk.RIGHT_WRIST] += torch.tensor([0.03, 0.02, -0.02])
    targets[0, 5:25, sk.PELVIS] += torch.tensor([0.01, 0.0, 0.01])
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, 5:25, [sk.PELVIS, sk.RIGHT_WRIST]] = True
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    contacts = torch.zeros(1, frames, 4, dtype=torch.bool)
    contacts[..., CONTACT_JOINTS.index(sk.LEFT_FOOT)] = True
    calls = []
    original = torch.autograd.grad
    monkeypatch.setattr(torch.autograd, "grad", lambda *a, **k: calls.append(1) or original(*a, **k))
    lengths = torch.tensor([frames])
    results = {}
    for budget in (8, 40):
        calls.clear()
        results[budget] = polish_targets(rig, variable, control, contacts, lengths, iterations=budget)
        results[f"{budget} steps"] = len(calls)
    assert torch.equal(results[8], results[40]) and 1 <= results["40 steps"] < 8
    assert (_posed(rig, results[40]) - targets)[mask].abs().max() <= 1e-5
    calls.clear()
    polish_targets(rig, variable, control, contacts, lengths, iterations=12, tolerance=0.0)
    assert len(calls) == 12
    # Motion by motion: beside a motion already on its targets, this one is polished as alone, the other
    # one left as it was.
    on_target = ControlTensors(_posed(rig, variable), mask, torch.ones(1, frames, 22))
    pair = ControlTensors(
        torch.cat([targets, on_target.targets]), mask.repeat(2, 1, 1), torch.ones(2, frames, 22)
    )
    both = polish_targets(rig, variable.repeat(2, 1, 1), pair, contacts.repeat(2, 1, 1), lengths.repeat(2))
    assert torch.allclose(both[:1], results[40], atol=1e-6)
    unchanged = polish_targets(rig, variable, on_target, contacts, lengths, iterations=0)
    assert torch.equal(both[1:], unchanged)


def test_the_target_polish_takes_a_bounded_step_toward_an_unreachable_target(real_joints):
    rig = canonical_rig()
    frames = 12
    variable = _rig_variable(rig, real_joints[:frames])
    before = _posed(rig, variable)
    targets = before.clone()
    targets[0, 6, sk.RIGHT_WRIST, 1] += 5.0  # 5 m up: no arm reaches it
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, 6, sk.RIGHT_WRIST] = True
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    contacts = torch.zeros(1, frames, 4, dtype=torch.bool)
    after = _posed(rig, polish_targets(rig, variable, control, contacts, torch.tensor([frames])))
    assert torch.isfinite(after).all()
    assert (after - before).norm(dim=-1).max() < 2.0  # moved toward it, not thrown across the scene
    assert after[0, 6, sk.RIGHT_WRIST, 1] > before[0, 6, sk.RIGHT_WRIST, 1]


def test_the_rig_solve_polishes_only_when_asked(real_joints):
    frames = 40
    motion = torch.as_tensor(real_joints[:frames], dtype=torch.float32)[None]
    targets = motion.clone()
    targets[0, ::8, sk.PELVIS, 0] += 0.03
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, ::8, sk.PELVIS] = True
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    features = torch.zeros(1, frames, 263)
    errors = []
    for polish in (0, 3):
        config = RigSolveConfig(iterations=5, polish_iterations=polish)
        joints = solve_rig(
            canonical_rig(), motion, features, torch.tensor([frames]), control=control, config=config
        )
        errors.append(float((joints.joints - targets).norm(dim=-1)[mask].mean()))
    assert errors[1] < 0.1 * errors[0]
    with pytest.raises(ValueError):
        RigSolveConfig(polish_iterations=-1)


def test_a_foot_targeted_on_the_ground_keeps_its_contact_one_targeted_in_the_air_loses_it(real_joints):
    frames = 40
    motion = torch.as_tensor(real_joints[:frames], dtype=torch.float32)[None]
    features = torch.zeros(1, frames, 263)
    features[0, :, 259:263] = 1.0  # the model says: feet in contact throughout
    motion[..., [sk.LEFT_ANKLE, sk.LEFT_FOOT], 1] = torch.tensor([0.05, 0.02])  # ... and they are low
    motion[..., [sk.LEFT_ANKLE, sk.LEFT_FOOT], 0] = 0.0  # ... and still
    targets = motion.clone()
    targets[0, 20, sk.LEFT_FOOT, 1] = 0.3  # frame 20: the toes raised 30 cm
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, [10, 20], sk.LEFT_FOOT] = True  # frame 10: the toes targeted where they are, on the ground
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    solution = solve_rig(
        canonical_rig(),
        motion,
        features,
        torch.tensor([frames]),
        control=control,
        config=RigSolveConfig(iterations=1),
    )
    left_toes = solution.contacts[0, :, CONTACT_JOINTS.index(sk.LEFT_FOOT)]
    assert bool(left_toes[10]) and not bool(left_toes[20]) and bool(left_toes[19])


def test_rig_solve_variables_are_scaled_by_the_skeletons_levers():
    rig = canonical_rig()
    scales = variable_scales(rig)  # (135,)
    assert torch.allclose(scales[:3], torch.full((3,), sk.NUM_JOINTS**-0.5))
    per_joint = scales[3:].reshape(sk.NUM_JOINTS, 6)
    assert (per_joint == per_joint[:, :1]).all()  # one scale per joint
    # the pelvis moves the most, a leaf (the head) only itself: the floor
    assert per_joint[sk.PELVIS, 0] < per_joint[sk.RIGHT_ELBOW, 0] < per_joint[sk.HEAD, 0]
    assert float(per_joint[sk.HEAD, 0]) == pytest.approx(LEVER_FLOOR**-0.5, rel=1e-5)
    big = Rig(rig.names, rig.offsets * 2.0, rig.end_sites * 2.0)
    assert torch.allclose(variable_scales(big)[3:], scales[3:] / 2, rtol=1e-4)  # levers scale with the rig


@pytest.mark.parametrize(
    "joint, offset",
    [(sk.LEFT_WRIST, (0.1, 0.15, 0.0)), (sk.PELVIS, (0.1, 0.0, 0.1)), (sk.RIGHT_FOOT, (0.0, 0.1, 0.1))],
)
def test_the_default_budget_meets_targets_off_the_motion(real_joints, joint, offset):
    frames = 80
    motion = torch.as_tensor(real_joints[:frames], dtype=torch.float32)[None]
    targets = motion.clone()
    targets[..., joint, :] += torch.tensor(offset)
    mask = torch.zeros(1, frames, 22, dtype=torch.bool)
    mask[0, ::8, joint] = True
    control = ControlTensors(targets, mask, torch.ones(1, frames, 22))
    features = torch.zeros(1, frames, 263)
    joints = solve_rig(canonical_rig(), motion, features, torch.tensor([frames]), control=control).joints
    assert float((joints - targets).norm(dim=-1)[mask].max()) < 0.002


def test_foot_contacts_need_the_channel_a_low_foot_and_a_slow_one():
    joints = torch.zeros(1, 4, 22, 3)
    joints[0, :, sk.LEFT_FOOT, 1] = torch.tensor([0.01, 0.01, 0.2, 0.01])  # frame 2 lifted
    features = torch.zeros(1, 4, 263)
    features[0, :, 260] = torch.tensor([1.0, 0.0, 1.0, 1.0])  # frame 1: the channel says no
    contacts = foot_contacts(features, joints, torch.tensor([3]))
    assert contacts[0, :, 1].tolist() == [True, False, False, False]  # frame 3 is past the length


def test_unreachable_targets_are_refused_with_a_reason():
    rig = canonical_rig()

    def signal(entries):
        dense = np.full((40, 22, 3), np.nan)
        for frame, joint, xyz in entries:
            dense[frame, joint] = xyz
        return ControlSignal.from_dense(dense)

    check_reachable(signal([(0, sk.PELVIS, (0, 0.9, 0)), (20, sk.PELVIS, (1.0, 0.9, 0))]), rig)  # fine
    cases = [
        ([(5, sk.RIGHT_WRIST, (-15, 135, 45))], "look like centimetres"),
        ([(5, sk.RIGHT_WRIST, (0, 3.2, 0))], "out of a person.s reach"),
        ([(5, sk.LEFT_FOOT, (0, -0.3, 0))], "below the floor"),
        ([(5, sk.LEFT_WRIST, (0, 1, 0)), (5, sk.RIGHT_FOOT, (2.5, 0, 0))], "skeleton reaches at most"),
        ([(0, sk.PELVIS, (0, 0.9, 0)), (1, sk.PELVIS, (2.0, 0.9, 0))], "m/s"),
    ]
    for entries, message in cases:
        with pytest.raises(InputError, match=message) as caught:
            check_reachable(signal(entries), rig)
        assert "\n" not in str(caught.value)
    # A larger rig reaches higher.
    bigger = Rig(rig.names, rig.offsets * 1.4, rig.end_sites)
    check_reachable(signal([(5, sk.RIGHT_WRIST, (0, 3.5, 0))]), bigger)


# ------------------------------------------------------------------------------------------------ the files


def test_every_file_is_one_rigid_motion(tmp_path, tiny_model_dir):
    model = ["--model", str(tiny_model_dir), "--no-video"]
    runs = {
        "text": ["generate", "a person walks", "--length", "60"],
        "control": ["generate", "a person walks in a zigzag", "--control", f"{EXAMPLES}/zigzag_wave.json"],
        "objective": [
            "generate",
            "a person walks",
            "--length",
            "64",
            "--objective",
            f"{EXAMPLES}/objectives/stay_in_square.json",
        ],
        "timeline": ["timeline", f"{EXAMPLES}/timeline_walk_wave.json"],
    }
    for name, argv in runs.items():
        assert main([*argv, *model, "--out", str(tmp_path / name)]) == 0, name
        report = check_folder(tmp_path / name)
        assert report["rig_solve"] and report["bone_length_deviation_m"] < 1e-4
    control = json.loads((tmp_path / "control" / "report.json").read_text())
    assert control["control_error"]["mean_cm"] < 2.0 and "control_error_before_rig_solve" in control
    assert (
        control["unmet_targets"]["count"] == len(control["unmet_targets"]["targets"])
        or control["unmet_targets"]["count"] > 50
    )
    objective = json.loads((tmp_path / "objective" / "report.json").read_text())["objective"]
    assert set(objective) == {"after", "before_optimisation"} and "terms" in objective["after"]


def test_user_skeleton_scaled_and_its_targets(tmp_path, tiny_model_dir, real_joints):
    rig = canonical_rig("mixamo")
    big = Rig(rig.names, rig.offsets * 1.15, rig.end_sites * 1.15)
    root, rotations = fit_rig(big, torch.as_tensor(real_joints * 1.15))
    skeleton = tmp_path / "big.bvh"
    skeleton.write_text(rig_bvh_text(RigMotion(big, root.numpy(), rotations.numpy()), units="cm"))
    control = tmp_path / "control.json"
    control.write_text(
        json.dumps(
            {
                "length": 80,
                "targets": [
                    {
                        "joint": "pelvis",
                        "frames": [0, 40, 79],
                        "positions": [[0, 1.05, 0], [0.3, 1.05, 1.2], [0.6, 1.05, 2.4]],
                    },
                    {"joint": "right_wrist", "frame": 40, "position": [0.1, 1.5, 1.5]},
                ],
            }
        )
    )
    out = tmp_path / "out"
    assert (
        main(
            [
                "generate",
                "a person walks forward",
                "--control",
                str(control),
                "--skeleton",
                str(skeleton),
                "--model",
                str(tiny_model_dir),
                "--no-video",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = check_folder(out)
    joints = np.load(out / "joints.npy")
    np.testing.assert_allclose(
        sk.bone_lengths(joints)[0, 1:], big.bone_lengths[1:], atol=1e-4
    )  # the user's bones
    assert report["control_error"]["max_cm"] < 2.0  # targets met on the user's skeleton
    assert report["skeleton"][sk.PELVIS] == "Hips"
    text = (out / "motion.bvh").read_text()
    assert "ROOT Hips" in text and "LeftUpLeg" in text


def test_length_is_kept_exactly_with_targets_at_every_frame(tmp_path, tiny_model_dir):
    dense = np.full((102, 22, 3), np.nan)
    dense[:, sk.PELVIS] = np.stack([np.zeros(102), np.full(102, 0.9), np.linspace(0, 1.0, 102)], -1)
    path = tmp_path / "every_frame.npy"
    np.save(path, dense)
    out = tmp_path / "out"
    assert (
        main(
            [
                "generate",
                "a person walks",
                "--control",
                str(path),
                "--model",
                str(tiny_model_dir),
                "--no-video",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert np.load(out / "joints.npy").shape == (102, 22, 3)
    assert (
        main(
            [
                "generate",
                "a person walks",
                "--length",
                "102",
                "--model",
                str(tiny_model_dir),
                "--no-video",
                "--out",
                str(tmp_path / "free"),
            ]
        )
        == 0
    )
    assert np.load(tmp_path / "free" / "joints.npy").shape == (102, 22, 3)


def test_no_finish_is_the_decoder_motion(tmp_path, tiny_model_dir):
    out = tmp_path / "raw"
    assert (
        main(
            [
                "generate",
                "a person walks",
                "--length",
                "60",
                "--no-finish",
                "--model",
                str(tiny_model_dir),
                "--no-video",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = json.loads((out / "report.json").read_text())
    assert not report["rig_solve"] and not (out / "motion.npz").exists()
    assert (
        main(
            [
                "generate",
                "walk",
                "--no-finish",
                "--skeleton",
                "x.bvh",
                "--model",
                str(tiny_model_dir),
                "--out",
                str(tmp_path / "bad"),
            ]
        )
        == 2
    )


def test_output_files_follow_the_umask(tmp_path, tiny_model_dir):
    previous = os.umask(0o022)
    try:
        out = tmp_path / "out"
        assert (
            main(
                [
                    "generate",
                    "a person walks",
                    "--length",
                    "48",
                    "--model",
                    str(tiny_model_dir),
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
    finally:
        os.umask(previous)
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir()}
    assert set(modes.values()) == {0o644}, modes


def test_the_rig_solve_holds_regions_harder(real_joints, real_features):
    """`for_rig_solve` scales each library term by its class's `rig_solve_weight` (regions x100, heights x1,
    other callables unchanged), and with it the rig solve leaves a motion that pokes out of a region much less
    outside than with the plain weight."""
    from maskcontrol.eval.conditions import PerSampleObjective  # the evaluation's batch of HSI presets
    from maskcontrol.generation.objectives import HeightLimit, StayInRegion, WeightedSum
    from maskcontrol.generation.objectives.base import for_rig_solve

    frames = 196
    joints = torch.as_tensor(real_joints[:frames], dtype=torch.float32)[None]  # (1, T, 22, 3)
    features = torch.as_tensor(real_features[:frames], dtype=torch.float32)[None]
    lengths = torch.tensor([frames])
    floor = joints[0, :, :, [0, 2]].reshape(-1, 2)
    low, high = floor.min(0).values, floor.max(0).values
    center = ((low + high) / 2).tolist()
    half = float((high - low).max() / 2) - 0.03  # the motion leaves the square by up to 3 cm
    region = StayInRegion(half_size=half, center=tuple(center), penalty="linear")
    height = HeightLimit((sk.HEAD,), min_height=0.5)
    weighted = for_rig_solve(WeightedSum(((1.0, region), (0.5, height))))
    assert [w for w, _ in weighted.terms] == [100.0, 0.5]
    assert for_rig_solve(height) is height
    user = lambda j, n: j[..., 1].mean((1, 2))  # noqa: E731
    assert for_rig_solve(user) is user
    (per_sample,) = for_rig_solve(PerSampleObjective([region])).objectives
    assert [w for w, _ in per_sample.terms] == [100.0]

    def outside(objective) -> float:
        solved = solve_rig(canonical_rig(), joints, features, lengths, objective=objective).joints[0]
        xz = (solved[:, :, [0, 2]] - torch.tensor(center)).abs()  # (T, 22, 2)
        return float(torch.relu(xz - half).max())

    plain, held = outside(region), outside(for_rig_solve(region))
    assert held < 0.5 * plain, (plain, held)


def test_ancestors_walk_the_kinematic_chains_up_to_the_pelvis():
    for chain in sk.KINEMATIC_CHAINS:
        tip = chain[-1]
        assert sk.ancestors(tip)[: len(chain) - 1] == tuple(reversed(chain[:-1]))
        assert sk.ancestors(tip)[-1] == sk.PELVIS
    assert sk.ancestors(sk.PELVIS) == ()


def test_an_objective_gets_the_rig_solves_objective_budget(real_joints):
    frames = 40
    motion = torch.as_tensor(real_joints[:frames], dtype=torch.float32)[None]
    calls = []

    def lower_head(joints, lengths):  # (B, T, 22, 3) -> (B,)
        calls.append(1)
        return joints[..., sk.HEAD, 1].mean(-1)

    config = RigSolveConfig(iterations=3, objective_iterations=7)
    features = torch.zeros(1, frames, 263)
    solve_rig(canonical_rig(), motion, features, torch.tensor([frames]), objective=lower_head, config=config)
    assert 3 < len(calls) <= 7
    with pytest.raises(ValueError, match="non-negative"):
        RigSolveConfig(objective_iterations=-1)
