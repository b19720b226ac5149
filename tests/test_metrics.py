import json

import numpy as np
import pytest

from torchtrack.errors import UserError
from torchtrack.metrics import evaluate, second_difference, umeyama_align
from torchtrack.results import Results
from torchtrack.skeleton import JOINTS


def make_gt(F=20, seed=0, with3d=True):
    rng = np.random.default_rng(seed)
    frames = np.arange(F)
    j3 = rng.normal(size=(F, 16, 3)) * 0.3 + np.array([0.0, 0.0, 4.0])
    j3 += np.cumsum(rng.normal(size=(F, 1, 3)) * 0.01, 0)
    j2 = j3[..., :2] / j3[..., 2:] * 800 + np.array([320.0, 240.0])
    return Results(frames, j2, j3 if with3d else None, None, None)


def with_values(res, j2=None, j3=None, frames=None):
    return Results(res.frames if frames is None else frames,
                   res.joints2d if j2 is None else j2,
                   res.joints3d if j3 is None else j3, None, None)


def random_similarity(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q, rng.uniform(0.5, 2.0), rng.normal(size=3)


def test_perfect_prediction_scores_zero():
    gt = make_gt()
    ev = evaluate(gt, gt)
    assert ev.err2d_mean_px == 0 and ev.err2d_median_px == 0 and ev.err2d_p95_px == 0
    assert ev.pck == 1 and ev.lost == 0 and ev.missing == 0
    assert ev.mpjpe_mm == 0 and ev.accel2d_px == 0 and ev.accel3d_mm == 0
    assert ev.pa_mpjpe_mm == pytest.approx(0, abs=1e-6)
    assert set(ev.per_joint) == set(JOINTS)


def test_constant_shift_gives_its_length():
    gt = make_gt()
    ev = evaluate(gt, with_values(gt, j2=gt.joints2d + np.array([3.0, 4.0])))
    assert ev.err2d_mean_px == pytest.approx(5) and ev.err2d_p95_px == pytest.approx(5)
    assert ev.pck == 1 and ev.lost == 0
    assert ev.accel2d_px == pytest.approx(0, abs=1e-9)
    ev = evaluate(gt, with_values(gt, j2=gt.joints2d + np.array([0.0, 11.0])))
    assert ev.err2d_mean_px == pytest.approx(11) and ev.pck == 0 and ev.lost == 0
    # Only half the joints shifted past the threshold: PCK 1/2.
    j2 = gt.joints2d.copy()
    j2[:, ::2, 0] += 30
    ev = evaluate(gt, with_values(gt, j2=j2))
    assert ev.pck == 0.5 and ev.err2d_mean_px == pytest.approx(15) and ev.lost == 0
    assert ev.per_joint["pelvis"].pck == 0 and ev.per_joint["spine"].pck == 1
    j2[:, 1::2, 0] += 30
    assert evaluate(gt, with_values(gt, j2=j2)).lost == 1


def test_similarity_transform_is_removed_by_procrustes_only():
    gt = make_gt()
    rng = np.random.default_rng(1)
    rot, scale, t = random_similarity(rng)
    pred3 = scale * gt.joints3d @ rot.T + t
    ev = evaluate(gt, with_values(gt, j3=pred3))
    assert ev.pa_mpjpe_mm == pytest.approx(0, abs=1e-6)
    assert ev.mpjpe_mm > 50
    for s in ev.per_joint.values():
        assert s.pa_mpjpe_mm == pytest.approx(0, abs=1e-6)


def test_pelvis_alignment_removes_translation_from_mpjpe():
    gt = make_gt()
    ev = evaluate(gt, with_values(gt, j3=gt.joints3d + np.array([0.1, -0.2, 0.5])))
    assert ev.mpjpe_mm == pytest.approx(0, abs=1e-9)


def test_umeyama_never_reflects():
    gt = make_gt(F=3).joints3d
    mirrored = gt * np.array([-1.0, 1.0, 1.0])
    aligned = umeyama_align(mirrored, gt)
    # The best proper rotation cannot undo a mirror image of a generic point set.
    assert np.abs(aligned - gt).max() > 1e-3
    src = gt - gt.mean(1, keepdims=True)
    ref = aligned - aligned.mean(1, keepdims=True)
    # A similarity preserves distance ratios: pairwise distances scale uniformly.
    d_src = np.linalg.norm(src[:, :, None] - src[:, None], axis=-1)
    d_ref = np.linalg.norm(ref[:, :, None] - ref[:, None], axis=-1)
    ratio = d_ref[:, 0, 1:] / d_src[:, 0, 1:]
    np.testing.assert_allclose(ratio, ratio[:, :1].repeat(15, 1), rtol=1e-9)


def test_umeyama_matches_a_per_frame_loop():
    rng = np.random.default_rng(2)
    src, dst = rng.normal(size=(4, 16, 3)), rng.normal(size=(4, 16, 3))
    fast = umeyama_align(src, dst)
    for f in range(4):
        # Batched equals one frame at a time, and no random similarity fits better.
        one = umeyama_align(src[f:f + 1], dst[f:f + 1])[0]
        np.testing.assert_allclose(one, fast[f], atol=1e-12)
        best = ((fast[f] - dst[f]) ** 2).sum()
        for _ in range(20):
            rot, scale, t = random_similarity(rng)
            assert best <= ((scale * src[f] @ rot.T + t - dst[f]) ** 2).sum() + 1e-9


def test_nan_rows_and_missing_frames_count_as_lost():
    gt = make_gt(F=10)
    j2 = gt.joints2d.copy()
    j2[3] = np.nan           # a whole row lost
    j2[5, 4] = np.nan        # one joint lost
    keep = np.arange(10) != 7  # frame 7 not written at all
    pred = Results(gt.frames[keep], j2[keep], None, None, None)
    ev = evaluate(gt, pred)
    assert ev.lost == pytest.approx(3 / 10)
    assert ev.missing == pytest.approx((16 + 1 + 16) / 160)
    assert ev.pck == pytest.approx(1 - ev.missing)
    assert ev.err2d_mean_px == 0
    assert ev.mpjpe_mm is None and ev.pa_mpjpe_mm is None
    assert ev.per_joint["r_shoulder"].missing == pytest.approx(3 / 10)
    assert np.isnan(ev.err2d[3]).all() and ev.err2d.shape == (10, 16)


def test_frames_are_matched_by_number_not_position():
    gt = make_gt(F=10)
    order = np.random.default_rng(0).permutation(10)
    pred = Results(gt.frames[order], gt.joints2d[order], gt.joints3d[order], None, None)
    ev = evaluate(gt, pred)
    assert ev.err2d_mean_px == 0 and ev.mpjpe_mm == 0


def test_range_and_acceleration():
    gt = make_gt(F=10)
    j2 = gt.joints2d.copy()
    j2[5] += 2.0  # a one-frame jump of (2, 2): second differences +-(2,2), -2(2,2), ...
    ev = evaluate(gt, with_values(gt, j2=j2), start=2, end=9)
    assert ev.frames == 7 and ev.first_frame == 2 and ev.last_frame == 8
    acc = second_difference(j2 - gt.joints2d, gt.frames)
    want = np.linalg.norm(acc, axis=-1)[2:7].mean()  # acc[i] is centred on frame i + 1
    assert ev.accel2d_px == pytest.approx(want)
    with pytest.raises(UserError):
        evaluate(gt, gt, start=50)


def test_to_dict_is_strict_json():
    gt = make_gt(F=5, with3d=False)
    j2 = gt.joints2d.copy()
    j2[:, 0] = np.nan
    d = evaluate(gt, with_values(gt, j2=j2)).to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["per_joint"]["pelvis"]["err2d_mean_px"] is None
    assert back["mpjpe_mm"] is None and "err2d" not in back


def test_free_sides_scores_each_frame_with_the_nearer_labelling():
    from torchtrack.metrics import nearer_sides
    from torchtrack.skeleton import SIDE_SWAP

    gt = make_gt()
    swap = np.arange(20) % 3 == 0                       # every third frame mislabelled
    j2 = np.where(swap[:, None, None], gt.joints2d[:, list(SIDE_SWAP)], gt.joints2d) + 1.0
    j3 = np.where(swap[:, None, None], gt.joints3d[:, list(SIDE_SWAP)], gt.joints3d)
    np.testing.assert_array_equal(nearer_sides(j2, gt.joints2d), swap)
    j2[4, 5] = np.nan                                    # a missing joint compares the rest
    assert not nearer_sides(j2[4], gt.joints2d[4])
    assert not nearer_sides(np.full((16, 2), np.nan), gt.joints2d[0])
    pred = with_values(gt, j2=j2, j3=j3)
    plain, free = evaluate(gt, pred), evaluate(gt, pred, free_sides=True)
    assert plain.err2d_mean_px > 10 and plain.lost > 0.3
    assert free.err2d_mean_px == pytest.approx(np.sqrt(2))
    assert free.lost == pytest.approx(1 / 20)           # frame 4's missing joint: lost
    assert free.mpjpe_mm == pytest.approx(0, abs=1e-9)
