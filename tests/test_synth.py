"""Synthetic sequences (torchtrack/synth.py, tools/synth.py, tools/make_suite.py).

Frames are rendered tiny (160x120) so the file runs in a few seconds.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchtrack import camera, skeleton as sk
from torchtrack.bvh import load_bvh
from torchtrack.errors import UserError
from torchtrack.results import read_results
from torchtrack.synth import (DEMO_BVH, BodyRenderer, Primitive, SynthOptions, body_primitives,
                              clothing_colors, make_background, motion_from_bvh, parse_color,
                              project, render_sequence)

ROOT = Path(__file__).resolve().parents[1]
SIZE = (160, 120)
J = sk.JOINT_INDEX


@pytest.fixture(scope="module")
def clip():
    return load_bvh(DEMO_BVH)


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "seq"
    opts = SynthOptions(size=SIZE, length=45, seed=3, noise_sigma=0.0)
    meta = render_sequence(DEMO_BVH, out, opts, progress=False)
    return out, meta, opts


def test_folder_layout(seq):
    out, meta, _ = seq
    for name in ("video.mp4", "INIT.json", "gt/joints2d.csv", "gt/joints3d.csv",
                 "gt/angles.csv", "gt/scores.csv", "gt/meta.json"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "gt" / "meta.json").read_text())
    for key in ("focal_px", "principal_px", "fps", "height_m", "bone_lengths_m", "source_bvh",
                "seed", "depth_motion", "options"):
        assert key in saved, key
    assert saved["principal_px"] == [(SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2]
    assert saved["focal_px"] == pytest.approx(camera.focal_from_fov(60.0, SIZE[0]))
    res = read_results(out / "gt")
    assert list(res.frames) == list(range(45))
    assert np.isfinite(res.angles_deg).all()
    from torchtrack.video import VideoReader
    video = VideoReader(out / "video.mp4")
    assert video.size == SIZE and len(video) == 45


def test_ground_truth_is_exact(seq, clip):
    out, meta, opts = seq
    # In memory: the camera module's projection of the 3D joints is the 2D ground truth.
    motion = motion_from_bvh(clip, opts)
    uv = project(motion.joints_cam, motion.focal_px, motion.principal_px)
    uv_cam = camera.project(torch.as_tensor(motion.joints_cam), motion.focal_px,
                            torch.as_tensor(motion.principal_px))
    np.testing.assert_allclose(uv_cam.numpy(), uv, atol=1e-6)
    # In the files, to the 6 significant digits results.py writes (about 1e-3 px here).
    res = read_results(out / "gt")
    np.testing.assert_allclose(res.joints2d, uv, atol=2e-3)
    uv_file = camera.project(torch.as_tensor(res.joints3d), meta["focal_px"],
                             torch.as_tensor(meta["principal_px"])).numpy()
    np.testing.assert_allclose(uv_file, res.joints2d, atol=5e-3)


def test_bone_lengths_constant(seq, clip):
    out, meta, opts = seq
    motion = motion_from_bvh(clip, opts)
    child, parent = np.arange(1, 16), np.array(sk.PARENTS[1:])
    lengths = np.linalg.norm(motion.joints_cam[:, child] - motion.joints_cam[:, parent], axis=-1)
    want = np.asarray(sk.BONE_FRACTIONS) * opts.height_m
    np.testing.assert_allclose(lengths, np.broadcast_to(want, lengths.shape), atol=1e-9)
    j3 = read_results(out / "gt").joints3d
    np.testing.assert_allclose(np.linalg.norm(j3[:, child] - j3[:, parent], axis=-1),
                               np.broadcast_to(want, lengths.shape), atol=1e-4)
    np.testing.assert_allclose(list(meta["bone_lengths_m"].values()), want)


def test_pelvis_is_rigid_between_the_hips(seq, clip):
    """The pelvis is the midpoint of the hips in every frame, as in the annotated rest pose,
    so that the hips never slide down the body as the motion blends in. Before, the pelvis
    was the rig's root, 5 cm above the CMU clips' hip joints: the hips swung 18 degrees
    down in the blend, and no rest-pose model could follow."""
    _, _, opts = seq
    j = motion_from_bvh(clip, opts).joints_cam
    mid = 0.5 * (j[:, J["r_hip"]] + j[:, J["l_hip"]])
    np.testing.assert_allclose(j[:, 0], mid, atol=1e-9)
    # The rig's own hips are below its root, so the check above is not true by construction:
    # on the old mapping (the pelvis at the rig's root) it failed.
    from torchtrack.bvh import rig_joints
    rig = rig_joints(clip)
    below = 0.5 * (rig[:, J["r_hip"], 1] + rig[:, J["l_hip"], 1]) - rig[:, 0, 1]
    assert np.median(below) < -1e-3 * np.ptp(rig[:, :, 1])   # Y up: the hips are lower


def test_rest_pose_upright_arms_down(seq, clip):
    _, _, opts = seq
    j = motion_from_bvh(clip, opts).joints_cam
    rest = j[:opts.rest_frames]
    np.testing.assert_allclose(rest, np.broadcast_to(j[0], rest.shape))
    p = j[0]
    np.testing.assert_allclose(p[:, 2], p[0, 2])  # one depth: parallel to the image plane
    for name in ("spine", "neck", "head"):
        assert p[J[name], 0] == pytest.approx(p[0, 0])
    assert p[J["head"], 1] < p[J["neck"], 1] < p[J["spine"], 1] < p[0, 1]  # up is -y
    for s, sign in (("r", -1), ("l", 1)):  # subject's right on image left
        sh, el, wr = p[J[f"{s}_shoulder"]], p[J[f"{s}_elbow"]], p[J[f"{s}_wrist"]]
        assert sign * (sh[0] - p[J["neck"], 0]) > 0
        assert sh[0] == pytest.approx(el[0]) == pytest.approx(wr[0])
        assert sh[1] < el[1] < wr[1]
        hip, kn, an = p[J[f"{s}_hip"]], p[J[f"{s}_knee"]], p[J[f"{s}_ankle"]]
        assert hip[0] == pytest.approx(kn[0]) == pytest.approx(an[0])
        assert hip[1] < kn[1] < an[1]
    # The same pose passes the annotation module's rest-pose checks.
    from torchtrack.annotation import check_rest_pose
    assert check_rest_pose(project(p, 500.0, (80, 60))) == []


def test_blend_is_smooth(seq, clip):
    _, _, opts = seq
    j = motion_from_bvh(clip, opts).joints_cam
    step = np.linalg.norm(np.diff(j, axis=0), axis=-1).max(-1)  # (F-1,) metres per frame
    assert step.max() < 0.1  # the clip's hand moves 0.8 m during the blend
    accel = np.linalg.norm(np.diff(j, 2, axis=0), axis=-1).max(-1)
    assert accel[:opts.rest_frames + opts.blend_frames].max() < 0.04  # no jolt


def test_init_json(seq):
    out, meta, _ = seq
    init = json.loads((out / "INIT.json").read_text())
    assert init["frame"] == 0 and list(init["joints"]) == list(sk.JOINTS)
    res = read_results(out / "gt")
    np.testing.assert_allclose([init["joints"][n] for n in sk.JOINTS], res.joints2d[0], atol=1e-3)
    assert init["focal_px"] == meta["focal_px"] and init["height_m"] == meta["height_m"]
    from torchtrack.annotation import load_init
    ann = load_init(out / "INIT.json", SIZE)
    np.testing.assert_allclose(ann.joints_uv, res.joints2d[0], atol=1e-3)


def test_joints_land_on_the_body(clip):
    opts = SynthOptions(size=SIZE, length=60)
    motion = motion_from_bvh(clip, opts)
    colors = {"shirt": (0.9, 0.1, 0.1), "sleeve": (0.9, 0.1, 0.1), "skin": (0.3, 0.6, 0.9),
              "trousers": (0.1, 0.8, 0.1), "shoes": (0.9, 0.9, 0.1), "hair": (0.9, 0.1, 0.9)}
    r = BodyRenderer(SIZE, motion.focal_px, motion.principal_px, 1.7, colors, seed=1)
    bg = np.full((SIZE[1], SIZE[0], 3), 128, np.uint8)
    uv = project(motion.joints_cam, motion.focal_px, motion.principal_px)
    for i in (0, 25, 59):
        frame = r.render(motion.joints_cam[i], bg)
        ij = np.round(uv[i]).astype(int)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < SIZE[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < SIZE[1])
        assert inside.all()
        assert frame.mask[ij[:, 1], ij[:, 0]].all(), f"frame {i}"
        # and the pixels there are the body's colours, not the background's
        diff = np.abs(frame.image[ij[:, 1], ij[:, 0]].astype(int) - 128).max(-1)
        assert (diff > 20).all(), f"frame {i}"
        # the z-buffer there is as deep as the joint, give or take the body's thickness
        z = frame.depth[ij[:, 1], ij[:, 0]]
        assert (np.abs(z - motion.joints_cam[i, :, 2]) < 0.3).all()


def _reference_depth(prim: Primitive, rays: np.ndarray) -> np.ndarray:
    """First hit of each ray ``(P, 3)`` with a solid, by dense marching and bisection."""
    out = np.full(len(rays), np.inf)

    def inside(pts):  # (T, 3) -> (T,)
        q = (pts - prim.a) @ prim.A.T
        ba = prim.A @ (prim.b - prim.a)
        h = np.clip((q @ ba) / max(ba @ ba, 1e-12), 0, 1)
        return np.linalg.norm(q - h[:, None] * ba, axis=-1) <= 1.0

    ts = np.linspace(1.5, 4.5, 1500)
    for k, rd in enumerate(rays):
        ins = inside(ts[:, None] * rd)
        if not ins.any():
            continue
        i = int(np.argmax(ins))
        lo, hi = ts[i - 1], ts[i]
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if inside(mid * rd[None])[0] else (mid, hi)
        out[k] = hi
    return out


def test_raycast_against_reference():
    size = (32, 24)
    # an oblique capsule and an oblique ellipsoid, as the body builds them
    pose = motion_from_bvh(load_bvh(DEMO_BVH), SynthOptions(length=50)).joints_cam[40]
    prims = body_primitives(pose, 1.7)
    for prim in (prims[0], prims[-5]):  # the chest ellipsoid, the left shin capsule
        centre = 0.5 * (prim.a + prim.b)
        f = 100.0  # zoomed in on the solid: the principal point moves it to the middle
        principal = np.array([15.5, 11.5]) - f * centre[:2] / centre[2]
        r = BodyRenderer(size, f, principal, 1.7, clothing_colors(0))
        depth, *_ = r.rasterize([prim])
        ref = _reference_depth(prim, r.rays.reshape(-1, 3)).reshape(size[1], size[0])
        both = np.isfinite(ref) & np.isfinite(depth)
        assert both.sum() > 40
        # a ray grazing the surface may hit in one and miss in the other; nothing else differs
        assert (np.isfinite(ref) != np.isfinite(depth)).sum() <= 0.1 * both.sum()
        np.testing.assert_allclose(depth[both], ref[both], atol=1e-5)


def test_options(clip):
    flat = motion_from_bvh(clip, SynthOptions(size=SIZE, keep_depth_motion=False, length=120))
    np.testing.assert_allclose(flat.joints_cam[:, 0, 2], flat.joints_cam[0, 0, 2])
    deep = motion_from_bvh(clip, SynthOptions(size=SIZE, length=120))
    assert np.ptp(deep.joints_cam[:, 0, 2]) > 0.3  # the clip jumps towards the camera
    # the default depth puts the nearest standing body at 70% of the frame height
    z_near = deep.joints_cam[:, 0, 2].min()
    assert 1.7 * deep.focal_px / z_near == pytest.approx(0.7 * SIZE[1], rel=1e-6)
    # resampling: 15 fps shows twice the clip's time per frame
    slow = motion_from_bvh(clip, SynthOptions(size=SIZE, fps=15, length=40))
    np.testing.assert_allclose(np.diff(slow.bvh_frames[15:]), 2.0, rtol=1e-5)
    assert motion_from_bvh(clip, SynthOptions(size=SIZE, height_m=2.0, length=20)
                           ).bone_lengths_m.sum() == pytest.approx(2 * sum(sk.BONE_FRACTIONS))
    with pytest.raises(UserError, match="length <="):
        motion_from_bvh(clip, SynthOptions(size=SIZE, length=10_000))
    with pytest.raises(UserError, match="within"):
        motion_from_bvh(clip, SynthOptions(size=SIZE, depth_m=1.0, length=200))
    with pytest.raises(UserError, match="clothing colour"):
        SynthOptions(colors={"hat": (1, 1, 1)}).check()
    with pytest.raises(UserError, match="colour"):
        parse_color("#12345")
    assert parse_color("#ff8000") == (0.0, 128 / 255, 1.0)  # BGR


def test_backgrounds(shared):
    a = make_background("procedural", SIZE, 4, 140.0, (79.5, 59.5), 0.85, 3.0)
    b = make_background("procedural", SIZE, 4, 140.0, (79.5, 59.5), 0.85, 3.0)
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    assert a.std() > 10  # cluttered
    assert make_background("plain", SIZE, 4, 140.0, (79.5, 59.5), 0.85, 3.0).std() < 10
    photo = next((shared / "data" / "photos" / "coco").glob("*.jpg"))
    img = make_background(str(photo), SIZE, 0, 140.0, (79.5, 59.5), 0.85, 3.0)
    assert img.shape == (120, 160, 3)
    with pytest.raises(UserError, match="cannot read"):
        make_background("no/such.jpg", SIZE, 0, 140.0, (79.5, 59.5), 0.85, 3.0)


def _tool(name):
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import importlib
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)


def test_synth_tool(tmp_path, capsys):
    synth = _tool("synth")
    assert synth.main(["no/such.bvh", "--out", str(tmp_path / "x")]) == 2
    assert "BVH file not found" in capsys.readouterr().err
    assert synth.main(["--out", str(tmp_path / "x"), "--size", "big"]) == 2
    assert synth.main(["--out", str(tmp_path / "x"), "--background", "none.png"]) == 2
    assert synth.main(["--out", str(tmp_path / "s"), "--size", "96x72", "--length", "20",
                       "--shirt", "#2040c0", "--remove-depth-motion", "--quiet"]) == 0
    meta = json.loads((tmp_path / "s" / "gt" / "meta.json").read_text())
    assert meta["frames"] == 20 and meta["depth_motion"] is False
    assert meta["colors"]["shirt"] == pytest.approx((0xc0 / 255, 0x40 / 255, 0x20 / 255))


def test_make_suite_needs_data(tmp_path, capsys):
    suite = _tool("make_suite")
    assert suite.main([str(tmp_path / "s"), "--data", str(tmp_path)]) == 2
    assert "mocap" in capsys.readouterr().err
    assert len(suite.SUITE) >= 6


@pytest.mark.slow
def test_make_suite_one(tmp_path, shared):
    suite = _tool("make_suite")
    out = tmp_path / "suite"
    assert suite.main([str(out), "--data", str(shared / "data"), "--only", "wave_plain",
                       "--size", "160x120", "--quiet",
                       "--contact-sheet", str(tmp_path / "sheet.png")]) == 0
    listing = json.loads((out / "suite.json").read_text())
    assert [s["name"] for s in listing["sequences"]] == ["wave_plain"]
    assert listing["sequences"][0]["depth_motion"] is False
    assert 150 <= listing["sequences"][0]["frames"] <= 300
    assert (tmp_path / "sheet.png").is_file()


def test_angles_reproduce_the_joints(seq):
    # angles.csv holds the skeleton's no-twist IK: its FK gives back the 3D joints.
    out, meta, _ = seq
    res = read_results(out / "gt")
    angles = torch.as_tensor(np.radians(res.angles_deg))
    j3 = torch.as_tensor(res.joints3d)
    fk = sk.forward_kinematics(angles, torch.as_tensor(list(meta["bone_lengths_m"].values())),
                               j3[:, 0]).joints
    assert (fk - j3).abs().max() < 1e-4  # the CSV's 6 significant digits


def test_tpose_first_frame_skipped(shared):
    # CMU 01_01 starts with one T-pose frame: the motion starts at BVH frame 1.
    clip = load_bvh(shared / "data" / "mocap" / "cmu" / "01_01_jumps.bvh")
    motion = motion_from_bvh(clip, SynthOptions(size=SIZE, length=20))
    assert motion.bvh_frames[15] == 1.0 and np.isnan(motion.bvh_frames[:15]).all()
    assert motion_from_bvh(clip, SynthOptions(size=SIZE, length=20, start=0)).bvh_frames[15] == 0
