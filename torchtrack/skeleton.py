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

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from .errors import UserError, check_tensor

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
# JOINTS index order with every r_ joint and its l_ joint exchanged.
SIDE_SWAP: tuple[int, ...] = tuple(
    JOINT_INDEX["l_" + n[2:]] if n.startswith("r_") else
    JOINT_INDEX["r_" + n[2:]] if n.startswith("l_") else i for i, n in enumerate(JOINTS))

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


# Shortest image length (pixels) an annotated bone may have; shorter counts as zero length.
MIN_BONE_PX = 1.0


def _tree_levels(parents: Sequence[int]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Joints 1..J-1 ordered by depth in the tree, and the size of each depth level."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    order = tuple(sorted(range(1, len(parents)), key=lambda j: (depth[j], j)))
    sizes = tuple(depth.count(d) for d in range(1, max(depth) + 1))
    return order, sizes


LEVEL_ORDER, LEVEL_SIZES = _tree_levels(PARENTS)


@dataclass(frozen=True)
class FKResult:
    """Forward kinematics of a batch of poses (``*`` = any batch shape, e.g. ``(N,)``).

    Attributes:
        joints: ``(*, J, 3)`` joint positions, camera space, metres.
        rotations: ``(*, J, 3, 3)`` global rotation of each segment's frame, indexed by its child
            joint; index 0 is the root rotation. Maps the segment's local axes to camera axes.
    """

    joints: torch.Tensor
    rotations: torch.Tensor


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of Euler angles ``(z, y, x)``: ``R = Rz(z) @ Ry(y) @ Rx(x)``.

    Args:
        angles: ``(*, 3)`` radians, ordered ``(z, y, x)``.

    Returns:
        ``(*, 3, 3)`` rotation matrices.
    """
    check_tensor(angles, "angles", ["*", 3], finite=False)
    c, s = torch.cos(angles), torch.sin(angles)
    one, zero = torch.ones_like(c[..., 0]), torch.zeros_like(c[..., 0])
    cz, cy, cx = c.unbind(-1)
    sz, sy, sx = s.unbind(-1)
    shape = (*angles.shape[:-1], 3, 3)
    rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).reshape(shape)
    ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(shape)
    rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).reshape(shape)
    return rz @ ry @ rx


def segment_ik(bone: torch.Tensor, axis: int | torch.Tensor,
               sign: int | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Euler angles with no twist that turn a segment's rest direction onto ``bone``.

    In our y-down axes, with ``sg`` the rest sign and ``L = |bone|``:

    * axis y: ``bone = Rz(a) Rx(g) (0, sg L, 0)`` gives ``g = asin(sg dz / L)``,
      ``a = atan2(-sg dx, sg dy)``, angles ``(a, 0, g)``;
    * axis x: ``bone = Rz(a) Ry(b) (sg L, 0, 0)`` gives ``b = asin(-sg dz / L)``,
      ``a = atan2(sg dy, sg dx)``, angles ``(a, b, 0)``.

    The asin is evaluated as ``atan2(+-sg dz, hypot(dx, dy))``, the same angle, so that only the
    bone's direction matters and gradients stay finite for bones of any length.

    Args:
        bone: ``(*, 3)`` bone vectors in the parent segment's frame.
        axis: rest axis, ``0`` (x) or ``1`` (y): an int or a ``(*,)`` integer tensor.
        sign: rest sign, ``+1`` or ``-1``: an int or a ``(*,)`` tensor.

    Returns:
        ``(angles, R_local)``: ``(*, 3)`` radians ``(z, y, x)`` and ``(*, 3, 3)``.
    """
    check_tensor(bone, "bone", ["*", 3], finite=False)
    if isinstance(axis, int) and axis not in (0, 1):
        raise UserError(f"axis must be 0 (x) or 1 (y), got {axis}")
    if isinstance(axis, int):
        return _segment_ik_fixed(bone, axis, sign)
    axis = torch.as_tensor(axis, device=bone.device)
    sign = torch.as_tensor(sign, device=bone.device)
    dx, dy, dz = bone.unbind(-1)
    sdx, sdy, sdz = sign * dx, sign * dy, sign * dz
    planar = torch.hypot(dx, dy)
    zero = torch.zeros_like(dx)
    along_y = torch.stack([torch.atan2(-sdx, sdy), zero, torch.atan2(sdz, planar)], -1)
    along_x = torch.stack([torch.atan2(sdy, sdx), torch.atan2(-sdz, planar), zero], -1)
    angles = torch.where((axis == 1)[..., None], along_y, along_x)
    return angles, euler_to_matrix(angles)


def _segment_ik_fixed(bone: torch.Tensor, axis: int, sign: int | torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`segment_ik` for one rest axis (the tracker's hot path; ``sign`` an int or a
    tensor broadcasting with ``bone``'s leading dimensions): only that axis's branch, and ``R`` written out from the two non-zero angles' cos and sin. The
    written-out entries are the products that ``Rz @ Ry @ Rx`` forms with one angle 0 (every
    other term is an exact 0), so ``R`` is bit-identical to ``euler_to_matrix``'s."""
    dx, dy, dz = bone.unbind(-1)
    sdx, sdy, sdz = sign * dx, sign * dy, sign * dz
    planar = torch.hypot(dx, dy)
    zero = torch.zeros_like(dx)
    if axis == 1:                                     # angles (a, 0, g): R = Rz(a) Rx(g)
        a, g = torch.atan2(-sdx, sdy), torch.atan2(sdz, planar)
        angles = torch.stack([a, zero, g], -1)
        cz, sz, cx, sx = torch.cos(a), torch.sin(a), torch.cos(g), torch.sin(g)
        rows = [cz, -sz * cx, sz * sx, sz, cz * cx, -cz * sx, zero, sx, cx]
    else:                                             # angles (a, b, 0): R = Rz(a) Ry(b)
        a, b = torch.atan2(sdy, sdx), torch.atan2(-sdz, planar)
        angles = torch.stack([a, b, zero], -1)
        cz, sz, cy, sy = torch.cos(a), torch.sin(a), torch.cos(b), torch.sin(b)
        rows = [cz * cy, -sz, cz * sy, sz * cy, cz, sz * sy, -sy, zero, cy]
    return angles, torch.stack(rows, -1).reshape(*bone.shape[:-1], 3, 3)


def _forward_kinematics(angles: torch.Tensor, bone_lengths: torch.Tensor, root_pos: torch.Tensor,
                        root_rot: torch.Tensor | None, parents: torch.Tensor, order: torch.Tensor,
                        level_sizes: Sequence[int], rest_dirs: torch.Tensor) -> FKResult:
    """FK core; ``order``/``level_sizes`` from :func:`_tree_levels`, ``rest_dirs`` ``(S, 3)``."""
    bone_lengths = torch.as_tensor(bone_lengths, dtype=angles.dtype, device=angles.device)
    check_tensor(angles, "angles", ["*", S, 3], finite=False)
    check_tensor(bone_lengths, "bone_lengths", ["*", S], finite=False)
    check_tensor(root_pos, "root_pos", ["*", 3], finite=False)
    if root_rot is None:
        root_rot = torch.eye(3, dtype=angles.dtype, device=angles.device)
    check_tensor(root_rot, "root_rot", ["*", 3, 3], finite=False)
    try:
        batch = torch.broadcast_shapes(angles.shape[:-2], bone_lengths.shape[:-1],
                                       root_pos.shape[:-1], root_rot.shape[:-2])
    except RuntimeError as exc:
        raise UserError(f"angles, bone_lengths, root_pos and root_rot have batch shapes that do "
                        f"not broadcast: {exc}") from None
    r_local = euler_to_matrix(angles).expand(*batch, S, 3, 3)
    bones_local = (bone_lengths[..., None] * rest_dirs).expand(*batch, S, 3)  # (*, S, 3)
    rotations = root_rot[..., None, :, :].expand(*batch, J, 3, 3)
    joints = root_pos[..., None, :].expand(*batch, J, 3)
    dim = len(batch)
    start = 0
    for size in level_sizes:
        idx = order[start:start + size]
        start += size
        par, seg = parents[idx], idx - 1
        rot = rotations[..., par, :, :] @ r_local[..., seg, :, :]  # (*, n, 3, 3)
        pos = joints[..., par, :] + (rot @ bones_local[..., seg, :, None])[..., 0]
        rotations = rotations.index_copy(dim, idx, rot)
        joints = joints.index_copy(dim, idx, pos)
    return FKResult(joints=joints, rotations=rotations)


def _inverse_kinematics(joints: torch.Tensor, root_rot: torch.Tensor | None,
                        parents: torch.Tensor, order: torch.Tensor, level_sizes: Sequence[int],
                        rest_axis: torch.Tensor, rest_sign: torch.Tensor) -> torch.Tensor:
    """IK core; see :func:`inverse_kinematics`."""
    check_tensor(joints, "joints", ["*", J, 3], finite=False)
    if root_rot is None:
        root_rot = torch.eye(3, dtype=joints.dtype, device=joints.device)
    check_tensor(root_rot, "root_rot", ["*", 3, 3], finite=False)
    batch = torch.broadcast_shapes(joints.shape[:-2], root_rot.shape[:-2])
    joints = joints.expand(*batch, J, 3)
    rotations = root_rot[..., None, :, :].expand(*batch, J, 3, 3)
    angles = joints.new_zeros(*batch, S, 3)
    dim = len(batch)
    start = 0
    for size in level_sizes:
        idx = order[start:start + size]
        start += size
        par, seg = parents[idx], idx - 1
        rot_parent = rotations[..., par, :, :]  # (*, n, 3, 3)
        bone_cam = joints[..., idx, :] - joints[..., par, :]
        bone_parent = (rot_parent.transpose(-1, -2) @ bone_cam[..., None])[..., 0]
        ang, r_local = segment_ik(bone_parent, rest_axis[seg], rest_sign[seg])
        rotations = rotations.index_copy(dim, idx, rot_parent @ r_local)
        angles = angles.index_copy(dim, seg, ang)
    return angles


def _tree_tensors(device: torch.device) -> dict[str, torch.Tensor]:
    axis = torch.tensor(REST_AXIS, dtype=torch.long, device=device)
    sign = torch.tensor(REST_SIGN, dtype=torch.long, device=device)
    return {
        "parents": torch.tensor(PARENTS, dtype=torch.long, device=device),
        "order": torch.tensor(LEVEL_ORDER, dtype=torch.long, device=device),
        "rest_axis": axis,
        "rest_sign": sign,
        "rest_dirs": torch.nn.functional.one_hot(axis, 3) * sign[:, None],  # (S, 3) integers
    }


def forward_kinematics(angles: torch.Tensor, bone_lengths: torch.Tensor, root_pos: torch.Tensor,
                       root_rot: torch.Tensor | None = None) -> FKResult:
    """Joint positions and segment rotations of a batch of poses.

    ``R_global[j] = R_global[PARENTS[j]] @ R_local[j]`` and
    ``joint_j = joint_parent + R_global[j] @ (REST_SIGN * L * e_axis)``, looping over tree depth.

    Args:
        angles: ``(B, S, 3)`` Euler angles ``(z, y, x)``, radians, relative to the parent segment
            (any batch shape ``*`` in place of ``B``).
        bone_lengths: ``(S,)`` or ``(B, S)`` metres.
        root_pos: ``(B, 3)`` pelvis position, camera space, metres.
        root_rot: ``(B, 3, 3)`` root rotation, or ``None`` for the identity.

    Returns:
        :class:`FKResult` with ``joints`` ``(B, J, 3)`` and ``rotations`` ``(B, J, 3, 3)``.
    """
    t = _tree_tensors(angles.device)
    return _forward_kinematics(angles, bone_lengths, root_pos, root_rot, t["parents"], t["order"],
                               LEVEL_SIZES, t["rest_dirs"])


def inverse_kinematics(joints: torch.Tensor, root_rot: torch.Tensor | None = None) -> torch.Tensor:
    """No-twist Euler angles of a batch of poses: the exact inverse of FK for no-twist poses.

    Each bone vector is expressed in its parent segment's frame, then :func:`segment_ik`.

    Args:
        joints: ``(B, J, 3)`` camera space (any batch shape ``*`` in place of ``B``).
        root_rot: ``(B, 3, 3)`` root rotation, or ``None`` for the identity.

    Returns:
        ``(B, S, 3)`` angles ``(z, y, x)``, radians.
    """
    t = _tree_tensors(joints.device)
    return _inverse_kinematics(joints, root_rot, t["parents"], t["order"], LEVEL_SIZES,
                               t["rest_axis"], t["rest_sign"])


def bone_lengths_from_annotation(joints_uv: torch.Tensor | Sequence, height_m: float
                                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Bone lengths from the annotated rest pose (upright, facing the camera, one depth).

    ``s = height_m * (1 - ANKLE_HEIGHT_FRACTION) / |head - (r_ankle + l_ankle) / 2|_image`` and each
    length is ``s`` times the bone's image length.

    Args:
        joints_uv: ``(J, 2)`` pixels (a tensor keeps its dtype and device; anything else becomes
            float64 on the CPU).
        height_m: the subject's standing height, metres.

    Returns:
        ``(lengths, s)``: ``(S,)`` metres and the scale, a 0-d tensor in metres per pixel.
    """
    uv = joints_uv if isinstance(joints_uv, torch.Tensor) else torch.as_tensor(
        joints_uv, dtype=torch.float64)
    check_tensor(uv, "joints_uv", [J, 2])
    if not (isinstance(height_m, (int, float)) and math.isfinite(height_m) and height_m > 0):
        raise UserError(f"height_m must be a positive number of metres, got {height_m!r}")
    parents = torch.tensor(PARENTS[1:], device=uv.device)
    image_len = torch.linalg.vector_norm(uv[1:] - uv[parents], dim=-1)  # (S,)
    short = (image_len < MIN_BONE_PX).nonzero().flatten().tolist()
    if short:
        seg = short[0]
        child, parent = SEGMENTS[seg], JOINTS[PARENTS[seg + 1]]
        raise UserError(f"segment '{child}' ({parent} -> {child}) has zero length on the image: "
                        f"move {child} away from {parent}")
    ankles = 0.5 * (uv[JOINT_INDEX["r_ankle"]] + uv[JOINT_INDEX["l_ankle"]])
    body_px = torch.linalg.vector_norm(uv[JOINT_INDEX["head"]] - ankles)
    if float(body_px) < MIN_BONE_PX:
        raise UserError("the head top and the ankles are at the same pixel: fix the annotation")
    scale = height_m * (1.0 - ANKLE_HEIGHT_FRACTION) / body_px
    return scale * image_len, scale


def skeleton_urdf(bone_lengths: torch.Tensor | Sequence[float]) -> str:
    """A URDF of the same Euler chain, for pytorch-kinematics and robotics tools.

    Link ``pelvis`` is the root frame. Each segment ``seg`` hangs off its parent joint's link
    (a branch joint's children all hang off the parent segment's frame) through revolute joints
    ``{seg}_z``, ``{seg}_y``, ``{seg}_x`` (zero-length links ``{seg}_rz``, ``{seg}_ry``,
    ``{seg}_rx`` between), then a fixed joint ``{seg}_bone`` offsetting by the rest vector to link
    ``{seg}``, whose frame is the segment's frame moved to its child joint.

    Args:
        bone_lengths: ``(S,)`` metres.

    Returns:
        The URDF document as a string.
    """
    lengths = torch.as_tensor(bone_lengths, dtype=torch.float64).flatten().tolist()
    if len(lengths) != S or not all(math.isfinite(v) for v in lengths):
        raise UserError(f"bone_lengths must be {S} finite numbers, got {len(lengths)}")
    lines = ['<?xml version="1.0"?>', '<robot name="torchtrack_skeleton">', '  <link name="pelvis"/>']
    limit = f'<limit lower="{-math.pi:.17g}" upper="{math.pi:.17g}" effort="0" velocity="0"/>'
    for s, seg in enumerate(SEGMENTS):
        parent = JOINTS[PARENTS[s + 1]]
        offset = [0.0, 0.0, 0.0]
        offset[REST_AXIS[s]] = REST_SIGN[s] * lengths[s]
        chain = [(parent, f"{seg}_rz", "z", "0 0 1"), (f"{seg}_rz", f"{seg}_ry", "y", "0 1 0"),
                 (f"{seg}_ry", f"{seg}_rx", "x", "1 0 0")]
        for a, b, name, axis in chain:
            lines += [f'  <link name="{b}"/>',
                      f'  <joint name="{seg}_{name}" type="revolute"><parent link="{a}"/>'
                      f'<child link="{b}"/><origin xyz="0 0 0" rpy="0 0 0"/>'
                      f'<axis xyz="{axis}"/>{limit}</joint>']
        xyz = " ".join(f"{v:.17g}" for v in offset)
        lines += [f'  <link name="{seg}"/>',
                  f'  <joint name="{seg}_bone" type="fixed"><parent link="{seg}_rx"/>'
                  f'<child link="{seg}"/><origin xyz="{xyz}" rpy="0 0 0"/></joint>']
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


class SkeletonFK(nn.Module):
    """Forward and inverse kinematics of the 16-joint skeleton (see the module convention).

    Buffers: ``parents`` ``(J,)``, ``order`` ``(S,)`` joints by tree depth, ``rest_axis``,
    ``rest_sign`` ``(S,)`` (index tensors, not persistent) and ``rest_dirs`` ``(S, 3)`` integer
    unit vectors ``REST_SIGN * e_axis``.
    """

    def __init__(self) -> None:
        super().__init__()
        t = _tree_tensors(torch.device("cpu"))
        for name in ("parents", "order", "rest_axis", "rest_sign"):
            self.register_buffer(name, t[name], persistent=False)
        self.register_buffer("rest_dirs", t["rest_dirs"])
        self.level_sizes: tuple[int, ...] = LEVEL_SIZES

    def forward(self, angles: torch.Tensor, bone_lengths: torch.Tensor, root_pos: torch.Tensor,
                root_rot: torch.Tensor | None = None) -> FKResult:
        """``(B, S, 3)``, ``(S,)``/``(B, S)``, ``(B, 3)``, ``(B, 3, 3)``/None -> :class:`FKResult`."""
        return _forward_kinematics(angles, bone_lengths, root_pos, root_rot, self.parents,
                                   self.order, self.level_sizes, self.rest_dirs)

    def inverse(self, joints: torch.Tensor, root_rot: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, J, 3)`` joints, ``(B, 3, 3)``/None -> ``(B, S, 3)`` no-twist angles ``(z, y, x)``."""
        return _inverse_kinematics(joints, root_rot, self.parents, self.order, self.level_sizes,
                                   self.rest_axis, self.rest_sign)
