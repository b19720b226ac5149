"""Synthetic test sequences: a motion-capture clip rendered as a video, with exact ground truth.

Convention (owned here):

* Retargeting keeps only the *directions* of the mocap bones: the 16 rig joints of
  :func:`torchtrack.bvh.rig_joints` give 15 bone directions per frame, and the body is rebuilt
  from the pelvis with **our** proportions (``skeleton.BONE_FRACTIONS`` times the height), so
  the bone lengths are exactly constant and equal to what the tracker's model assumes. The
  neck is the midpoint of the rig's shoulder (upper-arm) joints; the head top lies along
  neck -> rig head joint, one head length from the neck. The pelvis is the midpoint of the
  rig's hip (upper-leg) joints, and its path, scaled by the ratio of our leg length to the
  mocap's, is the body's.
* World: the mocap's Y-up axes are turned into camera axes (x right, y down, z forward) by a
  half turn about x, ``(X, Y, Z) -> (X, -Y, -Z)`` (a rotation, so left stays left). The camera
  looks horizontally along +z from half the body height, straight at the rest pose's pelvis
  (``center="start"``) or at the middle of the pelvis path in x (``center="path"``).
* Time: the output runs at ``fps``; output motion frame ``m`` shows the clip at
  ``t = start / bvh_fps + m * speed / fps`` seconds (joint positions interpolated linearly).
  The first ``rest_frames`` frames hold the exact rest pose (upright, facing the camera, arms
  hanging, legs straight, feet on the ground); the motion then blends in over ``blend_frames``
  (heading, bone directions by slerp and pelvis position, eased by a smoothstep).
* Pixels: pinhole camera, ``u = f x / z + cx``, ``v = f y / z + cy``, pixel centres at integer
  coordinates, principal point ``((W-1)/2, (H-1)/2)`` (INTERFACE.md).
* Rendering: the body is a union of capsules (limbs, neck, shoulders, hands, feet) and
  ellipsoids (chest, abdomen, pelvis, head), each ray-cast per pixel inside its projected
  bounding box with a z-buffer; Lambert shading from one directional light plus ambient.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from . import skeleton as sk
from .bvh import BVH, load_bvh, rig_joints
from .errors import UserError
from .results import ResultsWriter
from .video import VideoWriter

REST_DIRS = np.zeros((sk.S, 3))
REST_DIRS[np.arange(sk.S), list(sk.REST_AXIS)] = sk.REST_SIGN  # (S, 3) camera axes
_CHILD = np.arange(1, sk.J)
_PARENT = np.array(sk.PARENTS[1:])
PELVIS_HEIGHT_FRACTION = sk.BONE_FRACTIONS[10] + sk.BONE_FRACTIONS[11] + sk.ANKLE_HEIGHT_FRACTION

DEMO_BVH = Path(__file__).resolve().parent / "data" / "cmu_01_01_jumps.bvh"

# Materials of the renderer; colours are BGR in [0, 1].
MATERIALS = ("background", "shirt", "sleeve", "skin", "trousers", "shoes", "hair")
DEFAULT_COLORS = {"shirt": (0.20, 0.25, 0.70), "sleeve": (0.20, 0.25, 0.70),
                  "skin": (0.55, 0.66, 0.86), "trousers": (0.45, 0.30, 0.15),
                  "shoes": (0.12, 0.12, 0.14), "hair": (0.08, 0.10, 0.15)}


@dataclass(frozen=True)
class SynthOptions:
    """Everything that decides a synthetic sequence. Lengths in metres, angles in degrees.

    ``colors`` maps material names (shirt, sleeve, skin, trousers, shoes, hair) to BGR in
    [0, 1]; missing ones are drawn from ``seed``. ``background`` is ``"procedural"`` (a
    cluttered room made from ``seed``), ``"plain"`` or the path of a photograph.
    ``depth_m`` is the rest pose's pelvis depth; None places it so that the standing body would
    fill ``fill`` of the frame height where the pelvis comes nearest the camera.
    ``start`` is the first BVH frame used (None: frame 0, or 1 when frame 0 is a T-pose).
    ``length`` is the total number of output frames (None: as many as the clip allows).
    """
    seed: int = 0
    height_m: float = sk.DEFAULT_HEIGHT_M
    size: tuple[int, int] = (640, 480)
    focal_px: float | None = None
    fov_deg: float = 60.0
    depth_m: float | None = None
    fill: float = 0.70
    keep_depth_motion: bool = True
    yaw_deg: float = 0.0
    center: str = "start"
    fps: float = 30.0
    speed: float = 1.0
    start: int | None = None
    length: int | None = None
    rest_frames: int = 15
    blend_frames: int = 20
    background: str = "procedural"
    colors: dict | None = None
    noise_sigma: float = 2.0
    light_drift: float = 0.0
    rig: str | None = None

    def check(self) -> None:
        W, H = self.size
        if W < 16 or H < 16:
            raise UserError(f"the frame size {W}x{H} is too small (at least 16x16)")
        for name in ("height_m", "fov_deg", "fps", "speed", "fill"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} must be positive, got {getattr(self, name)}")
        if self.focal_px is not None and not self.focal_px > 0:
            raise UserError(f"focal_px must be positive, got {self.focal_px}")
        if self.depth_m is not None and not self.depth_m > 0:
            raise UserError(f"depth_m must be positive, got {self.depth_m}")
        if self.center not in ("start", "path"):
            raise UserError(f"center must be 'start' or 'path', got {self.center!r}")
        if self.rest_frames < 1 or self.blend_frames < 1:
            raise UserError("rest_frames and blend_frames must be at least 1")
        if self.length is not None and self.length < self.rest_frames + 1:
            raise UserError(f"length must be at least rest_frames + 1 = {self.rest_frames + 1}")
        for k in (self.colors or {}):
            if k not in DEFAULT_COLORS:
                raise UserError(f"unknown clothing colour {k!r}: choose from "
                                f"{', '.join(DEFAULT_COLORS)}")

    @property
    def focal(self) -> float:
        W = self.size[0]
        return self.focal_px if self.focal_px is not None else \
            (W / 2) / math.tan(math.radians(self.fov_deg) / 2)


# --- motion ------------------------------------------------------------------------------

@dataclass(frozen=True)
class SynthMotion:
    """A retargeted motion placed in front of the camera.

    Fields:
        joints_cam: ``(F, 16, 3)`` camera space, metres.
        bone_lengths_m: ``(15,)`` metres (segment order).
        ground_y: the floor's camera y (metres; the camera is ``ground_y`` above the floor).
        focal_px, principal_px, fps, height_m: the camera and body.
        bvh_frames: ``(F,)`` the (fractional) BVH frame each output frame shows (NaN: rest pose).
    """
    joints_cam: np.ndarray
    bone_lengths_m: np.ndarray
    ground_y: float
    focal_px: float
    principal_px: tuple[float, float]
    fps: float
    height_m: float
    bvh_frames: np.ndarray


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _rot_y(angle: np.ndarray) -> np.ndarray:
    """``(*, 3, 3)`` rotations about the camera's y axis (vertical)."""
    c, s = np.cos(angle), np.sin(angle)
    o, l = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, o, s], -1), np.stack([o, l, o], -1),
                     np.stack([-s, o, c], -1)], -2)


def _slerp(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit vectors ``(*, 3)`` by weights ``(*, 1)``."""
    cos = np.clip((a * b).sum(-1, keepdims=True), -1.0, 1.0)
    omega = np.arccos(cos)
    sin = np.sin(omega)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    out = (np.sin((1 - w) * omega) * a + np.sin(w * omega) * b) / safe
    lerp = _normalize((1 - w) * a + w * b + 1e-9 * np.array([1.0, 0.0, 0.0]))
    return _normalize(np.where(small, lerp, out))


def _heading(joints: np.ndarray) -> np.ndarray:
    """Yaw ``(F,)`` of the body in camera axes: 0 faces the camera (-z), unwrapped over time.

    Forward is ``left x up`` with left from the hips and shoulders; ``R_y(yaw) @ (0, 0, -1)``
    is the forward direction.
    """
    J = sk.JOINT_INDEX
    left = (joints[:, J["l_hip"]] - joints[:, J["r_hip"]]) + \
        (joints[:, J["l_shoulder"]] - joints[:, J["r_shoulder"]])
    up = np.array([0.0, -1.0, 0.0])
    fwd = np.cross(left, up)
    return np.unwrap(np.arctan2(-fwd[:, 0], -fwd[:, 2]))


def build_joints(root: np.ndarray, dirs: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Joints ``(F, 16, 3)`` from the pelvis ``(F, 3)``, unit bone directions ``(F, 15, 3)``
    and bone lengths ``(15,)``; parents precede children in JOINTS order."""
    out = np.empty(root.shape[:-1] + (sk.J, 3))
    out[..., 0, :] = root
    for j in range(1, sk.J):
        out[..., j, :] = out[..., sk.PARENTS[j], :] + lengths[j - 1] * dirs[..., j - 1, :]
    return out


def rest_pose(height_m: float, pelvis: np.ndarray) -> np.ndarray:
    """The rest pose ``(16, 3)``: upright, facing the camera, arms down, pelvis at ``pelvis``."""
    lengths = np.asarray(sk.BONE_FRACTIONS) * height_m
    return build_joints(np.asarray(pelvis, float), REST_DIRS, lengths)


def _first_frame(joints: np.ndarray) -> int:
    """1 when frame 0 of a clip is a prepended T-pose (it jumps to frame 1), else 0."""
    if len(joints) < 12:
        return 0
    steps = np.abs(np.diff(joints[:12], axis=0)).max(axis=(1, 2))
    return 1 if steps[0] > 20 * np.median(steps[1:]) + 1e-9 else 0


def motion_from_bvh(bvh: BVH, opts: SynthOptions = SynthOptions()) -> SynthMotion:
    """Retarget a BVH clip onto our skeleton and place it before the camera (module docstring)."""
    opts.check()
    H_m = opts.height_m
    lengths = np.asarray(sk.BONE_FRACTIONS) * H_m
    mocap = rig_joints(bvh, opts.rig) * np.array([1.0, -1.0, -1.0])  # Y-up -> camera axes
    # Our neck joint is the base of the neck between the shoulders, where the shoulder
    # segments start; rigs put their neck joint higher or lower, so take the midpoint.
    mocap[:, sk.JOINT_INDEX["neck"]] = 0.5 * (mocap[:, sk.JOINT_INDEX["r_shoulder"]]
                                              + mocap[:, sk.JOINT_INDEX["l_shoulder"]])
    # Likewise our pelvis is the midpoint of the hip joints, which hang straight out sideways
    # from it on a rigid pelvis. A rig's root sits above them (about 5 cm at our body's size
    # in the CMU clips), and its hips' directions would swing them down as the motion blends in.
    mocap[:, 0] = 0.5 * (mocap[:, sk.JOINT_INDEX["r_hip"]] + mocap[:, sk.JOINT_INDEX["l_hip"]])
    start = _first_frame(mocap) if opts.start is None else opts.start
    if not 0 <= start < bvh.frames - 1:
        raise UserError(f"start {start} is outside the clip (it has {bvh.frames} frames)")
    step = bvh.fps * opts.speed / opts.fps  # BVH frames per output frame
    available = int(math.floor((bvh.frames - 1 - start) / step)) + 1
    if opts.length is None:
        n_motion = available
    else:
        n_motion = opts.length - opts.rest_frames
        if n_motion > available:
            raise UserError(
                f"{bvh.path} holds {available} output frames from frame {start} at "
                f"fps {opts.fps:g} and speed {opts.speed:g}: ask for length <= "
                f"{available + opts.rest_frames}")
    src = start + step * np.arange(n_motion)
    i0 = np.minimum(np.floor(src).astype(int), bvh.frames - 2)
    frac = (src - i0)[:, None, None]
    mocap = (1 - frac) * mocap[i0] + frac * mocap[i0 + 1]  # (M, 16, 3)

    leg = (np.linalg.norm(mocap[:, [11, 14]] - mocap[:, [10, 13]], axis=-1)
           + np.linalg.norm(mocap[:, [12, 15]] - mocap[:, [11, 14]], axis=-1))
    scale = (lengths[10] + lengths[11]) / float(np.median(leg))
    bones = mocap[:, _CHILD] - mocap[:, _PARENT]  # (M, 15, 3)
    short = np.linalg.norm(bones, axis=-1).min(0) < 1e-4 * float(np.median(leg))
    if short.any():
        raise UserError(f"{bvh.path}: the rig puts both ends of the "
                        f"{sk.SEGMENTS[int(np.argmax(short))]} segment on one point; "
                        f"it cannot be mapped")
    dirs = _normalize(bones)
    root = mocap[:, 0] * scale

    # Turn the clip about the vertical so that its first frame faces the camera (plus yaw).
    heading = _heading(mocap)
    turn = _rot_y(np.array(math.radians(opts.yaw_deg) - heading[0]))
    dirs = dirs @ turn.T
    root = (root - root[0]) @ turn.T
    heading = heading - heading[0] + math.radians(opts.yaw_deg)
    if not opts.keep_depth_motion:
        root[:, 2] = root[0, 2]

    # The floor: the lowest ankle of the clip stands on it.
    moving = build_joints(root, dirs, lengths)
    ground_y = float(moving[:, [12, 15], 1].max()) + sk.ANKLE_HEIGHT_FRACTION * H_m
    rest_root = np.array([root[0, 0], ground_y - PELVIS_HEIGHT_FRACTION * H_m, root[0, 2]])

    # Blend: heading and body-local directions from the rest pose into the motion.
    m = np.arange(n_motion)
    x = np.clip(m / opts.blend_frames, 0.0, 1.0)
    w = (x * x * (3 - 2 * x))[:, None]  # (M, 1)
    local = np.einsum("mab,msb->msa", _rot_y(-heading), dirs)
    local = _slerp(np.broadcast_to(REST_DIRS, local.shape), local, w[:, :, None])
    blended = np.einsum("mab,msb->msa", _rot_y(w[:, 0] * heading), local)
    root = (1 - w) * rest_root + w * root
    motion = build_joints(root, blended, lengths)
    rest = np.broadcast_to(rest_pose(H_m, rest_root), (opts.rest_frames, sk.J, 3))
    joints = np.concatenate([rest, motion], 0)

    # The camera: level, at half the body height, `depth` in front of the rest pelvis.
    W, Hpx = opts.size
    f = opts.focal
    if opts.depth_m is not None:
        depth = opts.depth_m
    else:  # the body fills `fill` of the frame height where the pelvis comes nearest
        depth = H_m * f / (opts.fill * Hpx) + rest_root[2] - float(joints[:, 0, 2].min())
    cam_x = rest_root[0] if opts.center == "start" else \
        0.5 * (joints[:, 0, 0].min() + joints[:, 0, 0].max())
    cam = np.array([cam_x, ground_y - 0.5 * H_m, rest_root[2] - depth])
    joints_cam = joints - cam
    near = float(joints_cam[..., 2].min())
    if near < 0.3:
        raise UserError(f"the body comes within {near:.2f} m of the camera: give a larger "
                        f"depth, or remove the motion in depth")
    bvh_frames = np.concatenate([np.full(opts.rest_frames, np.nan), src])
    return SynthMotion(joints_cam, lengths, float(ground_y - cam[1]), float(f),
                       ((W - 1) / 2, (Hpx - 1) / 2), float(opts.fps), float(H_m), bvh_frames)


def project(joints_cam: np.ndarray, focal_px: float, principal_px) -> np.ndarray:
    """Pixels ``(*, 2)`` of camera points ``(*, 3)``: ``u = f x / z + cx``, ``v = f y / z + cy``."""
    return focal_px * joints_cam[..., :2] / joints_cam[..., 2:3] + np.asarray(principal_px)


# --- body model --------------------------------------------------------------------------

# Radii as fractions of the height.
_LIMBS = (  # (parent joint, child joint, radius, material)
    ("r_shoulder", "r_elbow", 0.031, "sleeve"), ("l_shoulder", "l_elbow", 0.031, "sleeve"),
    ("r_elbow", "r_wrist", 0.025, "forearm"), ("l_elbow", "l_wrist", 0.025, "forearm"),
    ("r_hip", "r_knee", 0.047, "trousers"), ("l_hip", "l_knee", 0.047, "trousers"),
    ("r_knee", "r_ankle", 0.034, "trousers"), ("l_knee", "l_ankle", 0.034, "trousers"),
)
WIDTH_OF_SEGMENT = {  # rendered diameter across each segment, fraction of the height
    "spine": 0.19, "neck": 0.23, "head": 0.104, "r_shoulder": 0.08, "l_shoulder": 0.08,
    "r_elbow": 0.062, "l_elbow": 0.062, "r_wrist": 0.05, "l_wrist": 0.05,
    "r_hip": 0.13, "l_hip": 0.13, "r_knee": 0.094, "l_knee": 0.094,
    "r_ankle": 0.068, "l_ankle": 0.068,
}


@dataclass(frozen=True)
class Primitive:
    """One solid: the set of points within unit distance of segment ``a' b'`` after the
    world-to-unit map ``p' = A (p - a)`` (a capsule when ``A = I / r``, an ellipsoid when
    ``a = b``). ``frame`` ``(3, 3)`` rows e1, e2, axis give texture coordinates; ``radius``
    is its nominal radius (m)."""
    a: np.ndarray
    b: np.ndarray
    A: np.ndarray
    material: int
    frame: np.ndarray
    radius: float
    hair: bool = False


def _frame(axis: np.ndarray, forward: np.ndarray) -> np.ndarray:
    axis = _normalize(axis)
    e1 = forward - axis * (forward @ axis)
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [1.0, 0.0, 0.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 = _normalize(e1)
    return np.stack([e1, np.cross(axis, e1), axis])


def body_primitives(joints_cam: np.ndarray, height_m: float, short_sleeves: bool = False
                    ) -> list[Primitive]:
    """The solids of the body for one pose ``(16, 3)`` (camera metres)."""
    H = height_m
    j = {n: joints_cam[i] for i, n in enumerate(sk.JOINTS)}
    mat = {n: MATERIALS.index(n) for n in MATERIALS}
    mat["forearm"] = mat["skin"] if short_sleeves else mat["sleeve"]
    up_chest = _normalize(j["neck"] - j["spine"])
    up_low = _normalize(j["spine"] - j["pelvis"])
    side_sh = j["l_shoulder"] - j["r_shoulder"]
    side_hip = j["l_hip"] - j["r_hip"]
    fwd = _normalize(np.cross(_normalize(side_sh) + _normalize(side_hip), up_low))
    prims: list[Primitive] = []

    def capsule(a, b, r, material):
        prims.append(Primitive(a, b, np.eye(3) / r, material, _frame(b - a, fwd), r))

    def ellipsoid(c, up, side, radii, material, hair=False):
        fr = _frame(up, np.cross(side, up))  # rows: forward, side (up x forward), up
        rows = fr / np.asarray(radii)[:, None]  # (e1 / r_depth, e2 / r_side, up / r_up)
        prims.append(Primitive(c, c, rows, material, fr, float(max(radii)), hair))

    # Torso: chest, abdomen, pelvis ellipsoids, and a shoulder bar.
    ellipsoid(j["spine"] + 0.45 * (j["neck"] - j["spine"]), up_chest, side_sh,
              (0.072 * H, 0.115 * H, 0.088 * H), mat["shirt"])
    ellipsoid(j["pelvis"] + 0.55 * (j["spine"] - j["pelvis"]), up_low, side_sh + side_hip,
              (0.066 * H, 0.095 * H, 0.095 * H), mat["shirt"])
    ellipsoid(j["pelvis"] + 0.01 * H * up_low, up_low, side_hip,
              (0.072 * H, 0.108 * H, 0.068 * H), mat["trousers"])
    drop = -0.018 * H * up_chest
    capsule(j["neck"] + 0.72 * (j["r_shoulder"] - j["neck"]) + drop,
            j["neck"] + 0.72 * (j["l_shoulder"] - j["neck"]) + drop, 0.04 * H, mat["shirt"])
    # Neck and head (the head top is the head joint, just inside the surface).
    head_axis = _normalize(j["head"] - j["neck"])
    capsule(j["neck"] - 0.01 * H * head_axis, j["neck"] + 0.06 * H * head_axis, 0.028 * H,
            mat["skin"])
    ellipsoid(j["head"] - 0.058 * H * head_axis, head_axis, side_sh,
              (0.058 * H, 0.052 * H, 0.066 * H), mat["skin"], hair=True)
    for pa, ch, r, m in _LIMBS:
        capsule(j[pa], j[ch], r * H, mat[m])
    for side in "rl":
        wrist, elbow = j[f"{side}_wrist"], j[f"{side}_elbow"]
        capsule(wrist, wrist + 0.06 * H * _normalize(wrist - elbow), 0.021 * H, mat["skin"])
        ankle, knee = j[f"{side}_ankle"], j[f"{side}_knee"]
        shin = _normalize(ankle - knee)
        toe = fwd - shin * (fwd @ shin)
        toe = _normalize(toe) if np.linalg.norm(toe) > 1e-6 else fwd
        capsule(ankle - 0.015 * H * toe + 0.006 * H * shin,
                ankle + 0.1 * H * toe + 0.012 * H * shin, 0.024 * H, mat["shoes"])
    return prims


# --- renderer ----------------------------------------------------------------------------

def _noise_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A tileable fabric-like texture ``(size, size)``, mean 0, std about 1."""
    tex = np.zeros((size, size), np.float32)
    for cells, amp in ((8, 1.0), (32, 0.6), (128, 0.35)):
        coarse = rng.standard_normal((cells, cells)).astype(np.float32)
        tex += amp * cv2.resize(np.tile(coarse, (3, 3)), (3 * size, 3 * size),
                                interpolation=cv2.INTER_CUBIC)[size:2 * size, size:2 * size]
    yy, xx = np.mgrid[:size, :size]
    tex += 0.5 * np.sin(xx * (2 * np.pi * 32 / size)) * np.sin(yy * (2 * np.pi * 32 / size))
    return (tex - tex.mean()) / tex.std()


@dataclass(frozen=True)
class Render:
    """One rendered frame.

    Fields:
        image: ``(H, W, 3)`` uint8 BGR.
        mask: ``(H, W)`` bool, the body's pixels.
        depth: ``(H, W)`` float32 camera z of the body (inf elsewhere).
        material: ``(H, W)`` uint8 index into MATERIALS (0: background).
    """
    image: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    material: np.ndarray


class BodyRenderer:
    """Ray-casts the volumetric body over a background; one instance per sequence.

    Args:
        size: ``(W, H)`` pixels.
        focal_px, principal_px: the pinhole camera.
        height_m: the body's height (sets the radii).
        colors: material name -> BGR in [0, 1].
        seed: texture, stripes and noise.
        short_sleeves, stripes: clothing choices (None: drawn from the seed).
    """

    def __init__(self, size: tuple[int, int], focal_px: float, principal_px, height_m: float,
                 colors: dict, seed: int = 0, short_sleeves: bool | None = None,
                 stripes: bool | None = None):
        self.W, self.H = size
        self.f = float(focal_px)
        self.c = np.asarray(principal_px, float)
        self.height_m = height_m
        self.rng = np.random.default_rng(seed)
        self.colors = np.zeros((len(MATERIALS), 3), np.float32)
        for name, col in colors.items():
            self.colors[MATERIALS.index(name)] = col
        self.short_sleeves = (bool(self.rng.random() < 0.4) if short_sleeves is None
                              else short_sleeves)
        self.stripes = bool(self.rng.random() < 0.5) if stripes is None else stripes
        self.stripe_period = float(self.rng.uniform(0.04, 0.09))
        self.texture = _noise_texture(self.rng)
        # Texture strength per material: fabric strong, skin faint.
        self.tex_amp = np.array([0, 0.10, 0.10, 0.03, 0.12, 0.06, 0.15], np.float32)
        u = (np.arange(self.W) - self.c[0]) / self.f
        v = (np.arange(self.H) - self.c[1]) / self.f
        self.rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1)  # (H, W, 3)

    def _bbox(self, p: Primitive) -> tuple[int, int, int, int] | None:
        r = p.radius * 1.05 + 1e-3
        corners = np.array([[sx, sy, sz] for sx in (-r, r) for sy in (-r, r) for sz in (-r, r)])
        pts = np.concatenate([p.a + corners, p.b + corners])
        if pts[:, 2].min() <= 1e-3:
            return None
        uv = self.f * pts[:, :2] / pts[:, 2:] + self.c
        u0, v0 = np.floor(uv.min(0)).astype(int)
        u1, v1 = np.ceil(uv.max(0)).astype(int) + 1
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, self.W), min(v1, self.H)
        return None if u0 >= u1 or v0 >= v1 else (u0, v0, u1, v1)

    def rasterize(self, prims: list[Primitive]):
        """z-buffer ``(H, W)``, material ``(H, W)``, normals ``(H, W, 3)``, texture coordinates
        ``(H, W, 2)`` (metres around and along each solid)."""
        depth = np.full((self.H, self.W), np.inf, np.float32)
        material = np.zeros((self.H, self.W), np.uint8)
        normal = np.zeros((self.H, self.W, 3), np.float32)
        texuv = np.zeros((self.H, self.W, 2), np.float32)
        for k, p in enumerate(prims):
            box = self._bbox(p)
            if box is None:
                continue
            u0, v0, u1, v1 = box
            rd = self.rays[v0:v1, u0:u1] @ p.A.T  # (h, w, 3) unit space
            o = p.A @ (-p.a)
            ba = p.A @ (p.b - p.a)
            baba = float(ba @ ba)
            rr = (rd * rd).sum(-1)
            oa2 = float(o @ o)
            rdo = rd @ o
            if baba < 1e-12:  # a sphere in unit space
                disc = rdo * rdo - rr * (oa2 - 1.0)
                t = (-rdo - np.sqrt(np.maximum(disc, 0))) / rr
                hit = disc > 0
            else:
                bard = rd @ ba
                baoa = float(ba @ o)
                qa = baba * rr - bard * bard
                qb = baba * rdo - baoa * bard
                qc = baba * oa2 - baoa * baoa - baba
                disc = qb * qb - qa * qc
                t = (-qb - np.sqrt(np.maximum(disc, 0))) / np.where(np.abs(qa) < 1e-12, 1e-12, qa)
                y = baoa + t * bard
                body = (disc > 0) & (y > 0) & (y < baba)
                # End caps: the sphere at a (y <= 0) or at b.
                oc = np.where((y <= 0)[..., None], o, o - ba)
                cb = (rd * oc).sum(-1)
                cc = (oc * oc).sum(-1) - 1.0
                cdisc = cb * cb - rr * cc
                tcap = (-cb - np.sqrt(np.maximum(cdisc, 0))) / rr
                t = np.where(body, t, tcap)
                hit = body | (~body & (cdisc > 0))
            hit &= t > 0
            region = depth[v0:v1, u0:u1]
            win = hit & (t < region)
            if not win.any():
                continue
            region[win] = t[win]
            pt = o + t[win][:, None] * rd[win]  # unit space
            hpar = np.clip((pt @ ba) / baba, 0, 1) if baba >= 1e-12 else 0.0
            n_unit = pt - np.multiply.outer(hpar, ba) if baba >= 1e-12 else pt
            n = _normalize(n_unit @ p.A)  # normals map by A^T
            normal[v0:v1, u0:u1][win] = n
            world = t[win][:, None] * self.rays[v0:v1, u0:u1][win] - p.a
            loc = world @ p.frame.T  # (n, 3): e1, e2, axis
            mat = np.full(len(loc), p.material, np.uint8)
            if p.hair:  # the crown and the back of the head
                r = p.radius
                mat[(loc[:, 2] > 0.25 * r) | ((loc[:, 0] < -0.1 * r) & (loc[:, 2] > -0.45 * r))] = \
                    MATERIALS.index("hair")
            material[v0:v1, u0:u1][win] = mat
            around = np.arctan2(loc[:, 1], loc[:, 0]) * p.radius
            texuv[v0:v1, u0:u1][win] = np.stack([around + 0.37 * k, loc[:, 2] + 0.23 * k], -1)
        return depth, material, normal, texuv

    def shade(self, material: np.ndarray, normal: np.ndarray, texuv: np.ndarray,
              light_dir: np.ndarray, gain: float = 1.0) -> np.ndarray:
        """Body colours ``(n, 3)`` float [0, 1] of the body pixels (``material > 0``)."""
        sel = material > 0
        mats = material[sel]
        tuv = texuv[sel]
        n = normal[sel]
        size = self.texture.shape[0]
        ij = np.floor(tuv * 500.0).astype(np.int64) % size  # 2 mm texels
        tex = self.texture[ij[:, 1], ij[:, 0]]
        factor = 1.0 + self.tex_amp[mats] * tex
        if self.stripes:
            on_shirt = (mats == MATERIALS.index("shirt")) | (mats == MATERIALS.index("sleeve"))
            band = np.sin(2 * np.pi * tuv[:, 1] / self.stripe_period) > 0.3
            factor = np.where(on_shirt & band, factor * 0.55, factor)
        lam = np.maximum(0.0, -(n @ light_dir))  # light_dir points from the light
        shading = (0.38 + 0.72 * lam) * gain
        return np.clip(self.colors[mats] * (factor * shading)[:, None], 0, 1)

    def floor_shadow(self, joints_cam: np.ndarray, floor_y: float) -> np.ndarray:
        """``(H, W)`` darkening factors in (0, 1] of soft blobs on the floor plane under the
        ankles and the pelvis, fainter as they rise above it."""
        v0 = int(max(0, math.floor(self.c[1]) + 1))
        if v0 >= self.H or floor_y <= 0:
            return np.ones((self.H, self.W), np.float32)
        rays = self.rays[v0:]
        z = floor_y / rays[..., 1]  # floor point on each ray below the horizon
        x = rays[..., 0] * z
        factor = np.ones((self.H, self.W), np.float32)
        H = self.height_m
        region = factor[v0:]
        for name, radius, dark in (("pelvis", 0.22 * H, 0.3), ("r_ankle", 0.07 * H, 0.35),
                                   ("l_ankle", 0.07 * H, 0.35)):
            p = joints_cam[sk.JOINT_INDEX[name]]
            rise = max(0.0, floor_y - p[1] - (0.53 if name == "pelvis" else 0.039) * H)
            d = dark * math.exp(-rise / (0.15 * H))
            if d < 0.01:
                continue
            region *= 1 - d * np.exp(-((x - p[0]) ** 2 + (z - p[2]) ** 2) / radius ** 2)
        return factor

    def render(self, joints_cam: np.ndarray, background: np.ndarray, light_dir=None,
               gain: float = 1.0, noise_sigma: float = 0.0,
               rng: np.random.Generator | None = None, floor_y: float | None = None
               ) -> Render:
        """Render one pose ``(16, 3)`` over ``background`` ``(H, W, 3)`` uint8.

        ``floor_y`` (camera y of a floor the background shows) adds soft contact shadows
        under the feet and the body."""
        if light_dir is None:
            light_dir = _normalize(np.array([0.45, 0.75, 0.5]))
        prims = body_primitives(joints_cam, self.height_m, self.short_sleeves)
        depth, material, normal, texuv = self.rasterize(prims)
        mask = material > 0
        if getattr(self, "_bg_source", None) is not background:  # convert once per sequence
            self._bg_source, self._bg = background, background.astype(np.float32) / 255.0
        img = self._bg * (0.5 + 0.5 * gain) if gain != 1.0 else self._bg.copy()
        if floor_y is not None:
            img *= self.floor_shadow(joints_cam, floor_y)[..., None]
        img[mask] = self.shade(material, normal, texuv, np.asarray(light_dir, np.float32), gain)
        img = cv2.GaussianBlur(img, (3, 3), 0.6)  # lens blur, softens the silhouette
        img *= 255.0
        if noise_sigma > 0:
            rng = rng if rng is not None else self.rng
            img += rng.standard_normal(img.shape, dtype=np.float32) * noise_sigma
        return Render(np.clip(img, 0, 255).astype(np.uint8), mask, depth, material)


# --- backgrounds -------------------------------------------------------------------------

def load_photo(path: str | os.PathLike, size: tuple[int, int]) -> np.ndarray:
    """A photograph resized to cover ``size`` ``(W, H)`` and centre-cropped, BGR uint8."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"cannot read the background photograph {path}")
    W, H = size
    s = max(W / img.shape[1], H / img.shape[0])
    img = cv2.resize(img, (max(W, round(img.shape[1] * s)), max(H, round(img.shape[0] * s))),
                     interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    y0, x0 = (img.shape[0] - H) // 2, (img.shape[1] - W) // 2
    return np.ascontiguousarray(img[y0:y0 + H, x0:x0 + W])


def plain_background(size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """An evenly lit wall: one muted colour with a gentle gradient."""
    W, H = size
    base = rng.uniform(0.55, 0.8) * np.array(rng.uniform(0.85, 1.0, 3))
    grad = np.linspace(1.05, 0.9, H)[:, None, None]
    img = np.broadcast_to(base * grad, (H, W, 3))
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def procedural_background(size: tuple[int, int], rng: np.random.Generator, focal_px: float,
                          principal_px, camera_height_m: float, wall_depth_m: float
                          ) -> np.ndarray:
    """A cluttered room: a tiled floor in perspective, a wall with posters, shelves, a window,
    and furniture. ``camera_height_m`` above the floor, the wall ``wall_depth_m`` away."""
    W, H = size
    cx, cy = principal_px
    f = focal_px
    tex = _noise_texture(rng, 256)
    big = cv2.resize(tex, (W, H))
    wall = np.array(rng.uniform(0.45, 0.85, 3), np.float32)
    img = np.empty((H, W, 3), np.float32)
    img[:] = wall
    img *= (1 + 0.04 * big)[..., None]
    v_floor = cy + f * camera_height_m / wall_depth_m
    # Wall clutter: posters, a window, shelves with boxes, a clock.
    for _ in range(int(rng.integers(6, 11))):
        w, h = rng.uniform(0.05, 0.25) * W, rng.uniform(0.06, 0.3) * H
        x, y = rng.uniform(-0.05, 1.0) * W, rng.uniform(0.0, max(v_floor / H - 0.2, 0.05)) * H
        col = rng.uniform(0.05, 0.95, 3)
        x0, y0, x1, y1 = int(x), int(y), int(x + w), int(min(y + h, v_floor))
        cv2.rectangle(img, (x0, y0), (x1, y1), tuple(float(c) for c in col * 0.5), -1)
        cv2.rectangle(img, (x0 + 3, y0 + 3), (x1 - 3, y1 - 3), tuple(float(c) for c in col), -1)
        for _ in range(int(rng.integers(0, 4))):  # printed shapes on the poster
            cv2.circle(img, (int(rng.uniform(x0, x1 + 1)), int(rng.uniform(y0, y1 + 1))),
                       int(rng.uniform(3, max(4, w / 4))),
                       tuple(float(c) for c in rng.uniform(0, 1, 3)), -1)
    for _ in range(int(rng.integers(1, 3))):  # shelves with books
        y = int(rng.uniform(0.1, 0.6) * v_floor)
        x0 = int(rng.uniform(0, 0.7) * W)
        x1 = x0 + int(rng.uniform(0.15, 0.35) * W)
        cv2.rectangle(img, (x0, y), (x1, y + 6), (0.2, 0.3, 0.4), -1)
        x = x0
        while x < x1 - 6:
            bw, bh = int(rng.uniform(4, 12)), int(rng.uniform(15, 40))
            book = tuple(float(c) for c in rng.uniform(0, 1, 3))
            cv2.rectangle(img, (x, y - bh), (x + bw, y), book, -1)
            x += bw + 1
    cv2.circle(img, (int(rng.uniform(0.1, 0.9) * W), int(rng.uniform(0.05, 0.3) * H)), 14,
               (0.9, 0.9, 0.9), -1)
    # Floor: tiles in perspective below the wall's foot.
    vs = np.arange(H)[:, None].astype(np.float32)
    us = np.arange(W)[None, :].astype(np.float32)
    below = vs > max(v_floor, cy + 1)
    z = f * camera_height_m / np.maximum(vs - cy, 1e-3)
    xw = (us - cx) * z / f
    tile = rng.uniform(0.35, 0.6)
    checker = ((np.floor(xw / tile) + np.floor(z / tile)) % 2).astype(np.float32)
    floor_col = np.array(rng.uniform(0.3, 0.7, 3), np.float32)
    floor = floor_col * (0.85 + 0.15 * checker)[..., None] * (1 + 0.06 * big)[..., None]
    img = np.where(below[..., None], floor, img)
    # Furniture standing on the floor (a cabinet, a table), drawn in front of the wall.
    for _ in range(int(rng.integers(1, 4))):
        w = rng.uniform(0.1, 0.3) * W
        h = rng.uniform(0.1, 0.35) * H
        x = rng.choice([rng.uniform(-0.1, 0.25), rng.uniform(0.65, 0.95)]) * W
        yb = v_floor + rng.uniform(0, 0.06) * H
        col = tuple(float(c) for c in rng.uniform(0.1, 0.7, 3))
        cv2.rectangle(img, (int(x), int(yb - h)), (int(x + w), int(yb)), col, -1)
        cv2.rectangle(img, (int(x), int(yb - h)), (int(x + w), int(yb - h + 5)),
                      tuple(c * 0.6 for c in col), -1)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def make_background(kind: str, size: tuple[int, int], seed: int, focal_px: float,
                    principal_px, camera_height_m: float, depth_m: float) -> np.ndarray:
    """The background of a sequence: ``"procedural"``, ``"plain"`` or a photograph's path."""
    rng = np.random.default_rng([seed, 17])
    if kind == "procedural":
        return procedural_background(size, rng, focal_px, principal_px, camera_height_m,
                                     depth_m + rng.uniform(1.5, 3.0))
    if kind == "plain":
        return plain_background(size, rng)
    return load_photo(kind, size)


def clothing_colors(seed: int, given: dict | None = None) -> dict:
    """Colours (BGR, [0, 1]) of every material: ``given`` ones kept, the rest from ``seed``."""
    rng = np.random.default_rng([seed, 5])
    hsv = lambda h, s, v: cv2.cvtColor(np.array([[[h, s, v]]], np.float32),  # noqa: E731
                                       cv2.COLOR_HSV2BGR)[0, 0].astype(float)
    shirt = hsv(rng.uniform(0, 360), rng.uniform(0.45, 0.9), rng.uniform(0.45, 0.9))
    skin_tone = rng.uniform(0.3, 0.9)
    colors = {
        "shirt": shirt,
        "sleeve": shirt if rng.random() < 0.6 else hsv(rng.uniform(0, 360), 0.6, 0.7),
        "skin": hsv(rng.uniform(18, 32), rng.uniform(0.3, 0.55), skin_tone),
        "trousers": hsv(rng.uniform(0, 360), rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.55)),
        "shoes": hsv(rng.uniform(0, 360), 0.2, rng.uniform(0.08, 0.3)),
        "hair": hsv(rng.uniform(15, 40), 0.6, rng.uniform(0.08, 0.35)),
    }
    for k, v in (given or {}).items():
        colors[k] = tuple(float(x) for x in v)
    return {k: tuple(float(x) for x in v) for k, v in colors.items()}


def parse_color(text: str) -> tuple[float, float, float]:
    """``"#rrggbb"``, ``"rrggbb"`` or ``"r,g,b"`` (0-255) as BGR in [0, 1]."""
    t = text.strip().lstrip("#")
    try:
        if "," in t:
            r, g, b = (float(x) for x in t.split(","))
        elif len(t) == 6:
            r, g, b = (int(t[i:i + 2], 16) for i in (0, 2, 4))
        else:
            raise ValueError
    except ValueError:
        raise UserError(f"cannot read the colour {text!r}: write #rrggbb or r,g,b "
                        f"(0-255)") from None
    if not all(0 <= c <= 255 for c in (r, g, b)):
        raise UserError(f"colour {text!r} has a component outside 0-255")
    return (b / 255.0, g / 255.0, r / 255.0)


# --- a whole sequence --------------------------------------------------------------------

def angles_deg(joints_cam: np.ndarray) -> np.ndarray:
    """No-twist Euler angles ``(F, 15, 3)`` (z, y, x) in degrees, by the skeleton's IK."""
    ang = sk.inverse_kinematics(torch.as_tensor(joints_cam, dtype=torch.float64))
    return np.degrees(ang.numpy())


def _init_text(init: dict) -> str:
    """INIT.json with one joint per line."""
    lines = ["{"]
    for i, (k, v) in enumerate(init.items()):
        comma = "," if i < len(init) - 1 else ""
        if isinstance(v, dict):
            inner = ",\n".join(f"    {json.dumps(a)}: {json.dumps(b)}" for a, b in v.items())
            lines.append(f"  {json.dumps(k)}: {{\n{inner}\n  }}{comma}")
        else:
            lines.append(f"  {json.dumps(k)}: {json.dumps(v)}{comma}")
    return "\n".join(lines + ["}"]) + "\n"


def render_sequence(bvh_path: str | os.PathLike, outdir: str | os.PathLike,
                    opts: SynthOptions = SynthOptions(), progress: bool = True) -> dict:
    """Render a BVH clip into a synthetic sequence folder (docs/CONTRACTS.md).

    Writes ``video.mp4``, ``INIT.json``, ``gt/`` (joints2d/3d, angles, scores) and
    ``gt/meta.json``. Returns the metadata dictionary.
    """
    opts.check()
    bvh = load_bvh(bvh_path)
    motion = motion_from_bvh(bvh, opts)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    W, Hpx = opts.size
    F = len(motion.joints_cam)
    uv = project(motion.joints_cam, motion.focal_px, motion.principal_px)  # (F, 16, 2)
    colors = clothing_colors(opts.seed, opts.colors)
    renderer = BodyRenderer(opts.size, motion.focal_px, motion.principal_px, opts.height_m,
                            colors, seed=opts.seed)
    depth0 = float(motion.joints_cam[0, 0, 2])
    bg = make_background(opts.background, opts.size, opts.seed, motion.focal_px,
                         motion.principal_px, motion.ground_y, depth0)
    noise_rng = np.random.default_rng([opts.seed, 99])
    floor = motion.ground_y if opts.background == "procedural" else None  # shadows need a floor
    ang = angles_deg(motion.joints_cam)

    init = {
        "frame": 0,
        "joints": {n: [round(float(uv[0, i, 0]), 4), round(float(uv[0, i, 1]), 4)]
                   for i, n in enumerate(sk.JOINTS)},
        "height_m": opts.height_m,
        "widths_px": {s: round(WIDTH_OF_SEGMENT[s] * opts.height_m * motion.focal_px / depth0, 2)
                      for s in sk.SEGMENTS},
        "focal_px": motion.focal_px,
        "principal_px": list(motion.principal_px),
    }
    (out / "INIT.json").write_text(_init_text(init))

    t0 = time.perf_counter()
    with VideoWriter(out / "video.mp4", opts.fps, opts.size) as video, \
            ResultsWriter(out / "gt") as gt:
        for i in range(F):
            phase = 2 * np.pi * i / max(F, 1)
            drift = opts.light_drift
            az = math.radians(25) + drift * 0.9 * math.sin(phase)
            light = _normalize(np.array([math.sin(az), 0.8, 0.6 * math.cos(az)]))
            gain = 1.0 + 0.25 * drift * math.sin(1.7 * phase + 0.5)
            frame = renderer.render(motion.joints_cam[i], bg, light, gain, opts.noise_sigma,
                                    noise_rng, floor_y=floor)
            video.write(frame.image)
            gt.write(i, uv[i], motion.joints_cam[i], ang[i],
                     np.ones(sk.J))
            if progress and (i % 10 == 0 or i == F - 1):
                el = time.perf_counter() - t0
                print(f"\r{out.name}: frame {i + 1}/{F} ({el / (i + 1):.3f} s/frame)",
                      end="" if i < F - 1 else "\n", file=sys.stderr, flush=True)
    z = motion.joints_cam[:, 0, 2]
    opt_dict = asdict(opts)
    opt_dict["size"] = list(opts.size)
    meta = {
        "focal_px": motion.focal_px,
        "principal_px": list(motion.principal_px),
        "fps": motion.fps,
        "height_m": motion.height_m,
        "bone_lengths_m": {s: float(l) for s, l in zip(sk.SEGMENTS, motion.bone_lengths_m)},
        "source_bvh": Path(bvh_path).name,
        "source": str(bvh_path),
        "seed": opts.seed,
        "depth_motion": bool(z.max() - z.min() > 0.05),  # the pelvis moves in depth
        "pelvis_depth_m": [float(z.min()), float(z.max())],
        "frames": F,
        "rest_frames": opts.rest_frames,
        "blend_frames": opts.blend_frames,
        "size": [W, Hpx],
        "floor_y_m": motion.ground_y,
        "colors": colors,
        "retarget": "bone directions of the mocap, bone lengths from skeleton.BONE_FRACTIONS",
        "render_s_per_frame": round((time.perf_counter() - t0) / F, 4),
        "options": opt_dict,
    }
    (out / "gt" / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta
