"""Automatic first-frame annotation: a pose detector's landmarks mapped to our 16 joints.

The detector is MediaPipe's legacy Pose solution (BlazePose, ``model_complexity=1``), whose
model ``pose_landmark_full.tflite`` ships inside the ``mediapipe==0.10.14`` wheel, so nothing
is downloaded at run time (the lite and heavy models are, and fail offline). It is an optional
extra. MediaPipe declares ``opencv-contrib-python`` and ``jax`` as dependencies, which would
clash with our ``opencv-python-headless`` (both install ``cv2``) and need none of them for
pose, so it is installed without its dependencies, after the ones it really uses::

    pip install 'torchtrack[autoinit]'             # absl-py, attrs, flatbuffers, protobuf<5
    pip install --no-deps mediapipe==0.10.14

Mapping (MediaPipe's 33 landmarks, whose "left" is the subject's left, as ours):

* shoulders, elbows, wrists, hips, knees, ankles: the landmarks of the same name;
* ``pelvis``: the midpoint of the two hips;
* ``neck``: the midpoint of the two shoulders (the neck base, at shoulder level);
* ``spine`` (chest): on the line pelvis -> neck, at the fraction of the way that the skeleton's
  spine and neck bone lengths give (0.190 / (0.190 + 0.098) of the way, ``BONE_FRACTIONS``);
* ``head`` (top): the face's up direction is mouth centre -> eye centre (unaffected by a turned
  head, unlike the ears); the crown lies along it beyond the eyes by ``HEAD_TOP_FROM_EYES``
  times the eye-mouth distance (adult faces: eyes to mouth about 7 cm, eyes to vertex about
  12 cm). When the face landmarks are unsure, it falls back to continuing the line
  neck -> ear centre to the skeleton's head length.

The first frame faces the camera (INTERFACE.md), so when MediaPipe mirrors the sides of the
figure (both shoulders and hips with ``r_`` on the image right, as it does on plain or
synthetic figures), :func:`face_the_camera` swaps left and right and ``detect_init`` says so.

Pixels follow INTERFACE.md: the centre of pixel (i, j) is (u, v) = (i, j), u right, v down.
MediaPipe's normalised landmark x in [0, 1] spans the image's edges, so ``u = x * W - 0.5``.
"""
from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import warnings
from pathlib import Path

import numpy as np

from .errors import UserError
from .skeleton import BONE_FRACTIONS, JOINT_INDEX, JOINTS, SIDE_SWAP

MEDIAPIPE_VERSION = "0.10.14"
INSTALL_RECIPE = ("pip install 'torchtrack[autoinit]' "
                  f"&& pip install --no-deps mediapipe=={MEDIAPIPE_VERSION}")
INSTALL_HINT = f"auto-init needs the autoinit extra: {INSTALL_RECIPE}"

# MediaPipe Pose landmark indices.
MP_NOSE = 0
MP_L_EYE, MP_R_EYE = 2, 5
MP_L_EAR, MP_R_EAR = 7, 8
MP_MOUTH_L, MP_MOUTH_R = 9, 10
MP_LIMBS = {  # our joint -> MediaPipe landmark
    "r_shoulder": 12, "r_elbow": 14, "r_wrist": 16,
    "l_shoulder": 11, "l_elbow": 13, "l_wrist": 15,
    "r_hip": 24, "r_knee": 26, "r_ankle": 28,
    "l_hip": 23, "l_knee": 25, "l_ankle": 27,
}
HEAD_TOP_FROM_EYES = 1.7
SPINE_FRACTION = BONE_FRACTIONS[0] / (BONE_FRACTIONS[0] + BONE_FRACTIONS[1])
# Head length (neck base -> top) over shoulder width, from the skeleton's proportions.
_HEAD_OVER_SHOULDERS = BONE_FRACTIONS[2] / (BONE_FRACTIONS[3] + BONE_FRACTIONS[6])
UNSURE_VISIBILITY = 0.5


def _load_pose_module():
    """MediaPipe's legacy Pose solution module, or a UserError naming the install recipe."""
    try:
        from mediapipe.python.solutions import pose as mp_pose
    except ImportError as exc:
        raise UserError(INSTALL_HINT) from exc
    return mp_pose


def available() -> bool:
    """Whether MediaPipe is installed (looked up, not imported: importing it takes a second)."""
    try:
        return importlib.util.find_spec("mediapipe") is not None
    except (ImportError, ValueError):
        return False


def detect_landmarks(frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run MediaPipe Pose (full model) on one image.

    Args:
        frame_bgr: ``(H, W, 3)`` uint8 BGR.

    Returns:
        ``(landmarks_uv (33, 2), visibility (33,))``: pixels (this module's convention) and
        MediaPipe's visibility in [0, 1].

    Raises:
        UserError: MediaPipe is not installed, or no person was found.
    """
    frame_bgr = _check_frame(frame_bgr)
    with open_pose(static=True) as pose:
        found = pose_landmarks(pose, frame_bgr)
    if found is None:
        raise UserError("auto-init found no person in the frame: mark the joints by hand")
    return found[0], found[1]


@contextlib.contextmanager
def open_pose(static: bool):
    """MediaPipe's Pose solution (full model), quiet: ``static`` detects afresh on every
    image (a photo); otherwise it follows the person from frame to frame (a video)."""
    mp_pose = _load_pose_module()
    with _quiet_stderr(), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # protobuf's deprecation, inside MediaPipe
        pose = mp_pose.Pose(static_image_mode=static, model_complexity=1,
                            enable_segmentation=False, min_detection_confidence=0.5)
    try:
        yield pose
    finally:
        with _quiet_stderr():
            pose.close()


def pose_landmarks(pose, frame_bgr: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One image through an :func:`open_pose` solution.

    Returns:
        ``(landmarks_uv (33, 2), visibility (33,), world (33, 3))``, or None where it found no
        person: pixels (this module's convention), MediaPipe's visibility in [0, 1], and its
        world landmarks (metres, origin between the hips, axes along the camera's).
    """
    import cv2

    h, w = frame_bgr.shape[:2]
    with _quiet_stderr(), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        result = pose.process(cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB))
    if result.pose_landmarks is None:
        return None
    lm = result.pose_landmarks.landmark
    xy = np.array([[p.x, p.y] for p in lm], dtype=np.float64)  # (33, 2) normalised
    visibility = np.array([p.visibility for p in lm], dtype=np.float64)
    world = np.array([[p.x, p.y, p.z] for p in result.pose_world_landmarks.landmark],
                     dtype=np.float64)
    return xy * np.array([w, h], dtype=np.float64) - 0.5, visibility, world


def landmarks_to_joints(landmarks_uv: np.ndarray, visibility: np.ndarray | None = None
                        ) -> np.ndarray:
    """Map MediaPipe's 33 landmarks to our 16 joints (see the module docstring).

    Args:
        landmarks_uv: ``(33, 2)`` pixels, or ``(33, 3)`` points (its world landmarks: the
            same construction, in 3D).
        visibility: ``(33,)`` in [0, 1], or None (all sure).

    Returns:
        ``(16, 2)`` pixels (or ``(16, 3)``), in ``JOINTS`` order.
    """
    lm = np.asarray(landmarks_uv, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] != 33 or lm.shape[1] not in (2, 3):
        raise UserError(f"landmarks_uv must have shape (33, 2) or (33, 3), got {lm.shape}")
    vis = np.ones(33) if visibility is None else np.asarray(visibility, dtype=np.float64)
    joints = np.zeros((len(JOINTS), lm.shape[1]))
    for name, k in MP_LIMBS.items():
        joints[JOINT_INDEX[name]] = lm[k]
    pelvis = 0.5 * (lm[MP_LIMBS["r_hip"]] + lm[MP_LIMBS["l_hip"]])
    neck = 0.5 * (lm[MP_LIMBS["r_shoulder"]] + lm[MP_LIMBS["l_shoulder"]])
    joints[JOINT_INDEX["pelvis"]] = pelvis
    joints[JOINT_INDEX["neck"]] = neck
    joints[JOINT_INDEX["spine"]] = pelvis + SPINE_FRACTION * (neck - pelvis)

    eyes = 0.5 * (lm[MP_L_EYE] + lm[MP_R_EYE])
    mouth = 0.5 * (lm[MP_MOUTH_L] + lm[MP_MOUTH_R])
    face_up = eyes - mouth
    face_sure = min(vis[MP_L_EYE], vis[MP_R_EYE], vis[MP_MOUTH_L], vis[MP_MOUTH_R]) \
        >= UNSURE_VISIBILITY
    if face_sure and np.linalg.norm(face_up) > 1e-6:
        head = eyes + HEAD_TOP_FROM_EYES * face_up
    else:
        ears = 0.5 * (lm[MP_L_EAR] + lm[MP_R_EAR])
        up = ears - neck
        shoulders = np.linalg.norm(lm[MP_LIMBS["l_shoulder"]] - lm[MP_LIMBS["r_shoulder"]])
        norm = np.linalg.norm(up)
        head = neck + up / norm * _HEAD_OVER_SHOULDERS * shoulders if norm > 1e-6 else ears
    joints[JOINT_INDEX["head"]] = head
    return joints


def face_the_camera(joints_uv: np.ndarray) -> tuple[np.ndarray, bool]:
    """Swap left and right when the detector saw the subject from behind.

    The first frame shows the subject facing the camera (INTERFACE.md), so the subject's right
    shoulder and hip lie on the image left of their left ones (across the torso: the side
    ``(up_v, -up_u)`` of the pelvis -> neck direction ``up``). A detector unsure of the facing
    direction (a plain or synthetic figure) may mirror the labels; when both the shoulders
    and the hips are mirrored, every ``r_`` joint is swapped with its ``l_`` joint.

    Args:
        joints_uv: ``(16, 2)`` pixels.

    Returns:
        ``(joints_uv (16, 2), swapped)``.
    """
    j = np.asarray(joints_uv, dtype=np.float64)
    up = j[JOINT_INDEX["neck"]] - j[JOINT_INDEX["pelvis"]]
    towards_right = np.array([up[1], -up[0]])

    def right_of(a: str, b: str) -> bool:
        return float((j[JOINT_INDEX[a]] - j[JOINT_INDEX[b]]) @ towards_right) > 0

    if right_of("r_shoulder", "l_shoulder") or right_of("r_hip", "l_hip"):
        return j, False
    return j[list(SIDE_SWAP)], True


def joint_visibility(visibility: np.ndarray) -> np.ndarray:
    """``(33,)`` MediaPipe visibility -> ``(16,)`` per joint (derived joints: their sources' min)."""
    vis = np.asarray(visibility, dtype=np.float64)
    out = np.ones(len(JOINTS))
    for name, k in MP_LIMBS.items():
        out[JOINT_INDEX[name]] = vis[k]
    hips = min(vis[MP_LIMBS["r_hip"]], vis[MP_LIMBS["l_hip"]])
    shoulders = min(vis[MP_LIMBS["r_shoulder"]], vis[MP_LIMBS["l_shoulder"]])
    out[JOINT_INDEX["pelvis"]] = hips
    out[JOINT_INDEX["spine"]] = min(hips, shoulders)
    out[JOINT_INDEX["neck"]] = shoulders
    out[JOINT_INDEX["head"]] = max(min(vis[MP_L_EYE], vis[MP_R_EYE], vis[MP_MOUTH_L],
                                       vis[MP_MOUTH_R]), min(vis[MP_L_EAR], vis[MP_R_EAR]))
    return out


def detect_joints(frame_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Detect, map to our joints and turn to face the camera (no rest-pose check).

    Returns:
        ``(joints_uv (16, 2), visibility (16,), swapped)``; ``swapped``: left and right
        were exchanged by :func:`face_the_camera`.
    """
    landmarks_uv, visibility = detect_landmarks(frame_bgr)
    joints, swapped = face_the_camera(landmarks_to_joints(landmarks_uv, visibility))
    joint_vis = joint_visibility(visibility)
    return joints, joint_vis[list(SIDE_SWAP)] if swapped else joint_vis, swapped


def detect_init(frame_bgr: np.ndarray, frame: int = 0, strict: bool = True) -> dict:
    """Detect the subject's joints on a first frame and return an INIT.json dict.

    The dict holds ``frame`` and ``joints`` (all 16, rounded to 0.1 px), plus comment keys
    (``_source``, and ``_warnings`` when there are any: joints the detector is unsure of,
    joints moved inside the frame, and :func:`torchtrack.annotation.check_rest_pose`'s
    warnings). Widths, height and focal length are left to their defaults.

    Args:
        frame_bgr: ``(H, W, 3)`` uint8 BGR.
        frame: the frame number to write into the dict.
        strict: raise when ``check_rest_pose`` refuses the pose; False keeps the detection
            and records the reason in ``_warnings`` (a starting guess for the annotation
            page, which the user then corrects).

    Raises:
        UserError: MediaPipe is missing, no person was found, or (``strict``) the pose
            cannot serve as a first frame (``check_rest_pose``: e.g. an arm held out sideways).
    """
    from .annotation import check_rest_pose

    frame_bgr = _check_frame(frame_bgr)
    h, w = frame_bgr.shape[:2]
    joints, joint_vis, swapped = detect_joints(frame_bgr)
    warnings: list[str] = []
    if swapped:
        warnings.append("auto-init saw the subject from behind and swapped left and right "
                        "(the first frame must face the camera): check the sides")
    unsure = [n for n, v in zip(JOINTS, joint_vis) if v < UNSURE_VISIBILITY]
    if unsure:
        warnings.append("auto-init is unsure of " + ", ".join(unsure) + ": check them")
    clipped = np.clip(joints, [0.0, 0.0], [w - 1.0, h - 1.0])
    outside = [n for n, a, b in zip(JOINTS, joints, clipped) if not np.allclose(a, b)]
    if outside:
        warnings.append("auto-init placed " + ", ".join(outside)
                        + " outside the frame; moved to its edge")
    joints = np.round(clipped, 1)
    try:
        warnings += list(check_rest_pose(joints))
    except UserError as exc:
        if strict:
            raise
        warnings.append(str(exc))
    data: dict = {
        "_source": f"auto-init (MediaPipe Pose {MEDIAPIPE_VERSION}, full model)",
        "frame": int(frame),
        "joints": {n: [float(u), float(v)] for n, (u, v) in zip(JOINTS, joints)},
    }
    if warnings:
        data["_warnings"] = warnings
    return data


def write_auto_init(frame: np.ndarray, out_path: str | os.PathLike, frame_index: int = 0
                    ) -> dict:
    """:func:`detect_init` on ``frame``, validated by ``parse_init`` and written to ``out_path``.

    Returns:
        The INIT.json dict written.
    """
    from .annotation import parse_init

    data = detect_init(frame, frame=frame_index)
    parse_init(data, image_size=(frame.shape[1], frame.shape[0]))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(data, indent=2) + "\n")
    return data


def auto_init_for_video(video: str | os.PathLike, out_dir: str | os.PathLike, frame: int = 0
                        ) -> Path:
    """:func:`write_auto_init` on frame ``frame`` of ``video``, into ``out_dir/INIT.json``.

    What ``tools/track.py --auto-init`` uses. Returns the path written.
    """
    from .video import VideoReader

    out_path = Path(out_dir) / "INIT.json"
    write_auto_init(VideoReader(video).read(int(frame)), out_path, frame_index=int(frame))
    return out_path


@contextlib.contextmanager
def _quiet_stderr():
    """Silence file descriptor 2 for a moment: MediaPipe's C++ side (TFLite, absl logging
    before ``InitializeLog``) writes notices there that no setting turns off."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _check_frame(frame_bgr: object) -> np.ndarray:
    arr = np.asarray(frame_bgr)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise UserError(f"frame_bgr must be an (H, W, 3) uint8 image, got "
                        f"{getattr(arr, 'shape', None)} {getattr(arr, 'dtype', None)}")
    return arr


__all__ = ["detect_init", "write_auto_init", "auto_init_for_video", "detect_joints",
           "detect_landmarks", "face_the_camera", "landmarks_to_joints", "open_pose",
           "pose_landmarks",
           "joint_visibility", "available", "INSTALL_HINT", "INSTALL_RECIPE"]
