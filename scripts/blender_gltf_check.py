"""Import a motion .glb into Blender headless with Blender's own glTF importer; print how far its bones' world
head positions are from joints.npy at every frame.

    blender -b --factory-startup -P scripts/blender_gltf_check.py -- MOTION.glb JOINTS.npy [BONE_DIR]

JOINTS.npy holds (T, 22, 3) joint positions (metres, Y up) in the order of the glb's skin joints (our joint
order, `maskcontrol.motion.gltf`). The scene's frame rate is set to the file's 20 fps before the import, so
the key at time k / 20 lands on frame k. The importer turns glTF's +Y up into Blender's +Z up,
(x, y, z)_gltf -> (x, -z, y)_blender; the heads are turned back, (x, y, z) = (x_b, z_b, -y_b). Bone
orientations are the importer's choice (its "Bone Dir" option, BONE_DIR: TEMPERANCE (the default), BLENDER
or FORTUNE); a bone's head is its joint whatever they are. The skinned mesh is checked too: every deformed
vertex must stay next to a bone of its joint. Lines of this script start with "[gltf-check]" (Blender prints
a lot).

Blender's glTF importer needs NumPy, which Debian's Blender 3.4 (system Python 3.11) may lack; this script
does not use it. Lend it the virtualenv's NumPy (Blender ignores PYTHONPATH without --python-use-system-env):

    mkdir -p /tmp/blender_numpy && ln -sfn "$PWD/.venv/lib/python3.11/site-packages/numpy" /tmp/blender_numpy/
    PYTHONPATH=/tmp/blender_numpy blender -b --factory-startup --python-use-system-env \
        -P scripts/blender_gltf_check.py -- MOTION.glb JOINTS.npy
"""

import ast
import json
import math
import struct
import sys

import addon_utils
import bpy

PREFIX = "[gltf-check]"
FPS = 20


def say(text: str) -> None:
    print(f"{PREFIX} {text}", flush=True)


def glb_document(path: str) -> dict:
    """The JSON chunk of a .glb file."""
    with open(path, "rb") as stream:
        data = stream.read()
    magic, version, _ = struct.unpack_from("<III", data, 0)
    if magic != 0x46546C67 or version != 2:
        raise SystemExit(f"{path} is not a glTF 2.0 binary")
    length, _ = struct.unpack_from("<II", data, 12)
    return json.loads(data[20 : 20 + length].decode("utf-8"))


def load_joints(path: str) -> list[list[tuple[float, float, float]]]:
    """A (T, 22, 3) float .npy file as nested lists (Debian's Blender Python has no NumPy)."""
    with open(path, "rb") as stream:
        data = stream.read()
    if data[:6] != b"\x93NUMPY":
        raise SystemExit(f"{path} is not a .npy file")
    header_length, start = (
        (struct.unpack_from("<H", data, 8)[0], 10)
        if data[6] == 1
        else (struct.unpack_from("<I", data, 8)[0], 12)
    )
    header = ast.literal_eval(data[start : start + header_length].decode("latin1"))
    shape, descr = header["shape"], header["descr"]
    if header["fortran_order"] or len(shape) != 3 or shape[2] != 3 or descr not in ("<f4", "<f8"):
        raise SystemExit(f"{path}: expected a C-order (T, 22, 3) float array, got {descr} {shape}")
    values = struct.unpack_from(
        f"<{math.prod(shape)}{'f' if descr == '<f4' else 'd'}", data, start + header_length
    )
    joints = shape[1]
    return [
        [tuple(values[(t * joints + j) * 3 : (t * joints + j) * 3 + 3]) for j in range(joints)]
        for t in range(shape[0])
    ]


def segment_distance(point, start, end) -> float:
    """Distance of a point to the segment start..end (3-tuples)."""
    along = [e - s for s, e in zip(start, end, strict=True)]
    rel = [p - s for s, p in zip(start, point, strict=True)]
    t = sum(a * r for a, r in zip(along, rel, strict=True)) / max(sum(a * a for a in along), 1e-12)
    t = min(max(t, 0.0), 1.0)
    return math.dist(point, [s + t * a for s, a in zip(start, along, strict=True)])


def main() -> None:
    args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    if len(args) not in (2, 3):
        raise SystemExit(
            "usage: blender -b --factory-startup -P blender_gltf_check.py -- FILE.glb JOINTS.npy [BONE_DIR]"
        )
    glb_path, joints_path = args[:2]
    bone_heuristic = args[2] if len(args) > 2 else "TEMPERANCE"
    expected = load_joints(joints_path)  # (T, 22, 3)
    document = glb_document(glb_path)
    joint_nodes = document["skins"][0]["joints"]
    names = [document["nodes"][n]["name"] for n in joint_nodes]
    children = {  # skin joint index -> skin joint indices of its children
        i: [joint_nodes.index(c) for c in document["nodes"][n].get("children", []) if c in joint_nodes]
        for i, n in enumerate(joint_nodes)
    }

    if not addon_utils.check("io_scene_gltf2")[1]:
        bpy.ops.preferences.addon_enable(module="io_scene_gltf2")
    bpy.ops.object.select_all(action="SELECT")
    bpy.ops.object.delete()
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    bpy.ops.import_scene.gltf(filepath=glb_path, bone_heuristic=bone_heuristic)
    armature = next(o for o in scene.objects if o.type == "ARMATURE")
    meshes = [o for o in scene.objects if o.type == "MESH"]
    action = armature.animation_data.action if armature.animation_data else None
    say(
        f"Blender {bpy.app.version_string}, glTF importer "
        f"{'.'.join(map(str, sys.modules['io_scene_gltf2'].bl_info['version']))}"
        f", Bone Dir {bone_heuristic}; armature {armature.name!r} with {len(armature.pose.bones)} bones, "
        f"{len(meshes)} mesh(es), "
        f"action {action.name if action else None!r} frames {tuple(action.frame_range) if action else None}"
    )
    missing = [n for n in names if n not in armature.pose.bones]
    if missing:
        raise SystemExit(f"{PREFIX} bones missing from the armature: {missing}")

    frames = len(expected)
    worst, worst_at, total = 0.0, None, 0.0
    mesh_worst = 0.0
    for frame in range(frames):
        scene.frame_set(frame)
        for joint, name in enumerate(names):
            head = armature.matrix_world @ armature.pose.bones[name].head
            ours = (head.x, head.z, -head.y)  # Blender Z up -> our Y up
            error = math.dist(ours, expected[frame][joint])
            total += error
            if error > worst:
                worst, worst_at = error, (frame, name)
        if frame % 15 == 0 or frame == frames - 1:  # the skinned mesh follows its bones
            depsgraph = bpy.context.evaluated_depsgraph_get()
            for obj in meshes:
                evaluated = obj.evaluated_get(depsgraph)
                mesh = evaluated.to_mesh()
                groups = [g.name for g in obj.vertex_groups]
                for vertex in mesh.vertices:
                    if not vertex.groups:
                        continue
                    owner = names.index(groups[max(vertex.groups, key=lambda g: g.weight).group])
                    if not children[owner]:
                        continue  # a leaf's box runs to its end site, which joints.npy does not hold
                    world = evaluated.matrix_world @ vertex.co
                    point = (world.x, world.z, -world.y)
                    distance = min(
                        segment_distance(point, expected[frame][owner], expected[frame][child])
                        for child in children[owner]
                    )
                    mesh_worst = max(mesh_worst, distance)
                evaluated.to_mesh_clear()
    mean = total / (frames * len(names))
    say(
        f"{frames} frames x {len(names)} joints: bone heads vs joints.npy mean {mean * 1000:.4f} mm, "
        f"max {worst * 1000:.4f} mm (frame {worst_at[0] if worst_at else '-'}, "
        f"{worst_at[1] if worst_at else '-'})"
    )
    say(
        f"skinned mesh: farthest vertex from its joint's bones {mesh_worst * 100:.2f} cm "
        "(a box is at most 6 cm wide)"
    )
    say("PASS" if worst < 1e-3 else "FAIL: more than 1 mm")


main()
