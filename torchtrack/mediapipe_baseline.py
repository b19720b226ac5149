"""A learned pose estimator as a baseline: MediaPipe Pose run on every frame of a video.

torchtrack's aim is to track more accurately than a learned estimator such as MediaPipe,
without training data or model weights. This module makes that comparison measurable: it runs
MediaPipe's Pose solution (BlazePose, full model, the optional ``autoinit`` extra) in its
video mode, which follows the person from frame to frame, maps its landmarks to our 16 joints
as :mod:`torchtrack.autoinit` does, and writes the results folder of INTERFACE.md, so that
``tools/run_suite.py`` scores it beside the other trackers.

* ``joints2d.csv``: the mapped landmarks. A frame where MediaPipe finds no one is a row of empty
  cells (lost).
* ``joints3d.csv``: its world landmarks (metres, about the hips, axes along the camera's),
  mapped the same way and placed in camera metres by a scaled-orthographic fit to the 2D
  joints (``z = f / s``, ``f`` from INIT.json's ``focal_px`` or the default field of view).
  The root-relative scores (MPJPE, PA-MPJPE) do not depend on that placement.
* ``angles.csv`` empty (MediaPipe gives none), ``scores.csv`` its visibility per joint.

Sides. MediaPipe tells a person's left from right by the face and body; on a figure it cannot
read it may label the sides mirrored, and flip them from frame to frame. INIT.json's annotation
(the subject facing the camera) fixes the first frame: ``sides="first"`` keeps the labelling
that matches it where MediaPipe first finds the person for the whole video (its own labels,
mirrored once if need be);
``sides="continuity"`` instead takes, frame by frame, the labelling nearer the last frame's.
The annotation is used for nothing else: MediaPipe finds the person itself.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from .annotation import load_init
from .autoinit import (INSTALL_RECIPE, MEDIAPIPE_VERSION, available, joint_visibility,
                       landmarks_to_joints, open_pose, pose_landmarks)
from .baseline2d import Baseline2DRun, frame_range
from .config import TrackerConfig
from .errors import UserError
from .metrics import nearer_sides
from .results import ResultsWriter
from .run import Progress
from .skeleton import SIDE_SWAP, J, S
from .tracker import focal_from_annotation
from .video import CorruptFrame, VideoReader

SIDES = ("first", "continuity")


def place_in_camera(world: np.ndarray, joints_uv: np.ndarray, focal_px: float,
                    principal_px: tuple[float, float]) -> np.ndarray:
    """Root-relative 3D joints placed in camera metres by a scaled-orthographic fit.

    The scale ``s`` (pixels per metre) is the least-squares one taking the centred ``(x, y)``
    of ``world`` onto the centred ``joints_uv``; the joints' mean depth is then ``f / s`` and
    their mean lies on the ray through the 2D joints' mean.

    Args:
        world: ``(16, 3)`` metres, any origin, axes along the camera's (x right, y down, z away).
        joints_uv: ``(16, 2)`` pixels.

    Returns:
        ``(16, 3)`` camera metres, all NaN where the fit has no positive scale.
    """
    xy = world[:, :2] - world[:, :2].mean(0)
    uv = joints_uv - joints_uv.mean(0)
    scale = float((xy * uv).sum() / max(float((xy ** 2).sum()), 1e-12))
    if not scale > 0:
        return np.full((J, 3), np.nan)
    z = focal_px / scale
    centre = np.array([(joints_uv[:, 0].mean() - principal_px[0]) * z / focal_px,
                       (joints_uv[:, 1].mean() - principal_px[1]) * z / focal_px, z])
    return world - world.mean(0) + centre


def track_video_mediapipe(video: str | os.PathLike, init: str | os.PathLike,
                          outdir: str | os.PathLike, *, start: int | None = None,
                          end: int | None = None, sides: str = "first",
                          progress: bool = True) -> Baseline2DRun:
    """Run MediaPipe Pose on ``video`` from INIT.json's annotated frame and write a results
    folder (the module docstring says what each file holds).

    Rows are written for frames ``start <= frame < end`` (default: from the annotated frame to
    the end); MediaPipe starts at the annotated frame either way (its video mode follows the
    person from there). ``track.json`` records the settings and the speed.

    Raises:
        UserError: MediaPipe is missing, the video or INIT.json is unusable, the range is empty,
            ``sides`` is unknown, or a frame is corrupt (the rows before it are kept).
    """
    if sides not in SIDES:
        raise UserError(f"--sides must be one of {', '.join(SIDES)}, got {sides!r}")
    reader = VideoReader(video)
    ann = load_init(init, reader.size)
    first = int(ann.frame)
    start, end = frame_range(first, len(reader), start, end)
    if not available():
        raise UserError(f"the MediaPipe baseline needs the autoinit extra: {INSTALL_RECIPE}")
    focal, focal_source = focal_from_annotation(ann, reader.size, TrackerConfig())
    principal = tuple(float(c) for c in ann.principal_px)
    reference = np.asarray(ann.joints_uv, dtype=np.float64)   # the first frame's labelling
    swap = None                                               # decided on the first detection
    outdir = Path(outdir)
    lost = np.full((J, 2), np.nan)
    nan3, nan_angles, nan_scores = np.full((J, 3), np.nan), np.full((S, 3), np.nan), \
        np.full(J, np.nan)
    written, detected, flips, last = 0, 0, 0, start - 1
    bar = Progress(end - first, enabled=progress)
    t0 = time.perf_counter()
    with open_pose(static=False) as pose, ResultsWriter(outdir) as writer:
        try:
            for i, frame in reader.frames(first, end):
                found = pose_landmarks(pose, frame)
                if found is None:
                    uv, xyz, vis = lost, nan3, nan_scores
                else:
                    landmarks_uv, visibility, world = found
                    uv = landmarks_to_joints(landmarks_uv, visibility)
                    xyz = landmarks_to_joints(world, visibility)
                    vis = joint_visibility(visibility)
                    if swap is None or sides == "continuity":
                        was = swap
                        swap = bool(nearer_sides(uv, reference))
                        flips += was is not None and swap != was
                    if swap:
                        uv, xyz, vis = (a[list(SIDE_SWAP)] for a in (uv, xyz, vis))
                    if sides == "continuity":
                        reference = uv
                    xyz = place_in_camera(xyz, uv, focal, principal)
                    detected += 1
                if i >= start:
                    writer.write(i, uv, xyz, nan_angles, vis)
                    written, last = written + 1, i
                bar.update(i)
        except CorruptFrame as e:
            raise UserError(f"{video}: {e}; results up to frame {last} are in {outdir}") from None
        finally:
            bar.close()
    elapsed = time.perf_counter() - t0
    fps = (last - first + 1) / elapsed if elapsed > 0 else 0.0
    meta = {"tracker": "mediapipe", "detector": f"MediaPipe Pose {MEDIAPIPE_VERSION}, full model, "
            "video mode", "video": str(video), "init": str(init), "sides": sides,
            "start": start, "end": end, "frames_tracked": written,
            "frames_detected": detected, "side_flips": flips,
            "focal_px": focal, "focal_source": focal_source, "principal_px": list(principal),
            "joints3d": "MediaPipe's world landmarks, placed by a scaled-orthographic fit",
            "fps_achieved": round(fps, 2)}
    (outdir / "track.json").write_text(json.dumps(meta, indent=2) + "\n")
    return Baseline2DRun(outdir, start, last, written, fps)


__all__ = ["track_video_mediapipe", "place_in_camera", "SIDES"]
