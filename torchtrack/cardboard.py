"""The cardboard appearance model and its deformed template (paper sections 2.2, 3.2, 4).

One rectangle per segment, cut from the annotated first frame, plus one around the pelvis for
the root. Each rectangle's pixels are stored in the segment's rest frame; a candidate pose
rotates them, places them at the parent joint, projects every pixel with its own depth (the
deformed template), looks the frame up there and scores the match.

Conventions (owned here)
------------------------
* Pixels: the centre of pixel (column i, row j) is (u, v) = (i, j) (INTERFACE.md). The nearest
  pixel of a point is ``(floor(u + 0.5), floor(v + 0.5))``; a point is inside the frame when that
  pixel is, i.e. ``-0.5 <= u < W - 0.5`` and ``-0.5 <= v < H - 0.5``.
* ``grid_sample`` normalisation (the kornia reference path): ``align_corners=True``, so
  ``x_norm = 2 u / (W - 1) - 1`` and ``y_norm = 2 v / (H - 1) - 1`` (pixel centres map to the
  grid exactly; kornia's ``normalize_pixel_coordinates``), bilinear, border padding.
* Template pixels: ``local`` is in metres in the segment's *rest* frame (camera axes x right,
  y down, z forward; ``skeleton.REST_AXIS``/``REST_SIGN`` give the bone's rest direction). The
  annotated bone is rotated in the image plane onto its rest direction and scaled by ``s``
  (metres per pixel at the subject's depth); ``z = 0``. Origin: the segment's parent joint.
* Deformation: ``pixel_cam = origin_cam + R @ local`` with ``R`` the segment frame's global
  rotation (rest frame -> camera) and ``origin_cam`` its parent joint in camera metres; then
  ``u = f x / z + cx``, ``v = f y / z + cy`` — the paper's per-pixel scale ``s_p = z_p / f``.
* Rectangles are indexed like segments (``s = joint - 1``, ``skeleton.SEGMENTS``); index
  ``ROOT = S`` is the pelvis rectangle (origin the pelvis, rest frame the root frame).
* Frame maps are padded by one pixel on every side and flattened: padded index
  ``(v + 1) (W + 2) + (u + 1)`` (``FrameMaps.stride = W + 2``). The border and every pixel that
  may not be sampled (claimed) hold the sentinel bin ``K``, so "outside the frame" costs no
  test in the hot loop: coordinates are clamped to ``[-1, W]`` and ``[-1, H]`` and land on the
  border.
"""
from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, replace

import numpy as np
import torch
from kornia.geometry.conversions import normalize_pixel_coordinates
from torch import nn

from .errors import UserError, check_tensor
from .histogram import bhattacharyya, color_bins, hard_histogram, num_bins, soft_histogram
from .skeleton import JOINT_INDEX, PARENTS, REST_AXIS, REST_SIGN, S, SEGMENTS

ROOT = S            # index of the pelvis rectangle in every Cardboard tensor
NEAR_M = 1e-3       # points nearer than this (or behind the camera) are never inside the frame


# --------------------------------------------------------------------------------------------
# The appearance model
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Template:
    """One rectangle's pixels, ready for the hot loop (see :meth:`Cardboard.segment`).

    Fields (P template pixels, K bins):
        local: ``(P, 3)`` rest-frame coordinates, metres.
        colors: ``(P, 3)`` first-frame colours in ``[0, 1]``, the frame's channel order.
        bins: ``(P,)`` long, their colour bins.
        weight: ``(P,)`` pixel weights (0 for padding, lower near the joint ends).
        along: ``(P,)`` position along the bone, 0 at the parent joint, 1 at the child.
        ref_hist: ``(K,)`` the weighted first-frame histogram.
        local_h: ``(4, P)`` homogeneous ``[local^T; 1]``, so that one matmul with ``[R | o]``
            deforms and places every pixel.
        sqrt_ref: ``(K + 1,)`` ``sqrt(ref_hist)`` with a 0 appended for the sentinel bin.
        weight_total: ``()`` sum of ``weight``.
        radius: ``()`` largest ``|local|``: a candidate whose origin is nearer the camera than
            ``radius + NEAR_M`` may have pixels behind it and is scored 0 by :func:`score_poses`.
        edge_h: ``(4, 2 E)`` homogeneous rest-frame points of ``E`` edge pairs along the
            rectangle's long sides (:func:`edge_points`: ``E`` just inside, then the ``E``
            just outside), or None: :func:`score_poses` then also gives each pose's edge score.
        part_bins: ``(K + 1,)`` bool, the bins that hold at least ``EDGE_PART`` of the
            reference histogram (the part's own colours; never the sentinel): the edge
            pairs' test, and what :attr:`FrameMaps.see_through` lets the part see.
        bins_small: ``bins`` in the frame maps' dtype (``uint8`` when ``K < 255``, else int32).
    """
    local: torch.Tensor
    colors: torch.Tensor
    bins: torch.Tensor
    weight: torch.Tensor
    along: torch.Tensor
    ref_hist: torch.Tensor
    local_h: torch.Tensor
    sqrt_ref: torch.Tensor
    weight_total: torch.Tensor
    radius: torch.Tensor
    edge_h: torch.Tensor | None = None
    part_bins: torch.Tensor | None = None
    bins_small: torch.Tensor | None = None

    @staticmethod
    def make(local, colors, bins, weight, along, ref_hist, edges=None) -> "Template":
        """Build a template and its derived tensors from ``(P, ...)`` pixel fields (and the
        ``(2 E, 3)`` edge points, if any)."""
        local_h = torch.cat([local.T, local.new_ones(1, local.shape[0])], 0)
        sqrt_ref = torch.cat([ref_hist.clamp_min(0).sqrt(), ref_hist.new_zeros(1)])
        edge_h = None
        part = torch.cat([ref_hist >= EDGE_PART, ref_hist.new_zeros(1, dtype=torch.bool)])
        radius = local.norm(dim=-1).max()
        if edges is not None:
            edge_h = torch.cat([edges.T, edges.new_ones(1, edges.shape[0])], 0).contiguous()
            radius = torch.maximum(radius, edges.norm(dim=-1).max())
        local_h = local_h.contiguous()
        small = bins.to(torch.uint8 if ref_hist.shape[-1] < 255 else torch.int32)
        return Template(local, colors, bins, weight, along, ref_hist, local_h, sqrt_ref,
                        weight.sum(), radius, edge_h, part, small)

    @property
    def num_pixels(self) -> int:
        return self.local.shape[0]

    def without_edges(self) -> "Template":
        """The template without its edge pairs (no edge score; the same ``radius``; its own
        colours ``part_bins`` kept)."""
        return replace(self, edge_h=None)

    def subset(self, index: torch.Tensor) -> "Template":
        """The template restricted to pixels ``index`` ``(P_eval,)`` (reference unchanged)."""
        edges = None if self.edge_h is None else self.edge_h[:3].T
        return Template.make(self.local[index], self.colors[index], self.bins[index],
                             self.weight[index], self.along[index], self.ref_hist, edges)


def random_subset(template: Template, p_eval: int, generator: torch.Generator) -> Template:
    """A random subset of ``p_eval`` weighted (non-padding) pixels, drawn without replacement.

    Scoring a fixed random subset is the cheapest way to trade accuracy for candidates: the
    histogram of 128 of 512 pixels already separates right from wrong poses.
    """
    live = (template.weight > 0).to(template.weight.dtype)
    count = int((live > 0).sum())
    if count == 0:
        raise UserError("the segment's cardboard rectangle has no pixels inside the first frame")
    index = torch.multinomial(live, min(p_eval, count), replacement=False, generator=generator)
    return template.subset(index.sort().values)


@dataclass(frozen=True)
class TemplateGroup:
    """Templates scored in one :func:`score_poses` call (e.g. the right and the left forearm):
    the poses come in equal blocks, one per template."""
    templates: tuple[Template, ...]

    @staticmethod
    def of(template: "Template | TemplateGroup") -> "TemplateGroup":
        return template if isinstance(template, TemplateGroup) else TemplateGroup((template,))

    @property
    def size(self) -> int:
        return len(self.templates)


@dataclass(frozen=True)
class Cardboard:
    """All rectangles of the first frame, padded to one dense tensor (R = S + 1 rectangles).

    Fields:
        local: ``(R, P, 3)`` rest-frame pixel coordinates, metres (0 for padding).
        colors: ``(R, P, 3)`` colours in ``[0, 1]``, channels in ``order``.
        bins: ``(R, P)`` long colour bins.
        weight: ``(R, P)`` pixel weights, 0 for padding.
        along: ``(R, P)`` position along the bone (0 parent joint, 1 child joint).
        uv_px: ``(R, P, 2)`` the pixels' positions in the first frame.
        ref_hist: ``(R, K)`` weighted reference histograms.
        rest_rotation: ``(R, 3, 3)`` rest frame -> camera rotation of each rectangle in the
            first frame (the in-plane rotation of the annotated bone away from its rest axis):
            with it and the annotated origin, :func:`deform_template` gives back ``uv_px``.
        scale_s: ``()`` metres per pixel used for ``local``.
        order: channel order of ``colors`` (``"bgr"`` or ``"rgb"``).
        edges: ``(R, 2 E, 3)`` rest-frame edge points of each rectangle (:func:`edge_points`),
            or None.
    """
    local: torch.Tensor
    colors: torch.Tensor
    bins: torch.Tensor
    weight: torch.Tensor
    along: torch.Tensor
    uv_px: torch.Tensor
    ref_hist: torch.Tensor
    rest_rotation: torch.Tensor
    scale_s: torch.Tensor
    order: str = "bgr"
    edges: torch.Tensor | None = None

    def segment(self, index: int) -> Template:
        """Rectangle ``index`` (a segment ``0..S-1`` or ``ROOT``) as a :class:`Template`."""
        return Template.make(self.local[index], self.colors[index], self.bins[index],
                             self.weight[index], self.along[index], self.ref_hist[index],
                             None if self.edges is None else self.edges[index])


def _rectangle_pixels(start: np.ndarray, end: np.ndarray, width: float, height: int,
                      width_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel centres of the rectangle on the bone start->end, and their ``along``."""
    bone = end - start
    length = float(np.hypot(*bone))
    axis = bone / length
    normal = np.array([-axis[1], axis[0]])
    corners = np.stack([start + normal * width / 2, start - normal * width / 2,
                        end + normal * width / 2, end - normal * width / 2])
    lo = np.clip(np.floor(corners.min(0)), 0, [width_px - 1, height - 1]).astype(int)
    hi = np.clip(np.ceil(corners.max(0)), 0, [width_px - 1, height - 1]).astype(int)
    us, vs = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    pix = np.stack([us.ravel(), vs.ravel()], 1).astype(np.float64)   # (M, 2), raster order
    rel = pix - start
    t = rel @ axis / length
    across = rel @ normal
    keep = (t >= 0) & (t <= 1) & (np.abs(across) <= width / 2)
    return pix[keep], t[keep]


EDGE_PAIRS = 12       # edge pairs per long side of a rectangle
EDGE_SPAN = (0.2, 0.8)  # where along the bone they lie (the ends overlap the neighbours)
EDGE_OFFSET = 0.3     # inner / outer point at (1 -+ this) times the half-width from the bone
EDGE_PART = 0.02      # a bin holding this share of a part's reference histogram is its colour


def edge_points(length: float, width: float, axis: int, sign: float,
                pairs: int = EDGE_PAIRS) -> np.ndarray:
    """``(2 E, 3)`` rest-frame points of a rectangle's edge pairs (``E = 2 pairs``): along both
    long sides, each pair one point just inside the side and one just outside it, at
    ``EDGE_OFFSET`` of the half-width. ``length``, ``width``: metres; ``axis``, ``sign``: the
    rest direction of the bone (:data:`torchtrack.skeleton.REST_AXIS`, ``REST_SIGN``).

    A pair straddles the part's outline where its inner point shows one of the part's own
    colours and its outer point does not (:attr:`Template.part_bins`). A template too narrow
    (or too small: the body's scale too far) lies inside a region of its own colour, where its
    pixels all match but its pairs do not straddle the outline; one lying on a cluttered
    background sees colour changes, but not from the part's colours to others.
    """
    t = np.linspace(*EDGE_SPAN, pairs)
    pts = []
    for offset in (1 - EDGE_OFFSET, 1 + EDGE_OFFSET):
        for side in (1.0, -1.0):
            p = np.zeros((pairs, 3))
            p[:, axis] = sign * t * length
            p[:, 1 - axis] = side * offset * width / 2
            pts.append(p)
    return np.concatenate(pts)


def build_cardboard(frame: torch.Tensor, joints_uv: torch.Tensor, widths_px: torch.Tensor,
                    scale_s: float | torch.Tensor, *, n_pixels: int = 512, order: str = "bgr",
                    root_up_fraction: float = 0.5, root_width_px: float | None = None,
                    end_fraction: float = 0.15, end_weight: float = 0.3,
                    generator: torch.Generator | None = None) -> Cardboard:
    """Cut the cardboard from the annotated first frame.

    Each segment's rectangle is centred on its bone: the midline is the bone, the midpoints of
    the short edges are the two joints, the width is ``widths_px``. The root's rectangle runs
    from the pelvis ``root_up_fraction`` of the way up the spine, as wide as the hips (or
    ``root_width_px``). Every rectangle keeps up to ``n_pixels`` of its pixels, stratified over
    its raster order (one random pixel per stratum, so the subset covers it evenly), padded
    with weight 0. Pixels within ``end_fraction`` of the bone's length from either joint overlap
    the neighbouring rectangles; their weight falls linearly to ``end_weight`` at the joint.

    Args:
        frame: ``(H, W, 3)`` uint8 first frame (numpy arrays are accepted), channels ``order``.
        joints_uv: ``(J, 2)`` annotated joints, pixels.
        widths_px: ``(S,)`` rectangle widths, pixels.
        scale_s: metres per pixel at the subject's depth (``s = z / f``).
        n_pixels: ``P``, pixels kept per rectangle.
        generator: for the stratified choice (default: seed 0, so the build is reproducible).

    Returns:
        a :class:`Cardboard` with ``R = S + 1`` rectangles (``ROOT = S`` last), on
        ``joints_uv``'s device, in its dtype.
    """
    if isinstance(frame, np.ndarray):
        frame = torch.from_numpy(np.ascontiguousarray(frame))
    check_tensor(frame, "frame", ["H", "W", 3])
    if frame.dtype != torch.uint8:
        raise UserError(f"frame must be uint8 (a video frame), got {frame.dtype}")
    check_tensor(joints_uv, "joints_uv", [len(PARENTS), 2])
    check_tensor(widths_px, "widths_px", [S])
    if not joints_uv.is_floating_point():
        raise UserError("joints_uv must be a floating tensor")
    if bool((widths_px <= 0).any()):
        raise UserError("every cardboard width in widths_px must be positive")
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    height, width_px = frame.shape[:2]
    dtype, device = joints_uv.dtype, joints_uv.device
    uv = joints_uv.detach().cpu().double().numpy()
    widths = widths_px.detach().cpu().double().numpy()
    s = float(scale_s)
    if not s > 0:
        raise UserError(f"scale_s (metres per pixel) must be positive, got {s}")
    frame_cpu = frame.cpu()

    pelvis, spine = uv[JOINT_INDEX["pelvis"]], uv[JOINT_INDEX["spine"]]
    hips = np.hypot(*(uv[JOINT_INDEX["l_hip"]] - uv[JOINT_INDEX["r_hip"]]))
    rects = [(uv[PARENTS[j]], uv[j], widths[j - 1], REST_AXIS[j - 1], REST_SIGN[j - 1],
              SEGMENTS[j - 1]) for j in range(1, S + 1)]
    rects.append((pelvis, pelvis + root_up_fraction * (spine - pelvis),
                  root_width_px if root_width_px is not None else max(hips, 1.0),
                  REST_AXIS[0], REST_SIGN[0], "pelvis"))

    fields = {k: [] for k in ("local", "colors", "bins", "weight", "along", "uv", "rot",
                              "edges")}
    for start, end, wid, axis, sign, name in rects:  # build time: one pass per rectangle
        length = float(np.hypot(*(end - start)))
        if length < 1.0:
            raise UserError(f"the annotated joints of segment {name!r} coincide; mark them apart")
        pix, t = _rectangle_pixels(start, end, float(wid), height, width_px)
        if len(pix) == 0:
            raise UserError(f"segment {name!r} lies outside the first frame; check the annotation")
        m = len(pix)
        if m > n_pixels:
            jitter = torch.rand(n_pixels, generator=generator, dtype=torch.float64).numpy()
            pick = np.minimum(((np.arange(n_pixels) + jitter) * m / n_pixels).astype(int), m - 1)
            pix, t = pix[pick], t[pick]
        # In-plane rotation taking the annotated bone onto its rest direction.
        rest = np.zeros(2)
        rest[axis] = sign
        bone = (end - start) / length
        theta = math.atan2(rest[1], rest[0]) - math.atan2(bone[1], bone[0])
        c, sn = math.cos(theta), math.sin(theta)
        q = np.array([[c, -sn], [sn, c]])
        local = np.zeros((n_pixels, 3))
        local[:len(pix), :2] = s * (pix - start) @ q.T
        rot = np.eye(3)
        rot[:2, :2] = q.T                                     # rest frame -> camera
        ramp = np.clip(np.minimum(t, 1 - t) / end_fraction, 0, 1) if end_fraction > 0 else 1
        wgt = np.zeros(n_pixels)
        wgt[:len(pix)] = end_weight + (1 - end_weight) * ramp
        along = np.zeros(n_pixels)
        along[:len(pix)] = t
        uv_pad = np.zeros((n_pixels, 2))
        uv_pad[:len(pix)] = pix
        fields["edges"].append(torch.from_numpy(edge_points(s * length, s * float(wid), axis,
                                                            float(sign))))
        ij = torch.from_numpy(pix.astype(np.int64))
        col = torch.zeros(n_pixels, 3, dtype=torch.float64)
        col[:len(pix)] = frame_cpu[ij[:, 1], ij[:, 0]].double() / 255
        for key, val in (("local", local), ("weight", wgt), ("along", along), ("uv", uv_pad),
                         ("rot", rot)):
            fields[key].append(torch.from_numpy(val))
        fields["colors"].append(col)

    def stack(key):
        return torch.stack(fields[key]).to(device=device, dtype=dtype)

    colors = stack("colors")
    weight = stack("weight")
    bins = color_bins(colors, order)
    ref_hist = hard_histogram(bins, weight, num_bins())
    return Cardboard(local=stack("local"), colors=colors, bins=bins, weight=weight,
                     along=stack("along"), uv_px=stack("uv"), ref_hist=ref_hist,
                     rest_rotation=stack("rot"),
                     scale_s=torch.tensor(s, dtype=dtype, device=device), order=order,
                     edges=stack("edges"))


# --------------------------------------------------------------------------------------------
# The deformed template
# --------------------------------------------------------------------------------------------

def deform_template(local: torch.Tensor, rotation: torch.Tensor, origin_cam: torch.Tensor,
                    focal_px: float | torch.Tensor,
                    principal_px: tuple[float, float] | torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Place and project the template for every candidate pose (the deformed template).

    Args:
        local: ``(P, 3)`` rest-frame pixel coordinates, metres.
        rotation: ``(N, 3, 3)`` the segment frame's global rotation (rest frame -> camera).
        origin_cam: ``(N, 3)`` the parent joint, camera metres.
        focal_px: focal length ``f``, pixels.
        principal_px: ``(cx, cy)``, pixels.

    Returns:
        ``uv_px (N, P, 2)`` and ``depth (N, P)`` (camera z, metres). Points at
        ``z <= NEAR_M`` get ``u = v = -inf`` (outside any frame).
    """
    check_tensor(local, "local", ["P", 3])
    check_tensor(rotation, "rotation", ["N", 3, 3])
    check_tensor(origin_cam, "origin_cam", [rotation.shape[0], 3])
    return _deform(local, rotation, origin_cam, focal_px, principal_px)


def _deform(local, rotation, origin_cam, focal_px, principal_px):
    """:func:`deform_template` without its checks (for inputs the tracker made itself)."""
    cam = torch.matmul(rotation, local.T) + origin_cam[:, :, None]    # (N, 3, P)
    depth = cam[:, 2]
    cx, cy = principal_px[0], principal_px[1]
    in_front = depth > NEAR_M
    inv = torch.where(in_front, focal_px / depth.clamp_min(NEAR_M), torch.zeros_like(depth))
    far = torch.full_like(depth, -math.inf)
    u = torch.where(in_front, cam[:, 0] * inv + cx, far)
    v = torch.where(in_front, cam[:, 1] * inv + cy, far)
    return torch.stack([u, v], -1), depth                             # (N, P, 2), (N, P)


def in_frame(uv_px: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``(*, 2) -> (*,)`` bool: the nearest pixel lies inside an ``H x W`` frame."""
    u, v = uv_px[..., 0], uv_px[..., 1]
    return (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)


def sample_colors(image: torch.Tensor, uv_px: torch.Tensor) -> torch.Tensor:
    """Bilinear colours at sub-pixel positions by kornia grid sampling (the reference path).

    Args:
        image: ``(C, H, W)`` float frame (or ``(H, W, 3)`` uint8, converted to ``[0, 1]``).
        uv_px: ``(N, P, 2)`` pixel positions.

    Returns:
        ``(N, P, C)``, differentiable in ``image`` and ``uv_px``; outside the frame the border
        colour (mask with :func:`in_frame`).
    """
    if image.dtype == torch.uint8:
        check_tensor(image, "image", ["H", "W", 3])
        image = image.permute(2, 0, 1).to(uv_px.dtype) / 255
    check_tensor(image, "image", ["C", "H", "W"])
    check_tensor(uv_px, "uv_px", ["N", "P", 2], finite=False)
    _, height, width = image.shape
    grid_norm = normalize_pixel_coordinates(uv_px.nan_to_num(0, 0, 0), height, width)
    out = nn.functional.grid_sample(image[None], grid_norm[None], mode="bilinear",
                                    padding_mode="border", align_corners=True)  # (1, C, N, P)
    return out[0].permute(1, 2, 0)


# --------------------------------------------------------------------------------------------
# Per-frame maps: occlusion, claims, foreground
# --------------------------------------------------------------------------------------------

def _disk_offsets(radius: int, device: torch.device) -> torch.Tensor:
    r = torch.arange(-radius, radius + 1, device=device)
    du, dv = torch.meshgrid(r, r, indexing="xy")
    keep = du ** 2 + dv ** 2 <= radius ** 2 + radius
    return torch.stack([du[keep], dv[keep]], -1)                      # (D, 2)


def _splat_index(uv_px: torch.Tensor, height: int, width: int, radius: int):
    """Flat indices ``(M*D,)`` of the disk around each point, and a keep mask."""
    pix = torch.floor(uv_px.detach() + 0.5).long()                    # (M, 2)
    pts = pix[:, None, :] + _disk_offsets(radius, uv_px.device)       # (M, D, 2)
    keep = (pts[..., 0] >= 0) & (pts[..., 0] < width) & (pts[..., 1] >= 0) & (pts[..., 1] < height)
    flat = (pts[..., 1] * width + pts[..., 0]).clamp(0, height * width - 1)
    return flat.reshape(-1), keep.reshape(-1)


def new_depth_buffer(height: int, width: int, like: torch.Tensor) -> torch.Tensor:
    """An empty ``(H, W)`` depth buffer (``inf``: nothing placed), ``like``'s dtype/device."""
    return torch.full((height, width), math.inf, dtype=like.dtype, device=like.device)


def splat_depth(buffer: torch.Tensor, uv_px: torch.Tensor, depth: torch.Tensor,
                radius: int = 1) -> torch.Tensor:
    """Splat placed pixels into a depth buffer (nearest wins); returns a new buffer.

    Args:
        buffer: ``(H, W)`` depths, ``inf`` where nothing is placed.
        uv_px: ``(M, 2)`` placed pixels (e.g. a chosen candidate's deformed template).
        depth: ``(M,)`` their depths, metres.
        radius: each pixel covers the disk of this radius (fills gaps between template pixels).

    Returns:
        ``(H, W)`` the buffer with ``min(buffer, depth)`` over each disk.
    """
    check_tensor(buffer, "buffer", ["H", "W"], finite=False)
    check_tensor(uv_px, "uv_px", ["M", 2], finite=False)
    check_tensor(depth, "depth", [uv_px.shape[0]], finite=False)
    height, width = buffer.shape
    flat, keep = _splat_index(uv_px.nan_to_num(-1e9, -1e9, -1e9), height, width, radius)
    n_disk = flat.numel() // max(uv_px.shape[0], 1)
    vals = depth.detach().repeat_interleave(n_disk)
    vals = torch.where(keep, vals, torch.full_like(vals, math.inf))
    out = buffer.reshape(-1).scatter_reduce(0, flat, vals, reduce="amin")
    return out.reshape(height, width)


def splat_claimed(claimed: torch.Tensor, uv_px: torch.Tensor, radius: int = 1) -> torch.Tensor:
    """Mark the disks around ``uv_px (M, 2)`` in a ``(H, W)`` bool claimed map (new map)."""
    check_tensor(claimed, "claimed", ["H", "W"])
    height, width = claimed.shape
    flat, keep = _splat_index(uv_px.nan_to_num(-1e9, -1e9, -1e9), height, width, radius)
    out = claimed.reshape(-1).clone()
    out[flat[keep]] = True
    return out.reshape(height, width)


@dataclass(frozen=True)
class FrameMaps:
    """What every candidate of one frame (and one tracking step) looks up.

    Padded, flattened maps (``(H + 2) * (W + 2)``, see the module convention):
        bins: colour bins, ``uint8`` when ``K < 255`` (else int32); ``K`` on the border and on
            claimed pixels.
        fg: ``uint8`` foreground probability times 255 (0 on the border / claimed), or None.
        depth: ``float16`` depth buffer plus the occlusion margin (``inf`` = nothing placed),
            or None. float16 is exact to about 2 mm at 4 m, well inside any useful margin.
        height, width: the frame's ``H``, ``W``; num_bins: ``K``.
        margin_m: the occlusion margin already added to ``depth``.
        unshown: ``((H + 2) * (W + 2),)`` bool or None: where the nearest placed segment that
            marks its pixels (:func:`torchtrack.tracker._splat_into`) does not show one of its
            own colours there.
        see_through: score templates seeing through those pixels: one that lies behind sees
            such a pixel (it is neither hidden nor covered) where the pixel shows one of the
            template's own colours (:attr:`Template.part_bins`): a bare forearm across the
            shirt is not hidden by the chest, nor is its skin the chest's to explain.
    """
    bins: torch.Tensor
    fg: torch.Tensor | None
    depth: torch.Tensor | None
    height: int
    width: int
    num_bins: int
    margin_m: float = 0.0
    unshown: torch.Tensor | None = None
    see_through: bool = False

    @property
    def stride(self) -> int:
        """Row stride of the padded maps, ``W + 2``."""
        return self.width + 2

    @property
    def num_pixels(self) -> int:
        """Length of one padded flat map, ``(H + 2) * (W + 2)``."""
        return (self.height + 2) * (self.width + 2)

    def with_group_depths(self, count: int) -> "FrameMaps":
        """These maps with ``count`` copies of the depth map end to end: scored with a
        :class:`TemplateGroup` of ``count`` templates, each group sees only its own copy (two
        limbs placed at once, each as if the other were not there yet)."""
        return replace(self, depth=self.depth.repeat(count))

    def group_depth(self, index: int) -> "FrameMaps":
        """Group ``index``'s maps: its own depth map where :meth:`with_group_depths` made one
        per group (a view: splatting into it writes into that group's map), else these."""
        size = self.num_pixels
        if self.depth is None or self.depth.numel() == size:
            return self
        return replace(self, depth=self.depth[index * size:(index + 1) * size])


def _pad_flat(x: torch.Tensor, value) -> torch.Tensor:
    """``(H, W) -> ((H + 2) * (W + 2),)`` padded flat map (module convention)."""
    return nn.functional.pad(x[None], (1, 1, 1, 1), value=value)[0].reshape(-1)


def prepare_frame(bins: torch.Tensor, *, fg: torch.Tensor | None = None,
                  claimed: torch.Tensor | None = None, depth_buffer: torch.Tensor | None = None,
                  margin_m: float = 0.03, num_bins_k: int | None = None,
                  unshown: torch.Tensor | None = None) -> FrameMaps:
    """Fold the frame's bins, claims, foreground and occluders into lookup maps.

    Args:
        bins: ``(H, W)`` long colour bins (:func:`histogram.quantize_colors`, once per frame).
        fg: ``(H, W)`` foreground probability in ``[0, 1]``, or None.
        claimed: ``(H, W)`` bool, pixels already explained by a placed segment (the tracker
            leaves the margin near the shared joint unclaimed), or None.
        depth_buffer: ``(H, W)`` depths of placed segments (:func:`splat_depth`), or None.
        margin_m: a pixel is hidden where ``depth_buffer < its depth - margin_m``.
        num_bins_k: ``K`` (default: the histogram module's).
        unshown: ``(H, W)`` bool, placed pixels that do not show their segment's colours
            (:attr:`FrameMaps.unshown`), or None.

    Returns:
        :class:`FrameMaps`.
    """
    check_tensor(bins, "bins", ["H", "W"])
    height, width = bins.shape
    k = num_bins() if num_bins_k is None else num_bins_k
    small = bins.to(torch.uint8 if k < 255 else torch.int32)
    if claimed is not None:
        check_tensor(claimed, "claimed", [height, width])
        small = small.masked_fill(claimed, k)
    fg_map = None
    if fg is not None:
        check_tensor(fg, "fg", [height, width])
        fg_u8 = (fg.clamp(0, 1) * 255).round().to(torch.uint8)
        if claimed is not None:
            fg_u8 = fg_u8.masked_fill(claimed, 0)
        fg_map = _pad_flat(fg_u8, 0)
    depth_map = None
    if depth_buffer is not None:
        check_tensor(depth_buffer, "depth_buffer", [height, width], finite=False)
        depth_map = _pad_flat((depth_buffer + margin_m).to(torch.float16), math.inf)
    unshown_map = None
    if unshown is not None:
        check_tensor(unshown, "unshown", [height, width])
        unshown_map = _pad_flat(unshown.to(torch.uint8), 0).bool()
    return FrameMaps(_pad_flat(small, k), fg_map, depth_map, height, width, k, float(margin_m),
                     unshown_map)


def splat_maps(maps: FrameMaps, uv_px: torch.Tensor, depth: torch.Tensor | None = None, *,
               radius: int = 1, claim: bool = False) -> FrameMaps:
    """Place a chosen segment into the frame maps (new maps; the input is unchanged).

    Args:
        maps: the current :class:`FrameMaps`.
        uv_px: ``(M, 2)`` the placed segment's pixels (its deformed template).
        depth: ``(M,)`` their depths; written as ``min(map, depth + maps.margin_m)`` into
            ``maps.depth`` (which must exist: give ``prepare_frame`` a depth buffer).
        radius: disk radius around each pixel (closes the gaps between template pixels).
        claim: also mark the disks claimed (sentinel bin, foreground 0).

    Returns:
        :class:`FrameMaps`.
    """
    check_tensor(uv_px, "uv_px", ["M", 2], finite=False)
    flat, keep = _splat_index(uv_px.nan_to_num(-1e9, -1e9, -1e9), maps.height, maps.width,
                              radius)
    # unpadded (v * W + u) -> padded ((v + 1) (W + 2) + (u + 1))
    flat = flat + 2 * torch.div(flat, maps.width, rounding_mode="floor") + maps.stride + 1
    flat = flat[keep]
    new_depth, bins, fg = maps.depth, maps.bins, maps.fg
    if depth is not None:
        if maps.depth is None:
            raise UserError("splat_maps needs maps prepared with a depth_buffer")
        check_tensor(depth, "depth", [uv_px.shape[0]], finite=False)
        n_disk = keep.numel() // max(uv_px.shape[0], 1)
        vals = (depth.detach() + maps.margin_m).repeat_interleave(n_disk)[keep]
        new_depth = maps.depth.scatter_reduce(0, flat, vals.to(maps.depth.dtype), reduce="amin")
    if claim:
        bins = bins.index_fill(0, flat, maps.num_bins)
        fg = None if fg is None else fg.index_fill(0, flat, 0)
    return replace(maps, bins=bins, fg=fg, depth=new_depth)


# --------------------------------------------------------------------------------------------
# Scoring
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scores:
    """Per-candidate match terms, each ``(N,)`` in ``[0, 1]``.

    Fields:
        bhattacharyya: histogram of the valid template pixels' frame bins against the
            segment's first-frame histogram.
        agreement: weighted share of valid pixels whose frame bin equals the template's own
            bin there (the spatial layout: the deformed template predicts each pixel's colour).
        coverage: weighted share of template pixels that are valid (inside the frame, not
            claimed, not hidden by a nearer placed segment).
        foreground: weighted mean foreground probability over valid pixels (1 without a map).
        explains: weighted share of all template pixels that are valid, foreground (weighted
            by its probability; 1 without a map) and covered by no placed segment at all, in
            front or behind (``inf`` in the depth buffer): what the pose explains that nothing
            placed explains yet. A limb folded onto its own parent, or onto the torso, explains
            little; the same limb off the body on the background nothing either.
        edge: share of the template's edge pairs (:func:`edge_points`) that cross the part's
            outline: the inner point in one of its colours (:attr:`Template.part_bins`), the
            outer one inside the frame and not; None for templates without edge pairs.
    """
    bhattacharyya: torch.Tensor
    agreement: torch.Tensor
    coverage: torch.Tensor
    foreground: torch.Tensor
    explains: torch.Tensor
    edge: torch.Tensor | None = None

    def terms(self) -> tuple[torch.Tensor, ...]:
        """The fields that are set, in order."""
        return tuple(t for t in (self.bhattacharyya, self.agreement, self.coverage,
                                 self.foreground, self.explains, self.edge) if t is not None)


def _score_index(maps: FrameMaps, flat: torch.Tensor, depth: torch.Tensor | None,
                 template: Template) -> Scores:
    """Score candidates from padded flat indices ``(N, P)`` (int32/int64) and depths."""
    n, p = flat.shape
    k = maps.num_bins
    weight = template.weight
    shown = None                                   # (N, P) uint8: 1 where not hidden
    free = None                                    # (N, P) uint8: 1 where nothing is placed
    got = None                                     # (N, P) bins, where looked up early
    if maps.depth is not None and depth is not None:
        placed = maps.depth.index_select(0, flat.reshape(-1)).view(n, p)
        hidden = placed < depth
        free = placed.isinf()
        if maps.see_through and maps.unshown is not None:
            index = flat.reshape(-1)
            got = maps.bins.index_select(0, index).view(n, p)
            own = template.part_bins.index_select(0, got.reshape(-1).long())
            through = (maps.unshown.index_select(0, index) & own).view(n, p)
            hidden = hidden & ~through
            free = free | through
        free = free.view(torch.uint8)
        if maps.bins.dtype == torch.uint8:
            shown = (~hidden).view(torch.uint8)
        else:
            # A hidden pixel looks up padded index 0 instead, a border pixel: sentinel bin K
            # and foreground 0, as if masked.
            flat = flat.masked_fill(hidden, 0)
            got = None
    if got is None:
        got = maps.bins.index_select(0, flat.reshape(-1)).view(n, p)  # (N, P) bins
    if shown is not None:
        # Hidden pixels read the sentinel bin K, the largest: byte arithmetic is far cheaper
        # here than a masked_fill (measured: 23 against 148 us for 512 x 256).
        got = torch.maximum(got, (1 - shown) * k)
    # Empty bins start at a tiny normal number, not 0: sqrt(0) is ~30x slower than sqrt(x)
    # on some x86 CPUs (measured here), and 1e-30 changes no score by more than 1e-14.
    counts = torch.full((n, k + 1), _COUNT_FLOOR, dtype=weight.dtype, device=weight.device)
    counts.scatter_add_(1, got.long(), weight.expand(n, p))
    valid_w = (template.weight_total - counts[:, k]).clamp_min(0)      # (N,)
    denom = valid_w.clamp_min(torch.finfo(weight.dtype).tiny)
    bc = (counts.sqrt_() @ template.sqrt_ref) / denom.sqrt()
    bc = torch.where(valid_w > 0, bc, torch.zeros_like(bc))
    own = template.bins_small
    if own is None or own.dtype != got.dtype:
        own = template.bins.to(got.dtype)
    same = got == own                                                  # (N, P)
    # bool -> float through a uint8 view: a plain byte conversion, ~5x faster on CPU.
    agreement = same.view(torch.uint8).to(weight.dtype) @ weight / denom
    if maps.fg is not None:
        fg = maps.fg.index_select(0, flat.reshape(-1)).view(n, p)
        if shown is not None:
            fg = fg * shown
        foreground = fg.to(weight.dtype) @ weight / (255 * denom)
    else:
        foreground = torch.ones_like(valid_w)
    total = template.weight_total.clamp_min(torch.finfo(weight.dtype).tiny)
    coverage = valid_w / total
    if free is None:                               # nothing placed: every valid pixel is free
        explains = foreground * coverage
    elif maps.fg is not None:                      # fg is 0 on the border and claimed pixels
        explains = (fg * free).to(weight.dtype) @ weight / (255 * total)
    else:
        explains = ((got != k).view(torch.uint8) * free).to(weight.dtype) @ weight / total
    return Scores(bc.clamp(0, 1), agreement.clamp(0, 1), coverage.clamp(0, 1),
                  foreground.clamp(0, 1), explains.clamp(0, 1))


def _padded_index(uv_shifted: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Padded flat index of each point's nearest pixel, the border where outside the frame.

    Args:
        uv_shifted: ``(2, N, P)`` pixel positions plus 1.5 (so every clamped value is positive
            and truncation is the floor of ``u + 0.5`` in padded coordinates); clamped in place.

    Returns:
        ``(N, P)`` int32 indices into the ``(H + 2) * (W + 2)`` maps.
    """
    uv_shifted[0].clamp_(0.5, width + 1.5)
    uv_shifted[1].clamp_(0.5, height + 1.5)
    uv_i = uv_shifted.to(torch.int32)                                   # (2, N, P)
    return torch.add(uv_i[0], uv_i[1], alpha=width + 2)


def score_candidates(maps: FrameMaps, uv_px: torch.Tensor, template: Template,
                     depth: torch.Tensor | None = None) -> Scores:
    """Score already-projected candidates by nearest-pixel lookups (the fast path).

    Args:
        maps: the frame's :class:`FrameMaps`.
        uv_px: ``(N, P, 2)`` template pixels' positions (:func:`deform_template`).
        template: the segment's :class:`Template` (same ``P``).
        depth: ``(N, P)`` their depths, needed for occlusion when ``maps.depth`` is set.

    Returns:
        :class:`Scores`.
    """
    check_tensor(uv_px, "uv_px", ["N", template.num_pixels, 2], finite=False)
    shifted = uv_px.nan_to_num(-math.inf).permute(2, 0, 1) + 1.5       # (2, N, P)
    return _score_index(maps, _padded_index(shifted, maps.width, maps.height), depth, template)


CPU_TILE = 512     # candidates per tile on CPU: the (tile, 3, P) intermediates stay in cache
_COUNT_FLOOR = 1e-30
_MIN_TILE = 128   # smaller tiles cost more in thread hand-off than they gain


def score_poses(maps: FrameMaps, template: Template | TemplateGroup, rotation: torch.Tensor,
                origin_cam: torch.Tensor, focal_px: float,
                principal_px: tuple[float, float], *, tile: int | None = None,
                executor: Executor | None = None) -> Scores:
    """Deform, project and score every candidate pose in one pass (the tracker's hot loop).

    What each candidate costs: one ``(3, 4) x (4, P)`` product (camera matrix, rotation,
    origin and the index shift folded into one ``(3, 4)`` per candidate, so it gives
    ``(f x + cx z, f y + cy z, z)``), one division by depth, one clamp, an int32 index, a
    ``uint8`` gather from the per-frame bin map (outside/claimed pixels land on the sentinel
    bin, no tests), one ``scatter_add`` into ``(N, K + 1)``, and two matrix-vector products
    (Bhattacharyya with the precomputed ``sqrt(ref)``, agreement with the weights).
    A candidate whose origin is within ``template.radius + NEAR_M`` of the camera plane (some
    of its pixels could be behind the camera), or whose pose is not finite, is scored 0.

    On CPU the batch is cut into tiles of ``tile`` candidates (default ``CPU_TILE``) so that
    every intermediate stays in the cache: the tiles are batches themselves, and at
    ``P = 512`` tiles of 512 run about 1.5-3x faster than one 4096 batch (measured here).
    Elsewhere the whole batch is one tile unless ``tile`` is given. With an ``executor`` (e.g. a
    ``ThreadPoolExecutor`` of one worker per core, and ``torch.set_num_threads(1)``) the tiles
    run concurrently (torch releases the GIL inside its kernels): on a machine shared with
    other jobs this is far steadier than torch's own intra-op threads, which stall at every
    operation's barrier when a core is taken away.

    Several segments can be scored in one call: with a :class:`TemplateGroup` of ``G``
    templates, the ``N`` poses are ``G`` equal blocks, block ``g`` posing template ``g`` (and
    seeing depth map ``g`` where ``maps`` holds one per group, :meth:`FrameMaps.with_group_depths`).
    Each block is tiled as above; what the call costs beyond its tiles is paid once.

    Args:
        maps: the frame's :class:`FrameMaps`.
        template: the segment's :class:`Template` (or a :func:`random_subset` of it), or a
            :class:`TemplateGroup`.
        rotation: ``(N, 3, 3)`` segment frame's global rotation per candidate.
        origin_cam: ``(N, 3)`` its parent joint, camera metres.
        focal_px: ``f``, pixels (a Python number).
        principal_px: ``(cx, cy)``, pixels (Python numbers).

    Returns:
        :class:`Scores`, each ``(N,)``.
    """
    check_tensor(rotation, "rotation", ["N", 3, 3], finite=False)   # shapes only: no host sync
    check_tensor(origin_cam, "origin_cam", [rotation.shape[0], 3], finite=False)
    group = TemplateGroup.of(template)
    if rotation.shape[0] % group.size:
        raise UserError(f"{rotation.shape[0]} poses do not split into {group.size} equal blocks")
    if len({t.edge_h is None for t in group.templates}) > 1:
        raise UserError("the templates of one call must all have edge points, or none")
    n = rotation.shape[0] // group.size
    projection, bad = _projections(group, rotation, origin_cam, focal_px, principal_px)
    if tile is None:
        tile = CPU_TILE if rotation.device.type == "cpu" else n
    # Equal tiles (666 -> 2 x 333, not 512 + 154), so that pool threads finish together; with
    # a pool, a batch of at least 2 * _MIN_TILE is cut in two even if it fits one tile.
    count = -(-n // tile) if tile > 0 else 1
    if executor is not None and n >= 2 * _MIN_TILE:
        count = max(count, 2)
    size = -(-n // count)
    tiles = [(g, g * n + i) for g in range(group.size) for i in range(0, n, size)]

    def run(tile_: tuple[int, int]) -> tuple[torch.Tensor, ...]:
        g, i = tile_
        end = min(i + size, (g + 1) * n)
        return _score_poses_tile(maps.group_depth(g), group.templates[g], projection[i:end])
    if len(tiles) == 1:
        terms = run(tiles[0])
    else:
        parts = list(executor.map(run, tiles) if executor is not None else map(run, tiles))
        terms = tuple(torch.cat(t) for t in zip(*parts))
    # The poses too near the camera or not finite: 0 (masked once, after the tiles).
    return Scores(*torch.stack(terms).masked_fill_(bad, 0.0).unbind(0))


def _projections(group: TemplateGroup, rotation: torch.Tensor, origin_cam: torch.Tensor,
                 focal_px: float, principal_px: tuple[float, float]
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Each pose's ``(3, 4)`` projection of homogeneous rest-frame points to ``(f x + cx z +
    1.5 z, f y + cy z + 1.5 z, z)`` (the shift of :func:`_padded_index` folded in), and which
    poses are scored 0: ``((N, 3, 4), (N,) bool)``.

    A pose whose origin is within its template's ``radius + NEAR_M`` of the camera plane, or
    whose pose is not finite, is swapped for a harmless one first, so that no per-pixel test
    (and no host sync) is needed for it. (A sum of the 12 entries is finite exactly when all
    are, for any pose below 1e37 m.)"""
    n = rotation.shape[0]
    f = float(focal_px)
    shift = (float(principal_px[0]) + 1.5, float(principal_px[1]) + 1.5)
    camera = rotation.new_tensor([[f, 0.0, shift[0]], [0.0, f, shift[1]], [0.0, 0.0, 1.0]])
    pose = torch.cat([rotation, origin_cam[:, :, None]], 2)             # (N, 3, 4)
    if group.size == 1:
        radius = group.templates[0].radius
    else:
        radius = torch.stack([t.radius for t in group.templates]).repeat_interleave(
            n // group.size)
    bad = ((origin_cam[:, 2] - radius) <= NEAR_M) | ~pose.view(n, 12).sum(1).isfinite()
    safe = pose.new_tensor([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 1.0]])
    return camera @ torch.where(bad[:, None, None], safe, pose), bad


def _score_poses_tile(maps: FrameMaps, template: Template, projection: torch.Tensor
                      ) -> tuple[torch.Tensor, ...]:
    """The :class:`Scores` terms of ``(n, 3, 4)`` projections of one template (before the
    poses of :func:`_projections`' ``bad`` are masked)."""
    n = projection.shape[0]
    # Rows (u, v, z) outermost, so that each is a contiguous (n, P) block for what follows.
    rows = projection.transpose(0, 1).reshape(3 * n, 4)

    def project(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cam = torch.mm(rows, points).view(3, n, -1)
        depth = cam[2].clamp_min_(NEAR_M)                               # (n, P), in place
        uv_shifted = cam[:2].div_(depth)                                # (2, n, P), in place
        return _padded_index(uv_shifted, maps.width, maps.height), depth
    flat, depth = project(template.local_h)
    scores = _score_index(maps, flat, depth, template)
    if template.edge_h is None:
        return scores.terms()
    # Outside the frame a point reads the sentinel bin K: never one of the part's colours,
    # and a pair whose outer point is outside is no evidence of an outline.
    got = maps.bins.index_select(0, project(template.edge_h)[0].reshape(-1)).long()
    part = template.part_bins.index_select(0, got).view(n, 2, -1)
    outside = got.view(n, 2, -1)[:, 1] != maps.num_bins             # in the frame
    edge = (part[:, 0] & ~part[:, 1] & outside).view(torch.uint8).sum(1)
    return scores.terms() + (edge.to(depth.dtype) / part.shape[2],)


def score_candidates_reference(image: torch.Tensor, uv_px: torch.Tensor, template: Template, *,
                               depth: torch.Tensor | None = None,
                               claimed: torch.Tensor | None = None,
                               depth_buffer: torch.Tensor | None = None,
                               fg: torch.Tensor | None = None, margin_m: float = 0.03,
                               unshown: torch.Tensor | None = None,
                               soft: bool = False, order: str = "bgr") -> Scores:
    """The plain path: kornia bilinear colours, explicit masks, histograms of those colours.

    With ``soft=True`` the Bhattacharyya term uses :func:`histogram.soft_histogram` and is
    differentiable in ``image`` and ``uv_px``. Same conventions as :func:`score_candidates`.

    Args:
        image: ``(C, H, W)`` float in ``[0, 1]`` or ``(H, W, 3)`` uint8.
        uv_px: ``(N, P, 2)``; depth: ``(N, P)`` or None.
        claimed, fg, depth_buffer: ``(H, W)`` maps or None.
        unshown: ``(H, W)`` bool or None: seen through where the pixel shows one of the
            template's own colours (:attr:`FrameMaps.see_through`).

    Returns:
        :class:`Scores`.
    """
    colors = sample_colors(image, uv_px)                               # (N, P, C)
    height, width = (image.shape[:2] if image.dtype == torch.uint8 else image.shape[1:])
    valid = in_frame(uv_px, height, width)
    if depth is not None:
        valid = valid & (depth > NEAR_M)
    pix = torch.floor(uv_px.detach().nan_to_num(0, 0, 0) + 0.5).long()
    flat = (pix[..., 1].clamp(0, height - 1) * width + pix[..., 0].clamp(0, width - 1))
    if claimed is not None:
        valid = valid & ~claimed.reshape(-1)[flat]
    through = torch.zeros_like(valid)
    if unshown is not None:
        own = template.part_bins[color_bins(colors.detach(), order)]
        through = unshown.reshape(-1)[flat] & own
    if depth_buffer is not None and depth is not None:
        valid = valid & ~((depth_buffer.reshape(-1)[flat] < depth - margin_m) & ~through)
    w = template.weight * valid                                        # (N, P)
    k = template.ref_hist.shape[0]
    if soft:
        hist = soft_histogram(colors, w, order=order)
    else:
        hist = hard_histogram(color_bins(colors, order), w, k)
    bc = bhattacharyya(hist, template.ref_hist)
    wsum = w.sum(-1)
    denom = wsum.clamp_min(torch.finfo(w.dtype).tiny)
    same = color_bins(colors.detach(), order) == template.bins
    agreement = (w * same).sum(-1) / denom
    coverage = wsum / template.weight.sum()
    fg_px = fg.reshape(-1)[flat] if fg is not None else torch.ones_like(w)
    foreground = (fg_px * w).sum(-1) / denom if fg is not None else torch.ones_like(wsum)
    free = (~torch.isfinite(depth_buffer.reshape(-1)[flat]) | through
            if depth_buffer is not None else torch.ones_like(valid))
    explains = (fg_px * w * free).sum(-1) / template.weight.sum()
    return Scores(bc, agreement, coverage, foreground, explains)


# --------------------------------------------------------------------------------------------
# The module
# --------------------------------------------------------------------------------------------

class CardboardRenderer(nn.Module):
    """The cardboard of one video, deformed and scored for batches of candidate poses.

    Holds the :class:`Cardboard` tensors as buffers (``.to(device)`` moves them) and the camera.
    ``forward(maps, segment, rotation (N, 3, 3), origin_cam (N, 3), subset=None) -> Scores`` is
    :func:`score_poses` for rectangle ``segment`` (``0..S-1`` or ``ROOT``), optionally on
    a fixed pixel ``subset`` ``(P_eval,)`` long.

    Args:
        cardboard: from :func:`build_cardboard`.
        focal_px: ``f``, pixels.
        principal_px: ``(cx, cy)``, pixels.
    """

    def __init__(self, cardboard: Cardboard, focal_px: float, principal_px: tuple[float, float]):
        super().__init__()
        self.focal_px = float(focal_px)
        self.principal_px = (float(principal_px[0]), float(principal_px[1]))
        self.order = cardboard.order
        for name in ("local", "colors", "bins", "weight", "along", "uv_px", "ref_hist",
                     "rest_rotation", "scale_s", "edges"):
            self.register_buffer(name, getattr(cardboard, name))

    def cardboard(self) -> Cardboard:
        """The buffers as a :class:`Cardboard` (on the module's device)."""
        return Cardboard(self.local, self.colors, self.bins, self.weight, self.along,
                         self.uv_px, self.ref_hist, self.rest_rotation, self.scale_s, self.order,
                         self.edges)

    def template(self, segment: int, subset: torch.Tensor | None = None) -> Template:
        """Rectangle ``segment`` as a :class:`Template`, optionally on ``subset (P_eval,)``."""
        tpl = self.cardboard().segment(segment)
        return tpl if subset is None else tpl.subset(subset)

    def deform(self, segment: int, rotation: torch.Tensor,
               origin_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`deform_template` of rectangle ``segment``: ``(N, P, 2)``, ``(N, P)``."""
        return deform_template(self.local[segment], rotation, origin_cam, self.focal_px,
                               self.principal_px)

    def forward(self, maps: FrameMaps, segment: int, rotation: torch.Tensor,
                origin_cam: torch.Tensor, subset: torch.Tensor | None = None) -> Scores:
        return score_poses(maps, self.template(segment, subset), rotation, origin_cam,
                           self.focal_px, self.principal_px)
