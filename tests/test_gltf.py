"""glTF 2.0 binary export of a rig motion: the file is read back by a minimal, independent reader (header,
JSON and BIN chunks, accessors) and its own node TRS chain, animated at every frame, reproduces the motion."""

import json
import struct

import numpy as np
import pytest
import torch

from maskcontrol.errors import InputError
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.gltf import rig_glb_bytes, write_rig_glb
from maskcontrol.motion.rig import Rig, RigMotion, canonical_rig, fit_rig

COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
DTYPES = {5126: "<f4", 5121: "u1", 5123: "<u2", 5125: "<u4"}


# ------------------------------------------------------------------------------------------------ a reader


def read_glb(data: bytes) -> tuple[dict, bytes]:
    """The JSON document and the BIN chunk of a .glb file, checking the container layout."""
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and length == len(data)
    json_length, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_length % 4 == 0
    document = json.loads(data[20 : 20 + json_length].decode("utf-8"))
    offset = 20 + json_length
    bin_length, bin_type = struct.unpack_from("<II", data, offset)
    assert bin_type == 0x004E4942 and bin_length % 4 == 0
    assert offset + 8 + bin_length == len(data)
    return document, data[offset + 8 : offset + 8 + bin_length]


def accessor(document: dict, binary: bytes, index: int) -> np.ndarray:
    """(count, components) array of an accessor (tightly packed buffer views, as this writer makes them)."""
    spec = document["accessors"][index]
    view = document["bufferViews"][spec["bufferView"]]
    assert "byteStride" not in view
    width = COMPONENTS[spec["type"]]
    dtype = np.dtype(DTYPES[spec["componentType"]])
    start = view["byteOffset"] + spec.get("byteOffset", 0)
    assert start % dtype.itemsize == 0
    size = spec["count"] * width * dtype.itemsize
    assert start + size <= view["byteOffset"] + view["byteLength"] <= len(binary)
    return np.frombuffer(binary, dtype=dtype, count=spec["count"] * width, offset=start).reshape(-1, width)


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of quaternions (..., 4) x, y, z, w."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def world_matrices(document: dict, binary: bytes, *, animated: bool) -> np.ndarray:
    """(T, N, 4, 4) world matrix of every node at every key of the animation (T = 1 for the rest pose):
    each node's T * R * S from its defaults, overridden by the animation's samples."""
    nodes = document["nodes"]
    frames = 1
    overrides: dict[tuple[int, str], np.ndarray] = {}
    if animated:
        animation = document["animations"][0]
        for channel in animation["channels"]:
            sampler = animation["samplers"][channel["sampler"]]
            assert sampler["interpolation"] == "LINEAR"
            times = accessor(document, binary, sampler["input"])[:, 0]
            frames = len(times)
            np.testing.assert_allclose(times, np.arange(frames) / sk.FPS, atol=1e-6)
            target = channel["target"]
            overrides[(target["node"], target["path"])] = accessor(document, binary, sampler["output"])
    local = np.tile(np.eye(4), (frames, len(nodes), 1, 1))  # (T, N, 4, 4)
    for index, node in enumerate(nodes):
        assert "matrix" not in node
        translation = overrides.get((index, "translation"), np.array([node.get("translation", [0.0] * 3)]))
        rotation = overrides.get((index, "rotation"), np.array([node.get("rotation", [0, 0, 0, 1.0])]))
        scale = np.array(node.get("scale", [1.0, 1.0, 1.0]))
        local[:, index, :3, :3] = quat_xyzw_to_matrix(rotation.astype(np.float64)) * scale
        local[:, index, :3, 3] = translation
    world = np.zeros_like(local)

    def visit(index: int, parent: np.ndarray) -> None:
        world[:, index] = parent @ local[:, index]
        for child in nodes[index].get("children", []):
            visit(child, world[:, index])

    for root in document["scenes"][document.get("scene", 0)]["nodes"]:
        visit(root, np.tile(np.eye(4), (frames, 1, 1)))
    return world


# ------------------------------------------------------------------------------------------------ fixtures


def scaled_rig(rig: Rig, factor: float) -> Rig:
    return Rig(rig.names, rig.offsets * factor, rig.end_sites * factor)


def rig_motion(rig: Rig, joints: np.ndarray) -> RigMotion:
    root, rotations = fit_rig(rig, torch.as_tensor(joints))
    return RigMotion(rig, root.numpy(), rotations.numpy())


@pytest.fixture(scope="module", params=[1.0, 1.15], ids=["canonical", "scaled"])
def motion(request, real_joints) -> RigMotion:
    return rig_motion(scaled_rig(canonical_rig(), request.param), real_joints)


@pytest.fixture(scope="module")
def glb(motion) -> tuple[dict, bytes]:
    return read_glb(rig_glb_bytes(motion, name="clip"))


# ------------------------------------------------------------------------------------------------ tests


def test_structure_follows_the_rig_and_the_spec(motion, glb):
    document, binary = glb
    assert document["asset"]["version"] == "2.0"
    assert document["buffers"] == [{"byteLength": len(binary)}]
    nodes = document["nodes"]
    assert [node["name"] for node in nodes[: sk.NUM_JOINTS]] == list(motion.rig.names)
    for joint in range(1, sk.NUM_JOINTS):  # parent / child as in PARENTS, translation = rest offset
        assert joint in nodes[sk.PARENTS[joint]]["children"]
        np.testing.assert_allclose(nodes[joint]["translation"], motion.rig.offsets[joint], atol=1e-12)
    assert sum(len(node.get("children", [])) for node in nodes) == sk.NUM_JOINTS - 1
    (skin,) = document["skins"]
    assert skin["joints"] == list(range(sk.NUM_JOINTS))
    mesh_nodes = [i for i, node in enumerate(nodes) if "mesh" in node]
    assert len(mesh_nodes) == 1 and nodes[mesh_nodes[0]]["skin"] == 0
    assert set(document["scenes"][0]["nodes"]) == {sk.PELVIS, mesh_nodes[0]}  # the skinned mesh is a root
    assert not {"translation", "rotation", "scale", "matrix"} & set(nodes[mesh_nodes[0]])
    (animation,) = document["animations"]
    targets = sorted((c["target"]["node"], c["target"]["path"]) for c in animation["channels"])
    expected = [(sk.PELVIS, "translation")] + [(j, "rotation") for j in range(sk.NUM_JOINTS)]
    assert targets == sorted(expected)
    for view in document["bufferViews"]:
        assert view["byteOffset"] % 4 == 0 and view["byteOffset"] + view["byteLength"] <= len(binary)
    (primitive,) = document["meshes"][0]["primitives"]

    def view_of(index: int) -> dict:
        return document["bufferViews"][document["accessors"][index]["bufferView"]]

    for index in primitive["attributes"].values():
        assert view_of(index)["target"] == 34962  # ARRAY_BUFFER
    assert view_of(primitive["indices"])["target"] == 34963  # ELEMENT_ARRAY_BUFFER
    for index in [skin["inverseBindMatrices"]] + [s["output"] for s in animation["samplers"]]:
        assert "target" not in view_of(index)
    for index in [primitive["attributes"]["POSITION"], animation["samplers"][0]["input"]]:  # exact bounds
        spec, values = document["accessors"][index], accessor(document, binary, index)
        assert spec["min"] == values.min(0).tolist() and spec["max"] == values.max(0).tolist()
    weights = accessor(document, binary, primitive["attributes"]["WEIGHTS_0"])
    np.testing.assert_allclose(weights.sum(-1), 1.0, atol=1e-7)
    normals = accessor(document, binary, primitive["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-6)
    indices = accessor(document, binary, primitive["indices"])
    assert indices.max() < document["accessors"][primitive["attributes"]["POSITION"]]["count"]
    for sampler in animation["samplers"][1:]:  # rotations: unit, consecutive keys in one hemisphere
        quats = accessor(document, binary, sampler["output"]).astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-6)
        assert ((quats[1:] * quats[:-1]).sum(-1) >= 0).all()


def test_animation_reproduces_the_joints_within_a_millimetre(motion, glb):
    document, binary = glb
    world = world_matrices(document, binary, animated=True)  # (T, N, 4, 4)
    joints = world[:, document["skins"][0]["joints"]][..., :3, 3]  # (T, 22, 3)
    expected = motion.joints()
    assert joints.shape == expected.shape == (motion.frames, sk.NUM_JOINTS, 3)
    assert np.linalg.norm(joints - expected, axis=-1).max() < 1e-3


def test_inverse_bind_matrices_put_the_rest_mesh_on_the_rest_joints(motion, glb):
    document, binary = glb
    skin = document["skins"][0]
    inverse_bind = accessor(document, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4)
    inverse_bind = inverse_bind.transpose(0, 2, 1).astype(np.float64)  # column-major -> (22, 4, 4)
    rest_world = world_matrices(document, binary, animated=False)[0, skin["joints"]]  # (22, 4, 4)
    np.testing.assert_allclose(rest_world[..., :3, 3], motion.rig.rest_positions(), atol=1e-6)
    identity = np.tile(np.eye(4), (sk.NUM_JOINTS, 1, 1))
    np.testing.assert_allclose(rest_world @ inverse_bind, identity, atol=1e-6)

    # Every bone's box: its centre (rest mesh) is the bone's middle and it follows the bone's parent joint,
    # so skinned by the animation its centre is the middle of the animated bone.
    primitive = document["meshes"][0]["primitives"][0]
    positions = accessor(document, binary, primitive["attributes"]["POSITION"]).astype(np.float64)  # (V, 3)
    owners = accessor(document, binary, primitive["attributes"]["JOINTS_0"])[:, 0]  # (V,)
    assert len(positions) % 24 == 0
    centres = positions.reshape(-1, 24, 3).mean(1)  # (B, 3)
    box_owner = owners.reshape(-1, 24)
    assert (box_owner == box_owner[:, :1]).all()
    rest = motion.rig.rest_positions()
    world = world_matrices(document, binary, animated=True)[:, skin["joints"]]  # (T, 22, 4, 4)
    skinning = world @ inverse_bind  # (T, 22, 4, 4)
    joints = motion.joints()
    for joint in range(1, sk.NUM_JOINTS):
        parent = sk.PARENTS[joint]
        distance = np.linalg.norm(centres - (rest[parent] + rest[joint]) / 2, axis=-1)
        box = int(np.argmin(distance))
        assert distance[box] < 1e-5 and box_owner[box, 0] == parent
        skinned = skinning[:, parent, :3, :3] @ centres[box] + skinning[:, parent, :3, 3]  # (T, 3)
        np.testing.assert_allclose(skinned, (joints[:, parent] + joints[:, joint]) / 2, atol=1e-3)


def test_writer_and_size(tmp_path, motion):
    short = RigMotion(motion.rig, motion.root[:196], motion.rotations[:196])
    data = rig_glb_bytes(short)
    assert len(data) < 250_000  # a 196-frame motion is well under 1 MB
    write_rig_glb(tmp_path / "motion.glb", short)
    assert (tmp_path / "motion.glb").read_bytes() == data
    document, _ = read_glb(data)
    assert document["animations"][0]["name"] == "motion"
    assert document["accessors"][document["animations"][0]["samplers"][0]["input"]]["max"] == [
        pytest.approx(195 / sk.FPS)
    ]


def test_one_frame_and_other_names(real_joints):
    motion = rig_motion(canonical_rig("mixamo"), real_joints[:1])
    document, binary = read_glb(rig_glb_bytes(motion))
    assert [node["name"] for node in document["nodes"][: sk.NUM_JOINTS]] == list(motion.rig.names)
    world = world_matrices(document, binary, animated=True)
    assert np.linalg.norm(world[:, : sk.NUM_JOINTS, :3, 3] - motion.joints(), axis=-1).max() < 1e-3


def test_bad_motions_are_refused():
    rig = canonical_rig()
    with pytest.raises(InputError):
        rig_glb_bytes(RigMotion(rig, np.zeros((0, 3)), np.zeros((0, 22, 3, 3))))
    with pytest.raises(InputError):
        rig_glb_bytes(RigMotion(rig, np.zeros((2, 3)), np.zeros((3, 22, 3, 3))))
    rotations = np.tile(np.eye(3), (2, 22, 1, 1))
    with pytest.raises(InputError):
        rig_glb_bytes(RigMotion(rig, np.full((2, 3), np.nan), rotations))
