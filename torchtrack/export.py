"""BVH export of a results folder (``motion.bvh``).

Convention (owned here):

* **Axes.** The BVH world is the camera frame turned Y-up by a rotation of 180 degrees about x:
  ``(x, y, z)_bvh = (x, -y, -z)_cam``, so x is the image's right, y is up and z points from the
  subject towards the camera. A subject facing the camera faces **+Z** in the file; Blender's
  importer (forward -Z, up Y) turns that into Blender's **-Y**: the subject stands on Blender's
  Z up and looks out of the front view (numpad 1) at the viewer. With ``origin="floor"`` (the
  default) the world is then shifted so that the floor (the lowest ankle of the run, less the
  ankle height) is at y = 0 and the first frame's pelvis stands above the origin; with
  ``origin="camera"`` the camera centre stays the origin.
* **Units.** Offsets and positions in centimetres (``units="cm"``, the usual BVH unit) or metres.
  Rotations in degrees, channel order ``Zrotation Yrotation Xrotation`` (``R = Rz @ Ry @ Rx``,
  as in :mod:`torchtrack.skeleton`); a position channel replaces the joint's OFFSET (Blender's
  and most readers' reading).
* **Hierarchy.** The 16 joints by their names, ``pelvis`` the ROOT, in ``JOINTS`` order (which is
  a depth-first order of the tree), an ``End Site`` after each leaf (head, wrists, ankles).
  OFFSETs are the subject's bone lengths along the rest directions of ``skeleton.REST_AXIS``.
* **Branches.** In BVH all children of a joint hang off its one rotation; in our model the
  siblings at a branch (pelvis -> spine, r_hip, l_hip; neck -> head, r_shoulder, l_shoulder)
  each have their own rotation. Each BVH joint carries the global rotation of the segment
  leaving it towards its *lead* child (its first child: spine for the pelvis, head for the
  neck); the other children of a branch (r_hip, l_hip, r_shoulder, l_shoulder) carry position
  channels too, ``Xposition Yposition Zposition`` before the rotations, so that every joint
  position is reproduced exactly. Leaves carry zero rotations.
* **Rotations** are recovered from the 3D joints by the model's no-twist inverse kinematics
  (``y = 0`` for segments along y, ``x = 0`` for segments along x), so joints written by the
  tracker's forward kinematics give back the tracker's rotations, and each bone's direction is
  exact. A position round-trips exactly when the joint's distance to its parent equals the bone
  length in the file (as it does for the tracker's output).
* **Lost values** (NaN): a segment whose direction cannot be measured in a frame keeps its last
  measured rotation relative to its parent (the first measured one before it was ever seen);
  a lost pelvis keeps its last position. A frame with nothing measured holds the last pose.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from .errors import UserError
from .results import read_results
from .skeleton import (ANKLE_HEIGHT_FRACTION, JOINT_INDEX, JOINTS, PARENTS, REST_AXIS, REST_SIGN,
                       SEGMENTS, euler_to_matrix, segment_ik)

UNITS = {"cm": 100.0, "m": 1.0}
DEFAULT_FPS = 30.0
# Camera (x right, y down, z forward) to BVH Y-up: a rotation of 180 degrees about x.
CAM_TO_BVH = np.diag([1.0, -1.0, -1.0])

_CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(c for c in range(len(JOINTS)) if PARENTS[c] == j) for j in range(len(JOINTS)))
# The child whose segment a BVH joint's rotation carries (-1 for leaves).
LEAD_CHILD: tuple[int, ...] = tuple(c[0] if c else -1 for c in _CHILDREN)
# Joints that need position channels: children of a branch other than its lead child.
POSITION_JOINTS: tuple[int, ...] = tuple(
    j for j in range(1, len(JOINTS)) if LEAD_CHILD[PARENTS[j]] != j)
ROT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")
POS_CHANNELS = ("Xposition", "Yposition", "Zposition")


def rest_directions() -> np.ndarray:
    """``(S, 3)`` unit rest direction of each segment, camera axes (``REST_SIGN * e_axis``)."""
    d = np.zeros((len(SEGMENTS), 3))
    d[np.arange(len(SEGMENTS)), REST_AXIS] = REST_SIGN
    return d


def matrix_to_euler_zyx(rot: np.ndarray) -> np.ndarray:
    """``(*, 3, 3)`` rotations to ``(*, 3)`` angles (z, y, x) in radians, ``R = Rz @ Ry @ Rx``.

    At gimbal lock (``|y| = 90`` degrees) z is set to 0 and x takes the whole turn.
    """
    rot = np.asarray(rot, dtype=np.float64)
    sy = np.clip(-rot[..., 2, 0], -1.0, 1.0)
    y = np.arcsin(sy)
    cy = np.hypot(rot[..., 2, 1], rot[..., 2, 2])
    ok = cy > 1e-9
    z = np.where(ok, np.arctan2(rot[..., 1, 0], rot[..., 0, 0]), 0.0)
    x = np.where(ok, np.arctan2(rot[..., 2, 1], rot[..., 2, 2]),
                 np.arctan2(-rot[..., 1, 2], rot[..., 1, 1]))
    return np.stack([z, y, x], -1)


def _fill_along_frames(x: np.ndarray, default: float = 0.0) -> np.ndarray:
    """Hold the last finite value of each column (first axis = frames); before the first
    finite value use that first one; a column never finite becomes ``default``."""
    x = np.array(x, dtype=np.float64)
    flat = x.reshape(len(x), -1)                                         # (F, C)
    ok = np.isfinite(flat)
    idx = np.where(ok, np.arange(len(flat))[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)                          # last finite so far
    idx = np.where(idx < 0, np.argmax(ok, axis=0), idx)                  # none yet: first
    out = flat[idx, np.arange(flat.shape[1])]
    out[:, ~ok.any(0)] = default
    return out.reshape(x.shape)


def inverse_kinematics(joints_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """No-twist inverse kinematics of camera-space joints, with lost values held.

    Args:
        joints_cam: ``(F, J, 3)`` camera metres; NaN marks a lost joint.

    Returns:
        ``angles (F, S, 3)`` each segment's (z, y, x) radians relative to its parent, and
        ``rot_global (F, J, 3, 3)`` (the pelvis's is the identity), both with lost values
        held as the module's convention says.
    """
    p = np.asarray(joints_cam, dtype=np.float64)
    n = len(p)
    angles = np.zeros((n, len(SEGMENTS), 3))
    rot = np.broadcast_to(np.eye(3), (n, len(JOINTS), 3, 3)).copy()
    for j in range(1, len(JOINTS)):                     # parents before children
        s, parent = j - 1, PARENTS[j]
        bone = p[:, j] - p[:, parent]                                    # (F, 3) camera
        with np.errstate(invalid="ignore", divide="ignore"):
            d = bone / np.linalg.norm(bone, axis=-1, keepdims=True)
        d = np.einsum("fba,fb->fa", rot[:, parent], d)                   # parent frame
        a = segment_ik(torch.from_numpy(d), REST_AXIS[s], REST_SIGN[s])[0].numpy()
        a[~np.isfinite(d).all(-1)] = np.nan
        angles[:, s] = _fill_along_frames(a)
        rot[:, j] = rot[:, parent] @ euler_to_matrix(torch.from_numpy(angles[:, s])).numpy()
    return angles, rot


def forward_kinematics(rot_global: np.ndarray, bone_lengths: np.ndarray,
                       root_cam: np.ndarray) -> np.ndarray:
    """Joints ``(F, J, 3)`` from global rotations ``(F, J, 3, 3)``, lengths ``(S,)`` metres and
    the pelvis ``(F, 3)``, camera axes (a plain per-joint loop; numpy)."""
    rest = rest_directions() * np.asarray(bone_lengths, dtype=np.float64)[:, None]   # (S, 3)
    out = np.zeros(rot_global.shape[:2] + (3,))
    out[:, 0] = root_cam
    for j in range(1, len(JOINTS)):
        out[:, j] = out[:, PARENTS[j]] + rot_global[:, j] @ rest[j - 1]
    return out


def measured_bone_lengths(joints_cam: np.ndarray) -> np.ndarray:
    """``(S,)`` median length of each segment over the frames where both ends are known."""
    p = np.asarray(joints_cam, dtype=np.float64)
    lengths = np.linalg.norm(p[:, 1:] - p[:, list(PARENTS[1:])], axis=-1)   # (F, S)
    known = np.isfinite(lengths).any(0)
    if not known.all():
        missing = [SEGMENTS[s] for s in np.flatnonzero(~known)]
        raise UserError(f"joints3d.csv never gives both ends of {', '.join(missing)}: "
                        f"cannot measure the bone lengths (add bone_lengths_m to track.json)")
    return np.nanmedian(lengths, axis=0)


def bone_lengths_from(meta: dict, joints_cam: np.ndarray) -> np.ndarray:
    """``(S,)`` metres: ``meta["bone_lengths_m"]`` (a dict by segment name or a list of 15)
    if present, else measured from the joints."""
    given = meta.get("bone_lengths_m")
    if given is None:
        return measured_bone_lengths(joints_cam)
    try:
        if isinstance(given, dict):
            lengths = np.array([float(given[s]) for s in SEGMENTS])
        else:
            lengths = np.array([float(v) for v in given])
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"bone_lengths_m in track.json must give the 15 segments {SEGMENTS} "
                        f"in metres ({e})") from None
    if lengths.shape != (len(SEGMENTS),) or not (np.isfinite(lengths) & (lengths > 0)).all():
        raise UserError("bone_lengths_m in track.json must be 15 positive lengths in metres")
    return lengths


def fps_from(meta: dict) -> float:
    """The video's frame rate recorded in track.json (``video_fps``, else ``fps``), or 30."""
    for key in ("video_fps", "fps"):
        v = meta.get(key)
        if isinstance(v, (int, float)) and np.isfinite(v) and v > 0:
            return float(v)
    return DEFAULT_FPS


def _fmt(x: float) -> str:
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def bvh_text(joints_cam: np.ndarray, bone_lengths: np.ndarray, fps: float, *,
             units: str = "cm", origin: str = "floor") -> str:
    """The BVH file of a motion, as text (see the module's convention).

    Args:
        joints_cam: ``(F, J, 3)`` camera metres, NaN = lost.
        bone_lengths: ``(S,)`` metres.
        fps: frames per second of the video (frame time ``1 / fps``).
        units: ``"cm"`` or ``"m"``.
        origin: ``"floor"`` or ``"camera"``.
    """
    if units not in UNITS:
        raise UserError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    if origin not in ("floor", "camera"):
        raise UserError(f"origin must be 'floor' or 'camera', got {origin!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise UserError(f"the frame rate must be positive, got {fps}")
    p = np.asarray(joints_cam, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (len(JOINTS), 3) or len(p) == 0:
        raise UserError(f"joints3d must have shape (F, 16, 3) with F > 0, got {p.shape}")
    if not np.isfinite(p[:, 0]).any():
        raise UserError("the pelvis is lost in every frame: there is no motion to export")
    lengths = np.asarray(bone_lengths, dtype=np.float64)
    scale = UNITS[units]

    _, rot_cam = inverse_kinematics(p)                                   # (F, J, 3, 3)
    root_cam = _fill_along_frames(p[:, 0])
    pos_cam = forward_kinematics(rot_cam, lengths, root_cam)             # (F, J, 3) filled
    pos = pos_cam @ CAM_TO_BVH.T * scale                                 # (F, J, 3) BVH
    if origin == "floor":
        height = sum(lengths[JOINT_INDEX[s] - 1] for s in
                     ("spine", "neck", "head", "r_knee", "r_ankle")) / (1 - ANKLE_HEIGHT_FRACTION)
        ankles = pos[:, [JOINT_INDEX["r_ankle"], JOINT_INDEX["l_ankle"]], 1]
        shift = np.array([-pos[0, 0, 0], ANKLE_HEIGHT_FRACTION * height * scale - ankles.min(),
                          -pos[0, 0, 2]])
        pos = pos + shift
    # Global BVH rotation of each joint: the segment leaving it to its lead child.
    lead = np.array([c if c >= 0 else j for j, c in enumerate(LEAD_CHILD)])
    q_global = CAM_TO_BVH @ rot_cam[:, lead] @ CAM_TO_BVH.T             # (F, J, 3, 3)
    parent_q = np.concatenate([np.broadcast_to(np.eye(3), q_global[:, :1].shape),
                               q_global[:, list(PARENTS[1:])]], axis=1)
    q_local = np.swapaxes(parent_q, -1, -2) @ q_global                  # (F, J, 3, 3)
    euler_deg = np.degrees(matrix_to_euler_zyx(q_local))                # (F, J, 3) z, y, x

    rest_bvh = rest_directions() * lengths[:, None] @ CAM_TO_BVH.T * scale   # (S, 3)
    lines = ["HIERARCHY"]
    columns = []                                         # (F, k) blocks in file order

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {JOINTS[j]}")
        lines.append(pad + "{")
        offset = np.zeros(3) if j == 0 else rest_bvh[j - 1]
        lines.append(f"{pad}  OFFSET {' '.join(_fmt(v) for v in offset)}")
        if j == 0 or j in POSITION_JOINTS:
            local = pos[:, j] if j == 0 else np.einsum(
                "fba,fb->fa", parent_q[:, j], pos[:, j] - pos[:, PARENTS[j]])
            columns.append(local)
            channels = POS_CHANNELS + ROT_CHANNELS
        else:
            channels = ROT_CHANNELS
        columns.append(euler_deg[:, j])
        lines.append(f"{pad}  CHANNELS {len(channels)} {' '.join(channels)}")
        if _CHILDREN[j]:
            for c in _CHILDREN[j]:
                emit(c, depth + 1)
        else:
            # The End Site continues the incoming bone by a short tip.
            tip = rest_bvh[j - 1] / max(np.linalg.norm(rest_bvh[j - 1]), 1e-12) * 0.05 * scale
            lines.extend([f"{pad}  End Site", f"{pad}  {{",
                          f"{pad}    OFFSET {' '.join(_fmt(v) for v in tip)}", f"{pad}  }}"])
        lines.append(pad + "}")

    emit(0, 0)
    motion = np.concatenate(columns, axis=1)                             # (F, channels)
    lines += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += [" ".join(_fmt(v) for v in row) for row in motion]
    return "\n".join(lines) + "\n"


def write_bvh(outdir: str | os.PathLike, out_path: str | os.PathLike | None = None, *,
              units: str = "cm", fps: float | None = None, origin: str = "floor") -> Path:
    """Write ``motion.bvh`` for a results folder.

    Bone lengths come from ``track.json``'s ``bone_lengths_m`` when present, else they are
    measured from ``joints3d.csv``; the frame rate is ``fps``, else track.json's ``video_fps``,
    else 30.

    Args:
        outdir: the results folder (needs ``joints3d.csv``).
        out_path: where to write (default ``OUTDIR/motion.bvh``).
        units: ``"cm"`` or ``"m"``.
        fps: frames per second, overriding track.json.
        origin: ``"floor"`` (floor at y = 0, first pelvis above the origin) or ``"camera"``.

    Returns:
        The path written.
    """
    outdir = Path(outdir)
    res = read_results(outdir)
    if res.joints3d is None:
        raise UserError(f"{outdir} has no joints3d.csv: there is no 3D motion to export")
    meta = {}
    meta_path = outdir / "track.json"
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"cannot read {meta_path}: {e}") from None
        if not isinstance(meta, dict):
            raise UserError(f"{meta_path} must hold a JSON object")
    lengths = bone_lengths_from(meta, res.joints3d)
    text = bvh_text(res.joints3d, lengths, fps if fps is not None else fps_from(meta),
                    units=units, origin=origin)
    out_path = Path(out_path) if out_path is not None else outdir / "motion.bvh"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(out_path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(out_path)
    return out_path
