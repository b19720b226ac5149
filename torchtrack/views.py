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

import os
from pathlib import Path

import cv2
import numpy as np

from .errors import UserError
from .results import Results, read_results
from .skeleton import JOINTS, PARENTS, SIDE_OF_JOINT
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
