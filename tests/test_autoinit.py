"""Auto-initialisation: the landmark -> joint mapping (always) and MediaPipe on a photo (when
installed; skipped otherwise)."""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from torchtrack import autoinit
from torchtrack.errors import UserError
from torchtrack.skeleton import BONE_FRACTIONS, JOINT_INDEX, JOINTS

PHOTO = "060754485.jpg"  # MPII: a man standing, facing the camera, arms near the body
MPII_JOINTS = ("r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "pelvis", "neck",
               None, "head", "r_wrist", "r_elbow", "r_shoulder", "l_shoulder", "l_elbow",
               "l_wrist")


def standing_landmarks() -> np.ndarray:
    """(33, 2) MediaPipe-ordered landmarks of an upright figure facing the camera."""
    lm = np.zeros((33, 2))
    lm[12], lm[11] = [80, 100], [120, 100]      # right, left shoulder (image left, right)
    lm[14], lm[13] = [78, 140], [122, 140]      # elbows
    lm[16], lm[15] = [77, 175], [123, 175]      # wrists
    lm[24], lm[23] = [90, 190], [110, 190]      # hips
    lm[26], lm[25] = [90, 250], [110, 250]      # knees
    lm[28], lm[27] = [90, 305], [110, 305]      # ankles
    lm[5], lm[2] = [94, 60], [106, 60]          # right, left eye
    lm[10], lm[9] = [96, 72], [104, 72]         # mouth right, left
    lm[8], lm[7] = [88, 64], [112, 64]          # right, left ear
    lm[0] = [100, 66]                           # nose
    return lm


def test_limbs_are_copied_and_centre_line_derived():
    lm = standing_landmarks()
    joints = autoinit.landmarks_to_joints(lm)
    assert joints.shape == (16, 2)
    for name, k in autoinit.MP_LIMBS.items():
        np.testing.assert_array_equal(joints[JOINT_INDEX[name]], lm[k])
    np.testing.assert_allclose(joints[JOINT_INDEX["pelvis"]], [100, 190])
    np.testing.assert_allclose(joints[JOINT_INDEX["neck"]], [100, 100])
    spine_fraction = BONE_FRACTIONS[0] / (BONE_FRACTIONS[0] + BONE_FRACTIONS[1])
    np.testing.assert_allclose(joints[JOINT_INDEX["spine"]], [100, 190 - 90 * spine_fraction])
    # Head top: beyond the eyes along mouth -> eyes, 1.7 eye-mouth distances (12 px here).
    np.testing.assert_allclose(joints[JOINT_INDEX["head"]], [100, 60 - 1.7 * 12])


def test_head_falls_back_to_the_ears_when_the_face_is_unsure():
    lm = standing_landmarks()
    vis = np.ones(33)
    vis[[2, 5, 9, 10]] = 0.1
    joints = autoinit.landmarks_to_joints(lm, vis)
    head = joints[JOINT_INDEX["head"]]
    # Along neck -> ears, at the skeleton's head length for a 40 px shoulder width.
    expected = BONE_FRACTIONS[2] / (BONE_FRACTIONS[3] + BONE_FRACTIONS[6]) * 40
    np.testing.assert_allclose(head, [100, 100 - expected])
    assert autoinit.joint_visibility(vis)[JOINT_INDEX["head"]] == 1.0  # ears still sure
    vis[[7, 8]] = 0.2
    assert autoinit.joint_visibility(vis)[JOINT_INDEX["head"]] == pytest.approx(0.2)


def test_a_figure_seen_from_behind_is_turned_to_face_the_camera():
    joints = autoinit.landmarks_to_joints(standing_landmarks())
    same, swapped = autoinit.face_the_camera(joints)
    assert not swapped
    np.testing.assert_array_equal(same, joints)
    mirrored = joints[list(autoinit.SIDE_SWAP)]  # r_ labels on the image right
    fixed, swapped = autoinit.face_the_camera(mirrored)
    assert swapped
    np.testing.assert_array_equal(fixed, joints)
    # Only the hips mirrored: ambiguous, left alone.
    partly = joints.copy()
    partly[[JOINT_INDEX["r_hip"], JOINT_INDEX["l_hip"]]] = partly[[JOINT_INDEX["l_hip"],
                                                                  JOINT_INDEX["r_hip"]]]
    assert not autoinit.face_the_camera(partly)[1]


def test_the_mapping_gives_a_valid_rest_pose():
    annotation = pytest.importorskip("torchtrack.annotation")
    joints = autoinit.landmarks_to_joints(standing_landmarks())
    assert isinstance(annotation.check_rest_pose(joints), list)


def test_bad_shapes_are_user_errors():
    with pytest.raises(UserError, match=r"\(33, 2\)"):
        autoinit.landmarks_to_joints(np.zeros((17, 2)))
    with pytest.raises(UserError, match="uint8"):
        autoinit.detect_init(np.zeros((10, 10), np.float32))


def test_missing_mediapipe_names_the_extra(monkeypatch):
    for name in [m for m in sys.modules if m == "mediapipe" or m.startswith("mediapipe.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "mediapipe", None)
    assert not autoinit.available()
    with pytest.raises(UserError) as err:
        autoinit.detect_init(np.zeros((32, 32, 3), np.uint8))
    message = str(err.value)
    assert message.startswith("auto-init needs the autoinit extra: pip install "
                              "'torchtrack[autoinit]'") and "\n" not in message


@pytest.fixture
def photo(shared):
    pytest.importorskip("mediapipe")
    import cv2

    folder = shared / "data" / "photos" / "mpii"
    ann = next(a for a in json.loads((folder / "test_mpii.json").read_text())
               if a["image"] == PHOTO)
    return cv2.imread(str(folder / PHOTO)), ann


def test_detection_is_near_the_annotation(photo):
    frame, ann = photo
    data = autoinit.detect_init(frame, frame=3)
    assert data["frame"] == 3 and list(data["joints"]) == list(JOINTS)
    gt = np.asarray(ann["joints"])
    height = np.ptp(gt[:, 1])
    errors = {n: np.linalg.norm(np.subtract(data["joints"][n], gt[i]))
              for i, n in enumerate(MPII_JOINTS) if n is not None and ann["joints_vis"][i]}
    assert len(errors) == 15
    assert np.median(list(errors.values())) < 0.05 * height, errors
    assert max(errors.values()) < 0.12 * height, errors


def test_write_auto_init(photo, tmp_path):
    annotation = pytest.importorskip("torchtrack.annotation")
    frame, _ = photo
    out = tmp_path / "run" / "INIT.json"
    data = autoinit.write_auto_init(frame, out)
    assert json.loads(out.read_text()) == data
    parsed = annotation.load_init(out, image_size=(frame.shape[1], frame.shape[0]))
    assert parsed.frame == 0


def test_auto_init_for_video(photo, tmp_path):
    import cv2

    frame, _ = photo
    video = tmp_path / "video"
    video.mkdir()
    for k in range(2):
        cv2.imwrite(str(video / f"{k:03d}.png"), frame)
    path = autoinit.auto_init_for_video(video, tmp_path / "out", frame=1)
    assert path == tmp_path / "out" / "INIT.json"
    assert json.loads(path.read_text())["frame"] == 1


def test_no_person_is_a_user_error():
    pytest.importorskip("mediapipe")
    with pytest.raises(UserError, match="no person"):
        autoinit.detect_init(np.full((240, 320, 3), 128, np.uint8))
