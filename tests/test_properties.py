"""Property tests (hypothesis).

1. The spec parsers (control, objective, timeline) raise nothing but `InputError` on arbitrary JSON-like
   values, including spec-shaped values whose fields hold the wrong things (NaN, huge integers, strings).
2. Every valid spec they are given round-trips: spec -> signal / objective -> spec -> the same again.
3. joints -> features -> joints stays within 1 mm on random smooth motions built by forward kinematics from
   the canonical skeleton (random smooth local rotations and a random root path).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maskcontrol.errors import InputError
from maskcontrol.generation import timeline
from maskcontrol.generation.control import ControlSignal, control_from_spec, control_to_spec
from maskcontrol.generation.objectives import OBJECTIVE_TYPES, JointTargets, WeightedSum, objective_from_spec
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.features import features_to_joints, joints_to_features
from maskcontrol.motion.kinematics import forward_kinematics

FUZZ = settings(
    max_examples=150,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
SMALL = settings(max_examples=15, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])

# ------------------------------------------------------------------------------------------------ strategies

ODD_NAMES = ["all", "feet", "tail", "", "LEFT-WRIST", " pelvis ", "7", "22"]
NAMES = list(sk.JOINT_NAMES) + list(sk.BODY_PARTS) + ODD_NAMES
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-2000, 2000),
    st.integers(-300, 300),
    st.integers(-(10**400), 10**400),  # beyond the float range, still parseable JSON
    st.sampled_from([0, -0.0, 1e-320, 1e308, -1e308, 2**63, 1000.0001, 196, 197, 40, 39]),
)
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=12), st.sampled_from(NAMES))


def json_values(leaves=scalars):
    def containers(inner):
        return st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4))

    return st.recursive(leaves, containers, max_leaves=12)


junk = json_values()
vec3 = st.lists(st.one_of(st.floats(-5, 5), numbers), min_size=0, max_size=4)
frames_pair = st.lists(st.one_of(st.none(), st.integers(-250, 250), numbers), min_size=0, max_size=3)


def weighted(common, rare, one_in: int = 8):
    """`common`, except one time in `one_in` `rare` (st.one_of would pick each branch equally often)."""
    return st.sampled_from(range(one_in)).flatmap(lambda i: rare if i == 1 else common)


def maybe(strategy):
    """Mostly the right kind of value, sometimes (one time in eight) anything."""
    return weighted(strategy, junk)


# ------------------------------------------------------------------------------------------------ 1. fuzzing


def rarely(draw, value: dict) -> dict:
    """One time in ten: an unknown key (every parser must name it)."""
    if draw(st.sampled_from(range(10))) == 4:
        value[draw(st.sampled_from(["bogus", "", "Length", "weight ", "\n"]))] = draw(junk)
    return value


@st.composite
def control_targets(draw):
    target = {"joint": draw(maybe(st.one_of(st.sampled_from(NAMES), st.integers(-3, 25))))}
    if draw(st.sampled_from(range(4))) != 2:
        target["frame"] = draw(maybe(st.integers(-5, 200)))
        target["position"] = draw(maybe(vec3))
    else:
        count = draw(st.integers(0, 4))
        target["frames"] = draw(maybe(st.lists(st.integers(-5, 200), min_size=count, max_size=count)))
        target["positions"] = draw(maybe(st.lists(vec3, min_size=count, max_size=count)))
    if draw(st.booleans()):
        target["weight"] = draw(maybe(numbers))
    return rarely(draw, target)


@st.composite
def control_spec_like(draw):
    spec = {"targets": draw(maybe(st.lists(control_targets(), max_size=5)))}
    if draw(st.sampled_from(range(6))) != 3:
        spec["length"] = draw(maybe(weighted(st.integers(40, 196), st.integers(30, 210), 4)))
    if draw(st.booleans()):
        spec["text"] = draw(st.text(max_size=20))
    return rarely(draw, spec)


control_specs = weighted(control_spec_like(), junk, 5)


@FUZZ
@given(spec=control_specs, length=st.one_of(st.none(), st.integers(-5, 300), numbers))
def test_control_parser_raises_only_input_error(spec, length):
    try:
        signal = control_from_spec(spec, length=length)
    except InputError as error:
        assert "\n" not in str(error) and len(str(error)) <= 1000
        return
    assert isinstance(signal, ControlSignal)
    assert np.isfinite(signal.targets).all() and sk.MIN_FRAMES <= signal.length <= sk.MAX_FRAMES


def _polygons():
    """A regular polygon (valid), sometimes with a vertex moved anywhere."""

    def build(n, radius, cx, cz):
        angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
        return [[cx + radius * float(np.cos(a)), cz + radius * float(np.sin(a))] for a in angles]

    return st.builds(build, st.integers(3, 8), st.floats(0.2, 4), st.floats(-2, 2), st.floats(-2, 2))


GOOD = {
    "number": st.floats(0, 5),
    "coordinate": st.floats(-3, 3),
    "optional_number": st.one_of(st.none(), st.floats(0.1, 3)),
    "optional_coordinate": st.one_of(st.none(), st.floats(-1, 3)),
    "frame": st.integers(-48, 47),
    "frames": st.one_of(
        st.none(), st.tuples(st.integers(0, 20), st.one_of(st.none(), st.integers(21, 47))).map(list)
    ),
    "joint": st.sampled_from(sk.JOINT_NAMES),
    "joints": st.one_of(
        st.sampled_from(sorted(sk.BODY_PARTS) + ["all", "feet"]),
        st.lists(st.sampled_from(sk.JOINT_NAMES), min_size=1, max_size=4),
    ),
    "target": st.one_of(st.sampled_from(sk.JOINT_NAMES), st.lists(st.floats(-3, 3), min_size=3, max_size=3)),
    "vec3": st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    "vec2": st.lists(st.floats(-3, 3), min_size=2, max_size=2),
    "points3": st.lists(st.lists(st.floats(-3, 3), min_size=3, max_size=3), min_size=1, max_size=3),
    "polygon": st.one_of(st.none(), _polygons()),
    "numbers": st.lists(st.floats(0.05, 2), min_size=1, max_size=3),
    "penalty": st.sampled_from(["squared", "linear"]),
    "function": st.sampled_from(["os:getcwd", "no_such_module:f"]),
}
WILD = {
    "number": numbers,
    "coordinate": numbers,
    "optional_number": st.one_of(st.none(), numbers),
    "optional_coordinate": st.one_of(st.none(), numbers),
    "frame": st.one_of(st.integers(-250, 250), numbers),
    "frames": frames_pair,
    "joint": st.one_of(st.sampled_from(NAMES), st.integers(-3, 25)),
    "joints": st.one_of(
        st.sampled_from(NAMES),
        st.lists(st.sampled_from(NAMES), max_size=4),
        st.lists(st.integers(-2, 24), max_size=4),
    ),
    "target": st.one_of(st.sampled_from(NAMES), st.integers(-3, 25), vec3),
    "vec3": vec3,
    "vec2": st.lists(st.one_of(st.floats(-3, 3), numbers), max_size=3),
    "points3": st.lists(vec3, max_size=4),
    "polygon": st.one_of(st.none(), st.lists(st.lists(st.floats(-3, 3), min_size=2, max_size=2), max_size=6)),
    "numbers": st.lists(numbers, max_size=4),
    "penalty": st.sampled_from(["squared", "linear", "cubic", ""]),
    "function": st.sampled_from(["os:getcwd", "no_such_module:f", "not a reference"]),
}


def _field_strategy(kind: str):
    return weighted(GOOD[kind], st.one_of(WILD[kind], junk), 5)


@st.composite
def objective_entries(draw):
    kind = draw(st.sampled_from(sorted(OBJECTIVE_TYPES)))
    entry = {"type": kind if draw(st.sampled_from(range(10))) != 4 else draw(junk)}
    if kind == "joint_targets":
        entry["targets"] = draw(maybe(st.lists(control_targets(), max_size=4)))
    else:
        for f in dataclasses.fields(OBJECTIVE_TYPES[kind]):
            if not (f.init and "kind" in f.metadata):
                continue
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            if draw(st.sampled_from(range(10))) != 4 if required else draw(st.booleans()):
                entry[f.name] = draw(_field_strategy(f.metadata["kind"]))
    if draw(st.booleans()):
        entry["weight"] = draw(maybe(st.floats(0, 5)))
    return rarely(draw, entry)


@st.composite
def objective_spec_like(draw):
    spec = {"objectives": draw(maybe(st.lists(maybe(objective_entries()), min_size=1, max_size=3)))}
    if draw(st.booleans()):
        spec["length"] = draw(maybe(st.integers(-5, 300)))
    return rarely(draw, spec)


objective_specs = weighted(objective_spec_like(), junk, 5)
JOINTS = torch.randn(1, 48, sk.NUM_JOINTS, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))


@FUZZ
@given(spec=objective_specs, length=st.one_of(st.none(), st.integers(-5, 300), numbers))
def test_objective_parser_raises_only_input_error(spec, length):
    try:
        objective = objective_from_spec(spec, length=length)
    except InputError as error:
        assert "\n" not in str(error) and len(str(error)) <= 1000
        return
    assert isinstance(objective, WeightedSum)
    loss = objective(JOINTS, torch.tensor([48]))  # a validated objective evaluates without surprises
    assert loss.shape == (1,)


PARTS = sorted(sk.BODY_PARTS)


@st.composite
def timeline_entries(draw):
    start = draw(st.floats(0, 6))
    texts = st.sampled_from(["a person walks", "a person waves", " ", "a\u0007b", "é 走"])
    parts = st.one_of(
        st.sampled_from(PARTS), st.lists(st.sampled_from(PARTS), max_size=3), st.sampled_from(NAMES)
    )
    ends = st.one_of(st.floats(0.2, 4).map(lambda d: start + d), st.integers(-5, 250), numbers)
    entry = {
        "text": draw(maybe(texts)),
        "part": draw(maybe(parts)),
        "start": draw(maybe(st.one_of(st.just(start), st.just(start), st.integers(-5, 200), numbers))),
        "end": draw(maybe(ends)),
    }
    if draw(st.sampled_from(range(10))) == 4:
        del entry[draw(st.sampled_from(sorted(entry)))]
    return rarely(draw, entry)


@st.composite
def timeline_spec_like(draw):
    spec = {"entries": draw(maybe(st.lists(timeline_entries(), min_size=1, max_size=4)))}
    unit = draw(st.sampled_from(range(10)))
    if unit < 5:
        spec["length_seconds"] = draw(weighted(st.floats(10, 12), st.one_of(st.floats(0, 70), numbers), 6))
    elif unit < 9:
        spec["length"] = draw(maybe(weighted(st.integers(200, 250), st.integers(-5, 1300), 4)))
    if draw(st.booleans()):
        spec["base_text"] = draw(maybe(st.sampled_from(["a person stands", "", "a\x1bb", "走"])))
    return rarely(draw, spec)


timeline_specs = weighted(timeline_spec_like(), junk, 5)


@FUZZ
@given(spec=timeline_specs)
def test_timeline_parser_raises_only_input_error(spec):
    try:
        parsed = timeline.parse_timeline(spec)
    except InputError as error:
        assert "\n" not in str(error) and len(str(error)) <= 1000
        return
    assert sk.MIN_FRAMES <= parsed.length <= timeline.MAX_TIMELINE_FRAMES and parsed.entries


# -------------------------------------------------------------------------------------------- 2. round trips

coordinates = st.floats(-50, 50, allow_nan=False, allow_infinity=False)


@st.composite
def valid_control_specs(draw):
    length = draw(st.integers(sk.MIN_FRAMES, sk.MAX_FRAMES))
    targets = []
    for _ in range(draw(st.integers(1, 6))):
        joint = draw(st.one_of(st.sampled_from(sk.JOINT_NAMES), st.integers(0, sk.NUM_JOINTS - 1)))
        target = {"joint": joint}
        if draw(st.booleans()):
            target["frame"] = draw(st.integers(0, length - 1))
            target["position"] = draw(st.lists(coordinates, min_size=3, max_size=3))
        else:
            frames = draw(st.lists(st.integers(0, length - 1), min_size=1, max_size=5, unique=True))
            target["frames"] = frames
            target["positions"] = [draw(st.lists(coordinates, min_size=3, max_size=3)) for _ in frames]
        if draw(st.booleans()):
            target["weight"] = draw(st.floats(0.01, 10))
        targets.append(target)
    return {"length": length, "targets": targets}


@FUZZ
@given(spec=valid_control_specs())
def test_control_spec_round_trip(spec):
    signal = control_from_spec(spec)
    # The signal holds what the spec says (a later target on the same frame and joint wins).
    expected = {}
    for target in spec["targets"]:
        joint = sk.joint_id(target["joint"])
        if "frames" in target:
            pairs = zip(target["frames"], target["positions"], strict=True)
        else:
            pairs = [(target["frame"], target["position"])]
        for frame, position in pairs:
            expected[(frame, joint)] = (position, target.get("weight", 1.0))
    assert signal.length == spec["length"] and signal.num_targets == len(expected)
    for (frame, joint), (position, weight) in expected.items():
        assert signal.mask[frame, joint]
        np.testing.assert_allclose(signal.targets[frame, joint], position, rtol=1e-6, atol=1e-5)
        assert math.isclose(signal.weights[frame, joint], weight, rel_tol=1e-6)
    # spec -> signal -> spec -> signal is the identity, and the written spec is a fixed point.
    again = control_to_spec(signal)
    back = control_from_spec(again)
    np.testing.assert_array_equal(back.mask, signal.mask)
    np.testing.assert_allclose(back.targets, signal.targets, atol=1e-6)
    np.testing.assert_allclose(back.weights, signal.weights, rtol=1e-6)
    assert control_to_spec(back) == again


joint_sets = st.one_of(
    st.sampled_from(sorted(sk.BODY_PARTS) + ["feet"]),
    st.lists(st.sampled_from(sk.JOINT_NAMES), min_size=1, max_size=4, unique=True),
)
point3 = st.lists(st.floats(-5, 5), min_size=3, max_size=3)
penalties = st.sampled_from(["squared", "linear"])
windows = st.one_of(
    st.none(), st.tuples(st.integers(0, 20), st.integers(21, 47)).map(list), st.just([-10, None])
)


@st.composite
def valid_objective_entries(draw):
    kind = draw(
        st.sampled_from(
            [
                "reach_goal",
                "height_limit",
                "avoid_spheres",
                "speed_limit",
                "feet_on_ground",
                "hand_contact",
                "stay_in_region",
                "joint_targets",
                "acceleration_limit",
            ]
        )
    )
    if kind == "reach_goal":
        entry = {
            "joint": draw(st.sampled_from(sk.JOINT_NAMES)),
            "position": draw(point3),
            "frame": draw(st.integers(-48, 47)),
            "tolerance": draw(st.floats(0, 1)),
        }
    elif kind == "height_limit":
        low = draw(st.floats(-1, 1))
        entry = {
            "joints": draw(joint_sets),
            "min_height": low,
            "max_height": low + draw(st.floats(0, 2)),
            "frames": draw(windows),
        }
    elif kind == "avoid_spheres":
        count = draw(st.integers(1, 3))
        entry = {
            "centers": [draw(point3) for _ in range(count)],
            "radii": [draw(st.floats(0.05, 2)) for _ in range(count)],
            "joints": draw(joint_sets),
        }
    elif kind in ("speed_limit", "acceleration_limit"):
        limit = "max_speed" if kind == "speed_limit" else "max_acceleration"
        entry = {"joints": draw(joint_sets), limit: draw(st.floats(0, 20)), "frames": draw(windows)}
    elif kind == "feet_on_ground":
        entry = {"floor": draw(st.floats(-0.5, 0.5)), "tolerance": draw(st.floats(0, 0.2))}
    elif kind == "hand_contact":
        entry = {
            "joint": "right_wrist",
            "target": draw(st.one_of(st.just("left_wrist"), point3)),
            "distance": draw(st.floats(0, 0.5)),
        }
    elif kind == "stay_in_region":
        entry = {
            "half_size": draw(st.floats(0.1, 5)),
            "center": draw(st.lists(st.floats(-3, 3), min_size=2, max_size=2)),
        }
    else:
        entry = {
            "targets": [
                {
                    "joint": draw(st.sampled_from(sk.JOINT_NAMES)),
                    "frame": draw(st.integers(0, 47)),
                    "position": draw(point3),
                }
                for _ in range(draw(st.integers(1, 3)))
            ]
        }
    entry["type"] = kind
    entry["penalty"] = draw(penalties) if kind not in ("joint_targets",) else None
    if entry["penalty"] is None:
        del entry["penalty"]
    entry["weight"] = draw(st.floats(0, 5))
    return entry


@FUZZ
@given(entries=st.lists(valid_objective_entries(), min_size=1, max_size=3))
def test_objective_spec_round_trip(entries):
    objective = objective_from_spec({"length": 48, "objectives": entries})
    spec = objective.to_spec()
    again = objective_from_spec(spec, length=48)
    assert again.to_spec() == spec
    for (w1, a), (w2, b) in zip(objective.terms, again.terms, strict=True):
        assert w1 == w2 and type(a) is type(b)
        if not isinstance(a, JointTargets):
            assert a == b  # frozen dataclasses compare field by field
    lengths = torch.tensor([48])
    torch.testing.assert_close(objective(JOINTS, lengths), again(JOINTS, lengths))


# ------------------------------------------------------------------------------------------------ 3. features


def _smooth_motion(seed: int, frames: int, amplitude: float, speed: float) -> np.ndarray:
    """Joints (frames, 22, 3) by FK from the canonical skeleton: each joint turns about a random axis by a sum
    of slow sinusoids; the root turns (yaw, with a little pitch) and travels a smooth curved path."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None]
    axes = rng.normal(size=(sk.NUM_JOINTS, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    freq = rng.uniform(0.02, 0.25, size=(2, sk.NUM_JOINTS))
    phase = rng.uniform(0, 2 * np.pi, size=(2, sk.NUM_JOINTS))
    angle = amplitude * (np.sin(freq[0] * t + phase[0]) + 0.5 * np.sin(freq[1] * t + phase[1])) / 1.5
    half = angle[..., None] / 2
    quats = np.concatenate([np.cos(half), np.sin(half) * axes], axis=-1)  # (T, 22, 4)
    yaw = rng.uniform(-np.pi, np.pi) + rng.uniform(-0.05, 0.05) * t[:, 0] + 0.3 * np.sin(0.07 * t[:, 0])
    tilt = 0.15 * np.sin(rng.uniform(0.03, 0.2) * t[:, 0] + rng.uniform(0, 6))
    yaw_q = np.stack([np.cos(yaw / 2), 0 * yaw, np.sin(yaw / 2), 0 * yaw], -1)
    tilt_q = np.stack([np.cos(tilt / 2), np.sin(tilt / 2), 0 * tilt, 0 * tilt], -1)
    w1, v1, w2, v2 = yaw_q[:, :1], yaw_q[:, 1:], tilt_q[:, :1], tilt_q[:, 1:]
    root = np.concatenate(
        [w1 * w2 - (v1 * v2).sum(-1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)], -1
    )  # yaw * tilt
    quats[:, sk.PELVIS] = root
    heading = np.cumsum(rng.uniform(-0.08, 0.08) + 0.05 * np.sin(0.05 * t[:, 0] + rng.uniform(0, 6)))
    step = speed / sk.FPS
    path = np.stack(
        [
            np.cumsum(step * np.sin(heading)),
            0.9 + 0.05 * np.sin(0.3 * t[:, 0]),
            np.cumsum(step * np.cos(heading)),
        ],
        -1,
    ) + rng.uniform(-3, 3, size=3) * [1, 0, 1]
    joints = forward_kinematics(torch.as_tensor(quats), torch.as_tensor(path))
    return joints.numpy()


@SMALL
@given(
    seed=st.integers(0, 2**32 - 1),
    frames=st.integers(8, 80),
    amplitude=st.floats(0.0, 1.2),
    speed=st.floats(0.0, 3.0),
)
def test_features_round_trip_within_1mm(seed, frames, amplitude, speed):
    joints = _smooth_motion(seed, frames, amplitude, speed)
    assert np.isfinite(joints).all()
    features, canonical = joints_to_features(joints)
    assert features.shape == (frames - 1, 263) and np.isfinite(features).all()
    # Canonical placement is rigid for a motion already on the canonical skeleton.
    pairwise = lambda j: np.linalg.norm(j[:, :, None] - j[:, None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(pairwise(canonical), pairwise(joints), atol=1e-4)
    recovered = features_to_joints(torch.as_tensor(features)).numpy()
    error = np.linalg.norm(recovered - canonical[:-1], axis=-1)
    assert error.max() < 1e-3, f"max error {error.max() * 1000:.3f} mm"
