"""BVH export: round trip through an independent reader's forward kinematics, file structure,
and Blender's importer when it is installed.

The synthetic motion helpers here (``synthetic_motion``, ``write_synthetic_results``) are also
used by test_views.py and test_report.py.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from torchtrack.errors import UserError
from torchtrack.export import CAM_TO_BVH, POSITION_JOINTS, UNITS, bvh_text, write_bvh
from torchtrack.results import ResultsWriter
from torchtrack.skeleton import (BONE_FRACTIONS, JOINT_INDEX, JOINTS, PARENTS, REST_AXIS,
                                 REST_SIGN, SEGMENTS)

FOCAL_PX, WIDTH, HEIGHT = 600.0, 640, 480
PRINCIPAL = ((WIDTH - 1) / 2, (HEIGHT - 1) / 2)


# ----------------------------------------------------------------------------- synthetic motion

def _euler(a):
    """Plain per-pose Rz(z) @ Ry(y) @ Rx(x) for one (z, y, x) triple."""
    z, y, x = a
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    return rz @ ry @ rx


def plain_fk(angles, lengths, root):
    """Slow obvious FK of the skeleton.py convention: (F, S, 3) radians -> (F, J, 3)."""
    out = np.zeros((len(angles), len(JOINTS), 3))
    for f in range(len(angles)):
        rot = [np.eye(3)] * len(JOINTS)
        out[f, 0] = root[f]
        for j in range(1, len(JOINTS)):
            s = j - 1
            rot[j] = rot[PARENTS[j]] @ _euler(angles[f, s])
            rest = np.zeros(3)
            rest[REST_AXIS[s]] = REST_SIGN[s] * lengths[s]
            out[f, j] = out[f, PARENTS[j]] + rot[j] @ rest
    return out


def synthetic_motion(frames=90, seed=0, height_m=1.7, fps=30.0, random=False):
    """A smooth, person-like no-twist motion: walking in place while turning a little and
    drifting, the right arm rising sideways half-way. Returns angles (F, S, 3) radians,
    lengths (S,) m, root (F, 3) camera m. ``random=True`` adds smooth random angles."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    w = 2 * np.pi * 0.9
    a = np.zeros((frames, len(SEGMENTS), 3))
    s = {n: JOINT_INDEX[n] - 1 for n in SEGMENTS}
    swing = np.sin(w * t)
    raise_ = 1.3 * np.clip(np.sin(np.pi * t / t[-1] if frames > 1 else 0), 0, 1) ** 2
    a[:, s["spine"], 2] = 0.08 + 0.03 * swing         # lean forward/back (about x)
    a[:, s["spine"], 0] = 0.05 * np.sin(0.5 * w * t)  # side lean
    a[:, s["head"], 2] = -0.1
    a[:, s["r_hip"], 1] = 0.25 * np.sin(0.3 * w * t)  # hips turn (about y)
    a[:, s["l_hip"], 1] = 0.25 * np.sin(0.3 * w * t)
    a[:, s["r_shoulder"], 1] = 0.2 * np.sin(0.3 * w * t)
    a[:, s["l_shoulder"], 1] = 0.2 * np.sin(0.3 * w * t)
    a[:, s["r_knee"], 2] = -0.45 * swing              # thigh forward (towards camera) < 0
    a[:, s["l_knee"], 2] = 0.45 * swing
    a[:, s["r_ankle"], 2] = 0.5 * np.clip(swing, 0, None) + 0.05
    a[:, s["l_ankle"], 2] = 0.5 * np.clip(-swing, 0, None) + 0.05
    a[:, s["r_elbow"], 2] = 0.35 * swing
    a[:, s["l_elbow"], 2] = -0.35 * swing
    a[:, s["r_elbow"], 0] = 0.12 + raise_             # right arm rises sideways
    a[:, s["l_elbow"], 0] = -0.12
    a[:, s["r_wrist"], 2] = -0.4 - 0.2 * swing        # elbows bent forward
    a[:, s["l_wrist"], 2] = -0.4 + 0.2 * swing
    if random:
        for axis_y in (True, False):
            idx = [i for i in range(len(SEGMENTS)) if (REST_AXIS[i] == 1) == axis_y]
            cols = [0, 2] if axis_y else [0, 1]
            for c in cols:
                coef = rng.normal(size=(3, len(idx))) * 0.5
                phase = rng.uniform(0, 2 * np.pi, size=(3, len(idx)))
                for k in range(3):
                    a[:, idx, c] += coef[k] * np.sin((k + 1) * 1.7 * t[:, None] + phase[k])
    lengths = np.array(BONE_FRACTIONS) * height_m
    root = np.stack([0.3 * np.sin(0.25 * w * t), 0.02 + 0.02 * np.cos(2 * w * t),
                     3.6 + 0.4 * np.sin(0.2 * w * t)], -1)
    return a, lengths, root


def project(joints_cam):
    """Pinhole f = 600 px, 640x480: (..., 3) camera m -> (..., 2) px."""
    return joints_cam[..., :2] / joints_cam[..., 2:] * FOCAL_PX + np.array(PRINCIPAL)


def render_video(path, joints2d, fps=30.0):
    """A plain synthetic video of the person (thick limbs on a gradient floor) for overlays."""
    from torchtrack.video import VideoWriter
    bg = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    bg[:] = np.linspace(90, 170, HEIGHT, dtype=np.uint8)[:, None, None]
    bg[..., 0] = np.clip(bg[..., 0].astype(int) + 30, 0, 255)
    with VideoWriter(path, fps, (WIDTH, HEIGHT)) as w:
        for uv in joints2d:
            img = bg.copy()
            for j in range(1, len(JOINTS)):
                a, b = uv[PARENTS[j]], uv[j]
                if np.isfinite(a).all() and np.isfinite(b).all():
                    colour = ((60, 70, 150) if j >= 10 else (150, 180, 230) if j == 3
                              else (40, 120, 200))
                    cv2.line(img, tuple(int(x) for x in a), tuple(int(x) for x in b), colour,
                             26 if j in (1, 2) else 16, cv2.LINE_AA)
            w.write(img)


def write_synthetic_results(outdir, frames=90, seed=0, fps=30.0, lost=True, video=False,
                            random=False):
    """A realistic results folder from FK of the synthetic motion; returns the true joints."""
    angles, lengths, root = synthetic_motion(frames, seed, fps=fps, random=random)
    j3 = plain_fk(angles, lengths, root)
    j2 = project(j3)
    rng = np.random.default_rng(seed)
    scores = np.clip(0.8 + 0.1 * np.sin(np.arange(frames)[:, None] / 9 + rng.uniform(0, 6, 16))
                     + rng.normal(size=(frames, 16)) * 0.03, 0, 1)
    j2w, j3w, aw = j2.copy(), j3.copy(), np.degrees(angles)
    if lost and frames > 12:
        j2w[10, JOINT_INDEX["l_wrist"]] = j3w[10, JOINT_INDEX["l_wrist"]] = np.nan
        aw[10, JOINT_INDEX["l_wrist"] - 1] = np.nan
        scores[10, JOINT_INDEX["l_wrist"]] = 0
        j2w[11] = j3w[11] = aw[11] = np.nan
        scores[11] = 0
    outdir.mkdir(parents=True, exist_ok=True)
    with ResultsWriter(outdir) as w:
        for f in range(frames):
            w.write(f, j2w[f], j3w[f], aw[f], scores[f])
    meta = {"version": "0.1.0", "video_fps": fps, "fps_achieved": 12.5, "focal_px": FOCAL_PX,
            "focal_source": "configuration", "principal_px": list(PRINCIPAL),
            "image_size": [WIDTH, HEIGHT], "height_m": 1.7, "frames_tracked": frames,
            "bone_lengths_m": {s: float(v) for s, v in zip(SEGMENTS, lengths)},
            "status": "complete", "config": {"candidates": 64}}
    (outdir / "track.json").write_text(json.dumps(meta, indent=2))
    if video:
        render_video(outdir.parent / "video.mp4", j2, fps)
    return j3


# ----------------------------------------------------------------------------- BVH helpers

def bvhio_world_positions(path):
    """(F, J, 3) world joint positions by bvhio's own forward kinematics, in file units."""
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    count = root.getKeyframeRange()[1] + 1
    out = np.zeros((count, len(JOINTS), 3))
    for f in range(count):
        root.loadPose(f, recursive=True)
        for i, name in enumerate(JOINTS):
            p = joints[name].PositionWorld
            out[f, i] = (p.x, p.y, p.z)
    return out


# ----------------------------------------------------------------------------- tests

@pytest.mark.parametrize("units", ["cm", "m"])
def test_round_trip_through_bvhio(tmp_path, units):
    # random no-twist angles, far from the rest pose, through the whole tree
    angles, lengths, root = synthetic_motion(40, seed=3, random=True)
    try:
        import torch
        from torchtrack.skeleton import forward_kinematics
        j3 = forward_kinematics(torch.tensor(angles), torch.tensor(lengths),
                                torch.tensor(root)).joints.numpy()
        np.testing.assert_allclose(j3, plain_fk(angles, lengths, root), atol=1e-9)
    except ImportError:
        j3 = plain_fk(angles, lengths, root)
    path = tmp_path / "motion.bvh"
    path.write_text(bvh_text(j3, lengths, 25.0, units=units, origin="camera"))
    got = bvhio_world_positions(path) / UNITS[units]                     # metres, BVH axes
    want = j3 @ CAM_TO_BVH.T
    assert got.shape == want.shape
    assert np.abs(got - want).max() < 1e-3                               # 1 mm, every frame


def test_write_bvh_from_results_folder_floor_and_lost_frames(tmp_path):
    j3 = write_synthetic_results(tmp_path / "res", frames=30, lost=True)
    path = write_bvh(tmp_path / "res")
    assert path == tmp_path / "res" / "motion.bvh"
    got = bvhio_world_positions(path) / 100.0
    want = j3 @ CAM_TO_BVH.T
    shift = got[0, 0] - want[0, 0]                                      # the floor shift
    assert abs(got[0, 0, 0]) < 1e-6 and abs(got[0, 0, 2]) < 1e-6     # first pelvis above origin
    ok = np.ones(30, bool)
    ok[[10, 11]] = False
    assert np.abs(got[ok] - (want[ok] + shift)).max() < 1e-3
    # frame 10 lost only the left wrist: everything else is exact, the forearm is held
    keep = [j for j in range(16) if JOINTS[j] != "l_wrist"]
    assert np.abs(got[10, keep] - (want[10, keep] + shift)).max() < 1e-3
    # frame 11 is lost entirely: it holds frame 10's pose
    np.testing.assert_allclose(got[11], got[10], atol=1e-6)
    # the floor: the lowest ankle sits at the ankle height above y = 0, feet below the head
    ankles = got[:, [JOINT_INDEX["r_ankle"], JOINT_INDEX["l_ankle"]], 1]
    assert 0.05 < ankles.min() < 0.08
    assert (got[:, JOINT_INDEX["head"], 1] > got[:, JOINT_INDEX["r_ankle"], 1] + 1.3).all()


def test_leading_lost_frames_take_the_first_pose(tmp_path):
    angles, lengths, root = synthetic_motion(6, seed=1)
    j3 = plain_fk(angles, lengths, root)
    j3[:2] = np.nan
    path = tmp_path / "m.bvh"
    path.write_text(bvh_text(j3, lengths, 30.0, units="m", origin="camera"))
    got = bvhio_world_positions(path)
    np.testing.assert_allclose(got[0], got[2], atol=1e-6)
    np.testing.assert_allclose(got[2:], j3[2:] @ CAM_TO_BVH.T, atol=1e-3)
    with pytest.raises(UserError, match="pelvis"):
        bvh_text(np.full((3, 16, 3), np.nan), lengths, 30.0)


def test_bvh_structure(tmp_path):
    write_synthetic_results(tmp_path / "res", frames=12, lost=False)
    text = write_bvh(tmp_path / "res", units="m", fps=24).read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    assert lines[0] == "HIERARCHY" and lines[1] == "ROOT pelvis"
    names = [ln.split()[1] for ln in lines if ln.split()[0] in ("ROOT", "JOINT")]
    assert names == list(JOINTS)
    for i, ln in enumerate(lines):
        if ln == "{":
            assert lines[i + 1].startswith("OFFSET ") and len(lines[i + 1].split()) == 4
    assert text.count("{") == text.count("}") == 16 + 5
    # End Sites exactly at the leaves
    leaves = {"head", "r_wrist", "l_wrist", "r_ankle", "l_ankle"}
    current, ends = None, []
    for ln in lines:
        if ln.split()[0] in ("ROOT", "JOINT"):
            current = ln.split()[1]
        elif ln == "End Site":
            ends.append(current)
    assert set(ends) == leaves and len(ends) == 5
    # channels
    chans = [ln.split() for ln in lines if ln.startswith("CHANNELS")]
    assert len(chans) == 16
    for name, c in zip(JOINTS, chans):
        assert int(c[1]) == len(c) - 2
        assert c[-3:] == ["Zrotation", "Yrotation", "Xrotation"]
        has_pos = name == "pelvis" or JOINT_INDEX[name] in POSITION_JOINTS
        assert (c[2:5] == ["Xposition", "Yposition", "Zposition"]) == has_pos
    assert {JOINTS[j] for j in POSITION_JOINTS} == {"r_hip", "l_hip", "r_shoulder", "l_shoulder"}
    total = sum(int(c[1]) for c in chans)
    m = lines.index("MOTION")
    assert lines[m + 1] == "Frames: 12"
    assert re.fullmatch(r"Frame Time: ([0-9.]+)", lines[m + 2])
    assert float(lines[m + 2].split()[2]) == pytest.approx(1 / 24)
    rows = lines[m + 3:]
    assert len(rows) == 12 and all(len(r.split()) == total for r in rows)
    # each JOINT's OFFSET is its bone length in the unit asked for (End Site tips left out)
    meta = json.loads((tmp_path / "res" / "track.json").read_text())
    joint_offsets = [np.array(lines[i + 2].split()[1:], float) for i, ln in enumerate(lines)
                     if ln.startswith("JOINT ")]
    np.testing.assert_allclose(np.linalg.norm(joint_offsets, axis=1),
                               [meta["bone_lengths_m"][s] for s in SEGMENTS], rtol=1e-5)


def test_fps_from_track_json_and_errors(tmp_path):
    write_synthetic_results(tmp_path / "res", frames=5, lost=False, fps=25.0)
    text = write_bvh(tmp_path / "res").read_text()
    assert "Frame Time: 0.04000000" in text
    with pytest.raises(UserError, match="units"):
        write_bvh(tmp_path / "res", units="inch")
    (tmp_path / "res" / "joints3d.csv").unlink()
    with pytest.raises(UserError, match="joints3d"):
        write_bvh(tmp_path / "res")


def test_cli(tmp_path, capsys):
    import importlib.util
    import sys
    from pathlib import Path
    write_synthetic_results(tmp_path / "res", frames=5, lost=False)
    tool = Path(__file__).resolve().parents[1] / "tools" / "export_bvh.py"
    r = subprocess.run([sys.executable, str(tool), str(tmp_path / "res"), "--units", "m"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "res" / "motion.bvh").exists()
    spec = importlib.util.spec_from_file_location("export_bvh_tool", tool)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    capsys.readouterr()
    assert mod.main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


# Debian's Blender 3.4 runs on Python 3.11, where its BVH importer's open(path, 'rU') fails;
# the check gives that one module an open() that drops the obsolete 'U' and changes nothing else.
BLENDER_CHECK = r"""
import builtins, bpy, sys
import io_anim_bvh.import_bvh as importer
importer.open = lambda path, mode='r', *a, **k: builtins.open(path, mode.replace('U', ''), *a, **k)
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=sys.argv[-1])
arm = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE'][0]
scene = bpy.context.scene
out = []
for f in (1, 10, 20):  # the importer keys frames 1..20
    scene.frame_set(f)
    pb = arm.pose.bones
    z = lambda n: (arm.matrix_world @ pb[n].head).z
    x = lambda n: (arm.matrix_world @ pb[n].head).x
    out.append((z('head'), z('r_ankle'), z('l_ankle'), x('r_hip') - x('l_hip')))
print('RESULT', len(arm.data.bones), sorted(b.name for b in arm.data.bones), out)
"""


@pytest.mark.slow
def test_blender_imports_upright(tmp_path):
    blender = shutil.which("blender")
    if blender is None:
        pytest.skip("blender is not installed")
    write_synthetic_results(tmp_path / "res", frames=20, lost=False)
    path = write_bvh(tmp_path / "res")
    script = tmp_path / "check.py"
    script.write_text(BLENDER_CHECK)
    r = subprocess.run([blender, "-b", "--factory-startup", "--python", str(script), "--",
                        str(path)], capture_output=True, text=True, timeout=300)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT")]
    assert line, r.stdout[-2000:] + r.stderr[-2000:]
    _, count, rest = line[0].split(" ", 2)
    assert int(count) == 16
    names, poses = eval(rest.split("] ", 1)[0] + "]"), eval(rest.split("] ", 1)[1])
    assert sorted(names) == sorted(JOINTS)
    assert poses[0] != poses[1] != poses[2]                   # the motion is keyed
    for head_z, r_ankle_z, l_ankle_z, right_minus_left_x in poses:
        assert head_z > max(r_ankle_z, l_ankle_z) + 100       # cm: upright, head on top
        assert min(r_ankle_z, l_ankle_z) > -5                  # standing on the floor
        assert right_minus_left_x < 0                          # facing -Y: right hip at -X
