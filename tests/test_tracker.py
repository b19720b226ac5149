"""The Tracker used as a library: it recovers a synthetic sequence, is deterministic for a
seed, takes numpy or tensor frames, and runs the same code on any device.

The sequence (tools/synth.py's Python API) is the shipped CMU jumps clip at half speed, 320x240,
30 frames, no motion in depth, 2 rest frames so that the body moves from frame 3 on. Holding
the first frame's joints still is about 11 px off on average; a working tracker is well below.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from torchtrack.annotation import load_init, parse_init
from torchtrack.config import TrackerConfig
from torchtrack.errors import UserError
from torchtrack.results import read_results
from torchtrack.skeleton import JOINTS, PARENTS, SEGMENTS
from torchtrack.synth import DEMO_BVH, SynthOptions, render_sequence
from torchtrack.tracker import TrackState, build_tracker, focal_from_annotation
from torchtrack.video import VideoReader

# Fewer candidates than the defaults, for speed on CPU; enough to follow this clip.
RECOVERY = TrackerConfig(candidates=128, root_candidates=128, beam=3, ensemble=1)
TINY = TrackerConfig(ensemble=1, candidates=16, root_candidates=16, beam=2, template_pixels=64,
                     eval_pixels=32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


SEQUENCE = SynthOptions(size=(320, 240), length=30, rest_frames=2, blend_frames=6, speed=0.5,
                        keep_depth_motion=False)


@pytest.fixture(scope="session")
def sequence(tmp_path_factory) -> dict:
    seq = tmp_path_factory.mktemp("tracker") / "seq"
    render_sequence(DEMO_BVH, seq, SEQUENCE, progress=False)
    reader = VideoReader(seq / "video.mp4")
    frames = [img for _, img in reader.frames()]
    return {"frames": frames, "ann": load_init(seq / "INIT.json", reader.size),
            "gt": read_results(seq / "gt"), "size": reader.size, "path": seq}


def run(config: TrackerConfig, seq: dict, frames: int | None = None, device="cpu",
        as_tensor: bool = False) -> dict:
    """Track the first ``frames`` frames; the output rows stacked: ``joints2d (F, J, 2)`` ..."""
    tracker = build_tracker(config)
    focal, _ = focal_from_annotation(seq["ann"], seq["size"], config)
    clip = seq["frames"][:frames]
    if as_tensor:
        clip = [torch.from_numpy(f) for f in clip]
    model, state = tracker.initialise(clip[0], seq["ann"], focal, device=device)
    rows = [tracker.outputs(model, state)]
    for frame in clip[1:]:
        state = tracker.step(model, state, frame)
        rows.append(tracker.outputs(model, state))
    out = {k: np.stack([r[i] for r in rows]) for i, k in
           enumerate(("joints2d", "joints3d", "angles", "scores"))}
    out["state"] = state
    out["restarts"] = tracker.restarts
    if hasattr(tracker, "close"):
        tracker.close()
    return out


@pytest.mark.parametrize("settings", [{}, {"w_edge": 0.0}, {"coarse_pixels": 64}],
                         ids=["default", "no_edges", "coarse_64"])
def test_recovers_the_2d_pose_of_a_synthetic_sequence(sequence, device, settings):
    """At the defaults (the edge term on), with the edge term off (``w_edge: 0``) and with
    the coarse passes scored on 64 of the 256 pixels (``coarse_pixels: 64``)."""
    out = run(RECOVERY.replace(**settings), sequence, device=device)
    gt = sequence["gt"].joints2d                                           # (F, J, 2)
    err = np.linalg.norm(out["joints2d"] - gt, axis=-1)                    # (F, J)
    still = np.linalg.norm(gt[:1] - gt, axis=-1)
    assert np.isfinite(err).all()
    assert err.mean() < 8.0, f"mean 2D error {err.mean():.1f} px"
    assert err.mean() < 0.75 * still.mean(), \
        f"mean 2D error {err.mean():.1f} px, holding frame 0 still: {still.mean():.1f} px"
    # The torso (large, placed first) stays on the body. It moves only 3.8 px on average in
    # this clip, as little as its error: whether it follows is left to the whole body's check
    # above (a bound of half its motion plus 2 px failed 2 of 9 runs, seeds 0-2 by these
    # three settings, with w_explain on and 2 of 9 with it off; twenty-sixth session).
    torso = [JOINTS.index(j) for j in ("pelvis", "spine", "neck", "head")]
    assert err[:, torso].mean() < 5.0 and err[:, torso].max() < 25.0
    # 3D: the pelvis stays at the ground truth's depth (no motion in depth here).
    z_gt = sequence["gt"].joints3d[:, 0, 2]
    assert np.abs(out["joints3d"][:, 0, 2] - z_gt).max() < 0.1 * z_gt.mean()


def test_outputs_have_the_interface_shapes_and_units(sequence, device):
    out = run(TINY, sequence, frames=4, device=device)
    assert out["joints2d"].shape == (4, len(JOINTS), 2)
    assert out["joints3d"].shape == (4, len(JOINTS), 3)
    assert out["angles"].shape == (4, len(SEGMENTS), 3)
    assert out["scores"].shape == (4, len(JOINTS))
    assert all(v.dtype == np.float64 for k, v in out.items() if k not in ("state", "restarts"))
    assert ((out["scores"] >= 0) & (out["scores"] <= 1)).all()
    # The annotated frame is given back as annotated; angles are degrees.
    np.testing.assert_allclose(out["joints2d"][0], sequence["ann"].joints_uv, atol=1e-3)
    assert np.abs(out["angles"]).max() <= 180.0 + 1e-6
    state = out["state"]
    assert isinstance(state, TrackState) and state.frame == 3
    assert state.uv.device.type == torch.device(device).type


def test_same_seed_same_output_and_other_seed_differs(sequence):
    a = run(TINY, sequence, frames=6)
    b = run(TINY, sequence, frames=6)
    c = run(TINY.replace(seed=1), sequence, frames=6)
    for k in ("joints2d", "joints3d", "angles", "scores"):
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["joints2d"], c["joints2d"])


def test_numpy_and_tensor_frames_give_the_same_track(sequence):
    a = run(TINY, sequence, frames=4)
    b = run(TINY, sequence, frames=4, as_tensor=True)
    for k in ("joints2d", "joints3d", "angles", "scores"):
        np.testing.assert_array_equal(a[k], b[k])


def test_used_from_a_dict_without_files(sequence):
    """The README's few lines: an annotation dict and frames in memory, no CLI, no files."""
    joints = {n: [float(u), float(v)] for n, (u, v) in zip(JOINTS, sequence["ann"].joints_uv)}
    ann = parse_init({"frame": 0, "joints": joints, "focal_px": sequence["ann"].focal_px},
                     sequence["size"])
    tracker = build_tracker(TINY)
    model, state = tracker.initialise(sequence["frames"][0], ann, ann.focal_px)
    state = tracker.step(model, state, sequence["frames"][1])
    joints2d, joints3d, angles, scores = tracker.outputs(model, state)
    assert joints2d.shape == (16, 2) and np.isfinite(joints3d).all()
    assert np.linalg.norm(joints2d - sequence["gt"].joints2d[1], axis=-1).mean() < 10.0


def test_restore_continues_from_written_rows(sequence):
    """``restore`` (``--resume``) rebuilds the state of the last row: same joints, frame."""
    first = run(TINY, sequence, frames=5)
    tracker = build_tracker(TINY)
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], TINY)
    model, state = tracker.initialise(sequence["frames"][0], sequence["ann"], focal)
    rows = {k: first[k] for k in ("joints2d", "joints3d", "angles", "scores")}
    state = tracker.restore(model, state, rows)
    assert state.frame == 4
    np.testing.assert_allclose(state.uv.numpy(), first["joints2d"][-1], atol=1e-4)
    np.testing.assert_allclose(state.cam.numpy(), first["joints3d"][-1], atol=1e-3)
    state = tracker.step(model, state, sequence["frames"][5])
    assert state.frame == 5 and torch.isfinite(state.uv).all()


def test_the_torso_the_limbs_and_the_ankles_weigh_their_own_foreshortening_change(sequence):
    """``w_length`` is the limbs' prior on a bone's 2D foreshortening changing,
    ``w_length_torso`` the torso's and ``w_length_ankles`` the ankles': on the same draws, a
    joint's candidates lose score with its own weight and not with the others'."""
    from torchtrack.cardboard import prepare_frame
    from torchtrack.skeleton import PARENTS

    frame = sequence["frames"][0]
    off = TINY.replace(w_length=0.0, w_length_torso=0.0, w_length_ankles=0.0)
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], off)
    tracker = build_tracker(off)
    model, state = tracker.initialise(frame, sequence["ann"], focal)
    maps = prepare_frame(tracker.histogram.quantize(torch.from_numpy(frame)))

    def totals(name: str, **weights) -> torch.Tensor:
        j, i = JOINTS.index(name), PARENTS[JOINTS.index(name)]
        state.generator.manual_seed(0)
        return build_tracker(off.replace(**weights))._candidates(
            model, state, maps, (j,), state.uv[i][None, None], state.cam[i][None, None],
            state.rot[i][None, None], 64).total

    weights = ("w_length", "w_length_torso", "w_length_ankles")
    for name, own in (("neck", "w_length_torso"), ("r_elbow", "w_length"),
                      ("l_knee", "w_length"), ("r_ankle", "w_length_ankles")):
        base = totals(name)
        for other in weights:
            if other != own:
                torch.testing.assert_close(totals(name, **{other: 1.0}), base)
        weighed = totals(name, **{own: 1.0})
        assert (weighed <= base + 1e-6).all() and (weighed < base - 0.05).any(), name


def test_a_hidden_share_scores_hidden_score(sequence):
    """A template's share that a nearer placed part hides gets ``hidden_score``; what is in
    view scores as before. The forearm of the first frame is slid across a frame whose left
    half lies behind a near occluder, so its hidden share runs from none to all."""
    from torchtrack.cardboard import prepare_frame, score_poses
    from torchtrack.skeleton import PARENTS

    frame = sequence["frames"][0]
    plain = build_tracker(TINY.replace(hidden_score=0.0))
    kind = build_tracker(TINY.replace(hidden_score=0.2))
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], TINY)
    model, state = plain.initialise(frame, sequence["ann"], focal)
    height, width = frame.shape[:2]
    depth = torch.full((height, width), float("inf"))
    depth[:, : width // 2] = 0.5                                  # nearer than the subject
    maps = prepare_frame(plain.histogram.quantize(torch.from_numpy(frame)), depth_buffer=depth)
    j = JOINTS.index("r_wrist")
    shift = torch.linspace(-0.6, 0.6, 41) * state.cam[0, 2] * width / (2 * focal)
    origin = state.cam[PARENTS[j]].repeat(41, 1)
    origin[:, 0] += shift                                         # slide along x, metres
    rot = state.rot[j].expand(41, 3, 3)
    m0 = plain._score(model, maps, j - 1, rot, origin)
    m1 = kind._score(model, maps, j - 1, rot, origin)
    cover = score_poses(maps, model.templates[j - 1], rot, origin, model.focal_px,
                        model.principal_px).coverage
    hidden, seen = cover < 1e-6, cover > 1 - 1e-6
    assert hidden.any() and seen.any() and not (hidden | seen).all()
    torch.testing.assert_close(m1 - m0, 0.2 * (1 - cover))
    torch.testing.assert_close(m1[seen], m0[seen])
    torch.testing.assert_close(m1[hidden] - m0[hidden], torch.full_like(m1[hidden], 0.2))


def test_torso_joints_draw_their_share_of_the_candidates():
    """Coarse + fine counts: limbs get ``candidates``, the narrowly searched torso joints
    ``torso_share`` of them (never fewer than 12)."""
    from torchtrack.tracker import Tracker
    tracker = Tracker(TrackerConfig(candidates=200, torso_share=0.4))
    assert sum(tracker._counts("r_elbow")) == 200 and sum(tracker._counts("l_ankle")) == 200
    for name in ("spine", "neck", "head", "r_shoulder", "l_hip"):
        assert sum(tracker._counts(name)) == 80
    assert sum(Tracker(TrackerConfig(candidates=16, torso_share=0.1))._counts("neck")) == 12


# Each pair's three joints and its restart setting.
_FOLD = {"legs": (("hip", "knee", "ankle"), "leg_restart", 0.35),
         "arms": (("shoulder", "elbow", "wrist"), "arm_restart", 0.2)}


@pytest.mark.parametrize("part", ["legs", "arms"])
def test_folded_limbs_come_back(sequence, part):
    """Self-recovery: legs folded up level with the hips (thigh out, shin back, as lost legs
    were seen on the suite's kick), or arms folded the same way level with the shoulders,
    match their colours about as well as limbs in place; with a background model that knows
    the scene behind them, the pair's restart puts them back.

    The edge term, the foreground explained, the body's turn and the root's second depth
    search are off here, and the torso's foreshortening prior is the limbs' (``w_edge: 0``,
    ``w_explain: 0``, ``turn_candidates: 0``, ``depth_candidates: 0``, ``w_length_torso:
    0.6``; the defaults are 0.2, 0.3, 64, 48 and 1.0): the test checks the restart on its own,
    and then that the foreground explained alone brings folded legs back (a shin folded back
    along its thigh explains none of the foreground below the knee). (With the depth search
    on, the folded arms come back without the restart too, 5.5 px at frame 18, and so they do
    with the torso's stiffer prior, 5.1 px; with the turn on,
    the legs never folded are 15.1 px off at frame 18 instead of 5.2: a crouch looks like
    hips turned, see docs/RESULTS.md, seventh session). With the edge term on, arms folded
    on this short clip come back without the restart (5.6 px at frame 18) and with it stay 23
    px off; on the suite the arm restart is still worth 1.8 px with the edge term on
    (docs/RESULTS.md, fifth session)."""

    from torchtrack.bvh import load_bvh
    from torchtrack.synth import make_background, motion_from_bvh

    motion = motion_from_bvh(load_bvh(DEMO_BVH), SEQUENCE)
    background = make_background(SEQUENCE.background, SEQUENCE.size, SEQUENCE.seed,
                                 motion.focal_px, motion.principal_px, motion.ground_y,
                                 float(motion.joints_cam[0, 0, 2]))
    gt = sequence["gt"].joints2d
    names, setting, threshold = _FOLD[part]
    limbs = [JOINTS.index(f"{side}_{n}") for side in "rl" for n in names[1:]]
    frames = sequence["frames"]
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    other = "arms" if part == "legs" else "legs"
    errors = {}
    runs = [(threshold, True, 0.0), (threshold, False, 0.0), (0.0, True, 0.0)]
    if part == "legs":
        runs.append((0.0, True, RECOVERY.w_explain))
    for restart, fold, explain in runs:
        settings = {"leg_restart": 0.0, "arm_restart": 0.0, setting: restart}
        tracker = build_tracker(RECOVERY.replace(w_edge=0.0, turn_candidates=0,
                                                 depth_candidates=0, w_length_torso=0.6,
                                                 w_explain=explain, **settings))
        model, state = tracker.initialise(frames[0], sequence["ann"], focal)
        for frame in frames[1:10]:
            state = tracker.step(model, state, frame)
        cam = state.cam.clone()
        for side, out in (("r", -1.0), ("l", 1.0)):
            top, mid, end = (JOINTS.index(f"{side}_{n}") for n in names)
            upper, lower = (float(model.bone_lengths[j - 1]) for j in (mid, end))
            cam[mid] = cam[top] + torch.tensor([out * upper, 0.0, 0.0])
            cam[end] = cam[mid] - torch.tensor([out * lower, 0.0, 0.0])
        c = torch.tensor(model.principal_px)
        uv = cam[:, :2] / cam[:, 2:] * model.focal_px + c
        assert np.linalg.norm(uv[limbs].numpy() - gt[9, limbs], axis=-1).mean() > 30
        known = dict(background=torch.from_numpy(background).float(),
                     bg_known=torch.ones(background.shape[:2], dtype=torch.bool))
        if fold:
            state = replace(state, uv=uv, cam=cam, vel=torch.zeros_like(uv),
                            dz_vel=torch.zeros_like(state.dz_vel), **known)
        else:
            state = replace(state, **known)
        for frame in frames[10:19]:
            state = tracker.step(model, state, frame)
        errors[restart, fold, explain] = np.linalg.norm(state.uv[limbs].numpy()
                                                        - gt[18, limbs], axis=-1).mean()
        if fold and restart:
            assert tracker.restarts[part]["kept"] >= 1
        if not restart:
            assert tracker.restarts[part] == {"tried": 0, "kept": 0}
        assert tracker.restarts[other] == {"tried": 0, "kept": 0}
    # Back in place (measured at frame 18: legs 3.4 px, against 3.4 px never folded and 41.1
    # px without the restart, where they stay folded; arms 6.7, 4.2 and 15.9 px; twenty-sixth
    # session).
    assert errors[threshold, True, 0.0] < 15.0 and errors[threshold, False, 0.0] < 10.0, errors
    assert errors[threshold, True, 0.0] < 0.5 * errors[0.0, True, 0.0], errors
    if part == "legs":
        # Without the restart, the foreground explained (w_explain at its default) brings the
        # folded legs back (5.7 px at frame 18, twenty-sixth session).
        assert errors[0.0, True, RECOVERY.w_explain] < 0.5 * errors[0.0, True, 0.0], errors


def _limit_reference(bone, forward, thigh=None):
    """tracker._leg_limit restated in numpy: how far past its limit a leg bone is, the penalty
    ``1 - exp(-x^2 / 2)`` of that distance over 0.15."""
    unit = bone / np.linalg.norm(bone, axis=-1, keepdims=True)
    if thigh is None:
        over = np.maximum(0.0, -0.4 - unit @ forward)
    else:
        back = (forward @ thigh) * thigh - forward
        over = np.maximum(0.0, -(unit @ (back / np.linalg.norm(back))))
    return 1 - np.exp(-0.5 * (over / 0.15) ** 2)


def _unleaned_reference(joints, lengths, bias):
    """tracker._unleaned restated in numpy, one bone at a time, parents first."""
    out = joints.copy()
    for j in range(1, len(JOINTS)):
        p, length = PARENTS[j], lengths[j - 1]
        bone = joints[j] - joints[p]
        r = math.sqrt(max(0.0, 1 - (bone[2] / length) ** 2))
        dz = math.copysign(length * math.sqrt(max(0.0, 1 - min(1.0, r + bias) ** 2)), bone[2])
        xy = bone[:2] / np.linalg.norm(bone[:2]) * math.sqrt(length ** 2 - dz ** 2)
        out[j] = out[p] + np.array([xy[0], xy[1], dz])
    return out


def test_unleaned_output_closed_form():
    """Each bone leaning ``dz / L`` out of the image plane shows ``r = sqrt(1 - (dz / L)^2)``
    of its length; written ``bias`` nearer 1 it leans ``sqrt(1 - min(1, r + bias)^2)`` the
    same way, keeps its image direction and its length, and bias 0 changes nothing."""
    from torchtrack.tracker import _unleaned

    rng = np.random.default_rng(3)
    lengths = rng.uniform(0.1, 0.5, len(JOINTS) - 1)
    leans = np.concatenate([[0.0, 0.1, 0.2, 0.24, -0.24, 0.3, -0.5, 0.9, -0.99],
                            rng.uniform(-1, 1, 6)])                       # dz / L per bone
    joints = np.zeros((len(JOINTS), 3))
    joints[0] = [0.1, -0.2, 3.0]
    for j in range(1, len(JOINTS)):
        a = rng.uniform(0, 2 * math.pi)
        flat = math.sqrt(1 - leans[j - 1] ** 2)
        joints[j] = joints[PARENTS[j]] + lengths[j - 1] * np.array(
            [flat * math.cos(a), flat * math.sin(a), leans[j - 1]])
    t = torch.tensor(joints), torch.tensor(lengths)
    torch.testing.assert_close(_unleaned(*t, 0.0), t[0])
    out = _unleaned(*t, 0.03).numpy()
    np.testing.assert_allclose(out, _unleaned_reference(joints, lengths, 0.03), atol=1e-12)
    bones = out[1:] - out[list(PARENTS[1:])]
    before = joints[1:] - joints[list(PARENTS[1:])]
    np.testing.assert_allclose(np.linalg.norm(bones, axis=-1), lengths, rtol=1e-12)
    cos = (bones[:, :2] * before[:, :2]).sum(-1) / (np.linalg.norm(bones[:, :2], axis=-1)
                                                     * np.linalg.norm(before[:, :2], axis=-1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)                     # image direction kept
    lean = bones[:, 2] / lengths
    assert (np.abs(lean) <= np.abs(leans) + 1e-12).all() and (lean * leans >= 0).all()
    assert (lean[np.sqrt(1 - leans ** 2) >= 0.97] == 0).all()            # 0.24 and less: flat
    assert abs(lean[6]) > 0.4 and abs(lean[7]) > 0.85                    # leaning ones keep most


def test_foreshortening_bias_changes_only_what_is_written(sequence):
    """The wiring: the tracking is the same with and without the bias (the same state after
    some frames); the written 3D joints are that state's joints unleaned, the written angles
    their inverse kinematics, and the 2D joints and scores are unchanged."""
    from torchtrack.skeleton import inverse_kinematics
    from torchtrack.tracker import _unleaned

    frames = sequence["frames"][:4]
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    rows, states = {}, {}
    for bias in (0.0, 0.05):
        tracker = build_tracker(RECOVERY.replace(foreshortening_bias=bias))
        model, state = tracker.initialise(frames[0], sequence["ann"], focal)
        for frame in frames[1:]:
            state = tracker.step(model, state, frame)
        rows[bias], states[bias] = tracker.outputs(model, state), state
    torch.testing.assert_close(states[0.05].cam, states[0.0].cam)
    off, on = rows[0.0], rows[0.05]
    np.testing.assert_array_equal(on[0], off[0])
    np.testing.assert_array_equal(on[3], off[3])
    cam = states[0.0].cam
    expected = _unleaned(cam, model.bone_lengths, 0.05)
    np.testing.assert_allclose(on[1], expected.double().numpy(), atol=1e-6)
    lean = lambda j3: np.abs(j3[1:, 2] - j3[list(PARENTS[1:]), 2])       # noqa: E731
    assert (lean(on[1]) <= lean(off[1]) + 1e-6).all() and lean(off[1]).max() > 1e-4
    assert (lean(on[1]) < lean(off[1]) - 1e-4).any()                       # some bone leaned
    angles = torch.rad2deg(inverse_kinematics(expected[None], states[0.0].rot[0][None])[0])
    np.testing.assert_allclose(on[2], angles.double().numpy(), atol=1e-4)


def test_leg_limits_closed_form():
    """The body faces -z (the camera) in the rest pose and turns with its hips; a thigh may
    swing forward but back only to sin(angle) = 0.4; a knee bends only backwards."""
    from torchtrack.tracker import _body_forward, _leg_limit

    pelvis, spine = torch.zeros(3), torch.tensor([0.0, -0.3, 0.0])
    hips = torch.tensor([[[-0.1, 0.0, 0.0]], [[0.1, 0.0, 0.0]]])          # (G=2, B=1, 3)
    side = torch.tensor([-1.0, 1.0])                                     # right, left
    torch.testing.assert_close(_body_forward(hips, side, pelvis, spine),
                               torch.tensor([0.0, 0.0, -1.0]).expand(2, 1, 3))
    yaw = math.radians(50)                   # turned about the vertical: forward turns along
    turned = torch.tensor([[math.cos(yaw), 0.0, math.sin(yaw)]]) * 0.1
    torch.testing.assert_close(_body_forward(torch.stack([-turned, turned]), side, pelvis, spine),
                               torch.tensor([math.sin(yaw), 0.0, -math.cos(yaw)]).expand(2, 1, 3))

    forward = torch.tensor([0.0, 0.0, -1.0]).view(1, 1, 3)
    angles = torch.linspace(-math.pi / 2, math.pi / 2, 37)    # in the sagittal plane, 0: down
    bones = torch.stack([torch.zeros(37), torch.cos(angles), torch.sin(angles)], -1)
    thigh_pen = _leg_limit(bones.view(1, 1, 1, 37, 3), forward, None)[0, 0, 0]
    np.testing.assert_allclose(thigh_pen.numpy(), _limit_reference(bones.numpy(), forward[0, 0]
                                                                     .numpy()), atol=1e-6)
    backward = torch.sin(angles) > 0.4 + 1e-3    # z > 0: behind the hip
    assert (thigh_pen[~backward] == 0).all() and (thigh_pen[backward] > 0).all()
    down = torch.tensor([0.0, 1.0, 0.0]).view(1, 1, 3)
    shank_pen = _leg_limit(bones.view(1, 1, 1, 37, 3), forward, down)[0, 0, 0]
    np.testing.assert_allclose(shank_pen.numpy(), _limit_reference(
        bones.numpy(), forward[0, 0].numpy(), down[0, 0].numpy()), atol=1e-6)
    bent_back, bent_forward = torch.sin(angles) > -1e-6, torch.sin(angles) < -1e-3
    assert (shank_pen[bent_back] == 0).all() and (shank_pen[bent_forward] > 0).all()
    assert float(shank_pen[0]) > 0.99                      # the shank folded up in front


def test_leg_limits_rank_the_ankles_candidates(sequence):
    """The wiring: an ankle's candidates, drawn alike with the limits on and off, differ in
    total by exactly ``w_limits`` times the reference penalty of each candidate's shank, so
    that of the two depth roots the one bending the knee forwards ranks lower."""
    from torchtrack.cardboard import prepare_frame
    from torchtrack.tracker import _IDX, _leg_context

    frame = sequence["frames"][0]
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    totals = {}
    for w in (0.0, 0.3):
        tracker = build_tracker(RECOVERY.replace(w_limits=w))
        model, state = tracker.initialise(frame, sequence["ann"], focal)
        height, width = frame.shape[:2]
        maps = prepare_frame(tracker.histogram.quantize(torch.from_numpy(frame)),
                             depth_buffer=torch.full((height, width), math.inf))
        hip, knee, ankle = (_IDX[f"r_{n}"] for n in ("hip", "knee", "ankle"))
        cam = state.cam
        leg = _leg_context(cam[hip].view(1, 1, 3), cam[knee].view(1, 1, 3), 2,
                           torch.tensor([-1.0]), cam[0], cam[_IDX["spine"]])
        placed = tracker._candidates(model, state, maps, (ankle,), state.uv[knee].view(1, 1, 2),
                                     cam[knee].view(1, 1, 3), state.rot[knee].view(1, 1, 3, 3),
                                     64, leg=leg)
        totals[w] = placed
    off, on = totals[0.0], totals[0.3]
    torch.testing.assert_close(on.cam, off.cam)            # the same candidates
    cam = off.cam.numpy().astype(np.float64)
    knee_cam = state.cam[knee].numpy().astype(np.float64)
    expected = 0.3 * _limit_reference(cam - knee_cam, leg[0][0, 0].numpy().astype(np.float64),
                                      leg[1][0, 0].numpy().astype(np.float64))
    np.testing.assert_allclose((off.total - on.total).numpy(), expected, atol=1e-5)
    # The annotated leg hangs straight: of each pair of roots, the one with the ankle nearer
    # the camera than the knee bends the knee forwards and is the one penalised.
    in_front = cam[:, 2] < knee_cam[2] - 0.05
    assert in_front.any() and (expected[in_front] > 0).all()
    assert (expected[cam[:, 2] > knee_cam[2]] == 0).all()


def test_gait_prior_ranks_a_walkers_ankles_against_the_other_leg(sequence):
    """``w_gait`` (``_walking``, ``_gait_phase``, ``_gait_penalty``): a body walking to the
    image's left whose left ankle was ahead of its hip by ``a`` leg lengths last frame; the
    right ankle's candidates, drawn alike with the prior on and off, differ in total by exactly
    ``w_gait * min(1, max(0, b a) / _GAIT_FULL)``, ``b`` each candidate's lead (its camera
    offset from the right hip along -x, over the leg's length): a right foot ahead of the hip
    with the left one ahead too pays, behind it pays nothing. Walking too slowly, or before any
    motion, nothing pays."""
    from dataclasses import replace as dc_replace

    from torchtrack.cardboard import prepare_frame
    from torchtrack.tracker import _FACING_FAST, _FACING_SLOW, _GAIT_FULL, _IDX, _walking

    frame = sequence["frames"][0]
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    height, width = frame.shape[:2]
    hip, knee, ankle = (_IDX[f"r_{n}"] for n in ("hip", "knee", "ankle"))
    l_hip, l_ankle = _IDX["l_hip"], _IDX["l_ankle"]
    placed, walkers = {}, {}
    for w in (0.0, 0.4):
        tracker = build_tracker(RECOVERY.replace(w_gait=w, w_limits=0.0))
        model, state = tracker.initialise(frame, sequence["ann"], focal)
        leg_m = float(model.bone_lengths[[knee - 1, ankle - 1]].sum())
        spine_m = float(model.bone_lengths[_IDX["spine"] - 1])
        cam = state.cam.clone()
        cam[l_ankle, 0] = cam[l_hip, 0] - 0.25 * leg_m          # the left foot a = 0.25 ahead
        walker = dc_replace(state, cam=cam,
                            walk=torch.tensor([-2 * _FACING_FAST * spine_m, 0.0]))
        maps = prepare_frame(tracker.histogram.quantize(torch.from_numpy(frame)),
                             depth_buffer=torch.full((height, width), math.inf))
        weight, move = _walking(model, walker)
        assert float(weight) == 1.0
        way = move / move.norm()
        torch.testing.assert_close(way, torch.tensor([-1.0, 0.0]))
        gait = (cam[hip].view(1, 1, 3), torch.tensor([0.25]), way, weight) if w > 0 else None
        placed[w] = tracker._candidates(model, walker, maps, (ankle,),
                                        state.uv[knee].view(1, 1, 2), cam[knee].view(1, 1, 3),
                                        state.rot[knee].view(1, 1, 3, 3), 96, gait=gait)
        walkers[w] = (model, walker)
    off, on = placed[0.0], placed[0.4]
    torch.testing.assert_close(on.cam, off.cam)            # the same candidates
    lead = (-(off.cam[:, 0] - cam[hip, 0]) / leg_m).double()
    expected = 0.4 * (lead * 0.25 / _GAIT_FULL).clamp(0, 1)
    np.testing.assert_allclose((off.total - on.total).double().numpy(), expected.numpy(),
                               atol=1e-5)
    assert (expected[lead > 0.01] > 0).all() and (expected[lead < 0] == 0).all()
    assert (lead > 0.01).any() and (lead < 0).any()
    # The phase is the other leg's, read from the state: for the right leg, the left one's.
    from torchtrack.tracker import _LEGS, _gait_phase
    model, walker = walkers[0.4]
    phase = _gait_phase(model, walker, _LEGS, way)
    torch.testing.assert_close(phase[0], torch.tensor(0.25), atol=1e-5, rtol=0)
    # Slower than _FACING_SLOW spine lengths a frame, or before any motion: no walking.
    slow = dc_replace(walker, walk=torch.tensor([-0.9 * _FACING_SLOW * spine_m, 0.0]))
    assert float(_walking(model, slow)[0]) == 0.0
    assert _walking(model, dc_replace(walker, walk=None)) is None


def test_girdle_prior_holds_the_hips_on_one_line_through_the_pelvis(sequence):
    """``w_girdle``: both hips' candidates, drawn alike with the prior on and off, differ in
    total by exactly ``w_girdle * (1 - exp(-((phi - phi0) / _GIRDLE_SIGMA)^2 / 2))``, ``phi``
    the angle (worked here in numpy) between the candidate's bone and the other hip's bone
    reversed, ``phi0`` that angle as annotated; ``_girdle_rest`` reads 2 x 10 degrees off a
    shoulder line drooping 10 degrees on each side."""
    from types import SimpleNamespace

    from torchtrack.cardboard import prepare_frame
    from torchtrack.tracker import _GIRDLE_SIGMA, _IDX, _girdle_rest

    frame = sequence["frames"][0]
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    height, width = frame.shape[:2]
    hips = (_IDX["r_hip"], _IDX["l_hip"])
    placed = {}
    for w in (0.0, 0.5):
        tracker = build_tracker(RECOVERY.replace(w_girdle=w))
        model, state = tracker.initialise(frame, sequence["ann"], focal)
        maps = prepare_frame(tracker.histogram.quantize(torch.from_numpy(frame)),
                             depth_buffer=torch.full((height, width), math.inf))
        other = state.cam[list(hips[::-1])] - state.cam[0]
        rest = _girdle_rest(model, list(hips))
        girdle = (other, rest) if w > 0 else None
        placed[w] = tracker._candidates(model, state, maps, hips,
                                        state.uv[[0, 0]].view(2, 1, 2),
                                        state.cam[[0, 0]].view(2, 1, 3),
                                        state.rot[[0, 0]].view(2, 1, 3, 3), 64, girdle=girdle)
    off, on = placed[0.0], placed[0.5]
    torch.testing.assert_close(on.cam, off.cam)            # the same candidates
    uv0 = np.array(sequence["ann"].joints_uv, dtype=float)
    a, b = uv0[hips[0]] - uv0[0], uv0[hips[1]] - uv0[0]
    phi0 = np.arccos(np.clip(-(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
    cam = off.cam.double().numpy().reshape(2, -1, 3)
    pelvis = state.cam[0].double().numpy()
    expected = []
    for side in range(2):
        bone = cam[side] - pelvis
        away = -(state.cam[hips[1 - side]].double().numpy() - pelvis)
        cos = bone @ away / np.linalg.norm(bone, axis=-1) / np.linalg.norm(away)
        phi = np.arccos(np.clip(cos, -1, 1))
        expected.append(0.5 * (1 - np.exp(-0.5 * ((phi - phi0) / _GIRDLE_SIGMA) ** 2)))
    expected = np.concatenate(expected)
    np.testing.assert_allclose((off.total - on.total).double().numpy(), expected, atol=2e-4)
    assert expected.max() > 0.1 and expected.min() < 0.01     # the fan of candidates spans it
    # A shoulder line drooping 10 degrees on each side of the neck: 20 degrees off one line.
    uv = torch.zeros(16, 2)
    droop = math.radians(10)
    uv[_IDX["r_shoulder"]] = torch.tensor([-math.cos(droop), math.sin(droop)])
    uv[_IDX["l_shoulder"]] = torch.tensor([math.cos(droop), math.sin(droop)])
    rest = _girdle_rest(SimpleNamespace(init_uv=uv), [_IDX["r_shoulder"], _IDX["l_shoulder"]])
    torch.testing.assert_close(rest, torch.full((2,), 2 * droop), atol=1e-5, rtol=0)


def test_ensemble_writes_the_members_score_weighted_mean(sequence):
    """``ensemble: 3`` (``EnsembleTracker``): its members are the tracker with seeds 0, 1, 2,
    each exactly as it runs alone; each written row is, joint by joint, their mean weighted by
    ``score ** SCORE_POWER`` (worked here from the members' own rows) in 2D and in scores, its
    angles the inverse kinematics of their weighted mean 3D joints, its 3D joints those
    angles' forward kinematics with the model's bone lengths, within a few centimetres of
    that mean."""
    from torchtrack.ensemble import SCORE_POWER, EnsembleTracker
    from torchtrack.skeleton import SkeletonFK, inverse_kinematics

    frames = 8
    alone = [run(TINY.replace(seed=s), sequence, frames) for s in range(3)]
    together = run(TINY.replace(ensemble=3), sequence, frames)
    assert isinstance(build_tracker(TINY.replace(ensemble=3)), EnsembleTracker)
    assert together["state"].frame == frames - 1
    assert [m.frame for m in together["state"].members] == [frames - 1] * 3
    assert not np.array_equal(alone[0]["joints2d"], alone[1]["joints2d"])   # they do differ
    scores = np.stack([a["scores"] for a in alone])                         # (K, F, J)
    w = np.maximum(scores, 1e-6) ** SCORE_POWER
    w = w / w.sum(0)
    mean2d = sum(w[k][..., None] * alone[k]["joints2d"] for k in range(3))
    mean3d = sum(w[k][..., None] * alone[k]["joints3d"] for k in range(3))
    np.testing.assert_allclose(together["joints2d"], mean2d, atol=1e-9)
    np.testing.assert_allclose(together["scores"], (w * scores).sum(0), atol=1e-12)
    # The weights follow the scores: where one member matches clearly best, it dominates.
    top = scores.argmax(0)
    clear = np.sort(scores, 0)[-1] > 1.2 * np.sort(scores, 0)[-2]
    assert clear.any() and (np.take_along_axis(w, top[None], 0)[0][clear] > 0.68).all()
    j3 = torch.as_tensor(together["joints3d"])
    angles = torch.as_tensor(together["angles"])
    torch.testing.assert_close(torch.rad2deg(inverse_kinematics(torch.as_tensor(mean3d))),
                               angles, atol=1e-3, rtol=0)
    model, _ = build_tracker(TINY).initialise(sequence["frames"][0], sequence["ann"],
                                              focal_from_annotation(sequence["ann"],
                                                                    sequence["size"], TINY)[0])
    fk = SkeletonFK()(torch.deg2rad(angles), model.bone_lengths.double(), j3[:, 0])
    torch.testing.assert_close(fk.joints, j3, atol=1e-6, rtol=0)
    assert np.abs(together["joints3d"] - mean3d).max() < 0.1
    np.testing.assert_allclose(together["joints3d"][:, 0], mean3d[:, 0], atol=1e-9)


def test_ensemble_in_worker_processes_tracks_as_in_this_one(sequence, monkeypatch, tmp_path):
    """``workers: 2``: the members stepped in two worker processes (``torchtrack.workers``)
    write exactly the rows and restart counts of the same ensemble stepped here; where the
    workers cannot start, a warning and the same rows from this process; a state the workers
    have moved on from is refused, a worker that dies is reported, and ``close`` ends them."""
    import sys

    from torchtrack.ensemble import EnsembleTracker

    frames = 6
    here = run(TINY.replace(ensemble=3, workers=1), sequence, frames)
    there = run(TINY.replace(ensemble=3, workers=2), sequence, frames)
    for key in ("joints2d", "joints3d", "angles", "scores"):
        np.testing.assert_array_equal(there[key], here[key])
    assert there["restarts"] == here["restarts"]
    assert there["state"].frame == frames - 1
    with monkeypatch.context() as patch:
        patch.setattr(sys, "executable", str(tmp_path / "no-python-here"))
        with pytest.warns(RuntimeWarning, match="worker processes did not start"):
            fallback = run(TINY.replace(ensemble=3, workers=2), sequence, frames)
    np.testing.assert_array_equal(fallback["joints2d"], here["joints2d"])

    tracker = build_tracker(TINY.replace(ensemble=2, workers=2))
    assert isinstance(tracker, EnsembleTracker) and tracker.workers == 2
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], TINY)
    model, first = tracker.initialise(sequence["frames"][0], sequence["ann"], focal)
    procs = list(tracker._pool.procs)
    assert len(procs) == 2 and all(p.poll() is None for p in procs) and tracker.processes == 2
    second = tracker.step(model, first, sequence["frames"][1])
    with pytest.raises(ValueError, match="moved on"):
        tracker.step(model, first, sequence["frames"][1])
    # A user's error in a worker comes back as it is (one line for the command), the
    # members' states as they were.
    with pytest.raises(UserError, match="frame 2 is 160x120"):
        tracker.step(model, second, sequence["frames"][2][::2, ::2])
    third = tracker.step(model, second, sequence["frames"][2])
    assert third.frame == 2
    procs[1].kill()
    procs[1].wait()
    with pytest.raises(RuntimeError, match="exited unexpectedly"):
        tracker.step(model, third, sequence["frames"][3])
    tracker.close()
    assert all(p.poll() is not None for p in procs) and tracker.processes == 1


def test_ensemble_workers_follow_the_cores_this_process_may_use(monkeypatch):
    """``workers: 0``: one worker per core the process may run on (its affinity, as under
    ``taskset``), at most one per member; the GPU, or ``workers: 1``, keeps them here."""
    import os

    from torchtrack.ensemble import EnsembleTracker

    for cores, ensemble, expected in ((1, 2, 1), (2, 2, 2), (4, 3, 3), (4, 2, 2)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, n=cores: set(range(n)),
                            raising=False)
        tracker = build_tracker(TrackerConfig(ensemble=ensemble))
        assert isinstance(tracker, EnsembleTracker) and tracker.workers == expected
    assert build_tracker(TrackerConfig(ensemble=2, workers=1)).workers == 1
    assert build_tracker(TrackerConfig(ensemble=2, device="cuda")).workers == 1
    assert not isinstance(build_tracker(TrackerConfig(ensemble=1)), EnsembleTracker)


def _zoomed(frame: np.ndarray, centre, m: float) -> np.ndarray:
    """``frame`` zoomed by ``m`` about the pixel ``centre`` (a body ``1 / m`` as far away)."""
    import cv2

    return cv2.warpAffine(frame, np.float32([[m, 0, (1 - m) * centre[0]],
                                             [0, m, (1 - m) * centre[1]]]),
                          frame.shape[1::-1], flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def test_root_depth_follows_a_body_coming_nearer(sequence):
    """The root's depth (``depth_candidates``, ``Tracker._root_depth``): the first frame
    zoomed about the pelvis by 2% more each frame, to 1.12, is the body coming 1 / 1.12 of the
    way nearer; the tracked pelvis's depth follows it to within 3%, and without the depth
    stage it stays put (measured: 0.892 against the truth's 0.893, and 1.006 without)."""
    frame0 = sequence["frames"][0]
    pelvis = sequence["ann"].joints_uv[0]
    zooms = [1 + 0.02 * k for k in range(1, 7)] + [1.12] * 6
    clip = [frame0] + [_zoomed(frame0, pelvis, m) for m in zooms]
    seq = dict(sequence, frames=clip)
    ratio = {}
    for n in (0, 48):
        cfg = RECOVERY.replace(depth_candidates=n, foreground=False, arm_restart=0,
                               leg_restart=0)
        out = run(cfg, seq)
        ratio[n] = float(out["joints3d"][-1, 0, 2] / out["joints3d"][0, 0, 2])
    truth = 1 / 1.12
    assert abs(ratio[48] - truth) < 0.03 * truth, ratio
    assert abs(ratio[0] - truth) > 2 * abs(ratio[48] - truth), ratio


def test_reach_sees_a_body_drawn_too_small(sequence):
    """``depth_reach`` (``Tracker._reach``): the first frame's pose scored on the first frame
    zoomed about the pelvis. Where the image matches the pose (zoom 1) the shins and head end
    where placed and stretching them costs (measured -0.24, the least of the three), far below
    the level from which the depth is nudged nearer; where the body shows 10-20% larger than
    drawn all three run on past their ends and the stretched rectangles match as well or
    better (measured +0.03 and +0.005), past the level of the full nudge. (Drawn too large,
    zoom 0.8-0.9, it reads -0.04: a partial nudge the wrong way, which the depth search
    undoes, since rectangles overrunning the body are what it tells best.)"""
    from torchtrack.cardboard import prepare_frame
    from torchtrack.tracker import _REACH_FROM, _REACH_FULL, _frame_tensor

    frame0 = sequence["frames"][0]
    pelvis = sequence["ann"].joints_uv[0]
    cfg = RECOVERY.replace(depth_reach=0.02, foreground=False)
    tracker = build_tracker(cfg)
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], cfg)
    model, state = tracker.initialise(frame0, sequence["ann"], focal)
    reach = {}
    for m in (1.0, 1.1, 1.2):
        img = _zoomed(frame0, pelvis, m)
        bins = tracker.histogram.quantize(_frame_tensor(img, torch.device("cpu")))
        with torch.inference_mode():
            reach[m] = float(tracker._reach(model, prepare_frame(bins), state.cam, state.rot))
    assert reach[1.0] < _REACH_FROM - 0.1, reach
    assert min(reach[1.1], reach[1.2]) > _REACH_FULL, reach


def test_coarse_templates_are_a_fixed_subset_of_the_scored_pixels(sequence):
    """``coarse_pixels``: each segment's coarse template holds that many of its scored
    pixels, with their colours, bins and weights, the reference histogram unchanged; the
    subsets do not change the other random draws (the eval subsets are as without them)."""
    ann = sequence["ann"]
    focal, _ = focal_from_annotation(ann, sequence["size"], RECOVERY)
    frame0 = sequence["frames"][0]
    models = {n: build_tracker(RECOVERY.replace(coarse_pixels=n)).initialise(frame0, ann, focal)[0]
              for n in (0, 64)}
    assert models[0].coarse is None
    torch.testing.assert_close(models[64].subsets, models[0].subsets, rtol=0, atol=0)
    for full, coarse in zip(models[64].templates, models[64].coarse):
        assert coarse.num_pixels == 64
        # every coarse pixel is one of the scored ones, with the same fields
        match = (coarse.local[:, None] == full.local[None]).all(-1)            # (64, P)
        assert match.any(1).all()
        row = match.float().argmax(1)
        for name in ("colors", "bins", "weight", "along"):
            torch.testing.assert_close(getattr(coarse, name), getattr(full, name)[row])
        torch.testing.assert_close(coarse.ref_hist, full.ref_hist)
        assert (coarse.edge_h is None) == (full.edge_h is None)


def test_turn_closed_form(sequence):
    """The body's turn (``Tracker._turned``): both shoulders (hips) keep their bone lengths and
    turn about the parent's vertical axis (y in its frame) by exactly the angle asked, which
    the heading of the line between them (``_yaw``) reads back: an offset ``(x, y, z)`` goes
    to ``(c x + s z, y, -s x + c z)``; each segment's rest axis points along its new bone."""
    from torchtrack.skeleton import REST_AXIS, REST_SIGN
    from torchtrack.tracker import _TURN_PAIRS
    from torchtrack.tracker import _wrap as wrap
    from torchtrack.tracker import _yaw as yaw

    frame = sequence["frames"][0]
    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    tracker = build_tracker(RECOVERY.replace(turn_candidates=16))
    model, state = tracker.initialise(frame, sequence["ann"], focal)
    delta = torch.tensor([0.0, 0.3, -0.5, 2.0])
    for pair, parent in zip(_TURN_PAIRS, ("neck", "pelvis")):
        p = JOINTS.index(parent)
        cam, rot, _ = tracker._turned(model, state, state.cam, state.rot, pair, delta)
        torch.testing.assert_close(cam[0], state.cam[list(pair)])
        lengths = model.bone_lengths[[j - 1 for j in pair]]
        torch.testing.assert_close(torch.linalg.vector_norm(cam - state.cam[p], dim=-1),
                                   lengths.expand(4, 2))
        before = (state.cam[list(pair)] - state.cam[p]) @ state.rot[p]       # parent's frame
        for k in range(4):
            moved = state.cam.clone()
            moved[list(pair)] = cam[k]
            torch.testing.assert_close(wrap(yaw(moved, state.rot, pair)
                                            - yaw(state.cam, state.rot, pair)),
                                       wrap(delta[k]), atol=1e-5, rtol=0)
            c, s = math.cos(float(delta[k])), math.sin(float(delta[k]))
            expected = torch.stack([c * before[:, 0] + s * before[:, 2], before[:, 1],
                                    -s * before[:, 0] + c * before[:, 2]], -1)
            torch.testing.assert_close((cam[k] - state.cam[p]) @ state.rot[p], expected,
                                       atol=1e-6, rtol=0)
            for side in range(2):
                seg = pair[side] - 1
                axis = torch.zeros(3)
                axis[REST_AXIS[seg]] = float(REST_SIGN[seg])
                bone = cam[k, side] - state.cam[p]
                torch.testing.assert_close(rot[k, side] @ axis, bone / bone.norm(),
                                           atol=1e-5, rtol=0)
        # The parent placed elsewhere this frame, leaning: the turned offsets go with it.
        lean = torch.tensor([[1.0, 0.0, 0.0], [0.0, math.cos(0.4), -math.sin(0.4)],
                             [0.0, math.sin(0.4), math.cos(0.4)]])
        now_rot, now_cam = state.rot.clone(), state.cam + torch.tensor([0.1, -0.05, 0.3])
        now_rot[p] = lean @ state.rot[p]
        cam2, _, _ = tracker._turned(model, state, now_cam, now_rot, pair, delta[1:2])
        c, s = math.cos(0.3), math.sin(0.3)
        local = torch.stack([c * before[:, 0] + s * before[:, 2], before[:, 1],
                             -s * before[:, 0] + c * before[:, 2]], -1)
        torch.testing.assert_close(cam2[0], now_cam[p] + local @ now_rot[p].T, atol=1e-6, rtol=0)


def test_torso_narrows_as_an_elliptic_section_turns(sequence):
    """``torso_depth``: the abdomen's and the chest's rectangles are as wide as an elliptic
    section of that depth ratio shows, turned by the body's heading. The width is checked
    against the extent of a sampled ellipse; the frame's copy of the model (``_narrowed``)
    scales the two rectangles' pixels, edge pairs and splatted pixels across their bones
    only, so that they project that much narrower, and leaves every other rectangle as it is."""
    from torchtrack.cardboard import deform_template
    from torchtrack.tracker import _narrowed, _torso_width

    t = np.linspace(0, 2 * np.pi, 20001)
    for heading in (0.0, 0.4, 1.0, np.pi / 2, 2.5, -1.2):
        for ratio in (0.5, 0.7, 1.0):
            x, z = np.cos(t), ratio * np.sin(t)                 # breadth 2, depth 2 ratio
            seen = np.cos(heading) * x + np.sin(heading) * z    # x after turning by heading
            expected = (seen.max() - seen.min()) / 2
            got = float(_torso_width(torch.tensor(heading), ratio))
            assert abs(got - expected) < 1e-6, (heading, ratio, got, expected)

    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    tracker = build_tracker(RECOVERY)
    model, state = tracker.initialise(sequence["frames"][0], sequence["ann"], focal)
    assert _narrowed(model, 1.0) is model
    thin = _narrowed(model, 0.6)
    assert thin.narrow == 0.6 and model.narrow == 1.0
    torso = {JOINTS.index("spine") - 1, JOINTS.index("neck") - 1}
    for seg, (before, after) in enumerate(zip(model.templates, thin.templates)):
        if seg not in torso:
            assert after is before       # (the pelvis's rectangle, last, splats nothing)
            assert seg == len(model.splat_local) or thin.splat_local[seg] is model.splat_local[seg]
            continue
        joint = seg + 1
        parent = state.cam[JOINTS.index("pelvis") if seg == 0 else JOINTS.index("spine")]
        spans = []
        for local in (before.local, after.local, model.splat_local[seg],
                      thin.splat_local[seg], before.edge_h[:3].T, after.edge_h[:3].T):
            uv, _ = deform_template(local, state.rot[joint][None], parent[None], model.focal_px,
                                    model.principal_px)
            spans.append((uv[0, :, 0].max() - uv[0, :, 0].min(),     # across (upright bone)
                          uv[0, :, 1].max() - uv[0, :, 1].min()))    # along
        for wide, narrow in zip(spans[0::2], spans[1::2]):
            assert abs(float(narrow[0] / wide[0]) - 0.6) < 0.02, (seg, narrow, wide)
            assert abs(float(narrow[1] / wide[1]) - 1.0) < 0.02, (seg, narrow, wide)
        for name in ("colors", "bins", "weight", "along", "ref_hist"):
            torch.testing.assert_close(getattr(after, name), getattr(before, name))


def test_facing_prior_closed_form(sequence):
    """``w_facing`` (``_facing``): a body turned by heading ``h`` (``_yaw`` of its shoulder
    line) faces the cross product of that line and the spine, as ``_body_forward`` takes it;
    a pelvis that keeps moving that way costs nothing, the opposite way 1, at right angles 1/2;
    the mirror turn (``-h``) of a walker seen side-on costs 1; below the slow speed, or before
    any motion, nothing costs. The sustained motion (``_walked``) is a moving average of the
    pelvis's moves with their depth halved."""
    from dataclasses import replace as dc_replace

    from torchtrack.tracker import (_FACING_FAST, _FACING_SLOW, _TURN_PAIRS, _WALK_KEEP,
                                    _facing, _walked)
    from torchtrack.tracker import _yaw as yaw

    focal, _ = focal_from_annotation(sequence["ann"], sequence["size"], RECOVERY)
    tracker = build_tracker(RECOVERY.replace(turn_candidates=16))
    model, state = tracker.initialise(sequence["frames"][0], sequence["ann"], focal)
    assert state.walk is None and float(_facing(model, state, torch.tensor([2.0]))[0]) == 0.0
    spine_m = float(model.bone_lengths[JOINTS.index("spine") - 1])
    pair = _TURN_PAIRS[0]
    up = state.cam[JOINTS.index("neck")] - state.cam[JOINTS.index("spine")]
    speed_m = 2 * _FACING_FAST * spine_m
    for h in (0.0, 0.7, math.pi / 2, -math.pi / 2, 2.6):
        cam, _, _ = tracker._turned(model, state, state.cam, state.rot, pair, torch.tensor([h]))
        turned = state.cam.clone()
        turned[list(pair)] = cam[0]
        heading = yaw(turned, state.rot, pair).view(1)
        forward = torch.linalg.cross(turned[pair[1]] - turned[pair[0]], up)
        forward = forward / forward.norm()               # -z at h = 0, towards the camera
        for sign, want in ((1.0, 0.0), (-1.0, 1.0)):
            moving = dc_replace(state, walk=sign * speed_m * forward[[0, 2]])
            got = float(_facing(model, moving, heading)[0])
            assert abs(got - want) < 1e-4, (h, sign, got)
            side = float(_facing(model, moving, heading + math.pi / 2)[0])
            assert abs(side - 0.5) < 1e-4, (h, side)
    # Walking to the image's left: facing left (h = +90 deg) is free, its mirror costs all.
    left = torch.tensor([-speed_m, 0.0])
    costs = _facing(model, dc_replace(state, walk=left), torch.tensor([math.pi / 2, -math.pi / 2]))
    torch.testing.assert_close(costs, torch.tensor([0.0, 1.0]), atol=1e-5, rtol=0)
    slow = left * 0.9 * _FACING_SLOW / (2 * _FACING_FAST)
    assert float(_facing(model, dc_replace(state, walk=slow), torch.tensor([-1.5]))[0]) == 0.0
    # The moving average: the first move counts 1 - _WALK_KEEP; equal moves converge to it.
    p0, step = torch.zeros(3), torch.tensor([0.03, -0.01, 0.04])
    walk = _walked(None, p0, p0 + step)
    torch.testing.assert_close(walk, (1 - _WALK_KEEP) * torch.tensor([0.03, 0.02]))
    for k in range(1, 500):
        walk = _walked(walk, p0 + k * step, p0 + (k + 1) * step)
    torch.testing.assert_close(walk, torch.tensor([0.03, 0.02]), atol=1e-6, rtol=0)


_WALK: dict = {}


def _walk(shared, tmp_path_factory, **settings) -> tuple[dict, list[dict]]:
    """The synthetic suite's walk (built once) and the tracker's runs on it at seeds 0-2
    with ``settings`` (each made once; none without settings): the subject turns from facing
    the camera to side-on over frames 15-45 and walks across the view in profile, 6 m away,
    to frame 149."""
    import sys
    from pathlib import Path

    if "clip" not in _WALK:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
        import make_suite

        root = tmp_path_factory.mktemp("walk")
        assert make_suite.main([str(root), "--only", "walk", "--quiet",
                                "--data", str(shared / "data")]) == 0
        seq = root / "walk"
        reader = VideoReader(seq / "video.mp4")
        _WALK["clip"] = {"frames": [img for _, img in reader.frames()], "size": reader.size,
                         "ann": load_init(seq / "INIT.json", reader.size),
                         "gt": read_results(seq / "gt")}
    key = tuple(sorted(settings.items()))
    if settings and key not in _WALK:
        _WALK[key] = [run(TrackerConfig(seed=seed, ensemble=1, **settings), _WALK["clip"])
                      for seed in (0, 1, 2)]
    return _WALK["clip"], _WALK.get(key, [])


@pytest.mark.slow
def test_turn_follows_a_body_seen_side_on(shared, tmp_path_factory):
    """The suite's walk, side-on from frame 45. Searched about the body's turn
    (``turn_candidates``), the shoulders narrow as the ground truth's do and the 2D error of
    the side-on frames falls. Over frames 45-149, the mean of seeds 0-2 (one seed is not
    enough: on the rebuilt suite of the tenth session seed 0 alone gave 27.3 -> 21.9 px and
    18.2 -> 18.5 px), measured with the tracker's CLI: the shoulder line's length 27.8 -> 13.5
    px off, the mean 2D error 17.3 -> 15.5 px; the whole clip's mean 13.6 -> 12.2 px
    (docs/RESULTS.md). On the old suite, seed 0: 26.5 -> 3.3 and 19.3 -> 13.8 px."""
    clip, _ = _walk(shared, tmp_path_factory)
    gt = clip["gt"].joints2d
    r, l = JOINTS.index("r_shoulder"), JOINTS.index("l_shoulder")
    width = np.linalg.norm(gt[:, l] - gt[:, r], axis=-1)
    found = {}
    for n in (0, 64):
        _, runs = _walk(shared, tmp_path_factory, turn_candidates=n)
        found[n] = tuple(np.mean([m(out["joints2d"]) for out in runs]) for m in (
            lambda out: np.abs(np.linalg.norm(out[:, l] - out[:, r], axis=-1) - width)[45:].mean(),
            lambda out: np.linalg.norm(out - gt, axis=-1)[45:].mean()))
    assert width[45:].mean() < 0.4 * width[0]                  # side-on
    assert found[64][0] < 0.7 * found[0][0], found
    assert found[64][1] < found[0][1] - 1.0, found


@pytest.mark.slow
def test_torso_width_holds_the_distance_of_a_body_seen_side_on(shared, tmp_path_factory):
    """The suite's walk keeps its distance (6 m) throughout. Seen side-on, flat torso
    rectangles (``torso_depth: 0``) are wider than the body shows, and the body's scale
    creeps away from the camera to fit them; narrowed as the body turns (the default 0.7),
    the distance holds better. Measured over frames 45-149, the mean of seeds 0-2: the
    pelvis's depth 6.8% off the truth's with flat cards, 4.3% narrowed (with the CLI, frames
    45-199, seeds 0-5: 6.2% and 4.1%, docs/RESULTS.md, eleventh session). The torso's stiffer
    foreshortening prior (``w_length_torso: 1.0``, sixteenth session) holds both better:
    4.0% flat, 3.6% narrowed."""
    clip, narrowed = _walk(shared, tmp_path_factory, turn_candidates=64)
    _, flat = _walk(shared, tmp_path_factory, turn_candidates=64, torso_depth=0.0)
    truth = clip["gt"].joints3d[45:, 0, 2]
    off = {name: np.mean([np.abs(out["joints3d"][45:, 0, 2] / truth - 1).mean() for out in runs])
           for name, runs in (("flat", flat), ("narrowed", narrowed))}
    assert off["narrowed"] < off["flat"] and off["narrowed"] < 0.04, off


@pytest.mark.slow
def test_facing_prior_turns_a_walker_the_way_they_walk(shared, tmp_path_factory):
    """The suite's walk: the subject turns to their right and walks off to the image's left,
    side-on (heading about +90 degrees from frame 35). A turn and its mirror image look alike;
    without the facing prior (``w_facing: 0``) the tracked body turned the other way on every
    seed (its shoulder line's heading had the wrong sign on every frame 60-149, seeds 0-2,
    with the CLI), and so its near and far limbs were swapped in depth. With it (the default)
    the body faces the way it walks, and the side-on frames' 2D error falls."""
    clip, facing = _walk(shared, tmp_path_factory, turn_candidates=64)
    _, mirror = _walk(shared, tmp_path_factory, turn_candidates=64, w_facing=0.0)
    r, l = JOINTS.index("r_shoulder"), JOINTS.index("l_shoulder")

    def heading(j3):
        v = j3[:, l] - j3[:, r]
        return np.arctan2(-v[:, 2], v[:, 0])

    gt = clip["gt"]
    truth = heading(gt.joints3d)[60:150]
    assert truth.min() > math.radians(60)                      # side-on, facing left
    agree, error = {}, {}
    for name, runs in (("facing", facing), ("mirror", mirror)):
        agree[name] = np.mean([np.mean(heading(out["joints3d"])[60:150] > 0) for out in runs])
        error[name] = np.mean([np.linalg.norm(out["joints2d"] - gt.joints2d, axis=-1)[45:150]
                               .mean() for out in runs])
    assert agree["facing"] > 0.8 and agree["mirror"] < 0.3, agree
    assert error["facing"] < error["mirror"] - 1.0, error


def _probed(config: TrackerConfig, seq: dict, truth: np.ndarray, take: bool, frames: int,
            force: bool = False, joints: tuple[str, ...] = ("r_wrist",)):
    """Track ``frames`` frames with a :class:`TruthProbe` on ``joints`` offering ``truth``;
    returns ``(joints2d (F, J, 2), probe rows)``."""
    from torchtrack.tracker import TruthProbe

    tracker = build_tracker(config)
    tracker.probe = TruthProbe(truth, frozenset(JOINTS.index(n) for n in joints), take,
                               force=force)
    focal, _ = focal_from_annotation(seq["ann"], seq["size"], config)
    model, state = tracker.initialise(seq["frames"][0], seq["ann"], focal)
    rows = [tracker.outputs(model, state)[0]]
    for frame in seq["frames"][1:frames]:
        state = tracker.step(model, state, frame)
        rows.append(tracker.outputs(model, state)[0])
    return np.stack(rows), np.array(tracker.probe.rows)


def test_truth_probe_offers_the_truth_and_takes_it_only_when_told(sequence):
    """The probe offers the true wrist at the frame being tracked (on the truth wherever the
    tracked elbow can reach it), one row per coarse pass, whose match terms give back the
    truth's and the best's match; scored only (``take=False``), an
    offer changes nothing but the one draw it replaces, so any truth, even a wrong one, gives
    the same track; taken, the true one changes it."""
    frames, j = 12, JOINTS.index("r_wrist")
    truth = sequence["gt"].joints2d[:frames]
    wrong = truth + 40.0
    config = TINY.replace(candidates=64)
    _, rows = _probed(config, sequence, truth, True, frames)
    assert set(rows[:, 1].astype(int)) == {j}
    assert set(rows[:, 0].astype(int)) == set(range(1, frames))
    # The offer lies on the line from its parent hypothesis to this frame's truth, at the
    # truth or short of it (a bone that cannot reach it).
    first = rows[np.unique(rows[:, 0], return_index=True)[1]]
    parent, offer = first[:, 2:4], first[:, 4:6]
    to_truth, to_offer = truth[first[:, 0].astype(int), j] - parent, offer - parent
    along = (to_offer * to_truth).sum(1) / (to_truth ** 2).sum(1)
    across = np.abs(to_offer[:, 0] * to_truth[:, 1] - to_offer[:, 1] * to_truth[:, 0])
    assert (across / np.linalg.norm(to_truth, axis=1) < 1e-3).all()
    assert ((along > 0.5) & (along < 1 + 1e-6)).all() and (along > 1 - 1e-6).any()
    assert np.isfinite(first[:, 6:20]).all() and (first[:, 6:8] >= 0).all()
    # The terms recorded give back the match of the truth's better root and of the best
    # (the tracker's combination, written out).
    def combined(t):                        # (R, 5): hist, layout, coverage, foreground, edge
        c = config
        edge = np.nan_to_num(t[:, 4])
        w_edge = np.where(np.isnan(t[:, 4]), 0.0, c.w_edge)
        app = ((c.w_hist * t[:, 0] + c.w_layout * t[:, 1] + c.w_foreground * t[:, 3]
                + w_edge * edge) / (c.w_hist + c.w_layout + c.w_foreground + w_edge))
        return app * (0.4 + 0.6 * t[:, 2]) + c.hidden_score * (1 - t[:, 2])
    root = first[:, 8:10].argmax(1)
    np.testing.assert_allclose(combined(first[:, 20::2]), first[np.arange(len(first)), 6 + root],
                               atol=1e-5)
    np.testing.assert_allclose(combined(first[:, 21::2]), first[:, 12], atol=1e-5)
    own, _ = _probed(config, sequence, truth, False, frames)
    other, rows_wrong = _probed(config, sequence, wrong, False, frames)
    np.testing.assert_array_equal(own, other)
    assert not np.allclose(rows_wrong[:, 6:8], rows[:len(rows_wrong), 6:8])
    taken, _ = _probed(config, sequence, truth, True, frames)
    assert not np.array_equal(taken, own)



def test_truth_probe_forced_places_the_joints_on_their_truth(sequence):
    """``force``: the probed joints are placed on a truth shifted 6 px from the real one
    (where the tracked parent lets the bone reach it), where the truth only offered leaves
    them nearer the real joints."""
    frames = 8
    names = ("r_elbow", "l_knee")
    idx = [JOINTS.index(n) for n in names]
    real = sequence["gt"].joints2d[:frames]
    shifted = real.copy()
    shifted[:, idx] += (6.0, 0.0)
    config = TINY.replace(candidates=64)
    forced, _ = _probed(config, sequence, shifted, True, frames, force=True, joints=names)
    offered, _ = _probed(config, sequence, shifted, True, frames, joints=names)
    def off(rows, truth):                       # mean px of the probed joints, frames 1-7
        return np.linalg.norm(rows[1:, idx] - truth[1:frames, idx], axis=-1).mean()
    assert off(forced, shifted) < 2.0 < 4.0 < off(forced, real), (off(forced, shifted),
                                                                  off(forced, real))
    assert off(offered, real) < off(offered, shifted)


def test_truth_probe_offers_only_the_joints_probed():
    """Of a pair placed together, only the probed joint's draw 1 becomes the truth (closed
    form: its direction from each parent hypothesis, its distance over the bone's reach, at
    most 1); the other side's draws, and every other draw, stay as drawn."""
    from torchtrack.tracker import TruthProbe

    r, l = JOINTS.index("r_wrist"), JOINTS.index("l_wrist")
    truth = np.zeros((3, len(JOINTS), 2))
    truth[2, r], truth[2, l] = (13.0, 24.0), (50.0, 50.0)
    probe = TruthProbe(truth, frozenset({r}))
    parent = torch.tensor([[[10.0, 20.0], [13.0, 14.0]], [[0.0, 0.0], [1.0, 1.0]]])  # (G, B, 2)
    max_px = torch.tensor([[10.0, 5.0], [10.0, 10.0]])
    theta, ratio = torch.rand(2, 2, 4), torch.rand(2, 2, 4)
    before = theta.clone(), ratio.clone()
    assert probe.offer(2, (r, l), parent, max_px, theta, ratio) == 2
    torch.testing.assert_close(theta[0, :, 1], torch.tensor([math.atan2(4, 3), math.pi / 2]))
    torch.testing.assert_close(ratio[0, :, 1], torch.tensor([0.5, 1.0]))   # 5 / 10; 10 / 5 -> 1
    keep = torch.ones(2, 2, 4, dtype=torch.bool)
    keep[0, :, 1] = False
    assert torch.equal(theta[keep], before[0][keep]) and torch.equal(ratio[keep], before[1][keep])
    assert probe.offer(2, (l,), parent[1:], max_px[1:], theta[1:], ratio[1:]) is None
    assert probe.offer(3, (r, l), parent, max_px, theta, ratio) is None      # past the truth


def test_probe_truth_writes_its_table_rows_and_picture(sequence, tmp_path, capsys):
    """``tools/probe_truth.py`` on a sequence folder: one row per coarse pass of the joints
    named (its header ``COLUMNS``), the run's rows, the picture, and a
    printed line per joint."""
    import csv
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import probe_truth

    out = tmp_path / "probe"
    assert probe_truth.main([str(sequence["path"]), str(out), "--joints", "r_wrist,l_knee",
                             "--end", "6", "--score-only", "--config", _tiny_yaml(tmp_path)]) == 0
    with open(out / "probe.csv") as fh:
        table = list(csv.reader(fh))
    assert tuple(table[0]) == probe_truth.COLUMNS
    assert {row[1] for row in table[1:]} == {"r_wrist", "l_knee"}
    assert {int(row[0]) for row in table[1:]} == set(range(1, 6))
    assert read_results(out).frames.tolist() == list(range(6))
    assert (out / "probe.png").stat().st_size > 0
    printed = capsys.readouterr().out.split("\n\n")
    assert len(printed) == 3          # the table, the match's terms, every joint's error
    for block in printed[:2]:
        lines = block.strip().splitlines()
        head = next(i for i, line in enumerate(lines) if line.startswith("joint"))
        assert {line.split()[0] for line in lines[head + 1:]} == {"r_wrist", "l_knee"}
    errors = printed[2].split()
    assert {name for name in errors if name in JOINTS} == set(JOINTS)


def _tiny_yaml(folder) -> str:
    """``TINY`` as a YAML file (the fields it sets apart from the defaults)."""
    path = folder / "tiny.yaml"
    default = TrackerConfig().to_dict()
    path.write_text("".join(f"{k}: {v}\n" for k, v in TINY.to_dict().items()
                            if v != default[k]))
    return str(path)


def test_splat_marks_where_a_torso_segment_does_not_show_its_colours():
    """``_splat_into`` with an ``unshown`` map: a torso segment's write marks the pixels it
    makes nearer whose bin is none of its own colours; a limb's nearer write clears the mark;
    a farther write leaves it. Against a plain loop over the written pixels."""
    from torchtrack.cardboard import prepare_frame
    from torchtrack.tracker import _splat_into
    height, width, k = 6, 8, 10
    bins = torch.arange(height * width).reshape(height, width) % k
    maps = prepare_frame(bins, depth_buffer=torch.full((height, width), math.inf),
                         margin_m=0.0, num_bins_k=k,
                         unshown=torch.zeros(height, width, dtype=torch.bool))
    maps = replace(maps, depth=maps.depth.float())
    own = torch.zeros(k + 1, dtype=torch.bool)
    own[:5] = True                                         # the torso's colours: bins 0-4
    uv = torch.tensor([[2.0, 2.0], [5.0, 3.0]])
    _splat_into(maps, uv, torch.tensor([2.0, 2.0]), 1, own)
    grid = maps.unshown.view(height + 2, width + 2)[1:-1, 1:-1]
    written = torch.isfinite(maps.depth.view(height + 2, width + 2)[1:-1, 1:-1])
    assert int(written.sum()) == 18
    assert torch.equal(grid, written & (bins >= 5))
    # A limb in front over the first square clears it; one behind over the second does not.
    _splat_into(maps, uv[:1], torch.tensor([1.0]), 1)
    _splat_into(maps, uv[1:], torch.tensor([3.0]), 1)
    first = torch.zeros(height, width, dtype=torch.bool)
    first[1:4, 1:4] = True
    assert torch.equal(grid, written & (bins >= 5) & ~first)
