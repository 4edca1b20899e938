"""The Blender side of importing: the canonical rig's armature, its action, retargeting onto an armature,
and reading a rig's pose back into a motion. The maths is in `posing.py` (no bpy); this module only creates
bones and F-curves and reads matrices.
"""

from __future__ import annotations

import bpy

from . import geometry as g
from . import names, posing
from .motion import Motion

RIG_TAG = "maskcontrol_rig"  # custom property on the canonical rigs the add-on made
OFFSETS_KEY = "maskcontrol_offsets"
FPS = 20


class RigError(ValueError):
    """An armature the add-on cannot pose, said on one line."""


# ------------------------------------------------------------------------------------------- reading


def rest_bones(obj: bpy.types.Object) -> list[posing.RestBone]:
    """The armature's bones, parents first, with their rest orientation and head (armature space)."""
    bones = obj.data.bones
    order: list[bpy.types.Bone] = []
    stack = [b for b in bones if b.parent is None][::-1]
    while stack:
        bone = stack.pop()
        order.append(bone)
        stack.extend(list(bone.children)[::-1])
    index = {bone.name: i for i, bone in enumerate(order)}
    out = []
    for bone in order:
        q = bone.matrix_local.to_quaternion().normalized()
        out.append(
            posing.RestBone(
                bone.name,
                index[bone.parent.name] if bone.parent is not None else -1,
                (q.w, q.x, q.y, q.z),
                tuple(bone.head_local),
            )
        )
    return out


def object_transform(obj: bpy.types.Object) -> tuple[g.Mat3, g.Vec]:
    m = obj.matrix_world
    return tuple(tuple(float(m[i][j]) for j in range(3)) for i in range(3)), tuple(m.translation)


def is_canonical_rig(obj) -> bool:
    return obj is not None and obj.type == "ARMATURE" and bool(obj.get(RIG_TAG))


# ------------------------------------------------------------------------------------------- writing


def _ensure_object_mode(context) -> None:
    if context.mode != "OBJECT" and context.view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")


def build_canonical_rig(context, motion: Motion, name: str = "MaskControl") -> bpy.types.Object:
    """A new armature object for the canonical rig of `motion` (the server's offsets and rig names), at the
    world origin, in the scene's active collection."""
    _ensure_object_mode(context)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    (context.collection or context.scene.collection).objects.link(obj)
    obj[RIG_TAG] = 1
    obj[OFFSETS_KEY] = [c for offset in motion.offsets for c in offset]
    try:
        data.display_type = "STICK"
    except (AttributeError, TypeError):
        pass
    obj.show_in_front = True
    for other in context.view_layer.objects.selected:
        other.select_set(False)
    context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        made = {}
        for spec in posing.canonical_layout(motion):
            bone = data.edit_bones.new(spec.name)
            bone.head, bone.tail, bone.roll = spec.head, spec.tail, 0.0
            bone.use_connect = False
            if spec.parent is not None:
                bone.parent = made[spec.parent]
            made[spec.name] = bone
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def rig_matches(obj, motion: Motion) -> bool:
    """Whether a canonical rig made earlier has this motion's bones and offsets (then it is reused)."""
    if not is_canonical_rig(obj):
        return False
    stored = list(obj.get(OFFSETS_KEY, []))
    wanted = [c for offset in motion.offsets for c in offset]
    bone_names = [b.name for b in obj.data.bones]
    return (
        len(stored) == len(wanted)
        and all(abs(a - b) < 1e-6 for a, b in zip(stored, wanted, strict=True))
        and sorted(bone_names) == sorted(motion.rig_joint_names)
    )


def canonical_bones(obj, motion: Motion) -> list[posing.RestBone]:
    """The rig's bones in our joint order (the order `posing.canonical_channels` wants)."""
    by_name = {b.name: b for b in rest_bones(obj)}
    return [by_name[name] for name in motion.rig_joint_names]


def _fcurve(action, obj, path: str, index: int, group: str):
    if hasattr(action, "fcurve_ensure_for_datablock"):  # Blender 4.4+: layered actions
        return action.fcurve_ensure_for_datablock(obj, path, index=index, group_name=group)
    return action.fcurves.new(path, index=index, action_group=group)


def _set_keys(fcurve, frames: list[float], values: list[float]) -> None:
    points = fcurve.keyframe_points
    points.add(len(frames))
    flat = [v for pair in zip(frames, values, strict=True) for v in pair]
    points.foreach_set("co", flat)
    try:
        points.foreach_set("interpolation", [1] * len(frames))  # LINEAR (enum index)
    except (TypeError, AttributeError, RuntimeError):
        for point in points:
            point.interpolation = "LINEAR"
    fcurve.update()


def write_action(
    obj, channels: posing.Channels, *, frame_start: int, name: str, reset_pose: bool = False
) -> bpy.types.Action:
    """A new action on `obj` with one key per frame (frame_start + t) of each channel; the action keeps a
    fake user, so earlier results stay in the file. `reset_pose`: every pose bone at rest first (bones
    without keys then show their rest pose)."""
    if reset_pose:
        for pose_bone in obj.pose.bones:
            pose_bone.location = (0.0, 0.0, 0.0)
            pose_bone.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pose_bone.rotation_euler = (0.0, 0.0, 0.0)
            pose_bone.rotation_axis_angle = (0.0, 0.0, 1.0, 0.0)
            pose_bone.scale = (1.0, 1.0, 1.0)
    if obj.animation_data is None:
        obj.animation_data_create()
    previous = obj.animation_data.action
    if previous is not None:
        previous.use_fake_user = True  # replaced, not lost when the file is saved
    action = bpy.data.actions.new(name)
    action.use_fake_user = True
    obj.animation_data.action = action
    for bone_name, quats in channels.rotations.items():
        pose_bone = obj.pose.bones[bone_name]
        pose_bone.rotation_mode = "QUATERNION"
        path = pose_bone.path_from_id("rotation_quaternion")
        frames = [float(frame_start + t) for t in range(len(quats))]
        for i in range(4):
            _set_keys(_fcurve(action, obj, path, i, bone_name), frames, [q[i] for q in quats])
    for bone_name, locations in channels.locations.items():
        path = obj.pose.bones[bone_name].path_from_id("location")
        frames = [float(frame_start + t) for t in range(len(locations))]
        for i in range(3):
            _set_keys(_fcurve(action, obj, path, i, bone_name), frames, [p[i] for p in locations])
    return action


def action_name(motion: Motion, seed: int, suffix: str = "") -> str:
    text = " ".join(motion.text.split())[:40] or "motion"
    return f"MC {text} s{seed}{suffix}"


def import_motion(context, motion: Motion, *, seed: int, frame_start: int, reuse=None) -> bpy.types.Object:
    """The motion as an action on the canonical rig (`reuse` when it matches, else a new one)."""
    obj = reuse if reuse is not None and rig_matches(reuse, motion) else build_canonical_rig(context, motion)
    channels = posing.canonical_channels(motion, canonical_bones(obj, motion))
    write_action(obj, channels, frame_start=frame_start, name=action_name(motion, seed))
    obj["maskcontrol_text"] = motion.text
    obj["maskcontrol_seed"] = int(seed)
    obj["maskcontrol_frame_start"] = int(frame_start)
    obj["maskcontrol_frames"] = motion.frames
    return obj


def retarget(
    context, motion: Motion, target, *, frame_start: int, seed: int
) -> tuple[bpy.types.Action, list[str]]:
    """Key `target` (an armature with SMPL or Mixamo bone names) to follow the motion: a new action, the
    pose reset first (`posing.retarget_channels`); returns the action and notes for the panel."""
    if target is None or target.type != "ARMATURE":
        raise RigError("choose an armature to retarget onto")
    if is_canonical_rig(target):
        raise RigError(f"{target.name!r} is a MaskControl rig: choose your character's armature")
    bones = rest_bones(target)
    mapping = names.bone_map(b.name for b in bones)
    if not mapping:
        raise RigError(
            f"armature {target.name!r} has neither SMPL bone names (Pelvis, L_Hip, ...) nor Mixamo ones "
            "(Hips, LeftUpLeg, ..., or mixamorig:Hips)"
        )
    linear, translation = object_transform(target)
    try:
        channels = posing.retarget_channels(
            motion, bones, mapping, object_linear=linear, object_translation=translation
        )
    except ValueError as error:
        raise RigError(f"armature {target.name!r}: {error}") from None
    _ensure_object_mode(context)
    action = write_action(
        target,
        channels,
        frame_start=frame_start,
        name=action_name(motion, seed, " " + target.name),
        reset_pose=True,
    )
    return action, channels.notes


def motion_from_rig(context, obj) -> Motion:
    """The motion a canonical rig shows now (its action, sampled frame by frame), so a rig made earlier,
    or edited by hand, can be retargeted: world rotations from the pose bones, offsets from the rest."""
    if not is_canonical_rig(obj):
        raise RigError("select a MaskControl rig (made by Generate) to retarget from")
    bones_by_name = {b.name: b for b in obj.data.bones}
    rig_names = [b.name for b in obj.data.bones]
    mapping = names.bone_map(rig_names)
    by_joint = {joint: bone for bone, joint in mapping.items()}
    if len(by_joint) != names.NUM_JOINTS:
        raise RigError(f"{obj.name!r} is not a complete MaskControl rig")
    ordered = [by_joint[j] for j in names.JOINT_NAMES]
    linear, translation = object_transform(obj)
    rotation = g.mat3_to_quat(g.orthonormal(linear))
    heads = [
        g.blender_to_ours(g.add(g.mat3_vec(linear, tuple(bones_by_name[n].head_local)), translation))
        for n in ordered
    ]
    offsets = [(0.0, 0.0, 0.0)] + [
        g.sub(heads[j], heads[names.PARENTS[j]]) for j in range(1, names.NUM_JOINTS)
    ]
    frame_start = int(obj.get("maskcontrol_frame_start", context.scene.frame_start))
    frames = int(obj.get("maskcontrol_frames", context.scene.frame_end - frame_start + 1))
    scene = context.scene
    current = scene.frame_current
    root, rotations, positions = [], [], []
    try:
        for t in range(frames):
            scene.frame_set(frame_start + t)
            world = []
            joints = []
            for name in ordered:
                pose_bone = obj.pose.bones[name]
                q = pose_bone.matrix.to_quaternion().normalized()
                rest = bones_by_name[name].matrix_local.to_quaternion().normalized()
                delta = g.quat_mul((q.w, q.x, q.y, q.z), g.quat_conj((rest.w, rest.x, rest.y, rest.z)))
                pose = g.quat_mul(rotation, g.quat_mul(delta, g.quat_conj(rotation)))
                world.append(g.quat_blender_to_ours(pose))
                head = g.add(g.mat3_vec(linear, tuple(pose_bone.head)), translation)
                joints.append(g.blender_to_ours(head))
            local = [world[0]] + [
                g.quat_normalized(g.quat_mul(g.quat_conj(world[names.PARENTS[j]]), world[j]))
                for j in range(1, names.NUM_JOINTS)
            ]
            rotations.append(local)
            positions.append(joints)
            root.append(joints[0])
    finally:
        scene.frame_set(current)
    return Motion(
        fps=float(FPS),
        joint_names=list(names.JOINT_NAMES),
        rig_joint_names=ordered,
        parents=list(names.PARENTS),
        offsets=offsets,
        root=root,
        rotations=rotations,
        positions=positions,
        text=str(obj.get("maskcontrol_text", obj.name)),
    )
