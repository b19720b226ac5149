import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchtrack.baseline2d import (
    Baseline2DConfig, DeformablePatchTracker, box_patch_points, default_widths_px, patch_grid,
    patch_histogram, sample_colours, segment_patch_points, systematic_resample, track_video)
from torchtrack.errors import UserError
from torchtrack.histogram import bhattacharyya
from torchtrack.metrics import evaluate
from torchtrack.results import Results, read_results
from torchtrack.skeleton import BONE_FRACTIONS, JOINT_INDEX, PARENTS, REST_AXIS, REST_SIGN

ROOT = Path(__file__).resolve().parents[1]

# One distinct colour per segment (BGR), so that every patch has its own histogram.
COLOURS = np.array([
    (40, 40, 220), (40, 160, 220), (200, 200, 240), (30, 220, 30), (220, 60, 60), (220, 220, 40),
    (30, 120, 30), (120, 30, 120), (240, 120, 200), (60, 60, 140), (20, 90, 200), (200, 30, 200),
    (90, 200, 160), (160, 90, 30), (250, 250, 250)], np.uint8)


def stick_figure(F=24, size=(160, 176), height_px=120.0, seed=0):
    """A clip of a stick figure of coloured rectangles walking right over noise.

    Returns ``frames (F, H, W, 3)`` uint8, ``joints (F, 16, 2)`` px and ``widths (15,)``.
    """
    W, H = size
    rng = np.random.default_rng(seed)
    t = np.arange(F)[:, None]
    angles = np.zeros((F, 16))
    swing = np.sin(t[:, 0] / 4.0)
    for name, amp in (("r_elbow", 0.6), ("l_elbow", -0.6), ("r_knee", -0.35), ("l_knee", 0.35),
                      ("r_wrist", 0.4), ("l_wrist", -0.2)):
        angles[:, JOINT_INDEX[name]] = amp * swing
    joints = np.zeros((F, 16, 2))
    joints[:, 0] = np.stack([40 + 2.0 * t[:, 0], 95 + 3 * np.sin(t[:, 0] / 3.0)], -1)
    total = np.zeros((F, 16))
    for j in range(1, 16):
        p = PARENTS[j]
        total[:, j] = total[:, p] + angles[:, j]
        rest = np.zeros(2)
        rest[REST_AXIS[j - 1]] = REST_SIGN[j - 1] * BONE_FRACTIONS[j - 1] * height_px
        c, s = np.cos(total[:, j]), np.sin(total[:, j])
        joints[:, j] = joints[:, p] + np.stack([c * rest[0] - s * rest[1],
                                                s * rest[0] + c * rest[1]], -1)
    widths = default_widths_px(joints[0])
    background = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    frames = np.empty((F, H, W, 3), np.uint8)
    for f in range(F):
        img = background.copy()
        for j in range(1, 16):
            a, b = joints[f, PARENTS[j]], joints[f, j]
            d = (b - a) / max(np.linalg.norm(b - a), 1e-6)
            n = np.array([-d[1], d[0]]) * widths[j - 1] / 2
            quad = np.array([a + n, b + n, b - n, a - n])
            cv2.fillConvexPoly(img, np.round(quad * 16).astype(np.int32),
                               COLOURS[j - 1].tolist(), cv2.LINE_AA, 4)
        noise = rng.integers(-12, 13, img.shape)
        frames[f] = np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)
    return frames, joints, widths


def test_patch_points_span_the_rectangle():
    grid = patch_grid(4, 3)
    pts = segment_patch_points(torch.tensor([[10.0, 10.0]]), torch.tensor([[10.0, 30.0]]),
                               torch.tensor(6.0), grid)
    assert pts.shape == (1, 12, 2)
    assert pts[0, :, 1].min() == pytest.approx(12.5) and pts[0, :, 1].max() == pytest.approx(27.5)
    assert torch.allclose(pts[0, :, 0].unique(), torch.tensor([8.0, 10.0, 12.0]))
    box = box_patch_points(torch.tensor([[50.0, 40.0]]), torch.tensor([20.0, 10.0]), grid)
    assert box[0].mean(0).tolist() == pytest.approx([50.0, 40.0])


def test_sampling_matches_pixels_and_masks_outside():
    img = torch.arange(3 * 5 * 7, dtype=torch.float32).reshape(3, 5, 7)
    uv = torch.tensor([[[0.0, 0.0], [6.0, 4.0], [3.0, 2.0], [7.5, 1.0]]])
    colours, inside = sample_colours(img, uv)
    assert colours[0, 1].tolist() == img[:, 4, 6].tolist()
    assert colours[0, 2].tolist() == img[:, 2, 3].tolist()
    assert inside[0].tolist() == [True, True, True, False]


def test_batched_match_equals_a_per_particle_loop():
    frames, joints, widths = stick_figure(F=2)
    tracker = DeformablePatchTracker(frames[0], joints[0], widths)
    image = tracker._image(frames[1])
    gen = torch.Generator().manual_seed(0)
    noise = 6 * torch.randn(16, 2, generator=gen)
    cand = torch.as_tensor(joints[1, 5], dtype=torch.float32) + noise
    parent = torch.as_tensor(joints[1, 4], dtype=torch.float32)
    fast = tracker.match(image, 5, parent, cand)
    slow = torch.stack([tracker.match(image, 5, parent, c[None])[0] for c in cand])
    torch.testing.assert_close(fast, slow)
    # The first frame's own patch matches itself exactly.
    first = tracker._image(frames[0])
    j0 = torch.as_tensor(joints[0], dtype=torch.float32)
    assert tracker.match(first, 5, j0[4], j0[5][None]).item() == pytest.approx(1.0)
    assert tracker.match(first, 0, j0[0], j0[0][None]).item() == pytest.approx(1.0)


def test_histogram_of_one_colour_matches_itself_only():
    red = torch.tensor([[[0.0, 0.0, 255.0]]]).expand(2, 10, 3)
    mask = torch.ones(2, 10, dtype=torch.bool)
    h = patch_histogram(red, mask)
    assert torch.allclose(h.sum(-1), torch.ones(2))
    blue = patch_histogram(torch.tensor([[[255.0, 0.0, 0.0]]]).expand(1, 10, 3), mask[:1])
    assert bhattacharyya(h, h[0]).tolist() == pytest.approx([1.0, 1.0])
    assert bhattacharyya(blue, h[0]).item() == pytest.approx(0.0)


def test_systematic_resampling_follows_the_weights():
    w = torch.tensor([0.0, 0.5, 0.25, 0.25])
    idx = systematic_resample(w, torch.Generator().manual_seed(0))
    assert torch.bincount(idx, minlength=4).tolist() == [0, 2, 1, 1]


def test_tracks_a_moving_figure_better_than_standing_still():
    frames, joints, widths = stick_figure()
    tracker = DeformablePatchTracker(frames[0], joints[0], widths, Baseline2DConfig(particles=100),
                                     torch.Generator().manual_seed(0))
    pred = [joints[0]] + [tracker.step(f)[0] for f in frames[1:]]
    gt = Results(np.arange(len(frames)), joints, None, None, None)
    ev = evaluate(gt, Results(gt.frames, np.stack(pred), None, None, None))
    still = evaluate(gt, Results(gt.frames, np.repeat(joints[:1], len(frames), 0), None, None,
                                 None))
    assert still.err2d_mean_px > 20
    assert ev.err2d_mean_px < 0.5 * still.err2d_mean_px
    assert ev.pck > still.pck + 0.3


def test_track_video_writes_a_results_folder(tmp_path):
    frames, joints, widths = stick_figure(F=6)
    video = tmp_path / "frames"
    video.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(video / f"{i:04d}.png"), f)
    init = tmp_path / "INIT.json"
    init.write_text(json.dumps({"frame": 0, "joints": {n: joints[0, j].tolist()
                                                         for n, j in JOINT_INDEX.items()}}))
    run = track_video(video, init, tmp_path / "out", config=Baseline2DConfig(particles=20),
                      start=1, end=5)
    res = read_results(tmp_path / "out")
    assert res.frames.tolist() == [1, 2, 3, 4] and run.frames_tracked == 4
    assert np.isfinite(res.joints2d).all() and np.isnan(res.joints3d).all()
    assert ((res.scores >= 0) & (res.scores <= 1)).all()
    meta = json.loads((tmp_path / "out" / "track.json").read_text())
    assert meta["tracker"] == "baseline2d" and meta["fps_achieved"] > 0
    # The same seed gives the same track.
    track_video(video, init, tmp_path / "again", config=Baseline2DConfig(particles=20),
                start=1, end=5)
    np.testing.assert_array_equal(read_results(tmp_path / "again").joints2d, res.joints2d)
    with pytest.raises(UserError):
        track_video(video, tmp_path / "missing.json", tmp_path / "x")


def test_cli_bad_input_exits_2_with_one_line(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "track2d.py"),
                           str(tmp_path / "nope.mp4"), "--init", str(tmp_path / "INIT.json"),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "nope.mp4" in proc.stderr


def test_frame_range():
    from torchtrack.baseline2d import frame_range

    assert frame_range(2, 10, None, None) == (2, 10)
    assert frame_range(2, 10, 4, 99) == (4, 10)
    for args, message in (((10, 10, None, None), "annotates frame 10, but the video has 10"),
                          ((2, 10, 1, None), "--start 1 is before the annotated frame 2"),
                          ((2, 10, 12, None), "--start 12 is past the video's last frame (9)"),
                          ((2, 10, 5, 5), "--end 5 leaves no frames after --start 5")):
        with pytest.raises(UserError, match=message.replace("(", r"\(").replace(")", r"\)")):
            frame_range(*args)
