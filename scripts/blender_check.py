"""Import a motion.bvh into Blender headless; print the controlled joints' world positions and the targets.

    blender -b --factory-startup -P scripts/blender_check.py -- OUT_FOLDER [CONTROL.json]

OUT_FOLDER is a `maskcontrol generate` output (motion.bvh, report.json); the control file defaults to the one
named in report.json. Blender's own BVH importer reads the file (axis_up Y, axis_forward -Z: our Y-up world
becomes Blender's Z-up one); the pose bones' heads are read at every controlled frame and turned back to our
frame, (x, y, z) = (x_blender, z_blender, -y_blender). Debian's Blender 3.4 importer opens files with the old
'rU' mode, which Python 3.11 refuses: `open` is shimmed to drop the 'U'.
"""

import builtins
import json
import math
import sys
from pathlib import Path

import bpy

_open = builtins.open


def _open_without_u(file, mode="r", *args, **kwargs):
    return _open(file, mode.replace("U", ""), *args, **kwargs)


builtins.open = _open_without_u

# Our joint names -> the SMPL names motion.bvh uses (and Mixamo names for a --skeleton rig).
OURS = (
    "pelvis left_hip right_hip spine1 left_knee right_knee spine2 left_ankle right_ankle spine3 left_foot "
    "right_foot neck left_collar right_collar head left_shoulder right_shoulder left_elbow right_elbow "
    "left_wrist right_wrist"
).split()
SMPL_NAMES = (
    "Pelvis L_Hip R_Hip Spine1 L_Knee R_Knee Spine2 L_Ankle R_Ankle Spine3 L_Foot R_Foot Neck L_Collar "
    "R_Collar Head L_Shoulder R_Shoulder L_Elbow R_Elbow L_Wrist R_Wrist"
).split()
SMPL = dict(zip(OURS, SMPL_NAMES, strict=True))


def targets_of(control: Path) -> list[tuple[str, int, tuple[float, float, float]]]:
    spec = json.loads(control.read_text())
    out = []
    for target in spec["targets"]:
        if "frames" in target:
            pairs = zip(target["frames"], target["positions"], strict=True)
            out += [(target["joint"], f, tuple(p)) for f, p in pairs]
        else:
            out.append((target["joint"], target["frame"], tuple(target["position"])))
    return out


def main() -> None:
    args = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    folder = Path(args[0])
    report = json.loads((folder / "report.json").read_text())
    control = Path(args[1]) if len(args) > 1 else Path(report["control"])
    names = dict(zip(SMPL, report.get("skeleton") or SMPL.values(), strict=True))
    bpy.ops.object.select_all(action="SELECT")
    bpy.ops.object.delete()
    bpy.ops.import_anim.bvh(
        filepath=str(folder / "motion.bvh"),
        axis_forward="-Z",
        axis_up="Y",
        update_scene_fps=True,
        update_scene_duration=True,
        use_fps_scale=False,
    )
    armature = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    print(f"scene: {scene.render.fps} fps, frames {scene.frame_start}..{scene.frame_end}")
    errors = []
    for joint, frame, target in targets_of(control):
        scene.frame_set(scene.frame_start + frame)
        bone = armature.pose.bones[names[joint]]
        head = armature.matrix_world @ bone.head
        ours = (head.x, head.z, -head.y)
        error = math.dist(ours, target)
        errors.append(error)
        print(
            f"{joint:>12} frame {frame:3d}: blender {tuple(round(v, 4) for v in ours)} "
            f"target {tuple(round(v, 4) for v in target)} error {error * 100:.2f} cm"
        )
    mean, worst = sum(errors) / len(errors) * 100, max(errors) * 100
    print(
        f"{len(errors)} targets: mean {mean:.2f} cm, max {worst:.2f} cm; report.json (joints.npy): "
        f"mean {report['control_error']['mean_cm']:.2f} cm, max {report['control_error']['max_cm']:.2f} cm"
    )


main()
