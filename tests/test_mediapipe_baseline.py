"""The MediaPipe baseline: its closed-form parts always, MediaPipe on a real photo when the
autoinit extra is installed (skipped otherwise)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from torchtrack.autoinit import SPINE_FRACTION
from torchtrack.errors import UserError
from torchtrack.mediapipe_baseline import place_in_camera, track_video_mediapipe
from torchtrack.results import read_results
from torchtrack.skeleton import JOINT_INDEX, JOINTS, SIDE_SWAP

ROOT = Path(__file__).resolve().parents[1]
PHOTO = "060754485.jpg"  # MPII: a man standing, facing the camera, arms near the body
MPII_JOINTS = ("r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "pelvis", "neck",
               None, "head", "r_wrist", "r_elbow", "r_shoulder", "l_shoulder", "l_elbow",
               "l_wrist")


def test_place_in_camera_inverts_a_scaled_orthographic_camera():
    rng = np.random.default_rng(0)
    f, c = 800.0, (320.0, 240.0)
    joints = rng.normal(0, 0.3, (16, 3)) + [0.4, -0.2, 5.0]          # camera metres
    z = joints[:, 2].mean()
    uv = f * joints[:, :2] / z + c                                   # every joint at depth z
    world = joints - joints[JOINT_INDEX["pelvis"]] + [3.0, -1.0, 7.0]  # any origin
    np.testing.assert_allclose(place_in_camera(world, uv, f, c), joints, atol=1e-9)
    assert np.isnan(place_in_camera(world * [-1, -1, 1], uv, f, c)).all()  # no positive scale


@pytest.fixture
def photo_clip(shared, tmp_path):
    """Five frames of a real photo, the person moving 3 px right per frame; its MPII
    annotation as INIT.json; and each frame's true joints (those MPII labels)."""
    pytest.importorskip("mediapipe")
    import cv2

    folder = shared / "data" / "photos" / "mpii"
    ann = next(a for a in json.loads((folder / "test_mpii.json").read_text())
               if a["image"] == PHOTO)
    image = cv2.imread(str(folder / PHOTO))
    truth = np.full((16, 2), np.nan)
    for i, name in enumerate(MPII_JOINTS):
        if name is not None:
            truth[JOINT_INDEX[name]] = ann["joints"][i]
    pelvis, neck = truth[JOINT_INDEX["pelvis"]], truth[JOINT_INDEX["neck"]]
    truth[JOINT_INDEX["spine"]] = pelvis + SPINE_FRACTION * (neck - pelvis)
    video = tmp_path / "frames"
    video.mkdir()
    shifts = 3.0 * np.arange(5)
    for k, dx in enumerate(shifts):
        moved = cv2.warpAffine(image, np.float32([[1, 0, dx], [0, 1, 0]]),
                               (image.shape[1], image.shape[0]), borderMode=cv2.BORDER_REPLICATE)
        cv2.imwrite(str(video / f"{k:03d}.png"), moved)
    init = tmp_path / "INIT.json"
    init.write_text(json.dumps({"frame": 0, "joints": {n: list(map(float, truth[i]))
                                                       for i, n in enumerate(JOINTS)}}))
    return video, init, truth[None] + np.stack([shifts, 0 * shifts], 1)[:, None]


def test_mediapipe_follows_a_real_person(photo_clip, tmp_path):
    video, init, truth = photo_clip
    run = track_video_mediapipe(video, init, tmp_path / "out", progress=False)
    res = read_results(tmp_path / "out")
    assert (run.first_frame, run.last_frame, run.frames_tracked) == (0, 4, 5)
    assert list(res.frames) == [0, 1, 2, 3, 4]
    height = np.ptp(truth[0, :, 1])
    err = np.linalg.norm(res.joints2d - truth, axis=-1)             # (5, 16)
    assert np.median(err) < 0.05 * height, err
    # The 3D joints: in front of the camera, projecting onto the 2D ones.
    meta = json.loads((tmp_path / "out" / "track.json").read_text())
    assert meta["tracker"] == "mediapipe" and meta["frames_detected"] == 5
    xyz = res.joints3d
    assert (xyz[..., 2] > 0).all()
    proj = meta["focal_px"] * xyz[..., :2] / xyz[..., 2:] + meta["principal_px"]
    assert np.median(np.linalg.norm(proj - res.joints2d, axis=-1)) < 0.03 * height
    assert np.isnan(res.angles_deg).all() and ((res.scores >= 0) & (res.scores <= 1)).all()


def test_the_sides_first_and_by_continuity(tmp_path, monkeypatch):
    """A detector that mirrors the sides of a figure (as MediaPipe does on the suite's) on
    every frame but frame 3: ``first`` mirrors its labels back on every frame, frame 3
    included (MediaPipe's own flip stays); ``continuity`` follows the figure through it."""
    import contextlib

    import cv2

    from tests.test_autoinit import standing_landmarks
    from torchtrack import mediapipe_baseline as mpb
    from torchtrack.autoinit import landmarks_to_joints

    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(5):
        cv2.imwrite(str(frames / f"{k:03d}.png"), np.zeros((360, 200, 3), np.uint8))
    lm = standing_landmarks()
    truth = np.stack([landmarks_to_joints(lm + [2.0 * k, 0]) for k in range(5)])
    init = tmp_path / "INIT.json"
    init.write_text(json.dumps({"frame": 0, "joints": {n: list(map(float, truth[0, i]))
                                                       for i, n in enumerate(JOINTS)}}))
    mirrored = np.arange(33)
    for a, b in ((11, 12), (13, 14), (15, 16), (23, 24), (25, 26), (27, 28), (2, 5), (7, 8),
                 (9, 10)):
        mirrored[a], mirrored[b] = b, a
    calls = iter(range(5))

    def detect(pose, frame):
        k = next(calls)
        order = np.arange(33) if k == 3 else mirrored
        return (lm + [2.0 * k, 0])[order], np.ones(33), np.zeros((33, 3)) + np.arange(33)[:, None]
    monkeypatch.setattr(mpb, "open_pose", lambda static: contextlib.nullcontext(None))
    monkeypatch.setattr(mpb, "pose_landmarks", detect)
    mpb.track_video_mediapipe(frames, init, tmp_path / "first", progress=False)
    uv = read_results(tmp_path / "first").joints2d
    np.testing.assert_allclose(uv[[0, 1, 2, 4]], truth[[0, 1, 2, 4]])
    np.testing.assert_allclose(uv[3], truth[3][list(SIDE_SWAP)])
    assert json.loads((tmp_path / "first" / "track.json").read_text())["side_flips"] == 0
    calls = iter(range(5))
    mpb.track_video_mediapipe(frames, init, tmp_path / "cont", sides="continuity",
                              progress=False)
    np.testing.assert_allclose(read_results(tmp_path / "cont").joints2d, truth)
    assert json.loads((tmp_path / "cont" / "track.json").read_text())["side_flips"] == 2


def test_missing_mediapipe_names_the_extra(tmp_path, monkeypatch):
    import cv2

    cv2.imwrite(str(tmp_path / "000.png"), np.zeros((360, 200, 3), np.uint8))
    from tests.test_autoinit import standing_landmarks
    from torchtrack.autoinit import landmarks_to_joints
    joints = landmarks_to_joints(standing_landmarks())
    (tmp_path / "INIT.json").write_text(json.dumps(
        {"frame": 0, "joints": {n: list(map(float, joints[i])) for i, n in enumerate(JOINTS)}}))
    monkeypatch.setattr("torchtrack.mediapipe_baseline.available", lambda: False)
    with pytest.raises(UserError, match=r"^the MediaPipe baseline needs the autoinit extra: "
                                        r"pip install 'torchtrack\[autoinit\]'"):
        track_video_mediapipe(tmp_path, tmp_path / "INIT.json", tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_bad_input_is_one_line(tmp_path):
    with pytest.raises(UserError, match="--sides"):
        track_video_mediapipe(tmp_path / "none.mp4", tmp_path / "INIT.json", tmp_path / "o",
                              sides="nearest")
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "track_mediapipe.py"),
                           str(tmp_path / "missing.mp4"), "--init", str(tmp_path / "INIT.json"),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("track_mediapipe: ") and "missing.mp4" in lines[0]
    assert not (tmp_path / "out").exists()
