"""INIT.json, the first-frame annotation (INTERFACE.md): reading, checking, writing.

Convention: pixel coordinates as in :mod:`torchtrack.camera` (u right, v down, pixel centres at
integers); a point is inside a ``W x H`` frame when ``-0.5 <= u <= W - 0.5`` and
``-0.5 <= v <= H - 0.5``. Joints in :data:`torchtrack.skeleton.JOINTS` order, segments in
``SEGMENTS`` order. Every mistake a user can make in the file raises
:class:`~torchtrack.errors.UserError` with one line that says what to fix.
"""
from __future__ import annotations

import difflib
import json
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UserError
from .skeleton import (ANKLE_HEIGHT_FRACTION, DEFAULT_HEIGHT_M, JOINT_INDEX, JOINTS, MIN_BONE_PX,
                       PARENTS, SEGMENTS, WIDTH_FRACTIONS, J, S)

VALID_KEYS: tuple[str, ...] = ("frame", "joints", "height_m", "widths_px", "focal_px",
                               "principal_px", "calibration")
CALIBRATION_KEYS: tuple[str, ...] = ("frame", "joints")
CALIBRATION_JOINTS: tuple[str, ...] = ("neck", "r_shoulder", "r_elbow", "r_wrist")
HEIGHT_RANGE_M = (0.3, 3.0)

# Rest-pose limits, degrees (image angles). Beyond *_REFUSE_DEG the method cannot start.
ARM_WARN_DEG, ARM_REFUSE_DEG = 15.0, 50.0   # upper arm away from hanging straight down
ELBOW_WARN_DEG = 20.0                       # forearm bent against the upper arm
LEG_WARN_DEG, KNEE_WARN_DEG = 10.0, 15.0    # thigh away from vertical; shank against thigh
LEAN_WARN_DEG, LEAN_REFUSE_DEG = 10.0, 60.0  # pelvis -> neck away from vertical
TILT_WARN_DEG = 10.0                        # shoulder or hip line away from horizontal


@dataclass(frozen=True, eq=False)
class Annotation:
    """A parsed INIT.json. Arrays are float64 and read-only.

    Attributes:
        frame: the annotated frame's number.
        joints_uv: ``(J, 2)`` pixels.
        height_m: standing height, metres.
        widths_px: ``(S,)`` cardboard widths, pixels (given or default).
        focal_px: focal length in pixels, or None when not given.
        principal_px: ``(2,)`` pixels.
        calibration: None, or ``{"frame": int, "joints": (4, 2) array}`` of
            :data:`CALIBRATION_JOINTS` (neck, r_shoulder, r_elbow, r_wrist), pixels.
        warnings: the rest-pose deviations :func:`check_rest_pose` found.
    """

    frame: int
    joints_uv: np.ndarray
    height_m: float
    widths_px: np.ndarray
    focal_px: float | None
    principal_px: np.ndarray
    calibration: dict | None
    warnings: tuple[str, ...] = ()


def _frozen(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def _check_keys(obj: dict, valid: tuple[str, ...], where: str) -> None:
    for key in obj:
        if key.startswith("_") or key in valid:
            continue
        close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
        hint = f"did you mean '{close[0]}'?" if close else "valid keys: " + ", ".join(valid)
        raise UserError(f"unknown key '{key}' in {where}: {hint} (keys starting with '_' are "
                        f"comments)")


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"{what} must be a number, got {json.dumps(value)}")
    if not math.isfinite(value):
        raise UserError(f"{what} must be a finite number, got {value}")
    return float(value)


def _positive(value: Any, what: str) -> float:
    number = _number(value, what)
    if number <= 0:
        raise UserError(f"{what} must be positive, got {value}")
    return number


def _frame_number(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and float(value).is_integer() and value >= 0):
        raise UserError(f"{what} must be a frame number (0, 1, 2, ...), got {json.dumps(value)}")
    return int(value)


def _point(value: Any, what: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise UserError(f"{what} must be two numbers [u, v], got {json.dumps(value)}")
    return _number(value[0], f"{what} u"), _number(value[1], f"{what} v")


def _check_inside(uv: tuple[float, float], what: str, image_size: tuple[int, int]) -> None:
    w, h = image_size
    u, v = uv
    if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
        raise UserError(f"{what} at ({u:g}, {v:g}) is outside the {w}x{h} frame: fix its "
                        f"coordinates (u in 0..{w - 1}, v in 0..{h - 1})")


def _points(block: Any, names: tuple[str, ...], where: str,
            image_size: tuple[int, int]) -> np.ndarray:
    """A ``{name: [u, v]}`` block -> ``(len(names), 2)``, every name present and inside."""
    if not isinstance(block, dict):
        raise UserError(f"{where} must be an object mapping joint names to [u, v]")
    _check_keys(block, names, where)
    missing = [n for n in names if n not in block]
    if missing:
        raise UserError(f"{where} is missing {', '.join(missing)}: add their [u, v] pixel "
                        f"coordinates")
    out = np.zeros((len(names), 2))
    for i, name in enumerate(names):
        out[i] = _point(block[name], f"joint '{name}'")
        _check_inside(tuple(out[i]), f"joint '{name}'", image_size)
    return out


def _check_bones(joints_uv: np.ndarray, segments: list[tuple[int, int, str]], where: str) -> None:
    for parent, child, name in segments:
        if np.linalg.norm(joints_uv[child] - joints_uv[parent]) < MIN_BONE_PX:
            raise UserError(f"{where}: segment '{name}' ({JOINTS[parent]} -> {JOINTS[child]}) "
                            f"has zero length on the image: its two joints are at the same pixel")


def _body_px(joints_uv: np.ndarray) -> float:
    """Image height of the whole body: head top to the ankles' midpoint, plus the ankle height."""
    ankles = 0.5 * (joints_uv[JOINT_INDEX["r_ankle"]] + joints_uv[JOINT_INDEX["l_ankle"]])
    return float(np.linalg.norm(joints_uv[JOINT_INDEX["head"]] - ankles)) / (
        1.0 - ANKLE_HEIGHT_FRACTION)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Unsigned angle between two image vectors, degrees."""
    cross = a[0] * b[1] - a[1] * b[0]
    return math.degrees(math.atan2(abs(cross), float(a @ b)))


def check_rest_pose(joints_uv: np.ndarray) -> list[str]:
    """Check that the annotated first frame is the rest pose the method starts from.

    The subject should stand upright, facing the camera, arms hanging beside the body. Mild
    deviations (arms somewhat out, a bent elbow or knee, legs apart, torso leaning, shoulders or
    hips uneven) come back as warnings; poses the method cannot start from raise
    :class:`UserError`: an arm held out sideways (upper arm more than ``ARM_REFUSE_DEG`` from
    hanging), the head below the pelvis or the torso near horizontal, the subject's right side
    on the image right (facing away, or left/right labels swapped), limbs crossing the body.

    Args:
        joints_uv: ``(J, 2)`` pixels.

    Returns:
        A list of one-line warnings (empty for a clean rest pose).
    """
    uv = np.asarray(joints_uv, dtype=np.float64)
    if uv.shape != (J, 2) or not np.isfinite(uv).all():
        raise UserError(f"joints_uv must be {J} finite [u, v] points, got shape {uv.shape}")
    p = {name: uv[i] for name, i in JOINT_INDEX.items()}
    warnings: list[str] = []
    down = np.array([0.0, 1.0])

    if p["head"][1] >= p["pelvis"][1]:
        raise UserError("the head is not above the pelvis on the first frame: the subject must "
                        "stand upright (is the image upside down, or are head and pelvis swapped?)")
    torso = p["neck"] - p["pelvis"]
    lean = _angle_deg(torso, -down)
    if lean > LEAN_REFUSE_DEG:
        raise UserError(f"the torso leans {lean:.0f} degrees from vertical on the first frame: "
                        f"annotate a frame where the subject stands upright")
    if lean > LEAN_WARN_DEG:
        warnings.append(f"the torso leans {lean:.0f} degrees from vertical; the first frame "
                        f"should show the subject upright")

    # Lateral coordinate across the body: negative on the subject's right (image left).
    up = torso / np.linalg.norm(torso)

    def lateral(x: np.ndarray) -> float:
        rel = x - p["pelvis"]
        return float(up[0] * rel[1] - up[1] * rel[0])

    pairs = [(lateral(p[f"r_{j}"]) < lateral(p[f"l_{j}"])) for j in ("shoulder", "hip")]
    if not any(pairs):
        raise UserError("the subject's right shoulder and hip are on the image right: the "
                        "subject must face the camera on the first frame (or swap the left/right "
                        "labels: r_ is the subject's own right)")
    if not all(pairs):
        wrong, right = ("shoulders", "hips") if not pairs[0] else ("hips", "shoulders")
        raise UserError(f"the {wrong} are labelled the other way round from the {right}: check "
                        f"the left/right labels (r_ is the subject's own right, on the image left)")
    for joint in ("elbow", "wrist"):
        if lateral(p[f"r_{joint}"]) >= 0 or lateral(p[f"l_{joint}"]) <= 0:
            raise UserError(f"an arm crosses the body's midline on the first frame (check "
                            f"r_{joint} and l_{joint}): the arms must hang beside the body")
    for joint in ("knee", "ankle"):
        if lateral(p[f"r_{joint}"]) >= lateral(p[f"l_{joint}"]):
            raise UserError(f"the legs cross on the first frame (r_{joint} is not on the image "
                            f"left of l_{joint}): annotate a frame with the legs apart or side "
                            f"by side, or check the left/right labels")

    for side, name in (("r", "right"), ("l", "left")):
        upper = p[f"{side}_elbow"] - p[f"{side}_shoulder"]
        fore = p[f"{side}_wrist"] - p[f"{side}_elbow"]
        out = _angle_deg(upper, down)
        if out > ARM_REFUSE_DEG:
            raise UserError(f"the {name} arm is held out {out:.0f} degrees from the body on the "
                            f"first frame: annotate a frame where the arms hang beside the body "
                            f"(at most {ARM_REFUSE_DEG:.0f} degrees out)")
        if out > ARM_WARN_DEG:
            warnings.append(f"the {name} arm is {out:.0f} degrees out from the body; the first "
                            f"frame should have the arms hanging beside it")
        bend = _angle_deg(upper, fore)
        if bend > ELBOW_WARN_DEG:
            warnings.append(f"the {name} elbow is bent {bend:.0f} degrees; the first frame "
                            f"should have the arms straight")
        thigh = p[f"{side}_knee"] - p[f"{side}_hip"]
        shank = p[f"{side}_ankle"] - p[f"{side}_knee"]
        apart = _angle_deg(thigh, down)
        if apart > LEG_WARN_DEG:
            warnings.append(f"the {name} leg is {apart:.0f} degrees from vertical (legs apart); "
                            f"the first frame should have the legs straight below the hips")
        knee = _angle_deg(thigh, shank)
        if knee > KNEE_WARN_DEG:
            warnings.append(f"the {name} knee is bent {knee:.0f} degrees; the first frame should "
                            f"have the legs straight")
    for pair in ("shoulder", "hip"):
        line = p[f"l_{pair}"] - p[f"r_{pair}"]
        tilt = math.degrees(math.atan2(abs(line[1]), abs(line[0])))
        if tilt > TILT_WARN_DEG:
            warnings.append(f"the {pair}s are uneven ({tilt:.0f} degrees from level); the first "
                            f"frame should show the subject standing straight")
    return warnings


def parse_init(data: dict, image_size: tuple[int, int]) -> Annotation:
    """Check an INIT.json document and fill in the defaults.

    Args:
        data: the parsed JSON object.
        image_size: ``(W, H)`` of the video's frames, pixels.

    Returns:
        The :class:`Annotation`, with the rest-pose warnings.
    """
    if (not isinstance(image_size, (tuple, list)) or len(image_size) != 2
            or not all(isinstance(x, numbers.Integral) and x > 0 for x in image_size)):
        raise UserError(f"image_size must be (width, height) in pixels, got {image_size!r}")
    image_size = (int(image_size[0]), int(image_size[1]))
    if not isinstance(data, dict):
        raise UserError("INIT.json must be a JSON object like {\"frame\": 0, \"joints\": {...}}")
    _check_keys(data, VALID_KEYS, "INIT.json")
    if "joints" not in data:
        raise UserError("INIT.json has no 'joints': give the [u, v] pixel coordinates of all "
                        f"{J} joints ({', '.join(JOINTS)})")
    frame = _frame_number(data.get("frame", 0), "'frame'")
    joints_uv = _points(data["joints"], JOINTS, "'joints'", image_size)
    _check_bones(joints_uv, [(PARENTS[s + 1], s + 1, SEGMENTS[s]) for s in range(S)], "'joints'")
    warnings = check_rest_pose(joints_uv)

    height = data.get("height_m", DEFAULT_HEIGHT_M)
    height = _number(height, "'height_m'")
    lo, hi = HEIGHT_RANGE_M
    if not lo <= height <= hi:
        raise UserError(f"'height_m' must be the subject's height in metres ({lo} to {hi}), got "
                        f"{height:g}" + (" (centimetres?)" if height > 100 else ""))

    widths = np.asarray(WIDTH_FRACTIONS) * _body_px(joints_uv)
    given = data.get("widths_px", {})
    if not isinstance(given, dict):
        raise UserError("'widths_px' must be an object mapping segment names to pixel widths")
    _check_keys(given, SEGMENTS, "'widths_px'")
    for name, value in given.items():
        if not name.startswith("_"):
            widths[SEGMENTS.index(name)] = _positive(value, f"'widths_px' of '{name}'")

    focal = data.get("focal_px")
    focal = None if focal is None else _positive(focal, "'focal_px'")
    principal = data.get("principal_px")
    principal = ((image_size[0] - 1) / 2, (image_size[1] - 1) / 2) if principal is None else \
        _point(principal, "'principal_px'")

    calibration = data.get("calibration")
    if calibration is not None:
        calibration = _parse_calibration(calibration, image_size)

    return Annotation(frame=frame, joints_uv=_frozen(joints_uv), height_m=height,
                      widths_px=_frozen(widths), focal_px=focal, principal_px=_frozen(principal),
                      calibration=calibration, warnings=tuple(warnings))


def _parse_calibration(block: Any, image_size: tuple[int, int]) -> dict:
    where = "'calibration'"
    if not isinstance(block, dict):
        raise UserError(f"{where} must be an object {{\"frame\": N, \"joints\": {{...}}}}")
    _check_keys(block, CALIBRATION_KEYS, where)
    missing = [k for k in CALIBRATION_KEYS if k not in block]
    if missing:
        raise UserError(f"{where} is incomplete: add {' and '.join(repr(m) for m in missing)} "
                        f"(or remove the block)")
    frame = _frame_number(block["frame"], f"{where} 'frame'")
    joints = _points(block["joints"], CALIBRATION_JOINTS, f"{where} 'joints'", image_size)
    idx = {name: i for i, name in enumerate(CALIBRATION_JOINTS)}
    for parent, child in zip(CALIBRATION_JOINTS[:-1], CALIBRATION_JOINTS[1:]):
        if np.linalg.norm(joints[idx[child]] - joints[idx[parent]]) < MIN_BONE_PX:
            raise UserError(f"{where}: segment '{child}' ({parent} -> {child}) has zero length "
                            f"on the image: its two joints are at the same pixel")
    return {"frame": frame, "joints": _frozen(joints)}


def load_init(path: str | Path, image_size: tuple[int, int]) -> Annotation:
    """Read and check INIT.json; see :func:`parse_init`. Errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"annotation file {path} not found: give the path of the first-frame "
                        f"INIT.json with --init")
    try:
        text = path.read_text(encoding="utf-8")
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{path} is not valid JSON: {exc.msg} at line {exc.lineno} column "
                        f"{exc.colno}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read {path}: {exc}") from None
    try:
        return parse_init(data, image_size)
    except UserError as exc:
        raise UserError(f"{path}: {exc}") from None


def init_to_dict(annotation: Annotation) -> dict:
    """The INIT.json document of an annotation (widths always written out; warnings left out)."""
    out: dict[str, Any] = {
        "frame": int(annotation.frame),
        "joints": {name: [float(u), float(v)] for name, (u, v) in zip(JOINTS,
                                                                      annotation.joints_uv)},
        "height_m": float(annotation.height_m),
        "widths_px": {name: float(w) for name, w in zip(SEGMENTS, annotation.widths_px)},
        "principal_px": [float(x) for x in annotation.principal_px],
    }
    if annotation.focal_px is not None:
        out["focal_px"] = float(annotation.focal_px)
    if annotation.calibration is not None:
        out["calibration"] = {
            "frame": int(annotation.calibration["frame"]),
            "joints": {name: [float(u), float(v)] for name, (u, v) in
                       zip(CALIBRATION_JOINTS, annotation.calibration["joints"])},
        }
    return out


def save_init(annotation: Annotation, path: str | Path) -> None:
    """Write the annotation as INIT.json (indented, UTF-8)."""
    Path(path).write_text(json.dumps(init_to_dict(annotation), indent=2) + "\n", encoding="utf-8")
