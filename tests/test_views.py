import cv2
import numpy as np
import pytest

from torchtrack.errors import UserError
from torchtrack.results import ResultsWriter, read_results
from torchtrack.skeleton import JOINT_INDEX
from torchtrack.video import VideoWriter
from torchtrack.views import (CENTRE_BGR, LEFT_BGR, RIGHT_BGR, draw_skeleton, write_overlay)


def _standing(w=320, h=240):
    """A rough upright 2D skeleton facing the camera (subject's right at image left)."""
    cx = w / 2
    pts = {"pelvis": (cx, 130), "spine": (cx, 95), "neck": (cx, 75), "head": (cx, 40),
           "r_shoulder": (cx - 25, 75), "r_elbow": (cx - 28, 110), "r_wrist": (cx - 30, 140),
           "l_shoulder": (cx + 25, 75), "l_elbow": (cx + 28, 110), "l_wrist": (cx + 30, 140),
           "r_hip": (cx - 15, 130), "r_knee": (cx - 16, 175), "r_ankle": (cx - 17, 220),
           "l_hip": (cx + 15, 130), "l_knee": (cx + 16, 175), "l_ankle": (cx + 17, 220)}
    out = np.zeros((16, 2))
    for name, p in pts.items():
        out[JOINT_INDEX[name]] = p
    return out


def _near(img, uv, bgr, tol=40):
    u, v = int(round(uv[0])), int(round(uv[1]))
    patch = img[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3).astype(int)
    return (np.abs(patch - np.array(bgr)).max(axis=1) < tol).any()


def test_draw_skeleton_colours_by_side_and_skips_lost():
    frame = np.zeros((240, 320, 3), np.uint8)
    j2 = _standing()
    out = draw_skeleton(frame, j2, np.ones(16))
    assert out is not frame and frame.max() == 0
    mid = lambda a, b: (j2[JOINT_INDEX[a]] + j2[JOINT_INDEX[b]]) / 2  # noqa: E731
    assert _near(out, mid("r_elbow", "r_wrist"), RIGHT_BGR)
    assert _near(out, mid("l_elbow", "l_wrist"), LEFT_BGR)
    assert _near(out, mid("spine", "neck"), CENTRE_BGR)
    assert len({RIGHT_BGR, LEFT_BGR, CENTRE_BGR}) == 3
    lost = j2.copy()
    lost[JOINT_INDEX["l_wrist"]] = np.nan
    out2 = draw_skeleton(frame, lost, None)
    assert not _near(out2, mid("l_elbow", "l_wrist"), LEFT_BGR)
    assert _near(out2, mid("r_elbow", "r_wrist"), RIGHT_BGR)
    assert draw_skeleton(frame, np.full((16, 2), np.nan)).max() == 0


def test_draw_skeleton_checks_shapes():
    with pytest.raises(UserError, match="joints2d"):
        draw_skeleton(np.zeros((10, 10, 3), np.uint8), np.zeros((15, 2)))
    with pytest.raises(UserError, match="frame_bgr"):
        draw_skeleton(np.zeros((10, 10), np.uint8), np.zeros((16, 2)))


def test_write_overlay_from_results_folder(tmp_path):
    n = 6
    with VideoWriter(tmp_path / "video.mp4", 25, (320, 240)) as w:
        for i in range(n):
            w.write(np.full((240, 320, 3), 20 * i, np.uint8))
    res = tmp_path / "res"
    with ResultsWriter(res) as rw:
        for i in range(1, n - 1):  # frames 1..4 tracked
            j2 = _standing() + [2 * i, 0]
            if i == 2:
                j2[:] = np.nan
            rw.write(i, j2, np.zeros((16, 3)), np.zeros((15, 3)), np.full(16, 0.9))
    count = write_overlay(tmp_path / "video.mp4", res, tmp_path / "overlay.mp4")
    assert count == 4
    cap = cv2.VideoCapture(str(tmp_path / "overlay.mp4"))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    assert len(frames) == 4 and frames[0].shape == (240, 320, 3)
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(25, abs=0.5)
    # the fully lost frame is the plain video frame (20 * 2 grey); others carry red
    assert np.abs(frames[1].astype(int) - 40).max() < 12
    assert _near(frames[0], (_standing()[JOINT_INDEX["r_elbow"]] + _standing()[JOINT_INDEX["r_wrist"]]) / 2 + [2, 0], RIGHT_BGR, tol=70)
    # a bare array works too
    assert write_overlay(tmp_path / "video.mp4", read_results(res).joints2d, tmp_path / "o2.mp4", fps=10) == 4
