import dataclasses
import json
import math
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maskcontrol.errors import InputError
from maskcontrol.generation import objectives as ob
from maskcontrol.generation.control import ControlSignal
from maskcontrol.motion import skeleton as sk

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "objectives"
T = 12  # frames of the test motions


def rest_pose() -> torch.Tensor:
    """The canonical rest pose (22, 3), float64, pelvis above the origin, lowest joint on the floor."""
    joints = np.zeros((sk.NUM_JOINTS, 3))
    for j in range(1, sk.NUM_JOINTS):
        joints[j] = joints[sk.PARENTS[j]] + sk.CANONICAL_OFFSETS[j]
    joints[:, 1] -= joints[:, 1].min()
    return torch.as_tensor(joints)


REST = rest_pose()
CONTROLLED = sk.STANDARD_CONTROL_JOINTS
WRIST_GAP = float((REST[sk.RIGHT_WRIST] - REST[sk.LEFT_WRIST]).norm())
HEAD_Y = float(REST[sk.HEAD, 1])
PELVIS_REST = REST[sk.PELVIS].tolist()


def still(batch: int = 2, frames: int = T, offset=(0.0, 0.0, 0.0)) -> torch.Tensor:
    """Standing still: (B, T, 22, 3) float64."""
    return (REST + torch.tensor(offset, dtype=torch.float64)).expand(batch, frames, -1, -1).clone()


def sliding(speed: float, batch: int = 2, frames: int = T, accel: float = 0.0) -> torch.Tensor:
    """Rest pose translated along +x at `speed` m/s (plus `accel` m/s^2), 20 fps."""
    t = torch.arange(frames, dtype=torch.float64) / sk.FPS
    x = speed * t + 0.5 * accel * t**2
    shift = torch.zeros(frames, 1, 3, dtype=torch.float64)
    shift[:, 0, 0] = x
    return (REST + shift).expand(batch, -1, -1, -1).clone()


# (id, objective, satisfied joints, violated joints)
CASES = [
    (
        "joint_targets",
        ob.JointTargets(
            REST.expand(T, -1, -1),
            torch.zeros(T, 22, dtype=torch.bool).index_fill_(1, torch.tensor(CONTROLLED), True),
        ),
        still(),
        still(offset=(0.3, 0.0, -0.2)),
    ),
    ("height_limit", ob.HeightLimit(sk.HEAD, max_height=HEAD_Y + 0.1), still(), still(offset=(0, 0.5, 0))),
    (
        "height_limit_min",
        ob.HeightLimit("head", min_height=HEAD_Y - 0.1),
        still(),
        still(offset=(0, -0.5, 0)),
    ),
    (
        "avoid_spheres",
        ob.AvoidSpheres(centers=[[3.0, 1.0, 3.0], [-4.0, 1.0, 0.0]], radii=[1.0, 0.5]),
        still(),
        still(offset=(3.0, 0, 3.0)),
    ),
    (
        "avoid_boxes",
        ob.AvoidBoxes(mins=[[2.0, 0.0, 2.0]], maxs=[[4.0, 2.0, 4.0]], margin=0.05),
        still(),
        still(offset=(3.0, 0, 3.0)),
    ),
    (
        "overhead_bar",
        ob.OverheadBar(height=1.0, z=3.0, x_min=-1.0, x_max=1.0),
        still(),  # away from the bar, standing tall is fine
        still(offset=(0, 0, 3.0)),
    ),
    ("stay_in_region", ob.StayInRegion(half_size=1.0), still(), still(offset=(3.0, 0, 0))),
    (
        "stay_in_polygon",
        ob.StayInRegion(polygon=[[-1, -1], [3, -1], [3, 6], [1, 6], [1, 1], [-1, 1]]),
        still(offset=(2.0, 0, 4.0)),
        still(offset=(-0.5, 0, 3.0)),  # in the L's notch: outside
    ),
    ("reach_goal", ob.ReachGoal("pelvis", PELVIS_REST, frame=-1), still(), still(offset=(1.0, 0, 1.0))),
    ("feet_on_ground", ob.FeetOnGround(), still(), still(offset=(0, 0.3, 0))),
    ("feet_below_floor", ob.FeetOnGround(), still(), still(offset=(0, -0.1, 0))),
    ("no_skating", ob.NoSkating(), still(), sliding(1.0)),
    (
        "hand_contact_point",
        ob.HandContact("right_wrist", REST[sk.RIGHT_WRIST].tolist(), distance=0.01),
        still(),
        still(offset=(0.2, 0, 0)),
    ),
    (
        "hand_contact_joint",
        ob.HandContact("right_wrist", "left_wrist", distance=WRIST_GAP + 0.01),
        still(),
        still() * torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64),  # wider: the wrists move apart
    ),
    ("speed_limit", ob.SpeedLimit("all", max_speed=1.0), sliding(0.9), sliding(2.0)),
    (
        "acceleration_limit",
        ob.AccelerationLimit("all", max_acceleration=1.0),
        sliding(3.0),
        sliding(0.0, accel=5.0),
    ),
]
IDS = [case[0] for case in CASES]


def loss_and_grad(objective, joints, lengths=None):
    joints = joints.clone().requires_grad_(True)
    loss = objective(joints, lengths)
    (grad,) = torch.autograd.grad(loss.sum(), joints, allow_unused=True)
    return loss.detach(), torch.zeros_like(joints) if grad is None else grad


@pytest.mark.parametrize("name, objective, good, bad", CASES, ids=IDS)
def test_zero_when_satisfied_positive_with_gradient_when_violated(name, objective, good, bad):
    loss, grad = loss_and_grad(objective, good)
    assert loss.shape == (2,) and torch.all(loss == 0), loss
    assert torch.all(grad == 0)
    loss, grad = loss_and_grad(objective, bad)
    assert loss.shape == (2,) and torch.all(loss > 0) and torch.isfinite(loss).all(), loss
    assert torch.isfinite(grad).all() and all(grad[b].abs().sum() > 0 for b in range(2))


@pytest.mark.parametrize("name, objective, good, bad", CASES, ids=IDS)
def test_frames_beyond_length_ignored_and_batched_per_sample(name, objective, good, bad):
    lengths = torch.tensor([T, 8])
    garbage = good.clone()
    garbage[1, 8:] = float("nan")  # frames at or beyond the length hold anything
    mixed = torch.stack([bad[0], garbage[1]])
    loss, grad = loss_and_grad(objective, mixed, lengths)
    assert torch.isfinite(grad).all() and torch.all(grad[1, 8:] == 0)
    assert loss[1] == objective(good[1:, :8], torch.tensor([8]))[0]
    assert torch.allclose(loss[0], objective(bad[:1], torch.tensor([T]))[0])
    assert loss[0] > 0 and loss[1] == 0
    # a violation only in the ignored frames does not count
    late = good.clone()
    late[1, 8:] = bad[1, 8:]
    assert objective(late, lengths)[1] == 0


@pytest.mark.parametrize("name, objective, good, bad", CASES, ids=IDS)
def test_spec_round_trip(name, objective, good, bad):
    spec = {"objectives": [{**objective.to_spec(), "weight": 0.7}]}
    loaded = ob.load_objective(json.loads(json.dumps(spec)), length=T)
    joints = torch.randn(3, T, 22, 3, dtype=torch.float64) * 0.5 + REST
    lengths = torch.tensor([T, 9, 5])
    assert torch.allclose(loaded(joints, lengths), 0.7 * objective(joints, lengths), rtol=1e-5, atol=1e-7)
    assert loaded.to_spec() == json.loads(json.dumps(spec))


@pytest.mark.parametrize("name, objective, good, bad", CASES, ids=IDS)
def test_gradient_descent_on_joints_reaches_zero(name, objective, good, bad):
    noise = torch.randn(bad.shape, generator=torch.Generator().manual_seed(0), dtype=bad.dtype)
    joints = bad + 0.01 * noise
    joints = joints.float().requires_grad_(True)
    optimizer = torch.optim.Adam([joints], lr=0.05)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=300)
    initial = objective(joints).sum().item()
    for _ in range(300):
        optimizer.zero_grad()
        objective(joints).sum().backward()
        optimizer.step()
        schedule.step()
    final = objective(joints).sum().item()
    assert final < 1e-3 * initial + 1e-5, (initial, final)


def test_weighted_sum_is_linear_and_flattens():
    a, b = CASES[1][1], CASES[3][1]
    joints = torch.randn(2, T, 22, 3) + REST.float()
    lengths = torch.tensor([T, 7])
    total = ob.WeightedSum(((2.0, a), (0.5, b)))
    assert torch.allclose(total(joints, lengths), 2.0 * a(joints, lengths) + 0.5 * b(joints, lengths))
    combined = 2.0 * a + 0.5 * b + (lambda j, lengths: j[:, 0, 0, 0])
    assert len(combined.terms) == 3 and [w for w, _ in combined.terms] == [2.0, 0.5, 1.0]
    expected = 2.0 * a(joints, lengths) + 0.5 * b(joints, lengths) + joints[:, 0, 0, 0]
    assert torch.allclose(combined(joints, lengths), expected)
    nested = ob.WeightedSum(((3.0, total),))
    assert [w for w, _ in nested.terms] == [6.0, 1.5]
    with pytest.raises(TypeError, match="no spec"):
        combined.to_spec()
    with pytest.raises(InputError, match=">= 0"):
        ob.WeightedSum(((-1.0, a),))


def test_joint_targets_match_authors_loss_and_control_signal():
    gen = torch.Generator().manual_seed(1)
    targets = torch.randn(2, T, 22, 3, generator=gen)
    mask = torch.rand(2, T, 22, generator=gen) < 0.3
    weights = torch.rand(2, T, 22, generator=gen) + 0.5
    joints = torch.randn(2, T, 22, 3, generator=gen)
    objective = ob.JointTargets(targets, mask, weights)
    m = mask * weights
    expected = (m[..., None] * (joints - targets) ** 2).sum((1, 2, 3)) / (3 * m.sum((1, 2)))
    assert torch.allclose(objective(joints), expected)
    with pytest.raises(TypeError, match="batched"):
        objective.to_spec()
    dense = np.full((T, 22, 3), np.nan)
    dense[3, sk.HEAD] = [0.0, 1.6, 0.5]
    from_signal = ob.JointTargets.from_control(ControlSignal.from_dense(dense))
    expected = ((joints[:, 3, sk.HEAD] - torch.tensor([0.0, 1.6, 0.5])) ** 2).mean(-1)
    assert torch.allclose(from_signal(joints), expected)
    # targets shorter than the motion leave the extra frames free
    assert torch.allclose(
        ob.JointTargets(targets[0, :4], mask[0, :4])(joints[:1]),
        ob.JointTargets(targets[0, :4], mask[0, :4])(joints[:1, :4]),
    )


def test_reach_goal_last_valid_frame_per_sample():
    joints = torch.zeros(2, T, 22, 3)
    joints[0, T - 1, sk.PELVIS] = torch.tensor([1.0, 0.0, 0.0])
    joints[1, 5, sk.PELVIS] = torch.tensor([0.0, 2.0, 0.0])
    loss = ob.ReachGoal("pelvis", [0.0, 0.0, 0.0])(joints, torch.tensor([T, 6]))
    assert torch.allclose(loss, torch.tensor([1.0, 4.0]))
    # a fixed frame past a sample's length contributes nothing
    assert ob.ReachGoal("pelvis", [0, 0, 0], frame=8)(joints + 1, torch.tensor([T, 6]))[1] == 0


def test_frame_ranges_negative_and_open():
    y = torch.zeros(1, T, 22, 3)
    y[0, :, sk.HEAD, 1] = torch.arange(T, dtype=torch.float32)
    above = dict(max_height=0.0, penalty="linear")
    assert ob.HeightLimit(sk.HEAD, frames=(2, 4), **above)(y).item() == pytest.approx(2.5)
    last_two = ob.HeightLimit(sk.HEAD, frames=(-2, None), **above)
    assert last_two(y, torch.tensor([10])).item() == pytest.approx(8.5)


# ------------------------------------------------------------------------------------------------------------
# Spec files


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.json")), ids=lambda p: p.name)
def test_example_specs_load(path):
    objective = ob.load_objective(path, length=196)
    loss = objective(torch.randn(2, 196, 22, 3) * 0.3 + REST.float(), torch.tensor([196, 150]))
    assert loss.shape == (2,) and torch.isfinite(loss).all()
    assert ob.load_objective(objective.to_spec()).to_spec() == objective.to_spec()


def test_every_type_has_an_example():
    used = {e["type"] for p in EXAMPLES.glob("*.json") for e in json.loads(p.read_text())["objectives"]}
    assert used == set(ob.OBJECTIVE_TYPES) - {"python"}


def one(entry):
    return {"objectives": [entry]}


def good_entry(**extra):
    return {"objectives": [{"type": "avoid_spheres", "centers": [[0, 1, 0]], "radii": [1.0], **extra}]}


BAD_SPECS = [
    ([], "JSON object"),
    ({"objectives": []}, "non-empty list"),
    (one({"type": "teleport"}), "unknown objective type 'teleport'"),
    (one({"type": ["avoid_spheres"]}), "unknown objective type"),
    (one({"type": "avoid_spheres", "centers": [[0, 1, 0]]}), "needs field(s) radii"),
    (good_entry(colour="red"), "unknown field(s) colour"),
    ({"objectives": [{}], "extra": 1}, "unknown objective spec field(s): extra"),
    (good_entry(radii=[-1.0]), "radii must be positive"),
    (good_entry(radii=[1.0, 2.0]), "1 centers but 2 radii"),
    (good_entry(radii=["1"]), "must be a number"),
    (good_entry(radii=[True]), "must be a number"),
    (good_entry(radii=[float("nan")]), "must be finite"),
    (good_entry(radii=[float("inf")]), "must be finite"),
    (good_entry(centers=[[0, 1]]), "list of 3 numbers"),
    (good_entry(centers=[[0, 1, 1e9]]), "within +-1000 m"),
    (good_entry(joints="tail"), "unknown joint 'tail'"),
    (good_entry(joints=[22]), "out of range"),
    (good_entry(joints=[]), "non-empty list of joints"),
    (good_entry(penalty="cubic"), "one of squared, linear"),
    (good_entry(frames=[0, 200]), "outside the motion"),
    (good_entry(frames=[5, 5]), "empty frame range"),
    (good_entry(frames=[0.5, 4]), "integer frame"),
    (good_entry(frames=5), "[start, end]"),
    (good_entry(weight=-1), "weight must be >= 0"),
    (good_entry(weight="heavy"), "weight must be a number"),
    (one({"type": "stay_in_region", "polygon": []}), "non-empty list of points"),
    (one({"type": "stay_in_region", "polygon": [[0, 0], [1, 0]]}), "at least 3 vertices"),
    (one({"type": "stay_in_region", "polygon": [[0, 0], [1, 0], [2, 0]]}), "polygon"),
    (one({"type": "stay_in_region", "polygon": [[0, 0], [4, 0], [0, 2], [2, 3]]}), "intersect"),
    (one({"type": "stay_in_region"}), "exactly one of polygon or half_size"),
    (one({"type": "stay_in_region", "half_size": 0}), "half_size must be positive"),
    (one({"type": "height_limit", "joints": "head"}), "min_height, max_height or both"),
    (one({"type": "height_limit", "min_height": 2, "max_height": 1}), "above max_height"),
    (one({"type": "avoid_boxes", "mins": [[0, 0, 0]], "maxs": [[1, 0, 1]]}), "greater than its min"),
    (one({"type": "reach_goal", "joint": "pelvis", "position": [0, 1, 0], "frame": 120}), "outside"),
    (one({"type": "reach_goal", "joint": "pelvis", "position": [0, 1, 0], "frame": -121}), "outside"),
    (one({"type": "hand_contact", "joint": "left_wrist", "target": "left_wrist"}), "itself"),
    (one({"type": "hand_contact", "joint": "left_wrist", "target": {"x": 1}}), "point [x, y, z]"),
    (one({"type": "speed_limit", "joints": "all", "max_speed": -1}), "max_speed must be >= 0"),
    (one({"type": "overhead_bar", "height": 1, "z": 2, "depth": 0}), "depth must be positive"),
    (
        one({"type": "joint_targets", "targets": [{"joint": "head", "frame": 130, "position": [0, 1, 0]}]}),
        "outside the motion",
    ),
    (one({"type": "joint_targets", "targets": [{"joint": "head", "frame": 1}]}), "needs 'frame' and"),
    (one({"type": "python", "function": "os:getcwd"}), "disabled"),
    ({"objectives": [good_entry()["objectives"][0]], "length": 0}, "outside 1..4096"),
    ({"objectives": [good_entry()["objectives"][0]], "length": float("nan")}, "integer number of frames"),
    ({"objectives": [good_entry()["objectives"][0]], "length": float("inf")}, "integer number of frames"),
    ({"objectives": [good_entry()["objectives"][0]], "length": "long"}, "integer number of frames"),
]


@pytest.mark.parametrize("spec, message", BAD_SPECS, ids=[m for _, m in BAD_SPECS])
def test_bad_specs_give_one_line_input_errors(spec, message):
    with pytest.raises(InputError) as error:
        ob.load_objective(spec, length=120)
    text = str(error.value)
    assert message in text and "\n" not in text, text


def test_bad_files(tmp_path):
    (tmp_path / "bad.json").write_text("{not json\n")
    (tmp_path / "o.txt").write_text("{}")
    for path, message in [
        (tmp_path / "bad.json", "not valid JSON"),
        (tmp_path / "o.txt", ".json"),
        (tmp_path / "missing.json", "not found"),
    ]:
        with pytest.raises(InputError, match=message) as error:
            ob.load_objective(path)
        assert "\n" not in str(error.value)
    good = tmp_path / "good.json"
    good.write_text(json.dumps({**good_entry(frames=[0, 100]), "length": 120}))
    assert len(ob.load_objective(good).terms) == 1
    with pytest.raises(InputError, match="outside the motion"):
        ob.load_objective(good, length=50)  # the argument overrides the spec's length


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
    | st.sampled_from(["head", "pelvis", "all", "feet", "left_wrist", "squared", "linear"]),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=20,
)


@st.composite
def spec_candidates(draw):
    choice = draw(st.integers(0, 2))
    if choice == 0:
        return draw(json_values)
    if choice == 1:
        return {"objectives": draw(json_values)}
    kind = draw(st.sampled_from(sorted(ob.OBJECTIVE_TYPES)))
    names = ["weight", "frames", "frame", "joints", "joint"] + [
        f.name for f in dataclasses.fields(ob.OBJECTIVE_TYPES[kind]) if f.init
    ]
    entry = {"type": kind}
    for name in draw(st.lists(st.sampled_from(names), max_size=6, unique=True)):
        points = st.lists(st.lists(st.floats(-3, 3), min_size=2, max_size=3), max_size=4)
        entry[name] = draw(json_values | points)
    spec = {"objectives": [entry]}
    if draw(st.booleans()):
        spec["length"] = draw(json_values | st.integers(0, 300))
    return spec


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec_candidates(), st.none() | st.integers(-5, 300))
def test_garbage_specs_raise_only_input_error(spec, length):
    try:
        objective = ob.load_objective(spec, length=length)
    except InputError as error:
        assert "\n" not in str(error)
        return
    loss = objective(torch.zeros(1, 20, 22, 3), torch.tensor([20]))
    assert loss.shape == (1,)


# ------------------------------------------------------------------------------------------------------------
# Polygon distances


@st.composite
def convex_polygons(draw):
    count = draw(st.integers(3, 8))
    gaps = np.array(draw(st.lists(st.floats(0.2, 1.0), min_size=count, max_size=count)))
    angles = np.cumsum(gaps) / gaps.sum() * 2 * math.pi + draw(st.floats(0, 2 * math.pi))
    radius = draw(st.floats(0.3, 3.0))
    center = np.array(draw(st.tuples(st.floats(-2, 2), st.floats(-2, 2))))
    return center + radius * np.stack([np.cos(angles), np.sin(angles)], -1)  # counter-clockwise


def reference_distance(point: np.ndarray, vertices: np.ndarray) -> tuple[bool, float]:
    a, b = vertices, np.roll(vertices, -1, axis=0)
    edge, rel = b - a, point - a
    inside = bool(np.all(edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0] >= 0))
    t = np.clip((rel * edge).sum(1) / (edge * edge).sum(1), 0, 1)
    return inside, float(np.linalg.norm(rel - t[:, None] * edge, axis=1).min())


def one_point(xz) -> torch.Tensor:
    joints = torch.zeros(1, 1, 22, 3, dtype=torch.float64)
    joints[0, 0, sk.PELVIS, 0], joints[0, 0, sk.PELVIS, 2] = xz[0], xz[1]
    return joints


@settings(max_examples=100, deadline=None)
@given(
    convex_polygons(),
    st.lists(st.floats(0.01, 1.0), min_size=8, max_size=8),
    st.tuples(st.floats(-6, 6), st.floats(-6, 6)),
)
def test_polygon_loss_zero_inside_squared_distance_outside(vertices, mix, point):
    objective = ob.StayInRegion(polygon=vertices.tolist(), joints="pelvis")
    weights = np.array(mix[: len(vertices)])
    inner = (weights / weights.sum()) @ vertices  # a convex combination: inside
    assert objective(one_point(inner)).item() < 1e-12
    inside, distance = reference_distance(np.array(point), vertices)
    loss = objective(one_point(point)).item()
    if inside:
        assert loss < 1e-12
    else:
        assert loss == pytest.approx(distance**2, rel=1e-6, abs=1e-9)


def test_polygon_distance_non_convex_and_clockwise():
    ell = torch.tensor([[-1, -1], [3, -1], [3, 6], [1, 6], [1, 1], [-1, 1]], dtype=torch.float64)
    points = torch.tensor([[0.0, 0.0], [2.0, 5.0], [0.0, 3.0], [-2.0, 0.0], [4.0, 7.0]], dtype=torch.float64)
    expected = torch.tensor([0.0, 0.0, 1.0, 1.0, math.sqrt(2.0)], dtype=torch.float64)
    assert torch.allclose(ob.polygon_distance(points, ell), expected)
    assert torch.allclose(ob.polygon_distance(points, ell.flip(0)), expected)


# ------------------------------------------------------------------------------------------------------------
# User objectives


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    name = f"user_objective_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(
        "import torch\n"
        "def pelvis_height(joints, lengths):\n"
        "    return joints[:, :, 0, 1].sum(1)\n"
        "def wrong_shape(joints, lengths):\n"
        "    return joints.sum()\n"
        "NOT_CALLABLE = 3\n"
    )
    yield name, tmp_path
    sys.modules.pop(name, None)


def test_user_objective_from_sys_path_and_spec(user_module, monkeypatch):
    name, folder = user_module
    monkeypatch.syspath_prepend(str(folder))
    objective = ob.resolve_objective(f"{name}:pelvis_height")
    joints = torch.rand(2, T, 22, 3)
    assert torch.allclose(objective(joints, torch.tensor([T, T])), joints[:, :, 0, 1].sum(1))
    spec = {"objectives": [{"type": "python", "function": f"{name}:pelvis_height", "weight": 2.0}]}
    loaded = ob.load_objective(spec, allow_python=True)
    assert torch.allclose(loaded(joints), 2 * joints[:, :, 0, 1].sum(1))
    assert loaded.to_spec() == spec
    with pytest.raises(InputError, match="shape"):
        ob.resolve_objective(f"{name}:wrong_shape")(joints, torch.tensor([T, T]))
    plain = lambda j, lengths: j.sum((1, 2, 3))  # noqa: E731
    assert ob.resolve_objective(plain) is plain


def test_user_objective_from_current_directory(user_module, monkeypatch):
    name, folder = user_module
    monkeypatch.chdir(folder)
    objective = ob.resolve_objective(f"{name}:pelvis_height")
    assert objective(torch.ones(1, 3, 22, 3)).item() == 3.0


@pytest.mark.parametrize(
    "reference, message",
    [
        ("no_such_module_xyz:loss", "cannot import"),
        ("{name}:missing", "has no attribute"),
        ("{name}:NOT_CALLABLE", "not a callable"),
        ("{name}", "module:function"),
        ("os.path:join(1)", "module:function"),
    ],
)
def test_user_objective_errors(user_module, monkeypatch, reference, message):
    name, folder = user_module
    monkeypatch.syspath_prepend(str(folder))
    with pytest.raises(InputError, match=message) as error:
        ob.resolve_objective(reference.format(name=name))
    assert "\n" not in str(error.value)


def test_user_module_failing_on_import(tmp_path, monkeypatch):
    name = f"broken_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text("raise RuntimeError('boom\\nsecond line')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(InputError, match="RuntimeError: boom second line") as error:
        ob.resolve_objective(f"{name}:f")
    assert "\n" not in str(error.value)
    with pytest.raises(InputError, match="callable"):
        ob.resolve_objective(3)


# ------------------------------------------------------------------------------------------------------------
# HSI presets (ProgMoGen)


def test_hsi_head_height():
    task = ob.hsi_preset("head_height", 60, head_heights=(1.5, 1.4, 1.6))
    joints = torch.randn(3, 60, 22, 3)
    frames, heights = [0, 30, 59], torch.tensor([1.5, 1.4, 1.6])
    y = joints[:, frames, sk.HEAD, 1]
    progmogen = 2 * (y[:, 1] - 1.4) ** 2 + (y[:, 0] - 1.5) ** 2 + (y[:, 2] - 1.6) ** 2
    assert torch.allclose(task.objective(joints, torch.full((3,), 60)), progmogen)
    joints[:, frames, sk.HEAD, 1] = heights
    joints[1, 30, sk.HEAD, 1] += 0.06
    measured = task.measure(joints, torch.full((3,), 60))
    assert torch.allclose(measured["constraint_error"], torch.tensor([0.0, 0.02, 0.0]), atol=1e-6)
    assert measured["unsuccessful"].tolist() == [False, True, False]
    assert isinstance(task.text, str) and task.text


def test_hsi_barrier_objective_is_the_measure_plus_a_floor():
    task = ob.hsi_preset("barrier", 80)
    joints = torch.randn(4, 80, 22, 3).abs()  # above the floor: the objective is ProgMoGen's loss
    lengths = torch.full((4,), 80)
    assert torch.allclose(task.objective(joints, lengths), task.measure(joints, lengths)["constraint_error"])
    sunk = joints.clone()
    sunk[..., 1] -= 2.0  # the whole body 2 m into the ground meets the feet and the low head...
    assert torch.all(task.objective(joints, lengths) >= 0)
    assert torch.all(task.objective(sunk, lengths) > task.measure(sunk, lengths)["constraint_error"] + 1.0)
    joints[:, :, sk.HEAD, 1] = 1.6
    joints[:, 40, sk.HEAD, 1] = 0.4
    joints[:, 40, list(sk.FEET), 1] = 0.0
    assert torch.all(task.measure(joints, lengths)["constraint_error"] == 0)
    assert torch.all(task.objective(joints, lengths) == 0)


def test_hsi_square():
    task = ob.hsi_preset("square", 40)
    joints = still(2, 40)
    lengths = torch.full((2,), 40)
    assert torch.all(task.objective(joints, lengths) == 0)
    assert torch.all(task.measure(joints, lengths)["constraint_error"] == 0)
    joints[1, :, :, 0] = 2.0  # every joint 1 m beyond x = 1
    assert task.measure(joints, lengths)["constraint_error"][1].item() == pytest.approx(0.25)
    assert task.objective(joints, lengths)[1].item() > 0
    with pytest.raises(InputError, match="unknown HSI task"):
        ob.hsi_preset("ladder", 40)


def test_path_with_line_breaks_gives_one_line_error():
    """Found by the fuzz test above: a spec path of '\\n' was quoted into a two-line message."""
    with pytest.raises(InputError) as info:
        ob.load_objective("bad\nname.txt")
    assert "\n" not in str(info.value) and "bad" in str(info.value)
