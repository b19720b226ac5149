"""Pictures of a track: the skeleton over the video, the 3D skeleton, angle and score curves.

Convention (owned here):

* Colours by the subject's own side, BGR for OpenCV: the subject's **right** side is **red**
  (``RIGHT_BGR``), the **left** side is **blue** (``LEFT_BGR``), the centre line (pelvis, spine,
  neck, head) is **green** (``CENTRE_BGR``). A bone takes the side of its child joint, so the
  shoulder and hip bones are coloured by side. Matplotlib curves use the same three colours.
* A lost joint is NaN in ``joints2d``; it and every bone that touches it are skipped.
* Pixels follow INTERFACE.md: the centre of pixel (i, j) is (u, v) = (i, j), u right, v down.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import UserError
from .results import Results, read_results
from .skeleton import (ANKLE_HEIGHT_FRACTION, JOINT_INDEX, JOINTS, PARENTS, REST_AXIS, SEGMENTS,
                       SIDE_OF_JOINT)
from .video import VideoReader, VideoWriter

RIGHT_BGR = (40, 40, 230)
LEFT_BGR = (230, 120, 30)
CENTRE_BGR = (40, 190, 40)
SIDE_BGR = {"r": RIGHT_BGR, "l": LEFT_BGR, "c": CENTRE_BGR}
JOINT_BGR: tuple[tuple[int, int, int], ...] = tuple(SIDE_BGR[s] for s in SIDE_OF_JOINT)
# (parent, child) joint index pairs of the 15 bones, in segment order.
BONES: tuple[tuple[int, int], ...] = tuple((PARENTS[j], j) for j in range(1, len(JOINTS)))

_SUB = 4  # fixed-point bits for sub-pixel cv2 drawing
_LOW_SCORE = 0.5


def _fixed(p: np.ndarray) -> tuple[int, int]:
    return int(round(p[0] * (1 << _SUB))), int(round(p[1] * (1 << _SUB)))


def draw_skeleton(frame_bgr: np.ndarray, joints2d: np.ndarray,
                  scores: np.ndarray | None = None, thickness: int | None = None) -> np.ndarray:
    """Draw the 2D skeleton on a copy of a frame.

    Bones are lines, joints are dots; right side red, left side blue, centre line green (see
    the module's convention). A joint whose score is below 0.5 is drawn as a ring instead of
    a dot, so weak matches stand out.

    Args:
        frame_bgr: ``(H, W, 3)`` uint8 BGR.
        joints2d: ``(16, 2)`` pixels (u, v); NaN marks a lost joint (skipped with its bones).
        scores: ``(16,)`` match scores in [0, 1], or None.
        thickness: bone line width in pixels; default scales with the image size.

    Returns:
        A new ``(H, W, 3)`` uint8 frame; the input is left untouched.
    """
    frame_bgr = np.asarray(frame_bgr)
    if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3 or frame_bgr.dtype != np.uint8:
        raise UserError(f"frame_bgr must be an (H, W, 3) uint8 image, got "
                        f"{frame_bgr.shape} {frame_bgr.dtype}")
    uv = np.asarray(joints2d, dtype=np.float64)
    if uv.shape != (len(JOINTS), 2):
        raise UserError(f"joints2d must have shape (16, 2), got {uv.shape}")
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if scores.shape != (len(JOINTS),):
            raise UserError(f"scores must have shape (16,), got {scores.shape}")
    out = frame_bgr.copy()
    h, w = out.shape[:2]
    if thickness is None:
        thickness = max(2, int(round(min(h, w) / 160)))
    radius = thickness + 2
    ok = np.isfinite(uv).all(axis=1) & (np.abs(uv) < 1e6).all(axis=1)
    for a, b in BONES:
        if ok[a] and ok[b]:
            cv2.line(out, _fixed(uv[a]), _fixed(uv[b]), JOINT_BGR[b], thickness,
                     cv2.LINE_AA, _SUB)
    for j in range(len(JOINTS)):
        if not ok[j]:
            continue
        weak = scores is not None and not (scores[j] >= _LOW_SCORE)
        centre = _fixed(uv[j])
        r = radius << _SUB
        cv2.circle(out, centre, r, (255, 255, 255), -1 if not weak else 2, cv2.LINE_AA, _SUB)
        cv2.circle(out, centre, max(1, r - (1 << _SUB)), JOINT_BGR[j],
                   -1 if not weak else 1, cv2.LINE_AA, _SUB)
    return out


def _as_track(results_or_joints2d) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``frames (F,)``, ``joints2d (F, 16, 2)``, ``scores (F, 16)`` or None."""
    if isinstance(results_or_joints2d, (str, os.PathLike)):
        results_or_joints2d = read_results(results_or_joints2d)
    if isinstance(results_or_joints2d, Results):
        r = results_or_joints2d
        return r.frames, r.joints2d, r.scores
    j2 = np.asarray(results_or_joints2d, dtype=np.float64)
    if j2.ndim != 3 or j2.shape[1:] != (len(JOINTS), 2):
        raise UserError(f"joints2d must have shape (F, 16, 2), got {j2.shape}")
    return np.arange(len(j2)), j2, None


def write_overlay(video_path_or_reader, results_or_joints2d, out_path: str | os.PathLike,
                  fps: float | None = None) -> int:
    """Write the video with the tracked skeleton drawn on it (``overlay.mp4``).

    Only the tracked frames are written, in order: the frame numbers of a results folder say
    which video frames they are; a bare ``(F, 16, 2)`` array means frames ``0 .. F-1``.

    Args:
        video_path_or_reader: a video path or image folder, or a :class:`VideoReader`.
        results_or_joints2d: a results folder path, a :class:`Results`, or ``(F, 16, 2)``
            pixels (NaN = lost).
        out_path: the ``.mp4`` to write (a path without suffix writes a PNG folder).
        fps: frames per second of the output; default the input video's.

    Returns:
        The number of frames written.
    """
    reader = (video_path_or_reader if isinstance(video_path_or_reader, VideoReader)
              else VideoReader(video_path_or_reader))
    frames, joints2d, scores = _as_track(results_or_joints2d)
    if len(frames) == 0:
        raise UserError("there are no tracked frames to draw")
    row_of = {int(f): i for i, f in enumerate(frames)}
    first, last = int(frames.min()), int(frames.max())
    n = 0
    with VideoWriter(out_path, fps or reader.fps, reader.size) as writer:
        for index, img in reader.frames(first, last + 1):
            i = row_of.get(index)
            if i is None:
                continue
            writer.write(draw_skeleton(img, joints2d[i], None if scores is None else scores[i]))
            n += 1
    if n == 0:
        raise UserError(f"the video {reader.path} has none of the tracked frames "
                        f"{first}..{last}")
    return n


# ----------------------------------------------------------------------------- the 3D view

VIEW_YAWS_DEG = (0.0, 45.0)
CONTACT_SHEET_BELOW = 60   # runs shorter than this get a PNG contact sheet, not a video
_GRID_BGR = (150, 150, 150)
_BACKGROUND_BGR = (250, 248, 245)


@dataclass(frozen=True)
class ViewRig:
    """The virtual cameras of the 3D view, fixed for a whole run so motion shows.

    Each panel looks at ``centre`` from ``distance_m`` away, its viewing direction turned by
    ``yaw`` about the vertical (camera -y) axis from the real camera's (``yaw = 0`` is the front
    view the real camera had; 45 degrees looks from the subject's left-front) and tilted down by
    ``elevation_deg``. Pinhole projection with ``focal_px``; ``principal_px`` per panel.

    Fields:
        centre: ``(3,)`` camera metres. floor_y: the floor's camera y (metres, y down).
        yaws_deg: one per panel. panel: ``(W, H)`` pixels of one panel.
        principal_px: ``(len(yaws_deg), 2)``.
    """
    centre: np.ndarray
    floor_y: float
    yaws_deg: tuple[float, ...]
    elevation_deg: float
    distance_m: float
    focal_px: float
    panel: tuple[int, int]
    principal_px: np.ndarray


def _view_camera(points_cam: np.ndarray, rig: ViewRig, view: int) -> np.ndarray:
    """``(..., 3)`` camera metres to ``(..., 3)`` in panel ``view``'s virtual camera axes."""
    yaw, elev = np.radians(rig.yaws_deg[view]), np.radians(rig.elevation_deg)
    q = np.asarray(points_cam, dtype=np.float64) - rig.centre
    x = np.cos(yaw) * q[..., 0] + np.sin(yaw) * q[..., 2]
    z = -np.sin(yaw) * q[..., 0] + np.cos(yaw) * q[..., 2]
    y = np.cos(elev) * q[..., 1] - np.sin(elev) * z
    z = np.sin(elev) * q[..., 1] + np.cos(elev) * z + rig.distance_m
    return np.stack([x, y, z], -1)


def _view_project(points_cam: np.ndarray, rig: ViewRig, view: int,
                  focal_px: float | None = None, principal=None) -> tuple[np.ndarray, np.ndarray]:
    """``(..., 3)`` camera metres -> ``uv_px (..., 2)`` in panel ``view`` and depth ``(...)``."""
    v = _view_camera(points_cam, rig, view)
    f = rig.focal_px if focal_px is None else focal_px
    c = rig.principal_px[view] if principal is None else principal
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = v[..., :2] / v[..., 2:] * f + c
    return uv, v[..., 2]


def _floor_y(joints3d: np.ndarray) -> float:
    """The floor's camera y: under the lowest ankle of the run by the ankle height."""
    lowest = np.fmax(joints3d[:, JOINT_INDEX["r_ankle"], 1], joints3d[:, JOINT_INDEX["l_ankle"], 1])
    standing = lowest - joints3d[:, JOINT_INDEX["head"], 1]                # (F,) NaN if lost
    standing = standing[np.isfinite(standing)]
    height = np.median(standing) / (1 - ANKLE_HEIGHT_FRACTION) if len(standing) else 1.7
    return float(np.max(lowest[np.isfinite(lowest)]) + ANKLE_HEIGHT_FRACTION * height)


def make_rig(joints3d: np.ndarray, panel: tuple[int, int] = (480, 480),
             yaws_deg: tuple[float, ...] = VIEW_YAWS_DEG, elevation_deg: float = 12.0,
             distance_m: float = 5.0) -> ViewRig:
    """Fit the 3D view's virtual cameras to a run so every joint of every frame is in view.

    Args:
        joints3d: ``(F, J, 3)`` camera metres, NaN = lost (at least one finite joint).
        panel: ``(W, H)`` of one panel in pixels.
    """
    j3 = np.asarray(joints3d, dtype=np.float64)
    ok = np.isfinite(j3).all(-1)
    if not ok.any():
        raise UserError("joints3d has no finite joint: nothing to draw in 3D")
    pts = j3[ok]                                                         # (P, 3)
    floor = _floor_y(j3) if np.isfinite(j3[:, [JOINT_INDEX["r_ankle"],
                                                  JOINT_INDEX["l_ankle"]]]).any() \
        else float(pts[:, 1].max())
    lo, hi = pts.min(0), pts.max(0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + floor) / 2, (lo[2] + hi[2]) / 2])
    rig = ViewRig(centre, floor, tuple(yaws_deg), elevation_deg, distance_m, 1.0, tuple(panel),
                  np.zeros((len(yaws_deg), 2)))
    w, h = panel
    # include the floor under the subject so the feet stand on the grid
    floor_pts = np.concatenate([pts, pts * [1, 0, 1] + [0, floor, 0]])
    boxes, scale = [], np.inf
    for v in range(len(yaws_deg)):
        uv, _ = _view_project(floor_pts, rig, v, 1.0, np.zeros(2))
        a, b = uv.min(0), uv.max(0)
        boxes.append((a, b))
        scale = min(scale, 0.80 * w / max(b[0] - a[0], 0.3 / distance_m),
                    0.80 * h / max(b[1] - a[1], 0.3 / distance_m))
    principal = np.array([[w / 2 - scale * (a[0] + b[0]) / 2, h / 2 - scale * (a[1] + b[1]) / 2]
                          for a, b in boxes])
    return ViewRig(centre, floor, tuple(yaws_deg), elevation_deg, distance_m, float(scale),
                   tuple(panel), principal)


def _grid_lines(rig: ViewRig, half_m: float = 2.0, step_m: float = 0.5) -> np.ndarray:
    """``(L, 2, 3)`` floor grid line end points, camera metres, centred under the subject."""
    ticks = np.arange(-half_m, half_m + 1e-9, step_m)
    cx, cz, y = rig.centre[0], rig.centre[2], rig.floor_y
    along_z = [((cx + t, y, cz - half_m), (cx + t, y, cz + half_m)) for t in ticks]
    along_x = [((cx - half_m, y, cz + t), (cx + half_m, y, cz + t)) for t in ticks]
    return np.array(along_z + along_x, dtype=np.float64)


def render3d(joints_cam: np.ndarray, rig: ViewRig, label: str = "") -> np.ndarray:
    """Draw one pose in every panel of the rig, side by side.

    Bones are drawn far to near (painter's order), coloured by side, over the floor grid and
    the skeleton's grey shadow (straight down onto the floor). Lost joints are skipped.

    Args:
        joints_cam: ``(J, 3)`` camera metres, NaN = lost.
        rig: from :func:`make_rig`.
        label: text for the first panel's corner (e.g. the frame number).

    Returns:
        ``(H, W * len(rig.yaws_deg), 3)`` uint8 BGR.
    """
    p = np.asarray(joints_cam, dtype=np.float64)
    if p.shape != (len(JOINTS), 3):
        raise UserError(f"joints_cam must have shape (16, 3), got {p.shape}")
    w, h = rig.panel
    ok = np.isfinite(p).all(-1)
    shadow = p * [1, 0, 1] + [0, rig.floor_y, 0]
    grid = _grid_lines(rig)
    thick = max(2, int(round(h / 110)))
    panels = []
    for v, yaw in enumerate(rig.yaws_deg):
        img = np.empty((h, w, 3), np.uint8)
        img[:] = _BACKGROUND_BGR
        guv, gz = _view_project(grid, rig, v)
        for (a, b), (za, zb) in zip(guv, gz):
            if za > 0.1 and zb > 0.1:
                cv2.line(img, _fixed(a), _fixed(b), _GRID_BGR, 1, cv2.LINE_AA, _SUB)
        suv, _ = _view_project(shadow, rig, v)
        for a, b in BONES:
            if ok[a] and ok[b]:
                cv2.line(img, _fixed(suv[a]), _fixed(suv[b]), (200, 200, 200), thick,
                         cv2.LINE_AA, _SUB)
        uv, depth = _view_project(p, rig, v)
        items = [(depth[a] + depth[b]) / 2 for a, b in BONES]
        for k in np.argsort(items)[::-1]:
            a, b = BONES[k]
            if ok[a] and ok[b]:
                cv2.line(img, _fixed(uv[a]), _fixed(uv[b]), JOINT_BGR[b], thick + 1,
                         cv2.LINE_AA, _SUB)
                cv2.circle(img, _fixed(uv[b]), (thick + 1) << _SUB, JOINT_BGR[b], -1,
                           cv2.LINE_AA, _SUB)
        if ok[0]:
            cv2.circle(img, _fixed(uv[0]), (thick + 2) << _SUB, CENTRE_BGR, -1, cv2.LINE_AA,
                       _SUB)
        title = "front" if yaw == 0 else f"turned {yaw:g} deg"
        cv2.putText(img, title, (10, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (60, 60, 60), 1,
                    cv2.LINE_AA)
        if v == 0 and label:
            cv2.putText(img, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (60, 60, 60), 1,
                        cv2.LINE_AA)
        if v:
            img[:, :1] = (200, 200, 200)
        panels.append(img)
    return np.concatenate(panels, axis=1)


def _as_results(results) -> Results:
    if isinstance(results, (str, os.PathLike)):
        return read_results(results)
    if not isinstance(results, Results):
        raise UserError(f"expected a results folder or Results, got {type(results).__name__}")
    return results


def _need3d(res: Results) -> np.ndarray:
    if res.joints3d is None:
        raise UserError("the results have no joints3d.csv: there is no 3D skeleton to draw")
    return res.joints3d


def still3d(results, frame: int, path: str | os.PathLike,
            panel: tuple[int, int] = (480, 480)) -> Path:
    """Write the 3D view of one frame (by frame number) as a PNG; returns the path."""
    res = _as_results(results)
    j3 = _need3d(res)
    rows = np.flatnonzero(res.frames == frame)
    if len(rows) == 0:
        raise UserError(f"frame {frame} is not among the tracked frames "
                        f"{int(res.frames.min())}..{int(res.frames.max())}")
    rig = make_rig(j3, panel)
    return _imwrite(path, render3d(j3[rows[0]], rig, f"frame {frame}"))


def _imwrite(path, img) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise UserError(f"cannot write the image {path}")
    return path


def view3d(results, path: str | os.PathLike, fps: float = 30.0,
           panel: tuple[int, int] = (480, 480)) -> Path:
    """The recovered 3D skeleton from the front and turned 45 degrees, side by side, over a
    floor grid (like the paper's figures 9 and 10).

    A run of at least ``CONTACT_SHEET_BELOW`` frames is written as a video to ``path``
    (``view3d.mp4``); a shorter one as a PNG contact sheet of up to 8 frames, to ``path`` with
    the suffix ``.png``. Returns the path written.
    """
    res = _as_results(results)
    j3 = _need3d(res)
    path = Path(path)
    if len(j3) < CONTACT_SHEET_BELOW:
        rig = make_rig(j3, (panel[0] * 3 // 4, panel[1] * 3 // 4))
        picks = np.unique(np.linspace(0, len(j3) - 1, min(8, len(j3))).round().astype(int))
        tiles = [render3d(j3[i], rig, f"frame {int(res.frames[i])}") for i in picks]
        if len(tiles) % 2:
            tiles.append(np.full_like(tiles[0], 255))
        rows = [np.concatenate(tiles[i:i + 2], axis=1) for i in range(0, len(tiles), 2)]
        return _imwrite(path.with_suffix(".png"), np.concatenate(rows, axis=0))
    rig = make_rig(j3, panel)
    with VideoWriter(path, fps, (panel[0] * len(rig.yaws_deg), panel[1])) as writer:
        for i in range(len(j3)):
            writer.write(render3d(j3[i], rig, f"frame {int(res.frames[i])}"))
    return path


# ----------------------------------------------------------------------------- curves

LIMBS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("torso and head", ("spine", "neck", "head")),
    ("right arm", ("r_shoulder", "r_elbow", "r_wrist")),
    ("left arm", ("l_shoulder", "l_elbow", "l_wrist")),
    ("right leg", ("r_hip", "r_knee", "r_ankle")),
    ("left leg", ("l_hip", "l_knee", "l_ankle")),
)
SEGMENT_TITLES = {
    "spine": "pelvis-chest", "neck": "chest-neck", "head": "neck-head",
    "r_shoulder": "shoulder", "r_elbow": "upper arm", "r_wrist": "forearm",
    "l_shoulder": "shoulder", "l_elbow": "upper arm", "l_wrist": "forearm",
    "r_hip": "hip", "r_knee": "thigh", "r_ankle": "shank",
    "l_hip": "hip", "l_knee": "thigh", "l_ankle": "shank",
}


def _rgb(bgr) -> tuple[float, float, float]:
    return bgr[2] / 255, bgr[1] / 255, bgr[0] / 255


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _savefig(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    _pyplot().close(fig)
    return path


def plot_angles(results, path: str | os.PathLike) -> Path:
    """``angles.png``: each segment's Euler angles over time, small multiples by limb (rows)
    and segment (columns), like the paper's figure 12. The two free angles of each segment
    are drawn (z and x for segments along y, z and y for those along x; the twist is 0)."""
    res = _as_results(results)
    if res.angles_deg is None:
        raise UserError("the results have no angles.csv: there are no angles to plot")
    plt = _pyplot()
    fig, axes = plt.subplots(len(LIMBS), 3, figsize=(12, 11), sharex=True, squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.05, top=0.92, hspace=0.32, wspace=0.16)
    for r, (limb, segs) in enumerate(LIMBS):
        for c, seg in enumerate(segs):
            ax = axes[r, c]
            s = SEGMENTS.index(seg)
            colour = _rgb(JOINT_BGR[s + 1])
            free = ("z", "x") if REST_AXIS[s] == 1 else ("z", "y")
            for name, style in zip(free, ("-", "--")):
                ax.plot(res.frames, res.angles_deg[:, s, "zyx".index(name)], style,
                        color=colour, lw=1.4)
            ax.set_title(f"{limb}: {SEGMENT_TITLES[seg]} ({seg}), "
                         f"{free[0]} solid, {free[1]} dashed", fontsize=9)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel("degrees")
    for ax in axes[-1]:
        ax.set_xlabel("frame")
    fig.suptitle("Joint angles relative to the parent segment (Euler z, y, x; degrees)\n"
                 "red: subject's right, blue: left, green: centre line")
    return _savefig(fig, path)


def plot_scores(results, path: str | os.PathLike) -> Path:
    """``scores.png``: each joint's match score over time, one small panel per joint."""
    res = _as_results(results)
    if res.scores is None:
        raise UserError("the results have no scores.csv: there are no scores to plot")
    plt = _pyplot()
    fig, axes = plt.subplots(4, 4, figsize=(12, 8), sharex=True, sharey=True)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.07, top=0.91, hspace=0.3, wspace=0.08)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(res.frames, res.scores[:, j], color=_rgb(JOINT_BGR[j]), lw=1.2)
        ax.set_title(JOINTS[j], fontsize=9)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("frame")
    for ax in axes[:, 0]:
        ax.set_ylabel("score")
    fig.suptitle("Match score per joint (1 = the template's colours exactly)")
    return _savefig(fig, path)


# ----------------------------------------------------------------------------- all of them

def _read_meta(outdir: Path) -> dict:
    try:
        meta = json.loads((outdir / "track.json").read_text())
        return meta if isinstance(meta, dict) else {}
    except (OSError, ValueError):
        return {}


def write_visuals(outdir: str | os.PathLike, video=None) -> dict[str, Path]:
    """Write every picture of a results folder into it.

    ``overlay.mp4`` (when the video is given or track.json names one that exists),
    ``view3d.mp4`` (``view3d.png``, a contact sheet, under 60 frames) and ``view3d_still.png``
    (the middle frame) from joints3d.csv, ``angles.png``, ``scores.png``. Pictures whose input
    file is absent are left out.

    Returns:
        ``{name: path}`` of what was written (names: overlay, view3d, still3d, angles, scores).
    """
    outdir = Path(outdir)
    res = read_results(outdir)
    meta = _read_meta(outdir)
    fps = meta.get("video_fps")
    fps = float(fps) if isinstance(fps, (int, float)) and fps > 0 else None
    written: dict[str, Path] = {}
    if video is None and isinstance(meta.get("video"), str) and Path(meta["video"]).exists():
        video = meta["video"]
    if video is not None:
        out = outdir / "overlay.mp4"
        write_overlay(video, res, out, fps)
        written["overlay"] = out
    if res.joints3d is not None and np.isfinite(res.joints3d).all(-1).any():
        written["view3d"] = view3d(res, outdir / "view3d.mp4", fps or 30.0)
        written["still3d"] = still3d(res, int(res.frames[len(res.frames) // 2]),
                                     outdir / "view3d_still.png")
    if res.angles_deg is not None:
        written["angles"] = plot_angles(res, outdir / "angles.png")
    if res.scores is not None:
        written["scores"] = plot_scores(res, outdir / "scores.png")
    return written
