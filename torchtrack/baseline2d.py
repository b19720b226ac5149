"""The paper's baseline: a 2D deformable-patch tracker with Condensation, no 3D model.

Zou et al. (2008, section 5, figure 11) compare their method with "matching deformable patches
in the image plane", each joint predicted by Condensation (Isard & Blake 1998) with 200
particles. Their text gives no more; this module fills it in plainly:

* One planar patch per segment: the rectangle whose midline runs from the parent joint to the
  joint, its width the segment's annotated width. It may rotate and stretch in the image plane
  (the joint moves freely around its parent; the image length is kept within ``stretch`` times
  its first-frame length). The root (pelvis) has an axis-aligned box across the hips that only
  translates.
* Appearance: each patch's colour histogram in the first frame, binned as
  :mod:`torchtrack.histogram` bins colours for the 3D tracker (so both are judged by the same
  measure); a candidate is scored by the Bhattacharyya coefficient of its patch's histogram
  against it.
* Condensation per joint, parents first along the tree: a particle's state is the joint's image
  offset from its (already placed) parent, or the pelvis position for the root, and its
  velocity; resample by weight, drift by the (damped) velocity, diffuse with Gaussian noise,
  weight by ``exp(-lambda (1 - BC))`` (Perez et al. 2002), estimate the weighted mean.

Convention: pixels (u, v), the centre of pixel (i, j) at (i, j) (INTERFACE.md). A patch point
has local coordinates ``(a, b)``, ``a`` in [0, 1] from the parent joint to the joint, ``b`` in
[-1/2, 1/2] across the bone in units of the width. Frames are ``(H, W, 3)`` uint8 BGR; sampled
bilinearly with ``grid_sample(align_corners=True)``, where ``u = 0`` maps to -1 and
``u = W - 1`` to +1; points outside the image are left out of the histogram.

Shapes: ``N`` particles, ``P`` patch points, ``J`` joints, ``K`` histogram bins.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as tnf

from .annotation import load_init
from .errors import UserError, check_tensor
from .histogram import bhattacharyya, color_bins, hard_histogram, num_bins
from .results import ResultsWriter
from .skeleton import BONE_FRACTIONS, JOINT_INDEX, PARENTS, SEGMENTS, WIDTH_FRACTIONS
from .video import CorruptFrame, VideoReader

ROOT = 0


# ----------------------------------------------------------------------------- pure functions

def patch_grid(along: int, across: int, *, dtype=torch.float32, device=None) -> torch.Tensor:
    """Local coordinates of a patch's sample points, ``(P, 2)`` with ``P = along * across``:
    ``a`` in [0, 1] along the bone, ``b`` in [-1/2, 1/2] across it (cell centres)."""
    a = (torch.arange(along, dtype=dtype, device=device) + 0.5) / along
    b = (torch.arange(across, dtype=dtype, device=device) + 0.5) / across - 0.5
    return torch.stack(torch.meshgrid(a, b, indexing="ij"), -1).reshape(-1, 2)


def segment_patch_points(start_uv: torch.Tensor, end_uv: torch.Tensor, width_px: torch.Tensor,
                         grid: torch.Tensor) -> torch.Tensor:
    """Image points of rectangles from ``start_uv (N, 2)`` to ``end_uv (N, 2)``, ``width_px``
    wide (scalar or ``(N,)``), at local points ``grid (P, 2)``; returns ``(N, P, 2)``."""
    bone = end_uv - start_uv                                          # (N, 2)
    length = bone.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    normal = torch.stack([-bone[:, 1], bone[:, 0]], -1) / length      # (N, 2), unit
    width = torch.as_tensor(width_px, dtype=bone.dtype, device=bone.device).reshape(-1, 1, 1)
    return (start_uv[:, None] + grid[None, :, :1] * bone[:, None]
            + grid[None, :, 1:] * width * normal[:, None])


def box_patch_points(centre_uv: torch.Tensor, size_px: torch.Tensor,
                     grid: torch.Tensor) -> torch.Tensor:
    """Image points of axis-aligned boxes centred on ``centre_uv (N, 2)``, ``size_px (2,)``
    = (width, height), at local points ``grid (P, 2)`` (``a`` runs down, ``b`` across);
    returns ``(N, P, 2)``."""
    local = torch.stack([grid[:, 1], grid[:, 0] - 0.5], -1) * size_px   # (P, 2) (u, v)
    return centre_uv[:, None] + local[None]


def sample_colours(image: torch.Tensor, uv_px: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear colours of ``image (C, H, W)`` at ``uv_px (N, P, 2)``.

    Returns ``colours (N, P, C)`` and ``inside (N, P)`` (bool, the point lies in the image).
    """
    C, H, W = image.shape
    scale = uv_px.new_tensor([2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)])
    grid_norm = uv_px * scale - 1.0                                   # (N, P, 2)
    out = tnf.grid_sample(image[None], grid_norm[None], mode="bilinear",
                          padding_mode="border", align_corners=True)  # (1, C, N, P)
    inside = ((uv_px[..., 0] >= 0) & (uv_px[..., 0] <= W - 1)
              & (uv_px[..., 1] >= 0) & (uv_px[..., 1] <= H - 1))
    return out[0].permute(1, 2, 0), inside


def patch_histogram(colours: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Normalised colour histograms of patches, binned as :mod:`torchtrack.histogram` bins
    every colour (the 3D tracker's measure): ``colours (N, P, 3)`` BGR in [0, 255],
    ``mask (N, P)`` -> ``(N, K)`` summing to 1 (all zeros where nothing is masked in)."""
    bins = color_bins(colours / 255.0, "bgr")                         # (N, P)
    return hard_histogram(bins, None, num_bins(), mask=mask)


def systematic_resample(weights: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Indices ``(N,)`` drawn from ``weights (N,)`` (normalised) by systematic resampling."""
    n = weights.shape[0]
    u0 = torch.rand((), generator=generator, dtype=weights.dtype, device=weights.device)
    positions = (u0 + torch.arange(n, dtype=weights.dtype, device=weights.device)) / n
    cdf = weights.cumsum(0)
    cdf[-1] = 1.0
    return torch.searchsorted(cdf, positions).clamp_(max=n - 1)


# ----------------------------------------------------------------------------- the tracker

@dataclass(frozen=True)
class Baseline2DConfig:
    """Settings of the 2D baseline.

    Fields:
        particles: particles per joint (the paper's 200).
        along, across: patch sample points along and across each bone.
        likelihood_lambda: weight ``exp(-lambda (1 - BC))``.
        root_noise: pelvis position noise, as a fraction of the body's image height.
        joint_noise: a joint's position noise, as a fraction of its bone's first image length.
        min_noise_px: floor of every position noise (px).
        velocity_noise: velocity noise, as a fraction of the position noise.
        damping: velocity kept from one frame to the next.
        stretch: allowed image length of a bone, relative to its first-frame length (a
            colour histogram cannot see a patch shrink inside its own limb, so without a floor
            the joints creep towards their parents).
    """
    particles: int = 200
    along: int = 16
    across: int = 8
    likelihood_lambda: float = 20.0
    root_noise: float = 0.015
    joint_noise: float = 0.06
    min_noise_px: float = 1.5
    velocity_noise: float = 0.5
    damping: float = 0.8
    stretch: tuple[float, float] = (0.5, 1.2)


@dataclass
class ParticleState:
    """What the tracker carries from frame to frame.

    Fields:
        offset: ``(J, N, 2)`` px; the root's row is the pelvis position, every other row the
            joint's offset from its parent.
        velocity: ``(J, N, 2)`` px/frame, of ``offset``.
        weights: ``(J, N)``, each row sums to 1.
        joints_uv: ``(J, 2)`` the last estimate.
    """
    offset: torch.Tensor
    velocity: torch.Tensor
    weights: torch.Tensor
    joints_uv: torch.Tensor


def default_widths_px(joints_uv: np.ndarray) -> np.ndarray:
    """Patch widths ``(15,)`` from body proportions, the body's image size measured on the
    first-frame bones ``joints_uv (16, 2)`` (median of length / proportion)."""
    lengths = np.linalg.norm(joints_uv[1:] - joints_uv[list(PARENTS[1:])], axis=-1)
    height_px = float(np.median(lengths / np.asarray(BONE_FRACTIONS)))
    return np.asarray(WIDTH_FRACTIONS) * height_px


class DeformablePatchTracker:
    """Condensation over deformable image patches, one joint at a time, parents first.

    Args:
        first_frame: ``(H, W, 3)`` uint8 BGR, the annotated frame.
        joints_uv: ``(16, 2)`` the annotated joints (px).
        widths_px: ``(15,)`` patch widths per segment (px).
        config: :class:`Baseline2DConfig`.
        generator: the randomness (seeded by the caller).
        device: where to compute.
    """

    def __init__(self, first_frame: np.ndarray, joints_uv: np.ndarray, widths_px: np.ndarray,
                 config: Baseline2DConfig = Baseline2DConfig(),
                 generator: torch.Generator | None = None, device: str | torch.device = "cpu"):
        self.config = config
        self.generator = generator
        self.device = torch.device(device)
        dt = torch.float32
        joints = check_tensor(torch.tensor(np.array(joints_uv, float), dtype=dt),
                              "joints_uv", (16, 2)).to(self.device)
        widths = check_tensor(torch.tensor(np.array(widths_px, float), dtype=dt),
                              "widths_px", (15,)).to(self.device)
        self.parents = torch.tensor(PARENTS, device=self.device)
        self.grid = patch_grid(config.along, config.across, dtype=dt, device=self.device)
        self.widths = widths.clamp_min(2.0)                              # (S,)
        rest = joints[1:] - joints[self.parents[1:]]
        self.rest_length = rest.norm(dim=-1).clamp_min(1.0)              # (S,)
        hips = joints[JOINT_INDEX["l_hip"]] - joints[JOINT_INDEX["r_hip"]]
        thigh_w = self.widths[SEGMENTS.index("r_knee")]
        spine_len = self.rest_length[SEGMENTS.index("spine")]
        self.root_size = torch.stack([hips.norm() + thigh_w, 0.6 * spine_len])  # (2,) w, h
        body_px = float(joints[:, 1].max() - joints[:, 1].min())
        self.root_noise_px = max(config.root_noise * body_px, config.min_noise_px)
        self.joint_noise_px = (config.joint_noise * self.rest_length).clamp_min(config.min_noise_px)

        image = self._image(first_frame)
        parent_uv = joints[self.parents.clamp_min(0)]                   # (J, 2)
        pts = torch.cat([box_patch_points(joints[:1], self.root_size, self.grid),
                         segment_patch_points(parent_uv[1:], joints[1:], self.widths,
                                              self.grid)])              # (J, P, 2)
        colours, inside = sample_colours(image, pts)
        self.ref_hist = patch_histogram(colours, inside)                 # (J, K)

        N = config.particles
        offset = torch.cat([joints[:1], rest])[:, None].expand(-1, N, -1).clone()
        self.state = ParticleState(offset=offset, velocity=torch.zeros_like(offset),
                                   weights=torch.full((16, N), 1.0 / N, device=self.device),
                                   joints_uv=joints.clone())

    def _image(self, frame: np.ndarray) -> torch.Tensor:
        if not (isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] == 3):
            raise UserError("a frame must be an (H, W, 3) image")
        return torch.from_numpy(np.ascontiguousarray(frame.transpose(2, 0, 1))).to(
            self.device, torch.float32)                                  # (3, H, W)

    def patch_points(self, joint: int, parent_uv: torch.Tensor,
                     joint_uv: torch.Tensor) -> torch.Tensor:
        """Patch points ``(N, P, 2)`` of ``joint`` for candidates ``joint_uv (N, 2)``, its
        parent at ``parent_uv (2,)`` (ignored for the root)."""
        if joint == ROOT:
            return box_patch_points(joint_uv, self.root_size, self.grid)
        return segment_patch_points(parent_uv.expand_as(joint_uv), joint_uv,
                                    self.widths[joint - 1], self.grid)

    def match(self, image: torch.Tensor, joint: int, parent_uv: torch.Tensor,
              joint_uv: torch.Tensor) -> torch.Tensor:
        """Bhattacharyya match ``(N,)`` of candidates ``joint_uv (N, 2)`` against the first
        frame's patch."""
        colours, inside = sample_colours(image, self.patch_points(joint, parent_uv, joint_uv))
        return bhattacharyya(patch_histogram(colours, inside),
                             self.ref_hist[joint])

    def step(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Track one frame; returns ``joints_uv (16, 2)`` and ``scores (16,)`` (the match of
        each joint's estimated patch)."""
        cfg, st = self.config, self.state
        image = self._image(frame)
        joints_uv = torch.empty_like(st.joints_uv)
        scores = torch.empty(16, device=self.device)
        lo, hi = cfg.stretch
        for j in range(16):  # PARENTS[j] < j: the index order is parents first
            idx = systematic_resample(st.weights[j], self.generator)
            offset, velocity = st.offset[j, idx], st.velocity[j, idx]    # (N, 2)
            noise_px = self.root_noise_px if j == ROOT else self.joint_noise_px[j - 1]
            shape = offset.shape
            velocity = (cfg.damping * velocity + cfg.velocity_noise * noise_px
                        * torch.randn(shape, generator=self.generator, device=self.device))
            new = offset + velocity + noise_px * torch.randn(
                shape, generator=self.generator, device=self.device)
            if j == ROOT:
                parent_uv = new.new_zeros(2)
                cand = new
            else:
                length = new.norm(dim=-1, keepdim=True).clamp_min(1e-6)
                rest = self.rest_length[j - 1]
                new = new * (length.clamp(lo * rest, hi * rest) / length)
                parent_uv = joints_uv[PARENTS[j]]
                cand = parent_uv + new                                   # (N, 2)
            bc = self.match(image, j, parent_uv, cand)                   # (N,)
            logw = -cfg.likelihood_lambda * (1.0 - bc)
            w = torch.softmax(logw, 0)
            estimate = (w[:, None] * new).sum(0)                         # (2,)
            joints_uv[j] = estimate if j == ROOT else parent_uv + estimate
            st.offset[j], st.velocity[j], st.weights[j] = new, velocity, w
            scores[j] = self.match(image, j, parent_uv, joints_uv[j][None])[0]
        st.joints_uv = joints_uv
        return joints_uv.cpu().numpy().astype(float), scores.cpu().numpy().astype(float)


# ----------------------------------------------------------------------------- running on a video

def read_init(path: str | os.PathLike, image_size: tuple[int, int]) -> tuple[int, np.ndarray,
                                                                              np.ndarray]:
    """INIT.json -> ``(frame, joints_uv (16, 2), widths_px (15,))``, through
    :func:`torchtrack.annotation.load_init` (which checks it and fills default widths)."""
    ann = load_init(path, image_size)
    return int(ann.frame), np.array(ann.joints_uv, float), np.array(ann.widths_px, float)


def frame_range(first: int, frames: int, start: int | None, end: int | None
                ) -> tuple[int, int]:
    """The frames a baseline writes, ``start <= frame < end``, checked: from the annotated
    frame ``first`` (default) to the video's end ``frames`` (default, and at most)."""
    if not 0 <= first < frames:
        raise UserError(f"INIT.json annotates frame {first}, but the video has {frames} frames")
    start = first if start is None else int(start)
    end = frames if end is None else min(int(end), frames)
    if start < first:
        raise UserError(f"--start {start} is before the annotated frame {first}")
    if start >= frames:
        raise UserError(f"--start {start} is past the video's last frame ({frames - 1})")
    if end <= start:
        raise UserError(f"--end {end} leaves no frames after --start {start}")
    return start, end


@dataclass
class Baseline2DRun:
    """What :func:`track_video` did."""
    outdir: Path
    first_frame: int
    last_frame: int
    frames_tracked: int
    fps: float


def track_video(video: str | os.PathLike, init: str | os.PathLike, outdir: str | os.PathLike, *,
                config: Baseline2DConfig = Baseline2DConfig(), seed: int = 0,
                start: int | None = None, end: int | None = None,
                device: str = "cpu") -> Baseline2DRun:
    """Track ``video`` from its INIT.json annotation and write a results folder.

    Rows are written for frames ``start <= frame < end`` (default: from the annotated frame
    to the end); tracking always begins at the annotated frame, whose row holds the
    annotation. ``joints3d`` and ``angles`` are empty (this tracker has no 3D model); the
    scores are the patch matches. ``track.json`` records the settings and the speed.
    """
    reader = VideoReader(video)
    first, joints, widths = read_init(init, reader.size)
    start, end = frame_range(first, len(reader), start, end)
    if config.particles < 1:
        raise UserError("--particles must be at least 1")
    gen = torch.Generator(device=device).manual_seed(int(seed))
    outdir = Path(outdir)
    tracker = None
    nan3, nan_angles = np.full((16, 3), np.nan), np.full((15, 3), np.nan)
    written, last = 0, start - 1
    t0 = time.perf_counter()
    with ResultsWriter(outdir) as writer:
        try:
            for i, frame in reader.frames(first, end):
                if tracker is None:
                    tracker = DeformablePatchTracker(frame, joints, widths, config, gen, device)
                    uv, scores = joints, np.ones(16)
                else:
                    uv, scores = tracker.step(frame)
                if i >= start:
                    writer.write(i, uv, nan3, nan_angles, scores)
                    written, last = written + 1, i
        except CorruptFrame as e:
            raise UserError(f"{video}: {e}; results up to frame {last} are in {outdir}") from None
    elapsed = time.perf_counter() - t0
    fps = (last - first + 1) / elapsed if elapsed > 0 else 0.0
    meta = {"tracker": "baseline2d", "video": str(video), "init": str(init),
            "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
            "seed": int(seed), "start": start, "end": end, "frames_tracked": written,
            "fps_achieved": round(fps, 2), "widths_px": [float(w) for w in widths]}
    (outdir / "track.json").write_text(json.dumps(meta, indent=2) + "\n")
    return Baseline2DRun(outdir, start, last, written, fps)
