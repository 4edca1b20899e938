"""A rig motion as a glTF 2.0 binary file (.glb): a skinned, animated skeleton that Blender, Godot, Unity and
three.js import.

The file holds
- one node per joint (node j is joint j: the rig's joint name, translation = its rest offset, identity rest
  rotation, children as in `skeleton.PARENTS`), the root joint (node 0) at the scene root;
- a skin whose joints are those 22 nodes in our joint order, with the rest pose's inverse bind matrices (the
  rest pose has identity rotations, so joint j's bind matrix is a translation to its rest position);
- a mesh node (node 22, at the scene root, no transform, as the spec wants a skinned mesh) with a box along
  every bone (parent joint -> child joint, or leaf joint -> its end site), weighted 1.0 to the bone's
  parent joint, with flat normals, so the motion is visible;
- one animation: the root's translation and every joint's rotation sampled at 20 fps (`skeleton.FPS`),
  input times k / 20, LINEAR interpolation (slerp for rotations; consecutive quaternions are kept in one
  hemisphere so that it goes the short way).

glTF is Y up, metres and right-handed like our world, and a node's transform is T * R * S of its parent's,
which is our forward kinematics p_j = p_parent + R_parent o_j, R_j = R_parent r_j: no conversion is needed.
Everything is written with `json` and `struct`; floats are float32 (little endian), the binary chunk and
every buffer view are 4-byte aligned.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_write
from maskcontrol.motion import skeleton as sk
from maskcontrol.motion.rig import RigMotion

GLB_MAGIC = 0x46546C67  # "glTF"
GLB_VERSION = 2
CHUNK_JSON = 0x4E4F534A  # "JSON"
CHUNK_BIN = 0x004E4942  # "BIN\0"

# glTF enums
FLOAT = 5126
UNSIGNED_BYTE = 5121
UNSIGNED_SHORT = 5123
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
TRIANGLES = 4

BOX_WIDTH = 0.18  # a bone's box is this fraction of its length wide (and deep)
MIN_BOX_WIDTH, MAX_BOX_WIDTH = 0.015, 0.06  # metres, so short bones stay visible and long ones thin


def rig_glb_bytes(motion: RigMotion, *, name: str = "motion") -> bytes:
    """The .glb bytes of a rig motion: skeleton nodes, a skinned box mesh and a 20 fps animation."""
    root = np.asarray(motion.root, dtype=np.float64)
    rotations = np.asarray(motion.rotations, dtype=np.float64)
    frames = int(root.shape[0]) if root.ndim == 2 else 0
    if frames < 1 or root.shape != (frames, 3) or rotations.shape != (frames, sk.NUM_JOINTS, 3, 3):
        raise InputError(
            f"a rig motion needs root (T, 3) and rotations (T, 22, 3, 3) with T >= 1, got {root.shape} and "
            f"{rotations.shape}"
        )
    if not (np.isfinite(root).all() and np.isfinite(rotations).all()):
        raise InputError("a rig motion must be finite to be written as glTF")
    rig = motion.rig
    builder = _Builder()

    # ---- skeleton nodes: node j is joint j
    children: list[list[int]] = [[] for _ in range(sk.NUM_JOINTS)]
    for joint in range(1, sk.NUM_JOINTS):
        children[sk.PARENTS[joint]].append(joint)
    nodes: list[dict] = []
    for joint in range(sk.NUM_JOINTS):
        node: dict = {"name": rig.names[joint]}
        if joint != sk.PELVIS:
            node["translation"] = [float(v) for v in rig.offsets[joint]]
        if children[joint]:
            node["children"] = children[joint]
        nodes.append(node)
    mesh_node = len(nodes)
    nodes.append({"name": f"{name}_mesh", "mesh": 0, "skin": 0})

    # ---- skin: the rest pose's joint world matrices are translations to the rest positions
    rest = rig.rest_positions()  # (22, 3), root at the origin
    inverse_bind = np.tile(np.eye(4), (sk.NUM_JOINTS, 1, 1))  # (22, 4, 4)
    inverse_bind[:, :3, 3] = -rest
    # glTF matrices are column-major: the transpose's rows are the columns. (22, 4, 4) -> (22, 16)
    ibm_accessor = builder.accessor(inverse_bind.transpose(0, 2, 1).reshape(sk.NUM_JOINTS, 16), "MAT4")

    # ---- mesh: a box per bone, weighted to the bone's parent joint
    positions, normals, joint_ids, indices = _bone_boxes(rig.offsets, rig.end_sites, rest)
    weights = np.zeros((len(positions), 4))  # (V, 4)
    weights[:, 0] = 1.0
    joints4 = np.zeros((len(positions), 4), dtype=np.uint8)  # (V, 4) JOINTS_0, indices into skin.joints
    joints4[:, 0] = joint_ids
    attributes = {
        "POSITION": builder.accessor(positions, "VEC3", target=ARRAY_BUFFER, bounds=True),
        "NORMAL": builder.accessor(normals, "VEC3", target=ARRAY_BUFFER),
        "JOINTS_0": builder.accessor(joints4, "VEC4", target=ARRAY_BUFFER, component=UNSIGNED_BYTE),
        "WEIGHTS_0": builder.accessor(weights, "VEC4", target=ARRAY_BUFFER),
    }
    index_accessor = builder.accessor(
        indices.reshape(-1, 1), "SCALAR", target=ELEMENT_ARRAY_BUFFER, component=UNSIGNED_SHORT
    )

    # ---- animation: root translation, every joint's rotation (x, y, z, w), one shared time input
    times = np.arange(frames, dtype=np.float64) / sk.FPS  # (T,)
    time_accessor = builder.accessor(times[:, None], "SCALAR", bounds=True)
    quats = _continuous(motion.quaternions()[..., [1, 2, 3, 0]])  # (T, 22, 4) w,x,y,z -> x,y,z,w
    samplers = [{"input": time_accessor, "output": builder.accessor(root, "VEC3"), "interpolation": "LINEAR"}]
    channels = [{"sampler": 0, "target": {"node": sk.PELVIS, "path": "translation"}}]
    for joint in range(sk.NUM_JOINTS):
        output = builder.accessor(quats[:, joint], "VEC4")
        samplers.append({"input": time_accessor, "output": output, "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": joint, "path": "rotation"}})

    binary = builder.binary()
    document = {
        "asset": {"version": "2.0", "generator": "maskcontrol"},
        "extras": {"fps": sk.FPS, "frames": frames},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [sk.PELVIS, mesh_node]}],
        "nodes": nodes,
        "skins": [
            {
                "name": name,  # Blender names the armature after the skin
                "joints": list(range(sk.NUM_JOINTS)),
                "skeleton": sk.PELVIS,
                "inverseBindMatrices": ibm_accessor,
            }
        ],
        "meshes": [
            {
                "name": f"{name}_bones",
                "primitives": [
                    {"attributes": attributes, "indices": index_accessor, "mode": TRIANGLES, "material": 0}
                ],
            }
        ],
        "materials": [
            {
                "name": "bone",
                "pbrMetallicRoughness": {
                    "baseColorFactor": [0.8, 0.55, 0.3, 1.0],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 0.7,
                },
            }
        ],
        "animations": [{"name": name, "samplers": samplers, "channels": channels}],
        "accessors": builder.accessors,
        "bufferViews": builder.views,
        "buffers": [{"byteLength": len(binary)}],
    }
    text = json.dumps(document, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)  # the JSON chunk is padded with spaces to 4 bytes
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<III", GLB_MAGIC, GLB_VERSION, total),
            struct.pack("<II", len(text), CHUNK_JSON),
            text,
            struct.pack("<II", len(binary), CHUNK_BIN),
            binary,
        ]
    )


def write_rig_glb(path: str | Path, motion: RigMotion, **options) -> None:
    """Write `rig_glb_bytes(motion, **options)` to `path` (a .glb file), atomically."""
    atomic_write(path, rig_glb_bytes(motion, **options))


# ------------------------------------------------------------------------------------------------ internals


class _Builder:
    """Collects accessors and buffer views over one binary buffer (each view 4-byte aligned)."""

    def __init__(self) -> None:
        self.accessors: list[dict] = []
        self.views: list[dict] = []
        self._chunks: list[bytes] = []
        self._length = 0

    def accessor(
        self,
        data: np.ndarray,
        kind: str,
        *,
        target: int | None = None,
        component: int = FLOAT,
        bounds: bool = False,
    ) -> int:
        """Add `data` (N, components) as a new buffer view and accessor; returns the accessor's index."""
        dtype = {FLOAT: "<f4", UNSIGNED_BYTE: "u1", UNSIGNED_SHORT: "<u2"}[component]
        array = np.ascontiguousarray(data, dtype=dtype)
        payload = array.tobytes()
        view: dict = {"buffer": 0, "byteOffset": self._length, "byteLength": len(payload)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        padded = payload + b"\0" * (-len(payload) % 4)
        self._chunks.append(padded)
        self._length += len(padded)
        accessor: dict = {
            "bufferView": len(self.views) - 1,
            "componentType": component,
            "count": int(array.shape[0]),
            "type": kind,
        }
        if bounds:  # min / max of the values as stored (float32)
            accessor["min"] = [float(v) for v in array.min(axis=0)]
            accessor["max"] = [float(v) for v in array.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def binary(self) -> bytes:
        return b"".join(self._chunks)


def _continuous(quats: np.ndarray) -> np.ndarray:
    """Unit quaternions (T, J, 4), each frame's sign flipped to lie in the previous frame's hemisphere."""
    out = quats / np.linalg.norm(quats, axis=-1, keepdims=True)
    for frame in range(1, len(out)):
        flip = (out[frame] * out[frame - 1]).sum(-1) < 0  # (J,)
        out[frame, flip] *= -1
    return out


# Each box face: 4 corner ids (bit 0: along the bone, bit 1: +side, bit 2: +up) counter-clockwise seen from
# outside, and its outward normal in the box frame (along, side, up).
_FACES = (
    ((0, 4, 6, 2), (-1, 0, 0)),
    ((1, 3, 7, 5), (1, 0, 0)),
    ((0, 1, 5, 4), (0, -1, 0)),
    ((2, 6, 7, 3), (0, 1, 0)),
    ((0, 2, 3, 1), (0, 0, -1)),
    ((4, 5, 7, 6), (0, 0, 1)),
)


def _bone_boxes(
    offsets: np.ndarray, end_sites: np.ndarray, rest: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boxes along the rest pose's bones: positions (V, 3), normals (V, 3), the joint each vertex follows
    (V,), triangle indices (3F,). A bone runs from a joint to each child, and from a leaf to its end site."""
    bones: list[tuple[int, np.ndarray, np.ndarray]] = []  # (joint it follows, start, end)
    for joint in range(1, sk.NUM_JOINTS):
        parent = sk.PARENTS[joint]
        bones.append((parent, rest[parent], rest[joint]))
    leaves = set(range(sk.NUM_JOINTS)) - set(sk.PARENTS)
    for joint in sorted(leaves):
        if np.linalg.norm(end_sites[joint]) > 1e-6:  # rest rotations are identity: the end site as it is
            bones.append((joint, rest[joint], rest[joint] + end_sites[joint]))
    positions, normals, owners, indices = [], [], [], []
    for owner, start, end in bones:
        along = end - start
        length = float(np.linalg.norm(along))
        if length < 1e-6:
            continue
        along = along / length
        reference = np.array([0.0, 1.0, 0.0]) if abs(along[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        side = np.cross(reference, along)
        side /= np.linalg.norm(side)
        up = np.cross(along, side)  # (along, side, up) is right-handed
        half = 0.5 * float(np.clip(BOX_WIDTH * length, MIN_BOX_WIDTH, MAX_BOX_WIDTH))
        corners = np.array(
            [
                start
                + (bit & 1) * length * along
                + (1 if bit & 2 else -1) * half * side
                + (1 if bit & 4 else -1) * half * up
                for bit in range(8)
            ]
        )  # (8, 3)
        frame = np.stack([along, side, up])  # (3, 3) rows: the box axes in the world
        for corner_ids, normal in _FACES:
            base = len(positions)
            positions.extend(corners[list(corner_ids)])
            normals.extend([np.asarray(normal, dtype=np.float64) @ frame] * 4)
            owners.extend([owner] * 4)
            indices.extend([base, base + 1, base + 2, base, base + 2, base + 3])
    return (
        np.asarray(positions),  # (V, 3)
        np.asarray(normals),  # (V, 3)
        np.asarray(owners, dtype=np.int64),  # (V,)
        np.asarray(indices, dtype=np.int64),  # (3F,)
    )
