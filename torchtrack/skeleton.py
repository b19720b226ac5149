"""The 16-joint skeleton: joint order, tree, rest directions, proportions.

Convention (owned here, used everywhere):

* Joint order is ``JOINTS`` (INTERFACE.md); segment ``s`` is named by its child joint
  ``JOINTS[s + 1]`` and runs from ``PARENTS[s + 1]`` to that joint. ``S = 15`` segments.
* Camera / root axes: x right, y down, z forward (away from the camera), metres.
  In the rest pose the body faces the camera, so "up" is ``-y`` and the subject's right is ``-x``.
* Each segment's local frame has its origin at its parent joint. In the rest pose every local
  frame is aligned with the root frame. A segment's bone lies along ``REST_AXIS`` (0 = x,
  1 = y) with sign ``REST_SIGN``: ``bone_local = REST_SIGN * L * e_axis``.
* Euler angles are ``(z, y, x)`` in radians, and the local rotation is ``R = Rz(z) @ Ry(y) @ Rx(x)``
  (intrinsic z, then y, then x; BVH channel order ``Zrotation Yrotation Xrotation``). No twist
  about the bone's own axis: ``y = 0`` for segments along y, ``x = 0`` for segments along x.
  ``R_global[child] = R_global[parent segment] @ R_local[child]``; the root's rotation is the
  identity unless given.
"""
from __future__ import annotations

JOINTS: tuple[str, ...] = (
    "pelvis", "spine", "neck", "head",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_hip", "r_knee", "r_ankle",
    "l_hip", "l_knee", "l_ankle",
)
J = len(JOINTS)
SEGMENTS: tuple[str, ...] = JOINTS[1:]
S = len(SEGMENTS)
JOINT_INDEX = {name: i for i, name in enumerate(JOINTS)}

# Parent joint index of each joint (-1 for the root).
PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 0, 13, 14)

# Rest direction of each segment (index s = joint - 1), camera axes: axis 0 = x, 1 = y.
REST_AXIS: tuple[int, ...] = (1, 1, 1, 0, 1, 1, 0, 1, 1, 0, 1, 1, 0, 1, 1)
REST_SIGN: tuple[int, ...] = (-1, -1, -1, -1, 1, 1, 1, 1, 1, -1, 1, 1, 1, 1, 1)

# Body proportions as fractions of standing height H, from D. A. Winter, "Biomechanics and
# Motor Control of Human Movement" (4th ed., 2009), figure 4.1 (segment lengths):
# head top 1.000 H, shoulder (neck base) 0.818 H, chest 0.720 H, hip joint 0.530 H,
# knee 0.285 H, ankle 0.039 H, shoulder width 0.259 H, hip width 0.191 H,
# upper arm 0.186 H, forearm 0.146 H. The pelvis joint sits between the hips at hip height.
BONE_FRACTIONS: tuple[float, ...] = (
    0.190,  # spine: pelvis -> chest
    0.098,  # neck: chest -> neck base (shoulder level)
    0.182,  # head: neck base -> head top
    0.1295, 0.186, 0.146,  # right shoulder, upper arm, forearm
    0.1295, 0.186, 0.146,  # left
    0.0955, 0.245, 0.246,  # right hip, thigh, shank
    0.0955, 0.245, 0.246,  # left
)
# Default cardboard widths as fractions of H (rectangle across the bone; Winter's breadths,
# rounded); used when INIT.json gives no widths_px.
WIDTH_FRACTIONS: tuple[float, ...] = (
    0.160,  # spine (abdomen)
    0.180,  # neck segment (upper chest)
    0.110,  # head
    0.060, 0.055, 0.045,
    0.060, 0.055, 0.045,
    0.080, 0.085, 0.060,
    0.080, 0.085, 0.060,
)
# Height of the ankle joint above the ground, as a fraction of H (Winter).
ANKLE_HEIGHT_FRACTION = 0.039
DEFAULT_HEIGHT_M = 1.70

# Drawing colours (BGR) by side: the subject's right, left, and the centre line.
SIDE_OF_JOINT: tuple[str, ...] = tuple(
    "r" if n.startswith("r_") else "l" if n.startswith("l_") else "c" for n in JOINTS)
