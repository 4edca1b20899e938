"""Posing armatures with a motion, in Blender's terms but without bpy: the canonical rig's bones and keys,
retargeting onto another armature, and Blender's pose evaluation (to check both).

Blender's pose model, for a bone j with rest matrix (armature space) ``rest_j = (B_j, r_j)`` (orientation,
head) and key values ``basis_j`` (location ``l_j``, rotation ``q_j``):
``pose_j = pose_parent @ rest_parent^-1 @ rest_j @ basis_j``, so its head is
``h_j = h_p + P_p B_p^T (r_j + B_j l_j - r_p)`` and its orientation ``P_j = P_p B_p^T B_j q_j``.

The canonical rig (our 22 joints, the server's offsets) is built with each bone's head on its joint, in
Blender's axes (C: ours -> Blender, (x, y, z) -> (x, -z, y)), whatever orientation Blender gives the bones.
A joint's world rotation in our axes is G_j; the bone's key rotation is then
``q_j = B_j^T (C r_j C^T) B_j`` (r_j the local rotation of the server) and the root's location
``l_0 = B_0^T (C p_0 - r_0)``: the heads are exactly C p_j (`canonical_channels`).

Retargeting (`retarget_channels`) poses another armature whose bones are mapped to our joints
(`names.bone_map`): each mapped bone takes the canonical joint's world rotation relative to the rest pose,
corrected by the difference of the two rest poses (so an A-pose rig follows a T-pose motion), ``W_b =
Gb_j Q_j^-1 W0_b`` (W0_b the bone's rest world orientation, Gb_j = C G_j C^T, Q_j the rotation from the
canonical rest direction of joint j's bone to the target's); unmapped bones keep their rest pose (basis
identity) and follow their parents. The root bone's head follows the canonical pelvis scaled by the ratio of
the leg lengths (world space, as the targets were).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from . import geometry as g
from .motion import END_SITES, PRIMARY_CHILD, Motion, forward_kinematics, leg_length, rest_positions
from .names import JOINT_IDS, JOINT_NAMES, NUM_JOINTS, PARENTS

CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c in range(NUM_JOINTS) if PARENTS[c] == j) for j in range(NUM_JOINTS)
)
MIN_BONE_LENGTH = 0.02  # metres; Blender drops zero-length bones


@dataclass(frozen=True)
class BoneSpec:
    """A bone to create in edit mode (armature space, Blender axes)."""

    name: str
    parent: str | None
    head: g.Vec
    tail: g.Vec


@dataclass(frozen=True)
class RestBone:
    """A bone of an existing armature as Blender has it: its parent's index in the list (-1: none), its rest
    orientation (quaternion of ``bone.matrix_local``'s rotation, armature space) and head."""

    name: str
    parent: int
    rest: g.Quat
    head: g.Vec


@dataclass
class Channels:
    """Per-frame key values: {bone name: rotations (T,)} and {bone name: locations (T,)}."""

    rotations: dict[str, list[g.Quat]] = field(default_factory=dict)
    locations: dict[str, list[g.Vec]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # what the panel should say (missing joints, scale)


def primary_child(joint: int) -> int | None:
    children = CHILDREN[joint]
    if not children:
        return None
    if len(children) == 1:
        return children[0]
    return JOINT_IDS[PRIMARY_CHILD[JOINT_NAMES[joint]]]


def standing_lift(offsets: Sequence[g.Vec]) -> float:
    """How far the rest pose's root is above its lowest joint (so the rest rig stands on the ground)."""
    return -min(p[1] for p in rest_positions(list(offsets)))


def canonical_layout(motion: Motion) -> list[BoneSpec]:
    """The canonical rig's bones: heads on the rest joints (standing on the ground), tails at the primary
    child or the End Site, names the server's rig names; Blender axes, the armature at the origin."""
    rest = rest_positions(motion.offsets)
    lift = (0.0, standing_lift(motion.offsets), 0.0)
    specs = []
    for j in range(NUM_JOINTS):
        head = g.add(rest[j], lift)
        child = primary_child(j)
        offset = motion.offsets[child] if child is not None else END_SITES[JOINT_NAMES[j]]
        if g.norm(offset) < MIN_BONE_LENGTH:
            offset = g.scale(g.normalized(offset), MIN_BONE_LENGTH) if g.norm(offset) > 1e-9 else (0, 0.05, 0)
        parent = PARENTS[j]
        specs.append(
            BoneSpec(
                motion.rig_joint_names[j],
                motion.rig_joint_names[parent] if parent >= 0 else None,
                g.ours_to_blender(head),
                g.ours_to_blender(g.add(head, offset)),
            )
        )
    return specs


def canonical_channels(motion: Motion, bones: Sequence[RestBone]) -> Channels:
    """Key values that pose the canonical rig (bones in our joint order, as Blender built them from
    `canonical_layout`) so that its heads are the motion's joints: q_j = B_j^T (C r_j C^T) B_j, the root's
    location B_0^T (C p_0 - r_0)."""
    if len(bones) != NUM_JOINTS:
        raise ValueError(f"the canonical rig has {NUM_JOINTS} bones, got {len(bones)}")
    out = Channels()
    for j, bone in enumerate(bones):
        rest = bone.rest
        inverse = g.quat_conj(rest)
        out.rotations[bone.name] = g.continuous(
            g.quat_mul(inverse, g.quat_mul(g.quat_ours_to_blender(motion.rotations[t][j]), rest))
            for t in range(motion.frames)
        )
    root = bones[0]
    out.locations[root.name] = [
        g.quat_rotate(g.quat_conj(root.rest), g.sub(g.ours_to_blender(p), root.head)) for p in motion.root
    ]
    return out


# --------------------------------------------------------------------------------------- retargeting


def _world_head(linear: g.Mat3, translation: g.Vec, head: g.Vec) -> g.Vec:
    return g.add(g.mat3_vec(linear, head), translation)


def _mapped_descendant(joint: int, mapped: set[int]) -> int | None:
    """The first mapped joint down the primary-child chain from `joint` (a bone skipped by the target)."""
    child = primary_child(joint)
    while child is not None and child not in mapped:
        child = primary_child(child)
    return child


def _lateral(pairs: Sequence[tuple[str, str]], positions: dict[int, g.Vec]) -> g.Vec | None:
    for left, right in pairs:
        a, b = JOINT_IDS[left], JOINT_IDS[right]
        if a in positions and b in positions:
            return g.sub(positions[a], positions[b])
    return None


LATERAL_PAIRS: dict[str, tuple[tuple[str, str], ...]] = {
    "pelvis": (("left_hip", "right_hip"),),
    "spine3": (("left_collar", "right_collar"), ("left_shoulder", "right_shoulder")),
}


def rest_corrections(motion: Motion, target_heads: dict[int, g.Vec]) -> dict[int, g.Quat]:
    """For each mapped joint, the world rotation Q_j from the canonical rest pose's bone to the target's
    (Blender axes): shortest arc between the bone directions (joint -> next mapped joint down the chain),
    with the hips' / shoulders' line fixing the twist of the pelvis and spine3; a joint with nothing mapped
    below it takes its parent's."""
    canonical = {j: g.ours_to_blender(p) for j, p in enumerate(rest_positions(motion.offsets))}
    mapped = set(target_heads)
    out: dict[int, g.Quat] = {}
    for j in range(NUM_JOINTS):
        if j not in mapped:
            continue
        child = _mapped_descendant(j, mapped)
        correction = None
        if child is not None:
            d = g.sub(canonical[child], canonical[j])
            e = g.sub(target_heads[child], target_heads[j])
            if g.norm(e) > 1e-9:
                pairs = LATERAL_PAIRS.get(JOINT_NAMES[j], ())
                lat_c, lat_t = _lateral(pairs, canonical), _lateral(pairs, target_heads)
                try:
                    if lat_c is not None and lat_t is not None:
                        frame_c, frame_t = g.frame_from(d, lat_c), g.frame_from(e, lat_t)
                        correction = g.mat3_to_quat(g.mat3_mul(frame_t, g.transpose(frame_c)))
                    else:
                        correction = g.quat_between(d, e)
                except ValueError:  # parallel lines: fall back on the bone alone
                    correction = g.quat_between(d, e)
        if correction is None:
            parent = PARENTS[j]
            while parent >= 0 and parent not in out:
                parent = PARENTS[parent]
            correction = out[parent] if parent >= 0 else g.IDENTITY_QUAT
        out[j] = correction
    return out


def retarget_channels(
    motion: Motion,
    bones: Sequence[RestBone],
    mapping: dict[str, str],
    *,
    object_linear: g.Mat3 = g.IDENTITY3,
    object_translation: g.Vec = (0.0, 0.0, 0.0),
) -> Channels:
    """Key values that make an armature (its bones, parents before children, and its object's world matrix:
    `object_linear` 3x3 with rotation and scale, `object_translation`) follow the motion; `mapping`:
    {bone name: our joint} (`names.bone_map`). Mapped bones get rotations, the pelvis bone a location."""
    index = {bone.name: i for i, bone in enumerate(bones)}
    joint_of = {index[name]: JOINT_IDS[joint] for name, joint in mapping.items() if name in index}
    if JOINT_IDS["pelvis"] not in joint_of.values():
        raise ValueError("the armature has no bone for the pelvis (Pelvis / Hips)")
    for i, bone in enumerate(bones):
        if bone.parent >= i:
            raise ValueError("the bones must come parents first")
    out = Channels()
    bone_of = {j: i for i, j in joint_of.items()}
    heads = {j: _world_head(object_linear, object_translation, bones[i].head) for j, i in bone_of.items()}
    corrections = rest_corrections(motion, heads)
    missing = [JOINT_NAMES[j] for j in range(NUM_JOINTS) if j not in bone_of]
    if missing:
        out.notes.append(f"no bone for {', '.join(missing)}: those joints stay in the rest pose")
    a = g.mat3_to_quat(g.orthonormal(object_linear))
    a_inv = g.quat_conj(a)
    linear_inv = g.mat3_inverse(object_linear)
    # the root's height: the leg length ratio (as maskcontrol's rig retargeting)
    legs = []
    for side in ("left", "right"):
        hip, knee, ankle = (JOINT_IDS[f"{side}_{n}"] for n in ("hip", "knee", "ankle"))
        if all(j in heads for j in (hip, knee, ankle)):
            legs.append(g.distance(heads[hip], heads[knee]) + g.distance(heads[knee], heads[ankle]))
    canonical_leg = leg_length(motion.offsets)
    ratio = (sum(legs) / len(legs)) / canonical_leg if legs and canonical_leg > 1e-6 else 1.0
    if not legs:
        out.notes.append("no hip, knee and ankle bones: the root moves at the canonical scale")
    _, world = forward_kinematics(motion)
    pelvis_bone = bone_of[JOINT_IDS["pelvis"]]
    names_ = [b.name for b in bones]
    rotations: dict[int, list[g.Quat]] = {i: [] for i in joint_of}
    locations: list[g.Vec] = []
    rest_world = {i: g.quat_mul(a, bones[i].rest) for i in joint_of}
    for t in range(motion.frames):
        pose: list[g.Quat] = []
        for i, bone in enumerate(bones):
            parent_pose = pose[bone.parent] if bone.parent >= 0 else None
            if i in joint_of:
                j = joint_of[i]
                delta = g.quat_mul(g.quat_ours_to_blender(world[t][j]), g.quat_conj(corrections[j]))
                armature = g.quat_normalized(g.quat_mul(a_inv, g.quat_mul(delta, rest_world[i])))
                if parent_pose is None:
                    basis = g.quat_mul(g.quat_conj(bone.rest), armature)
                else:
                    chain = g.quat_mul(bones[bone.parent].rest, g.quat_conj(parent_pose))
                    basis = g.quat_mul(g.quat_conj(bone.rest), g.quat_mul(chain, armature))
                rotations[i].append(g.quat_normalized(basis))
                pose.append(armature)
            else:
                if parent_pose is None:
                    pose.append(bone.rest)
                else:
                    chain = g.quat_mul(parent_pose, g.quat_conj(bones[bone.parent].rest))
                    pose.append(g.quat_normalized(g.quat_mul(chain, bone.rest)))
        target = g.scale(g.ours_to_blender(motion.root[t]), ratio)
        in_armature = g.mat3_vec(linear_inv, g.sub(target, object_translation))
        root = bones[pelvis_bone]
        locations.append(g.quat_rotate(g.quat_conj(root.rest), g.sub(in_armature, root.head)))
    for i, values in rotations.items():
        out.rotations[names_[i]] = g.continuous(values)
    out.locations[names_[pelvis_bone]] = locations
    out.notes.append(f"root scaled by {ratio:.3f} (leg length ratio)")
    return out


# ------------------------------------------------------------------------------------ pose evaluation


def pose_world(
    bones: Sequence[RestBone],
    channels: Channels,
    frame: int,
    *,
    object_linear: g.Mat3 = g.IDENTITY3,
    object_translation: g.Vec = (0.0, 0.0, 0.0),
) -> tuple[list[g.Vec], list[g.Quat]]:
    """World heads and armature-space orientations of the bones at `frame` of `channels`, by Blender's pose
    model (bones without keys at their rest basis): what Blender shows, computed here to test the keys."""
    heads: list[g.Vec] = []
    orientations: list[g.Quat] = []
    for bone in bones:
        q = channels.rotations.get(bone.name, [g.IDENTITY_QUAT] * (frame + 1))[frame]
        loc = channels.locations.get(bone.name, [(0.0, 0.0, 0.0)] * (frame + 1))[frame]
        local_head = g.add(bone.head, g.quat_rotate(bone.rest, loc))
        if bone.parent < 0:
            head, orientation = local_head, g.quat_mul(bone.rest, q)
        else:
            parent = bones[bone.parent]
            chain = g.quat_mul(orientations[bone.parent], g.quat_conj(parent.rest))
            head = g.add(heads[bone.parent], g.quat_rotate(chain, g.sub(local_head, parent.head)))
            orientation = g.quat_mul(chain, g.quat_mul(bone.rest, q))
        heads.append(head)
        orientations.append(g.quat_normalized(orientation))
    return [_world_head(object_linear, object_translation, h) for h in heads], orientations
