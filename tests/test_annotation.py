"""INIT.json parsing and the rest-pose check, on a rest pose drawn by hand from Winter's table."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from torchtrack.annotation import (
    CALIBRATION_JOINTS, Annotation, check_rest_pose, init_to_dict, load_init, parse_init,
    save_init)
from torchtrack.errors import UserError
from torchtrack.skeleton import JOINTS, SEGMENTS, WIDTH_FRACTIONS

SIZE = (640, 480)
BODY_PX = 400.0  # standing height on the image, pixels
U0, FLOOR = 320.0, 460.0


def rest_joints() -> dict[str, list[float]]:
    """Upright, facing the camera, arms hanging: heights as fractions of H above the floor."""
    h = BODY_PX

    def at(du, height):
        return [U0 + du * h, FLOOR - height * h]

    return {
        "pelvis": at(0, 0.53), "spine": at(0, 0.72), "neck": at(0, 0.818), "head": at(0, 1.0),
        "r_shoulder": at(-0.1295, 0.818), "r_elbow": at(-0.1295, 0.632),
        "r_wrist": at(-0.1295, 0.486),
        "l_shoulder": at(0.1295, 0.818), "l_elbow": at(0.1295, 0.632),
        "l_wrist": at(0.1295, 0.486),
        "r_hip": at(-0.0955, 0.53), "r_knee": at(-0.0955, 0.285), "r_ankle": at(-0.0955, 0.039),
        "l_hip": at(0.0955, 0.53), "l_knee": at(0.0955, 0.285), "l_ankle": at(0.0955, 0.039),
    }


def rotate(point, centre, degrees):
    """Rotate an image point about centre (positive = clockwise on screen, v down)."""
    a = math.radians(degrees)
    du, dv = point[0] - centre[0], point[1] - centre[1]
    return [centre[0] + du * math.cos(a) - dv * math.sin(a),
            centre[1] + du * math.sin(a) + dv * math.cos(a)]


def as_array(joints):
    return np.array([joints[n] for n in JOINTS])


def test_clean_rest_pose_and_defaults():
    ann = parse_init({"joints": rest_joints()}, SIZE)
    assert isinstance(ann, Annotation)
    assert ann.warnings == () and ann.frame == 0 and ann.focal_px is None
    assert ann.calibration is None and ann.height_m == 1.70
    np.testing.assert_array_equal(ann.joints_uv, as_array(rest_joints()))
    assert ann.joints_uv.dtype == np.float64 and ann.joints_uv.shape == (16, 2)
    np.testing.assert_allclose(ann.principal_px, [319.5, 239.5])
    np.testing.assert_allclose(ann.widths_px, np.array(WIDTH_FRACTIONS) * BODY_PX)
    assert not ann.joints_uv.flags.writeable
    assert check_rest_pose(as_array(rest_joints())) == []


def full_document():
    joints = rest_joints()
    calib = {n: [100.0 + 10 * i, 200.0 + 25 * i] for i, n in enumerate(CALIBRATION_JOINTS)}
    return {
        "_comment": "annotated by hand",
        "frame": 3,
        "joints": {**joints, "_note": "head is the top of the head"},
        "height_m": 1.82,
        "widths_px": {"spine": 70, "r_elbow": 20.5},
        "focal_px": 800.0,
        "principal_px": [321.0, 241.0],
        "calibration": {"frame": 40, "joints": calib},
    }


def test_full_document_and_round_trip(tmp_path):
    ann = parse_init(full_document(), SIZE)
    assert ann.frame == 3 and ann.height_m == 1.82 and ann.focal_px == 800.0
    assert ann.widths_px[SEGMENTS.index("spine")] == 70.0
    assert ann.widths_px[SEGMENTS.index("r_elbow")] == 20.5
    assert ann.widths_px[SEGMENTS.index("head")] == pytest.approx(WIDTH_FRACTIONS[2] * BODY_PX)
    np.testing.assert_array_equal(ann.principal_px, [321.0, 241.0])
    assert ann.calibration["frame"] == 40 and ann.calibration["joints"].shape == (4, 2)
    path = tmp_path / "INIT.json"
    save_init(ann, path)
    again = load_init(path, SIZE)
    json.loads(path.read_text())  # plain JSON
    for field in ("joints_uv", "widths_px", "principal_px"):
        np.testing.assert_array_equal(getattr(again, field), getattr(ann, field))
    np.testing.assert_array_equal(again.calibration["joints"], ann.calibration["joints"])
    assert init_to_dict(again) == init_to_dict(ann)


def error_of(data, size=SIZE) -> str:
    with pytest.raises(UserError) as info:
        parse_init(data, size)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_missing_joints_are_named():
    joints = rest_joints()
    del joints["r_wrist"], joints["l_knee"]
    message = error_of({"joints": joints})
    assert "r_wrist" in message and "l_knee" in message
    assert "'joints'" in error_of({"frame": 0})


def test_unknown_keys_suggest_the_closest():
    assert "did you mean 'height_m'" in error_of({"joints": rest_joints(), "hieght_m": 1.8})
    joints = rest_joints()
    joints["r_elbo"] = joints.pop("r_elbow")
    assert "did you mean 'r_elbow'" in error_of({"joints": joints})
    widths = {"joints": rest_joints(), "widths_px": {"r_forarm": 10}}
    assert "'r_forarm'" in error_of(widths)
    assert "did you mean 'joints'" in error_of(
        {"joints": rest_joints(), "calibration": {"frame": 1, "joint": {}}})


def test_joint_outside_the_frame():
    joints = rest_joints()
    joints["r_wrist"] = [700.0, 200.0]
    message = error_of({"joints": joints})
    assert "r_wrist" in message and "(700, 200)" in message and "640x480" in message


def test_zero_length_bone_names_the_segment():
    joints = rest_joints()
    joints["l_wrist"] = list(joints["l_elbow"])
    message = error_of({"joints": joints})
    assert "'l_wrist'" in message and "l_elbow -> l_wrist" in message


def test_bad_coordinates():
    joints = rest_joints()
    joints["spine"] = [float("nan"), 100.0]
    assert "finite" in error_of({"joints": joints})
    joints["spine"] = ["320", 100.0]
    assert "number" in error_of({"joints": joints})
    joints["spine"] = [320.0]
    assert "[u, v]" in error_of({"joints": joints})
    joints["spine"] = [True, 100.0]
    assert "number" in error_of({"joints": joints})


def test_bad_optional_values():
    base = {"joints": rest_joints()}
    assert "centimetres" in error_of({**base, "height_m": 175})
    assert "height_m" in error_of({**base, "height_m": "tall"})
    assert "positive" in error_of({**base, "widths_px": {"spine": -3}})
    assert "focal_px" in error_of({**base, "focal_px": 0})
    assert "principal_px" in error_of({**base, "principal_px": [1.0, float("inf")]})
    assert "frame" in error_of({**base, "frame": -1})
    calib = {n: [100.0 + 10 * i, 200.0 + 25 * i] for i, n in enumerate(CALIBRATION_JOINTS)}
    assert "incomplete" in error_of({**base, "calibration": {"joints": calib}})
    del calib["r_wrist"]
    assert "r_wrist" in error_of({**base, "calibration": {"frame": 4, "joints": calib}})
    assert "image_size" in error_of(base, size=(640,))


def test_files(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_init(tmp_path / "nope.json", SIZE)
    bad = tmp_path / "bad.json"
    bad.write_text('{\n  "joints": {\n    "pelvis": [1, 2],,\n  }\n}\n')
    with pytest.raises(UserError, match="line 3 column"):
        load_init(bad, SIZE)
    doc = tmp_path / "INIT.json"
    doc.write_text(json.dumps({"joints": rest_joints(), "height_m": -2}))
    with pytest.raises(UserError, match="INIT.json: 'height_m'"):
        load_init(doc, SIZE)


def test_arm_held_out_sideways_refused():
    joints = rest_joints()
    shoulder = joints["r_shoulder"]
    joints["r_elbow"] = [shoulder[0] - 0.186 * BODY_PX, shoulder[1]]
    joints["r_wrist"] = [shoulder[0] - 0.332 * BODY_PX, shoulder[1]]
    message = error_of({"joints": joints})
    assert "right arm is held out 90 degrees" in message


def test_mild_deviations_warned():
    joints = rest_joints()
    joints["r_elbow"] = rotate(joints["r_elbow"], joints["r_shoulder"], 25)  # arm out 25 deg
    joints["r_wrist"] = rotate(joints["r_wrist"], joints["r_shoulder"], 25)
    joints["l_wrist"] = rotate(joints["l_wrist"], joints["l_elbow"], 35)  # bend the left elbow
    for j in ("r_knee", "r_ankle"):  # right leg 15 deg out
        joints[j] = rotate(joints[j], joints["r_hip"], 15)
    ann = parse_init({"joints": joints}, SIZE)
    text = " | ".join(ann.warnings)
    assert "right arm is 25 degrees out" in text
    assert "left elbow is bent 35 degrees" in text
    assert "right leg is 15 degrees from vertical" in text
    assert len(ann.warnings) == 3
    # Torso leaning: the whole upper body turned 15 degrees about the pelvis.
    joints = rest_joints()
    for name in ("spine", "neck", "head", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder",
                 "l_elbow", "l_wrist"):
        joints[name] = rotate(joints[name], joints["pelvis"], 15)
    warnings = check_rest_pose(as_array(joints))
    assert any("torso leans 15 degrees" in w for w in warnings)
    assert any("shoulders are uneven" in w for w in warnings)


def test_poses_the_method_cannot_start_from():
    flipped = {n: [u, SIZE[1] - 1 - v] for n, (u, v) in rest_joints().items()}
    assert "head is not above the pelvis" in error_of({"joints": flipped})
    mirrored = {n: [SIZE[0] - 1 - u, v] for n, (u, v) in rest_joints().items()}
    assert "image right" in error_of({"joints": mirrored})
    swapped = rest_joints()
    swapped["r_shoulder"], swapped["l_shoulder"] = swapped["l_shoulder"], swapped["r_shoulder"]
    assert "left/right labels" in error_of({"joints": swapped})
    crossed = rest_joints()
    crossed["r_wrist"] = [U0 + 30.0, crossed["r_wrist"][1]]
    assert "crosses the body's midline" in error_of({"joints": crossed})
    legs = rest_joints()
    legs["r_ankle"][0], legs["l_ankle"][0] = legs["l_ankle"][0], legs["r_ankle"][0]
    assert "legs cross" in error_of({"joints": legs})
    lying = rest_joints()
    for name in ("spine", "neck", "head", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder",
                 "l_elbow", "l_wrist"):
        lying[name] = rotate(lying[name], lying["pelvis"], 70)
    assert "torso leans 70 degrees" in error_of({"joints": lying})
