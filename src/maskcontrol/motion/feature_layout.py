"""The layout of the HumanML3D 263-d motion feature vector (no torch: configs and checks import it cheaply).

Per feature frame t (of T-1 for T joint frames), J = 22:
  [0]        root angular velocity about Y (half-angle of the yaw change t -> t+1)
  [1:3]      root linear velocity (x, z) in the root's facing frame
  [3]        root height
  [4:67]     ric: joints 1..21 relative to the root in XZ, rotated to face +Z
  [67:193]   local rotations of joints 1..21, continuous 6D
  [193:259]  velocities of all 22 joints in the root's facing frame
  [259:263]  foot contacts [left ankle, left foot, right ankle, right foot]
"""

from maskcontrol.motion import skeleton as sk

FEATURE_DIM = 263
ROOT_ROT_VEL = slice(0, 1)
ROOT_LIN_VEL = slice(1, 3)
ROOT_HEIGHT = slice(3, 4)
ROOT = slice(ROOT_ROT_VEL.start, ROOT_HEIGHT.stop)  # 0:4, the root's three channels together
RIC = slice(4, 4 + (sk.NUM_JOINTS - 1) * 3)  # 4:67
ROT6D = slice(RIC.stop, RIC.stop + (sk.NUM_JOINTS - 1) * 6)  # 67:193
LOCAL_VEL = slice(ROT6D.stop, ROT6D.stop + sk.NUM_JOINTS * 3)  # 193:259
FOOT_CONTACT = slice(LOCAL_VEL.stop, LOCAL_VEL.stop + 4)  # 259:263
assert FOOT_CONTACT.stop == FEATURE_DIM
