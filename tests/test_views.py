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
    forearm = (_standing()[JOINT_INDEX["r_elbow"]] + _standing()[JOINT_INDEX["r_wrist"]]) / 2
    assert _near(frames[0], forearm + [2, 0], RIGHT_BGR, tol=70)
    # a bare array works too
    bare = read_results(res).joints2d
    assert write_overlay(tmp_path / "video.mp4", bare, tmp_path / "o2.mp4", fps=10) == 4


# ----------------------------------------------------------------------------- 3D view, plots

from test_export import write_synthetic_results  # noqa: E402

from torchtrack.views import (VIEW_YAWS_DEG, make_rig, plot_angles, plot_scores,  # noqa: E402
                              render3d, still3d, view3d, write_visuals)


def _read_all(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            return out
        out.append(img)


def _has_colour(img, bgr, tol=40, count=20):
    return int((np.abs(img.astype(int) - np.array(bgr)).max(-1) < tol).sum()) >= count


def test_render3d_upright_and_sides(tmp_path):
    j3 = write_synthetic_results(tmp_path / "res", frames=5, lost=False)
    rig = make_rig(j3, (240, 240))
    img = render3d(j3[0], rig, "frame 0")
    assert img.shape == (240, 240 * len(VIEW_YAWS_DEG), 3)
    front = img[:, :240]
    for colour in (RIGHT_BGR, LEFT_BGR, CENTRE_BGR):
        assert _has_colour(front, colour)
    # front view: the head is above the pelvis, the subject's right (red) on the image's left
    from torchtrack.views import _view_project
    uv, _ = _view_project(j3[0], rig, 0)
    assert uv[JOINT_INDEX["head"], 1] < uv[JOINT_INDEX["pelvis"], 1] < uv[JOINT_INDEX["r_ankle"], 1]
    assert uv[JOINT_INDEX["r_hip"], 0] < uv[JOINT_INDEX["l_hip"], 0]
    red_cols = np.flatnonzero((np.abs(front.astype(int) - RIGHT_BGR).max(-1) < 40).any(0))
    blue_cols = np.flatnonzero((np.abs(front.astype(int) - LEFT_BGR).max(-1) < 40).any(0))
    assert red_cols.mean() < blue_cols.mean()
    # every joint of every frame is inside both panels
    for v in range(len(VIEW_YAWS_DEG)):
        uv, z = _view_project(j3, rig, v)
        assert (z > 0).all() and (uv >= 0).all() and (uv < 240).all()


def test_view3d_video_and_contact_sheet(tmp_path):
    write_synthetic_results(tmp_path / "long", frames=60, lost=True)
    path = view3d(tmp_path / "long", tmp_path / "long" / "view3d.mp4", fps=30,
                  panel=(160, 160))
    frames = _read_all(path)
    assert path.suffix == ".mp4" and len(frames) == 60 and frames[0].shape == (160, 320, 3)
    write_synthetic_results(tmp_path / "short", frames=12, lost=False)
    sheet = view3d(tmp_path / "short", tmp_path / "short" / "view3d.mp4", panel=(160, 160))
    img = cv2.imread(str(sheet))
    assert sheet.suffix == ".png" and img is not None and img.shape == (4 * 120, 2 * 240, 3)
    still = still3d(tmp_path / "short", 5, tmp_path / "still.png", panel=(200, 200))
    assert cv2.imread(str(still)).shape == (200, 400, 3)
    with pytest.raises(UserError, match="frame 99"):
        still3d(tmp_path / "short", 99, tmp_path / "x.png")


def test_plots_and_write_visuals(tmp_path):
    write_synthetic_results(tmp_path / "res", frames=20, lost=True, video=True)
    written = write_visuals(tmp_path / "res", video=tmp_path / "video.mp4")
    assert set(written) == {"overlay", "view3d", "still3d", "angles", "scores"}
    assert written["view3d"].name == "view3d.png"
    assert len(_read_all(written["overlay"])) == 20
    for key in ("view3d", "still3d", "angles", "scores"):
        assert cv2.imread(str(written[key])) is not None
    for key in ("angles", "scores"):  # curves in the side colours (matplotlib RGB, cv2 BGR)
        img = cv2.imread(str(written[key]))
        assert _has_colour(img, RIGHT_BGR, 60) and _has_colour(img, LEFT_BGR, 60)
    with pytest.raises(UserError, match="angles.csv"):
        plot_angles(read_results(tmp_path / "res").__class__(
            np.arange(2), np.zeros((2, 16, 2)), None, None, None), tmp_path / "a.png")
    with pytest.raises(UserError, match="scores.csv"):
        plot_scores(read_results(tmp_path / "res").__class__(
            np.arange(2), np.zeros((2, 16, 2)), None, None, None), tmp_path / "s.png")


def test_view3d_tool(tmp_path, capsys):
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "view3d_tool", Path(__file__).resolve().parents[1] / "tools" / "view3d.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    write_synthetic_results(tmp_path / "res", frames=8, lost=False)
    assert tool.main([str(tmp_path / "res"), "--frame", "3"]) == 0
    assert cv2.imread(str(tmp_path / "res" / "view3d_3.png")) is not None
    assert tool.main([str(tmp_path / "res")]) == 0
    assert cv2.imread(str(tmp_path / "res" / "view3d.png")) is not None
    capsys.readouterr()
    assert tool.main([str(tmp_path / "res"), "--frame", "50"]) == 2
    assert capsys.readouterr().err.startswith("error: frame 50")
