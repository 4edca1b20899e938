"""Tests of the Blender add-on (integrations/blender/maskcontrol_blender).

The add-on's plain-Python modules (names, targets, client, motion, posing, geometry) are imported by path,
without Blender: the name table against the project's, targets from a description of empties, request
bodies against the server's own request model, the HTTP client against a small stdlib server (errors,
timeout, cancel), response parsing and the posing maths (the canonical rig's keys and retargeting, checked
with Blender's pose model computed here), and the zip.

`test_addon_in_blender` runs the add-on in a real Blender, headless, against `maskcontrol serve` with a
tiny model (scripts/blender_addon_check.py does the Blender side), once per Blender found: the ones listed in
MASKCONTROL_BLENDER (os.pathsep-separated; a `blender` executable, or a Python with the bpy module), else
`blender` on PATH and .venv/bpy/bin/python. Without any it skips, unless MASKCONTROL_REQUIRE_BLENDER=1: then
it fails.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import math
import os
import py_compile
import random
import shutil
import socket
import subprocess
import sys
import threading
import time
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import torch
from servers import free_port, running_cli_server

from maskcontrol.motion import bvh
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.quaternion import matrix_to_quat, quat_to_matrix
from maskcontrol.motion.rig import RigMotion, canonical_rig

ROOT = Path(__file__).resolve().parent.parent
ADDON_PARENT = ROOT / "integrations" / "blender"
ADDON = ADDON_PARENT / "maskcontrol_blender"
SCRIPT = ROOT / "scripts" / "blender_addon_check.py"
PURE_MODULES = ("geometry", "names", "targets", "client", "motion", "posing")


def _load_addon():
    """The add-on package, imported by path (its __init__ does not import bpy; ui.py and rig.py do)."""
    name = "maskcontrol_blender"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, ADDON / "__init__.py", submodule_search_locations=[str(ADDON)]
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return {m: importlib.import_module(f"{name}.{m}") for m in PURE_MODULES}


_modules = _load_addon()
g = _modules["geometry"]
names = _modules["names"]
targets = _modules["targets"]
client = _modules["client"]
motion = _modules["motion"]
posing = _modules["posing"]
_build_zip_spec = importlib.util.spec_from_file_location(
    "maskcontrol_blender_build_zip", ADDON_PARENT / "build_zip.py"
)
build_zip = importlib.util.module_from_spec(_build_zip_spec)
_build_zip_spec.loader.exec_module(build_zip)


# ----------------------------------------------------------------------------------- modules, names


def test_the_pure_modules_do_not_import_bpy():
    assert "bpy" not in sys.modules
    for name in (*PURE_MODULES, "__init__"):
        tree = ast.parse((ADDON / f"{name}.py").read_text())
        imported = {
            alias.name.split(".")[0]
            for node in ast.walk(tree)
            if isinstance(node, ast.Import)
            for alias in node.names
        } | {
            node.module.split(".")[0]
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module
        }
        assert not imported & {"bpy", "mathutils", "numpy", "maskcontrol"}, (name, imported)


def test_the_name_table_is_the_projects():
    assert names.JOINT_NAMES == sk.JOINT_NAMES
    assert names.PARENTS == sk.PARENTS
    assert names.SMPL_NAMES == bvh.SMPL_BVH_NAMES
    assert names.MIXAMO_NAMES == bvh.MIXAMO_BVH_NAMES
    assert {sk.JOINT_IDS[k]: v for k, v in motion.END_SITES.items()} == bvh.END_SITES
    for joint, child in motion.PRIMARY_CHILD.items():
        assert sk.PARENTS[sk.JOINT_IDS[child]] == sk.JOINT_IDS[joint]


@pytest.mark.parametrize(
    ("name", "joint"),
    [
        ("right_wrist", "right_wrist"),
        ("Right_Wrist", "right_wrist"),
        ("right_wrist.001", "right_wrist"),
        ("R_Wrist", "right_wrist"),
        ("RightHand", "right_wrist"),
        ("mixamorig:RightHand", "right_wrist"),
        ("rig|LeftUpLeg", "left_hip"),
        ("Pelvis", "pelvis"),
        ("Hips", "pelvis"),
        ("LeftToeBase", "left_foot"),
        ("Spine", "spine1"),
        ("Spine1", "spine1"),  # SMPL (and ours) before Mixamo, whose Spine1 is our spine2
        ("Spine3", "spine3"),
        ("head", "head"),
        ("Empty", None),
        ("right_wrist_target", None),
        ("", None),
    ],
)
def test_empty_names(name, joint):
    assert names.joint_for_name(name) == joint


def test_bone_maps():
    smpl = names.bone_map(bvh.SMPL_BVH_NAMES)
    assert smpl == dict(zip(bvh.SMPL_BVH_NAMES, sk.JOINT_NAMES, strict=True))
    prefixed = [f"mixamorig:{n}" for n in bvh.MIXAMO_BVH_NAMES] + [
        "mixamorig:HeadTop_End",
        "mixamorig:LeftHandIndex1",
    ]
    mixamo = names.bone_map(prefixed)
    assert mixamo == {f"mixamorig:{n}": j for n, j in zip(bvh.MIXAMO_BVH_NAMES, sk.JOINT_NAMES, strict=True)}
    assert mixamo["mixamorig:Spine1"] == "spine2"  # Mixamo's own numbering, not SMPL's
    assert names.bone_map(sk.JOINT_NAMES) == dict(zip(sk.JOINT_NAMES, sk.JOINT_NAMES, strict=True))
    assert names.bone_map(["Bone", "Bone.001"]) == {}
    partial = names.bone_map(["Hips", "Spine", "LeftUpLeg"])
    assert names.missing_joints(partial)[:2] == ["right_hip", "left_knee"]


# ------------------------------------------------------------------------------------------- geometry


def test_the_axes_are_blenders_importers():
    # Blender's BVH / glTF importers: ours (x, y, z) -> Blender (x, -z, y); Y up becomes Z up, +Z forward -Y
    assert g.ours_to_blender((1.0, 2.0, 3.0)) == (1.0, -3.0, 2.0)
    assert g.blender_to_ours((1.0, -3.0, 2.0)) == (1.0, 2.0, 3.0)
    assert g.mat3_vec(g.OURS_TO_BLENDER, (0.0, 1.0, 0.0)) == (0.0, 0.0, 1.0)
    rng = np.random.default_rng(0)
    c = np.array(g.OURS_TO_BLENDER)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = quat_to_matrix(torch.as_tensor(q)).numpy()
        converted = quat_to_matrix(torch.tensor(g.quat_ours_to_blender(q), dtype=torch.float64)).numpy()
        np.testing.assert_allclose(converted, c @ r @ c.T, atol=1e-12)
        np.testing.assert_allclose(np.array(g.quat_to_mat3(q)), r, atol=1e-12)
        back = g.mat3_to_quat(tuple(map(tuple, r)))
        assert g.quat_angle(back, tuple(q)) < 1e-6
        np.testing.assert_allclose(g.quat_rotate(q, (0.3, -1.0, 2.0)), r @ [0.3, -1.0, 2.0], atol=1e-12)
        assert g.quat_blender_to_ours(g.quat_ours_to_blender(q)) == pytest.approx(tuple(q))
        a, b = rng.normal(size=3), rng.normal(size=3)
        turned = g.quat_rotate(g.quat_between(a, b), a)
        np.testing.assert_allclose(turned / np.linalg.norm(turned), b / np.linalg.norm(b), atol=1e-9)
    assert g.quat_rotate(g.quat_between((1, 0, 0), (-1, 0, 0)), (1, 0, 0)) == pytest.approx((-1, 0, 0))
    flips = g.continuous([(1, 0, 0, 0), (-0.99, -0.1, 0, 0), (0.98, 0.2, 0, 0)])
    assert all(c[0] > 0 for c in flips)


# -------------------------------------------------------------------------------------------- targets


def _empty(name, position, keys=()):
    return targets.SceneEmpty(name, position, tuple(keys))


def test_targets_from_empties():
    empties = [
        _empty("pelvis", (0, 0, 0.9), [(1, (0.0, 0.0, 0.92)), (41.0, (0.0, -0.6, 0.92))]),
        _empty("RightHand", (-0.35, -0.7, 1.3)),  # no keys: the current frame
        _empty("Camera target", (5, 5, 5)),
    ]
    collected = targets.collect_targets(empties, frame_start=1, frame_current=31, length=60)
    assert collected.ignored == ["Camera target"]
    got = [(t.joint, t.frame, t.position, t.source) for t in collected.targets]
    assert got == [
        ("pelvis", 0, (0.0, 0.92, -0.0), "pelvis"),
        ("pelvis", 40, (0.0, 0.92, 0.6), "pelvis"),
        ("right_wrist", 30, (-0.35, 1.3, 0.7), "RightHand"),
    ]
    spec = collected.spec(60)
    assert spec == {
        "length": 60,
        "targets": [
            {"joint": "pelvis", "frame": 0, "position": [0.0, 0.92, 0.0]},
            {"joint": "pelvis", "frame": 40, "position": [0.0, 0.92, 0.6]},
            {"joint": "right_wrist", "frame": 30, "position": [-0.35, 1.3, 0.7]},
        ],
    }
    from maskcontrol.generation.control import check_reachable, control_from_spec

    signal = control_from_spec(spec)  # the project's own parser takes it
    check_reachable(signal, canonical_rig())
    assert signal.num_targets == 3 and signal.mask[30, sk.RIGHT_WRIST]
    np.testing.assert_allclose(signal.targets[40, sk.PELVIS], [0, 0.92, 0.6], atol=1e-6)
    none = targets.collect_targets([_empty("Cube", (0, 0, 0))], frame_start=1, frame_current=1, length=60)
    assert none.targets == [] and none.spec(60) is None


def test_targets_one_per_joint_and_frame():
    same = [_empty("right_wrist", (0.1, 0.2, 1.0)), _empty("R_Wrist.001", (0.1, 0.2, 1.0))]
    collected = targets.collect_targets(same, frame_start=0, frame_current=5, length=40)
    assert [(t.joint, t.frame) for t in collected.targets] == [("right_wrist", 5)]
    differ = [_empty("right_wrist", (0.1, 0.2, 1.0)), _empty("RightHand", (0.5, 0.2, 1.0))]
    with pytest.raises(targets.TargetError, match="both set right_wrist at frame 5"):
        targets.collect_targets(differ, frame_start=0, frame_current=5, length=40)


@pytest.mark.parametrize(
    ("empty", "message"),
    [
        (
            _empty("pelvis", (0, 0, 1), [(70, (0, 0, 1))]),
            r"keyframe 70 is outside the motion, frames 1\.\.60",
        ),
        (_empty("pelvis", (0, 0, 1), [(0, (0, 0, 1))]), "outside the motion"),
        (_empty("pelvis", (0, 0, 1)), r"the current frame \(no keyframes\) 100 is outside"),
        (_empty("pelvis", (0, 0, 1), [(10.5, (0, 0, 1))]), "between frames"),
        (_empty("pelvis", (0, 0, 1), [(5, (0, float("nan"), 1))]), "not three finite numbers"),
        (_empty("pelvis", (0, 0, 1), [(5, (0, 0, 1500.0))]), "centimetres"),
    ],
)
def test_bad_targets(empty, message):
    with pytest.raises(targets.TargetError, match=message):
        targets.collect_targets([empty], frame_start=1, frame_current=100, length=60)


def test_too_many_targets_and_bad_lengths():
    keys = [(f, (0.0, 0.0, 1.0)) for f in range(196)]
    many = [_empty(name, (0, 0, 1), keys) for name in sk.JOINT_NAMES[:11]]  # 2156 targets
    with pytest.raises(targets.TargetError, match="at most 2000"):
        targets.collect_targets(many, frame_start=0, frame_current=0, length=196)
    for length in (39, 197, 60.0, True):
        with pytest.raises(targets.TargetError, match="40..196"):
            targets.collect_targets([], frame_start=0, frame_current=0, length=length)


# ------------------------------------------------------------------------------------------- requests


def test_request_bodies_are_the_servers():
    pytest.importorskip("fastapi")
    from maskcontrol.apps.server import GenerateRequest

    spec = {"length": 60, "targets": [{"joint": "pelvis", "frame": 0, "position": [0.0, 0.92, 0.0]}]}
    body = client.build_request(" a person waves ", length=60, seed=7, schedule="accurate", control=spec)
    assert body == {
        "text": "a person waves",
        "length": 60,
        "seed": 7,
        "schedule": "accurate",
        "formats": ["json"],
        "control": spec,
    }
    request = GenerateRequest.model_validate_json(json.dumps(body))  # strict, unknown fields refused
    assert request.control == spec and request.formats == ["json"]
    assert "control" not in client.build_request("walk", length=40)
    for kwargs, message in [
        ({"text": "  "}, "prompt is empty"),
        ({"text": "x" * 301}, "at most 300"),
        ({"length": 39}, "40..196"),
        ({"length": 120.0}, "40..196"),
        ({"seed": -1}, "seed"),
        ({"seed": 2**31}, "seed"),
        ({"schedule": "paper"}, "schedule"),
    ]:
        args = {"text": "walk", "length": 60} | kwargs
        with pytest.raises(client.ClientError, match=message):
            client.build_request(args.pop("text"), **args)


def test_server_urls():
    assert client.parse_url("http://127.0.0.1:8000").url == "http://127.0.0.1:8000"
    assert client.parse_url("localhost:8001/") == client.ServerAddress("http", "localhost", 8001, "")
    assert client.parse_url("https://example.org/mc/").base_path == "/mc"
    assert client.parse_url("https://example.org").port == 443
    assert client.parse_url("http://[::1]:8000").url == "http://[::1]:8000"
    for bad, message in [
        ("", "empty"),
        ("ftp://x", "http"),
        ("http://:80", "no host"),
        ("http://x:99999", "(?i)port"),
    ]:
        with pytest.raises(client.ClientError, match=message):
            client.parse_url(bad)


def test_error_messages():
    body = json.dumps({"error": "control: unknown joint 'rightwrist'"}).encode()
    assert client.error_message(422, body) == (
        "the server refused the request (HTTP 422): control: unknown joint 'rightwrist'"
    )
    assert client.error_message(503, b'{"error": "the server is busy"}').startswith("the server is busy or")
    assert (
        client.error_message(502, b"<html>\n bad gateway</html>")
        == "the server failed (HTTP 502): <html> bad gateway</html>"
    )
    assert client.error_message(500, b"") == "the server failed (HTTP 500)"


# --------------------------------------------------------------------------------- the HTTP client


class _FakeServer(BaseHTTPRequestHandler):
    """/ok/...: a JSON answer echoing the body; /refuse/...: 422; /slow/...: an answer after 5 s;
    /html/...: not JSON."""

    disconnects: list = []

    def log_message(self, *args):  # quiet
        pass

    def _answer(self, status, data: bytes, kind="application/json"):
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self):  # noqa: N802 - http.server's name
        self._answer(200, json.dumps({"model": "fake", "schedules": ["fast"]}).encode())

    def do_POST(self):  # noqa: N802
        body = self.rfile.read(int(self.headers["Content-Length"]))
        kind = self.path.split("/")[1]
        if kind == "ok":
            self._answer(
                200, json.dumps({"echo": json.loads(body), "type": self.headers["Content-Type"]}).encode()
            )
        elif kind == "refuse":
            self._answer(422, b'{"error": "control target of pelvis at frame 3 is 6 m high"}')
        elif kind == "html":
            self._answer(200, b"<html>hello</html>", "text/html")
        elif kind == "slow":
            self.connection.settimeout(0.05)
            end = time.monotonic() + 5
            while time.monotonic() < end:
                try:
                    if self.connection.recv(1, socket.MSG_PEEK) == b"":  # the client has gone
                        _FakeServer.disconnects.append(time.monotonic())
                        return
                except TimeoutError:
                    pass
                except OSError:
                    _FakeServer.disconnects.append(time.monotonic())
                    return
            self._answer(200, b"{}")


@pytest.fixture(scope="module")
def fake_url():
    server = ThreadingHTTPServer(("127.0.0.1", 0), _FakeServer)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def test_job_success_and_errors(fake_url):
    body = client.build_request("walk", length=40)
    job = client.GenerateJob(f"{fake_url}/ok", body, timeout=10).start()
    assert job.wait(10) and job.error is None
    assert job.result == {"echo": body, "type": "application/json"}
    assert client.server_info(fake_url)["model"] == "fake"
    cases = [
        (
            f"{fake_url}/refuse",
            "the server refused the request (HTTP 422): control target of pelvis at frame 3",
        ),
        (f"{fake_url}/html", "is not JSON: is this a maskcontrol server?"),
        (f"http://127.0.0.1:{free_port()}", "connection refused (is `maskcontrol serve` running?)"),
    ]
    for url, message in cases:
        job = client.GenerateJob(url, body, timeout=10).start()
        assert job.wait(10) and job.result is None
        assert message in job.error


def test_job_timeout(fake_url):
    started = time.monotonic()
    job = client.GenerateJob(f"{fake_url}/slow", client.build_request("walk", length=40), timeout=1).start()
    assert not job.poll()
    assert job.wait(4)
    assert "within 1 s" in job.error and time.monotonic() - started < 3


def test_job_cancel_is_immediate_and_closes_the_connection(fake_url):
    _FakeServer.disconnects.clear()
    job = client.GenerateJob(f"{fake_url}/slow", client.build_request("walk", length=40), timeout=30).start()
    time.sleep(0.3)
    assert not job.poll() and job.elapsed >= 0.3
    cancelled_at = time.monotonic()
    job.cancel()
    assert job.done and job.error == "cancelled" and job.cancelled
    job._thread.join(2)
    assert not job._thread.is_alive()
    deadline = time.monotonic() + 2
    while not _FakeServer.disconnects and time.monotonic() < deadline:
        time.sleep(0.02)
    assert _FakeServer.disconnects and _FakeServer.disconnects[0] - cancelled_at < 1.0  # the server saw it go


def test_job_timeout_bounds():
    for timeout in (0.5, 4000, "10"):
        with pytest.raises(client.ClientError, match="timeout"):
            client.GenerateJob("http://127.0.0.1:8000", {}, timeout=timeout)


# ------------------------------------------------------------------------------------- the response


def _response(frames: int = 30, seed: int = 0) -> dict:
    """A response as the server encodes it (its arrays rounded to 6 decimals), of a random rig motion."""
    rig = canonical_rig()
    generator = torch.Generator().manual_seed(seed)
    axis_angle = torch.randn(frames, 22, 3, generator=generator, dtype=torch.float64) * 0.4
    angle = axis_angle.norm(dim=-1, keepdim=True)
    quats = torch.cat([torch.cos(angle / 2), torch.sin(angle / 2) * axis_angle / angle], dim=-1)
    root = torch.zeros(frames, 3, dtype=torch.float64)
    root[:, 1] = 0.92
    root[:, 2] = torch.linspace(0, 1.5, frames)
    rig_motion = RigMotion(rig, root.numpy(), quat_to_matrix(quats).numpy())

    def rounded(values):
        return np.round(np.asarray(values, dtype=np.float64), 6).tolist()

    return {
        "frames": frames,
        "fps": 20.0,
        "joint_names": list(sk.JOINT_NAMES),
        "rig_joint_names": list(rig.names),
        "parents": list(sk.PARENTS),
        "offsets": rounded(rig.offsets),
        "root_translation": rounded(rig_motion.root),
        "local_rotations": rounded(matrix_to_quat(torch.as_tensor(rig_motion.rotations)).numpy()),
        "global_positions": rounded(rig_motion.joints()),
        "report": {"text": "a person walks", "control_error": {}},
        "files": {},
    }


@pytest.fixture(scope="module")
def response() -> dict:
    return _response()


def test_parse_response(response):
    parsed = motion.parse_response(json.dumps(response))
    assert parsed.frames == 30 and parsed.rig_joint_names[0] == "Pelvis" and parsed.text == "a person walks"
    assert motion.max_position_error(parsed) < 5e-6
    assert motion.leg_length(parsed.offsets) == pytest.approx(canonical_rig().leg_length, abs=1e-5)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"local_rotations": None}, "local_rotations are missing"),
        ({"rig_joint_names": None}, "finish false"),
        ({"joint_names": list(sk.JOINT_NAMES[::-1])}, "joint_names"),
        ({"parents": [-1] * 22}, "parents"),
        ({"offsets": [[0, 0, 0]] * 21}, "21 offsets"),
        ({"root_translation": [[0, 0]] * 30}, "not 3 finite numbers"),
        ({"global_positions": []}, "one row per frame"),
        ({"error": "boom", "frames": None}, None),
    ],
)
def test_bad_responses(response, change, message):
    broken = dict(response) | change
    if "error" in change:
        broken = {"error": "boom"}
        message = "the server said: boom"
    with pytest.raises(motion.MotionError, match=message):
        motion.parse_response(broken)
    with pytest.raises(motion.MotionError, match="not JSON"):
        motion.parse_response(b"<html>")


# ------------------------------------------------------------------------------------------- posing


def _random_quat(rng: random.Random):
    return g.quat_normalized([rng.gauss(0, 1) for _ in range(4)])


def _heads_error(bones, channels, parsed, *, scale=1.0, **transform) -> float:
    worst = 0.0
    for t in range(parsed.frames):
        heads, _ = posing.pose_world(bones, channels, t, **transform)
        for j in range(22):
            worst = max(
                worst, g.distance(heads[j], g.scale(g.ours_to_blender(parsed.positions[t][j]), scale))
            )
    return worst


def test_canonical_rig_keys_put_the_heads_on_the_joints(response):
    parsed = motion.parse_response(response)
    layout = posing.canonical_layout(parsed)
    assert [b.name for b in layout] == list(canonical_rig().names)
    assert min(b.head[2] for b in layout) == pytest.approx(0.0)  # the rest rig stands on the ground
    assert all(g.distance(b.head, b.tail) >= posing.MIN_BONE_LENGTH - 1e-9 for b in layout)
    rng = random.Random(0)
    # whatever orientations Blender gives the bones (their roll), the heads are the server's joints
    bones = [posing.RestBone(b.name, sk.PARENTS[j], _random_quat(rng), b.head) for j, b in enumerate(layout)]
    channels = posing.canonical_channels(parsed, bones)
    assert set(channels.locations) == {"Pelvis"} and len(channels.rotations["L_Wrist"]) == 30
    assert _heads_error(bones, channels, parsed) < 5e-6


def _armature(heads, bone_names, rng, *, linear=g.IDENTITY3, translation=(0.0, 0.0, 0.0), extra=()):
    """RestBones (armature space) whose world heads are `heads` (our joint order), random orientations."""
    inverse = g.mat3_inverse(linear)
    bones = [
        posing.RestBone(
            n, sk.PARENTS[j], _random_quat(rng), g.mat3_vec(inverse, g.sub(heads[j], translation))
        )
        for j, n in enumerate(bone_names)
    ]
    for name, parent, head in extra:
        bones.append(
            posing.RestBone(name, parent, _random_quat(rng), g.mat3_vec(inverse, g.sub(head, translation)))
        )
    return bones


def test_retarget_onto_the_same_skeleton_is_exact(response):
    parsed = motion.parse_response(response)
    heads = [b.head for b in posing.canonical_layout(parsed)]
    rng = random.Random(1)
    linear = g.mat3_mul(g.quat_to_mat3(_random_quat(rng)), ((0.01, 0, 0), (0, 0.01, 0), (0, 0, 0.01)))
    translation = (0.3, -0.2, 0.05)
    bones = _armature(heads, bvh.SMPL_BVH_NAMES, rng, linear=linear, translation=translation)
    channels = posing.retarget_channels(
        parsed,
        bones,
        names.bone_map(b.name for b in bones),
        object_linear=linear,
        object_translation=translation,
    )
    assert "root scaled by 1.000" in channels.notes[-1]
    assert _heads_error(bones, channels, parsed, object_linear=linear, object_translation=translation) < 5e-6


def test_retarget_onto_a_larger_mixamo_rig_in_an_a_pose(response):
    parsed = motion.parse_response(response)
    canonical = [b.head for b in posing.canonical_layout(parsed)]
    size = 1.15
    heads = [g.scale(h, size) for h in canonical]
    for side, sign in (("left", 1.0), ("right", -1.0)):  # the arms 40 degrees down about the shoulders
        shoulder = heads[sk.JOINT_IDS[f"{side}_shoulder"]]
        down = g.quat_normalized((math.cos(math.radians(20)), 0.0, sign * math.sin(math.radians(20)), 0.0))
        for joint in ("elbow", "wrist"):
            j = sk.JOINT_IDS[f"{side}_{joint}"]
            heads[j] = g.add(shoulder, g.quat_rotate(down, g.sub(heads[j], shoulder)))
    fbx = ((0.01, 0.0, 0.0), (0.0, 0.0, -0.01), (0.0, 0.01, 0.0))  # rotated 90 degrees about X, scale 0.01
    rng = random.Random(2)
    bone_names = [f"mixamorig:{n}" for n in bvh.MIXAMO_BVH_NAMES]
    extra = [("mixamorig:HeadTop_End", 15, g.add(heads[15], (0, 0, 0.2)))]
    bones = _armature(heads, bone_names, rng, linear=fbx, extra=extra)
    channels = posing.retarget_channels(
        parsed, bones, names.bone_map(b.name for b in bones), object_linear=fbx
    )
    assert "root scaled by 1.150" in channels.notes[-1]
    assert "mixamorig:HeadTop_End" not in channels.rotations
    worst_angle, worst_root = 0.0, 0.0
    for t in range(parsed.frames):
        world, _ = posing.pose_world(bones, channels, t, object_linear=fbx)
        server = [g.ours_to_blender(p) for p in parsed.positions[t]]
        for j in range(22):
            child = posing.primary_child(j)
            if child is not None:
                angle = g.angle_between(g.sub(world[child], world[j]), g.sub(server[child], server[j]))
                worst_angle = max(worst_angle, math.degrees(angle))
        worst_root = max(worst_root, g.distance(world[0], g.scale(server[0], size)))
        # the end bone rides on the head: its offset from the head turns with it
        assert g.distance(world[22], world[15]) == pytest.approx(0.2, abs=1e-6)
    assert worst_angle < 0.01 and worst_root < 1e-6  # degrees (the answer's 1e-6 m rounding), metres


def test_retarget_with_missing_bones(response):
    parsed = motion.parse_response(response)
    heads = [b.head for b in posing.canonical_layout(parsed)]
    rng = random.Random(3)
    bones = _armature(heads, bvh.SMPL_BVH_NAMES, rng)
    mapping = names.bone_map(b.name for b in bones)
    del mapping["Spine2"], mapping["L_Collar"]  # e.g. a rig without them: their bones stay at rest
    channels = posing.retarget_channels(parsed, bones, mapping)
    assert "no bone for spine2, left_collar" in channels.notes[0]
    for t in range(0, parsed.frames, 7):
        world, _ = posing.pose_world(bones, channels, t)
        server = [g.ours_to_blender(p) for p in parsed.positions[t]]
        for j in (sk.PELVIS, sk.LEFT_KNEE, sk.RIGHT_ANKLE, sk.LEFT_FOOT):  # chains without a missing bone
            assert g.distance(world[j], server[j]) < 1e-5
        for j, child in (
            (sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW),
            (sk.LEFT_ELBOW, sk.LEFT_WRIST),
            (sk.NECK, sk.HEAD),
        ):
            # below a missing bone the positions move, but each mapped bone still points the right way
            angle = g.angle_between(g.sub(world[child], world[j]), g.sub(server[child], server[j]))
            assert math.degrees(angle) < 0.01
    with pytest.raises(ValueError, match="pelvis"):
        posing.retarget_channels(parsed, bones, {"L_Hip": "left_hip"})
    with pytest.raises(ValueError, match="parents first"):
        posing.retarget_channels(parsed, bones[::-1], names.bone_map(b.name for b in bones))


# ---------------------------------------------------------------------------------------------- zip


def test_the_zip(tmp_path):
    info = build_zip.bl_info()
    assert info["blender"] == (3, 4, 0) and info["category"] == "Animation" and len(info["version"]) == 3
    (ADDON / "__pycache__").mkdir(exist_ok=True)  # a cache left by a run is not packed
    path = build_zip.build(tmp_path)
    assert path.name == f"maskcontrol_blender-{'.'.join(map(str, info['version']))}.zip"
    with zipfile.ZipFile(path) as archive:
        listed = sorted(archive.namelist())
    wanted = sorted(f"maskcontrol_blender/{p.name}" for p in ADDON.glob("*.py"))
    assert (
        listed == wanted
        and "maskcontrol_blender/__init__.py" in listed
        and "maskcontrol_blender/ui.py" in listed
    )
    assert build_zip.build(tmp_path / "again").read_bytes() == path.read_bytes()  # reproducible
    for source in ADDON.glob("*.py"):
        py_compile.compile(str(source), cfile=str(tmp_path / "c.pyc"), doraise=True)


# ------------------------------------------------------------------------------------- real Blender


def _blenders() -> list[tuple[str, list[str]]]:
    """(id, command line up to the script's arguments) of each Blender to run."""
    listed = os.environ.get("MASKCONTROL_BLENDER", "")
    candidates = [c for c in listed.split(os.pathsep) if c] or [
        shutil.which("blender") or "",
        str(ROOT / ".venv" / "bpy" / "bin" / "python"),
    ]
    found = []
    for candidate in candidates:
        path = Path(candidate)
        if not candidate or not path.is_file() or not os.access(path, os.X_OK):
            if listed:  # asked for by name: its absence is an error, not a skip
                found.append((f"missing:{candidate}", []))
            continue
        if path.name.startswith("python"):  # a Python with the bpy module
            found.append((f"bpy:{path}", [str(path), str(SCRIPT)]))
        else:
            found.append(
                (
                    f"blender:{path}",
                    [
                        str(path),
                        "-b",
                        "--factory-startup",
                        "--python-exit-code",
                        "1",
                        "-P",
                        str(SCRIPT),
                        "--",
                    ],
                )
            )
    return found


_FOUND = _blenders()


@pytest.fixture(scope="module")
def served_url(tiny_model_dir, tmp_path_factory):
    """`maskcontrol serve` with the tiny model on a free loopback port (a subprocess)."""
    pytest.importorskip("uvicorn")
    port = free_port()
    log = tmp_path_factory.mktemp("serve") / "serve.log"
    env = os.environ | {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    url = f"http://127.0.0.1:{port}"
    arguments = ["serve", "--model", str(tiny_model_dir), "--port", str(port)]
    with running_cli_server(arguments, f"{url}/health", log, env=env, cwd=ROOT, timeout_s=180):
        yield url


@pytest.mark.parametrize("blender", _FOUND or [("none", [])], ids=[b[0] for b in _FOUND] or ["none"])
def test_addon_in_blender(blender, request, tmp_path):
    name, command = blender
    if not command:
        if name.startswith("missing:"):
            message = (
                f"{name.removeprefix('missing:')} is named in MASKCONTROL_BLENDER but is not an executable"
            )
        else:
            message = "no Blender: apt-get install blender, or put the bpy module into .venv/bpy"
        if name.startswith("missing:") or os.environ.get("MASKCONTROL_REQUIRE_BLENDER") == "1":
            pytest.fail(message)
        pytest.skip(message)
    url = request.getfixturevalue("served_url")
    archive = build_zip.build(tmp_path / "zip")
    out = tmp_path / "result.json"
    env = os.environ | {"BLENDER_USER_SCRIPTS": str(tmp_path / "user_scripts"), "OMP_NUM_THREADS": "1"}
    args = [
        "--url",
        url,
        "--zip",
        str(archive),
        "--out",
        str(out),
        "--closed-url",
        f"http://127.0.0.1:{free_port()}",
    ]
    run = subprocess.run(
        [*command, *args],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
    )
    lines = "\n".join(
        line for line in (run.stdout + run.stderr).splitlines() if "[addon-check]" in line or "rror" in line
    )
    assert run.returncode == 0 and out.is_file(), (
        f"{name} exited with {run.returncode}:\n{lines}\n{run.stderr[-3000:]}"
    )
    result = json.loads(out.read_text())
    assert (
        tmp_path / "user_scripts" / "addons" / "maskcontrol_blender" / "__init__.py"
    ).is_file()  # from the zip
    assert result["frames"] == 60
    assert max(result["target_errors_cm"]) < 2.0, lines  # the rig solve meets the targets, in Blender too
    assert result["global_positions_max_mm"] < 1.0, lines  # Blender's heads are the server's joints
    assert result["retarget_smpl_max_mm"] < 1.0, lines
    assert result["retarget_mixamo_max_deg"] < 0.5 and result["retarget_mixamo_hips_mm"] < 1.0, lines
    errors = result["errors"]
    assert "cannot reach the server" in errors["unreachable"]
    assert "outside the motion" in errors["outside"]
    assert "HTTP 422" in errors["refused"] and "reach" in errors["refused"]


def _gui_blender() -> str | None:
    """A Blender executable with a window (not the bpy module) among the ones found."""
    for name, command in _FOUND:
        if name.startswith("blender:") and command:
            return command[0]
    return None


def test_addon_gui_in_blender(request, tmp_path):
    """The panel's path in a Blender with a window under Xvfb: Generate from invoke (the modal timer, the
    request in a thread), Esc, Cancel and the timeout against a server that never answers, screenshots."""
    executable, xvfb = _gui_blender(), shutil.which("xvfb-run")
    if executable is None or xvfb is None:
        message = "needs a Blender executable and xvfb-run (apt-get install blender xvfb)"
        if os.environ.get("MASKCONTROL_REQUIRE_BLENDER") == "1":
            pytest.fail(message)
        pytest.skip(message)
    url = request.getfixturevalue("served_url")
    archive = build_zip.build(tmp_path / "zip")
    out, shots = tmp_path / "gui.json", tmp_path / "shots"
    env = os.environ | {"BLENDER_USER_SCRIPTS": str(tmp_path / "user_scripts"), "OMP_NUM_THREADS": "1"}
    command = [
        xvfb,
        "-a",
        "-s",
        "-screen 0 1600x900x24",
        executable,
        "--factory-startup",
        "--enable-event-simulate",
        "-P",
        str(SCRIPT),
        "--",
        "--url",
        url,
        "--zip",
        str(archive),
        "--gui",
        str(shots),
        "--out",
        str(out),
    ]
    run = subprocess.run(
        command, capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path, stdin=subprocess.DEVNULL
    )
    lines = "\n".join(
        line for line in (run.stdout + run.stderr).splitlines() if "[addon-check]" in line or "rror" in line
    )
    assert run.returncode == 0 and out.is_file(), (
        f"exited with {run.returncode}:\n{lines}\n{run.stderr[-3000:]}"
    )
    result = json.loads(out.read_text())
    assert result["esc_status"] == "Cancelled" and result["esc_s"] < 3.0, lines
    assert result["cancel_status"] == "Cancelled" and result["cancel_s"] < 3.0, lines
    assert "within 5 s" in result["timeout_status"] and result["timeout_s"] < 10.0, lines
    for name in ("blender_panel.png", "blender_motion.png"):
        assert (shots / name).stat().st_size > 10_000
