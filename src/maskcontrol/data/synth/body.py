"""Body assembly: joint positions from a program's timeline of channels.

Forward kinematics over PARENTS (the arms follow the spine) builds pelvis, spine, head, collars and shoulders;
analytic two-bone IK solves hip-knee-ankle (knees bend forward, toward the foot) and shoulder-elbow-wrist (to
hand targets); the toe (HumanML3D 'foot' joint) is rigid with the ankle. The pelvis is lowered wherever a leg
could not reach its planted foot, so legs never over-stretch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter1d

from maskcontrol.data.synth.curves import smoothstep
from maskcontrol.data.synth.feet import FootTrack, Path2D
from maskcontrol.data.synth.programs import Style
from maskcontrol.data.synth.rig import (
    ARM_REACH,
    FOOT_TOE,
    FOREARM,
    LEFT,
    LEG_REACH,
    REST_OFFSETS,
    RIGHT,
    SHIN,
    SIDES,
    THIGH,
    UPPER_ARM,
    hanging_arm_pose,
    heading_forward,
    heading_left,
    joint_rotation,
    rot_x,
    rot_y,
    rot_z,
    rotate,
    rotate_foot,
    two_bone_ik,
)
from maskcontrol.motion import skeleton as sk


@dataclass
class Timeline:
    """All channels of a program over its internal timeline (N frames, with pre- and post-roll)."""

    path: Path2D
    height: np.ndarray  # (N,) desired pelvis height before gait bob and reach limits
    offset: np.ndarray  # (N, 2)
    tilt: np.ndarray  # (N, 3)
    torso: np.ndarray  # (N, 3)
    head: np.ndarray  # (N, 3)
    natural: np.ndarray  # (N, 2)
    hands: np.ndarray  # (N, 2, 3)
    poles: np.ndarray  # (N, 2, 3)
    follow: np.ndarray  # (N,)
    arm_amp: np.ndarray  # (N,) gait arm swing amplitude (rad)
    arm_elbow: np.ndarray  # (N,) elbow flexion of swinging arms (rad)
    bob: np.ndarray  # (N,) gait pelvis bob (m)
    sway: np.ndarray  # (N,) gait lateral sway amplitude (m)
    feet: tuple[FootTrack, FootTrack]


def _limit_pelvis_height(
    desired: np.ndarray, pelvis_xz: np.ndarray, pelvis_rot: np.ndarray, feet: tuple[FootTrack, FootTrack]
) -> np.ndarray:
    """Lower the pelvis (N,) wherever a leg could not reach its planted foot (smoothly).

    A foot in the air constrains the pelvis less and less over its first and last frames of swing (it is
    raised toward the hip instead, see `_reachable_swing`)."""
    limit = np.full_like(desired, np.inf)
    for foot, hip in ((LEFT, sk.LEFT_HIP), (RIGHT, sk.RIGHT_HIP)):
        hip_offset = rotate(pelvis_rot, REST_OFFSETS[hip])  # (N, 3)
        ankle = feet[foot].ankle
        horizontal = np.hypot(
            pelvis_xz[:, 0] + hip_offset[:, 0] - ankle[:, 0], pelvis_xz[:, 1] + hip_offset[:, 2] - ankle[:, 2]
        )
        vertical = np.sqrt(np.maximum(LEG_REACH[foot] ** 2 - horizontal**2, 0.0))
        into_swing = distance_transform_edt(feet[foot].airborne)  # (N,) frames to the nearest planted frame
        relax = 2.0 * smoothstep(into_swing / 3.0)
        limit = np.minimum(limit, ankle[:, 1] - hip_offset[:, 1] + vertical - 0.004 + relax)
    height = np.minimum(desired, limit)
    height = gaussian_filter1d(height, 1.2, mode="nearest")
    return np.minimum(height, limit + 0.003)


def _reachable_swing(hip: np.ndarray, track: FootTrack, reach: float) -> np.ndarray:
    """Ankle targets (N, 3): an airborne foot out of reach behind the hip is raised until the leg reaches it.

    Behind the hip the knee folds (a heel kick); the horizontal offset is kept up to 0.97 of the reach. A foot
    out of reach ahead is left to the IK, which stretches the leg toward it (reaching for the next step).
    """
    target = track.ankle.copy()
    delta = target - hip
    behind = delta[:, 0] * np.sin(track.yaw) + delta[:, 2] * np.cos(track.yaw) < 0
    far = track.airborne & behind & (np.linalg.norm(delta, axis=-1) > reach)
    if not far.any():
        return target
    horizontal = np.hypot(delta[:, 0], delta[:, 2])
    scale = np.minimum(1.0, 0.97 * reach / np.maximum(horizontal, 1e-9))
    raised = hip + np.stack([delta[:, 0] * scale, np.zeros_like(scale), delta[:, 2] * scale], -1)
    raised[:, 1] = hip[:, 1] - np.sqrt(np.maximum(reach**2 - (horizontal * scale) ** 2, 0.0))
    target[far] = raised[far]
    return target


def assemble_body(timeline: Timeline, style: Style) -> np.ndarray:
    """Joint positions (N, 22, 3) from the timeline's channels."""
    path, feet = timeline.path, timeline.feet
    heading = path.heading
    count = len(heading)
    forward, leftward = heading_forward(heading), heading_left(heading)  # (N, 2)

    # Gait-coupled signals: which foot is ahead, which foot carries the weight.
    ahead = np.sum((feet[LEFT].ankle[:, [0, 2]] - feet[RIGHT].ankle[:, [0, 2]]) * forward, -1)
    stride = np.tanh(ahead / 0.4)  # (N,) +1: left foot ahead
    weight = gaussian_filter1d(feet[RIGHT].airborne.astype(np.float64) - feet[LEFT].airborne, 2.0)
    pelvis_twist = -0.09 * stride * np.clip(timeline.arm_amp / 0.4, 0.0, 1.5)
    chest_twist = 0.07 * stride * np.clip(timeline.arm_amp / 0.4, 0.0, 1.5)

    lateral = timeline.offset[:, 0] + timeline.sway * weight
    pelvis_xz = path.xz + leftward * lateral[:, None] + forward * timeline.offset[:, 1:2]
    tilt = timeline.tilt
    pelvis_yaw = heading + tilt[:, 2] + pelvis_twist
    pelvis_rot = rot_y(pelvis_yaw) @ rot_x(tilt[:, 0]) @ rot_z(-(tilt[:, 1] - 0.04 * weight))
    height = _limit_pelvis_height(timeline.height + timeline.bob, pelvis_xz, pelvis_rot, feet)
    pelvis = np.stack([pelvis_xz[:, 0], height, pelvis_xz[:, 1]], -1)

    joints = np.zeros((count, sk.NUM_JOINTS, 3))
    world_rot: dict[int, np.ndarray] = {sk.PELVIS: pelvis_rot}
    joints[:, sk.PELVIS] = pelvis

    def place(joint: int, local: np.ndarray | None = None) -> None:
        parent = sk.PARENTS[joint]
        joints[:, joint] = joints[:, parent] + rotate(world_rot[parent], REST_OFFSETS[joint])
        if local is not None:
            world_rot[joint] = world_rot[parent] @ local

    torso = timeline.torso.copy()
    torso[:, 2] = torso[:, 2] - pelvis_twist + chest_twist - tilt[:, 2]  # the chest keeps facing the heading
    for joint, share in ((sk.SPINE1, 0.35), (sk.SPINE2, 0.35), (sk.SPINE3, 0.3)):
        place(joint, joint_rotation(share * torso[:, 0], share * torso[:, 1], share * torso[:, 2]))
    head = timeline.head
    place(sk.NECK, joint_rotation(0.5 * head[:, 0], 0.5 * head[:, 1], 0.5 * head[:, 2]))
    place(sk.HEAD)

    hands = timeline.hands.copy()
    poles = timeline.poles.copy()
    # Relaxed / gait arms: swing opposite to the legs.
    for arm in (LEFT, RIGHT):
        swing = -SIDES[arm] * stride * timeline.arm_amp * style.arm_swing
        elbow = timeline.arm_elbow + 0.25 * np.maximum(swing, 0.0)
        natural_hand, natural_pole = hanging_arm_pose(swing, style.arm_out, elbow, arm)
        w = timeline.natural[:, arm : arm + 1]
        hands[:, arm] = w * natural_hand + (1 - w) * hands[:, arm]
        poles[:, arm] = w * natural_pole + (1 - w) * poles[:, arm]
    # Collars lift a little when a hand goes above the shoulder.
    for arm, collar in ((LEFT, sk.LEFT_COLLAR), (RIGHT, sk.RIGHT_COLLAR)):
        lift = 0.3 * smoothstep((hands[:, arm, 1] + 0.05) / 0.5)
        place(collar, rot_z(SIDES[arm] * lift))
    place(sk.LEFT_SHOULDER)
    place(sk.RIGHT_SHOULDER)

    chest_pitch = tilt[:, 0] + torso[:, 0]
    chest_side = tilt[:, 1] + torso[:, 1]
    chest_yaw = heading + tilt[:, 2] + pelvis_twist + torso[:, 2]
    follow = timeline.follow
    arm_frame = rot_y(chest_yaw) @ rot_x(follow * chest_pitch) @ rot_z(-follow * chest_side)
    for arm, (shoulder, elbow, wrist) in enumerate(
        (
            (sk.LEFT_SHOULDER, sk.LEFT_ELBOW, sk.LEFT_WRIST),
            (sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW, sk.RIGHT_WRIST),
        )
    ):
        rel = hands[:, arm]
        length = np.linalg.norm(rel, axis=-1, keepdims=True)
        rel = rel * np.minimum(1.0, ARM_REACH[arm] / np.maximum(length, 1e-9))
        target = joints[:, shoulder] + rotate(arm_frame, rel)
        target[:, 1] = np.maximum(target[:, 1], 0.04)
        joints[:, elbow], joints[:, wrist] = two_bone_ik(
            joints[:, shoulder], target, rotate(arm_frame, poles[:, arm]), UPPER_ARM[arm], FOREARM[arm]
        )

    for foot, (hip, knee, ankle, toe) in enumerate(
        (
            (sk.LEFT_HIP, sk.LEFT_KNEE, sk.LEFT_ANKLE, sk.LEFT_FOOT),
            (sk.RIGHT_HIP, sk.RIGHT_KNEE, sk.RIGHT_ANKLE, sk.RIGHT_FOOT),
        )
    ):
        place(hip)
        track = feet[foot]
        target = _reachable_swing(joints[:, hip], track, LEG_REACH[foot])
        knee_pole = rotate(rot_y(track.yaw - SIDES[foot] * 0.1), np.array([0.0, 0.5, 1.0]))
        joints[:, knee], joints[:, ankle] = two_bone_ik(
            joints[:, hip], target, knee_pole, THIGH[foot], SHIN[foot]
        )
        joints[:, toe] = joints[:, ankle] + rotate_foot(track.yaw, track.pitch, FOOT_TOE[foot])
    return joints
