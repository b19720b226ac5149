"""cardboard.py: rest pose, a plain per-pixel reference, masks, fast vs kornia path."""
from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from torchtrack.cardboard import (ROOT, CardboardRenderer, TemplateGroup, build_cardboard,
                                  deform_template, in_frame, new_depth_buffer, prepare_frame,
                                  random_subset, sample_colors, score_candidates, score_candidates_reference,
                                  score_poses, splat_claimed, splat_depth, splat_maps)
from torchtrack.errors import UserError
from torchtrack.histogram import quantize_colors
from torchtrack.skeleton import JOINT_INDEX, S

H, W = 120, 160
F_PX = 200.0
C_PX = ((W - 1) / 2, (H - 1) / 2)
SCALE = 0.01          # metres per pixel, so the subject stands at z = SCALE * F_PX = 2 m
REST_UV = {"pelvis": (80, 62), "spine": (80, 42), "neck": (80, 26), "head": (80, 8),
           "r_shoulder": (68, 26), "r_elbow": (68, 46), "r_wrist": (68, 62),
           "l_shoulder": (92, 26), "l_elbow": (92, 46), "l_wrist": (92, 62),
           "r_hip": (74, 62), "r_knee": (74, 88), "r_ankle": (74, 112),
           "l_hip": (86, 62), "l_knee": (86, 88), "l_ankle": (86, 112)}


def _frame(generator) -> torch.Tensor:
    coarse = torch.randint(0, 256, (3, H // 4, W // 4), generator=generator).float()
    fine = torch.nn.functional.interpolate(coarse[None], size=(H, W), mode="nearest")[0]
    noise = torch.randint(-20, 21, (3, H, W), generator=generator)
    return (fine + noise).clamp(0, 255).to(torch.uint8).permute(1, 2, 0).contiguous()


def _joints(angle_deg: float = 0.0, dtype=torch.float64) -> torch.Tensor:
    uv = torch.tensor([REST_UV[n] for n in JOINT_INDEX], dtype=dtype)
    a = math.radians(angle_deg)
    rot = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=dtype)
    return (uv - uv[0]) @ rot.T + uv[0]


def _build(generator, angle=0.0, dtype=torch.float64, n_pixels=128):
    frame = _frame(generator)
    widths = torch.full((S,), 8.0, dtype=dtype)
    card = build_cardboard(frame, _joints(angle, dtype), widths, SCALE, n_pixels=n_pixels)
    return frame, card


def _origin(uv: torch.Tensor, z: float = SCALE * F_PX) -> torch.Tensor:
    s = z / F_PX
    return torch.stack([s * (uv[0] - C_PX[0]), s * (uv[1] - C_PX[1]),
                        uv.new_tensor(z)])


def _parent_uv(card_index: int, joints: torch.Tensor) -> torch.Tensor:
    from torchtrack.skeleton import PARENTS
    return joints[0] if card_index == ROOT else joints[PARENTS[card_index + 1]]


def test_build_shapes_and_padding(generator):
    frame, card = _build(generator)
    assert card.local.shape == (S + 1, 128, 3) and card.ref_hist.shape[0] == S + 1
    assert torch.all(card.local[..., 2] == 0)
    torch.testing.assert_close(card.ref_hist.sum(-1), torch.ones(S + 1, dtype=torch.float64))
    # A thin short segment has fewer than P pixels: its padding has weight 0.
    assert bool((card.weight == 0).any()) and bool((card.weight[card.weight > 0] >= 0.3).all())
    bins = quantize_colors(frame)
    ij = card.uv_px.long()
    live = card.weight > 0
    assert torch.equal(bins[ij[..., 1], ij[..., 0]][live], card.bins[live])


@pytest.mark.parametrize("angle", [0.0, 17.0])
def test_rest_pose_reproduces_template(generator, angle):
    frame, card = _build(generator, angle)
    joints = _joints(angle)
    if angle == 0.0:
        torch.testing.assert_close(card.rest_rotation, torch.eye(3, dtype=torch.float64)
                                   .expand(S + 1, 3, 3))
    maps = prepare_frame(quantize_colors(frame))
    image = frame.permute(2, 0, 1).double() / 255
    for r in range(S + 1):
        tpl = card.segment(r)
        origin = _origin(_parent_uv(r, joints))[None]
        uv, depth = deform_template(tpl.local, card.rest_rotation[r][None], origin, F_PX, C_PX)
        live = tpl.weight > 0
        torch.testing.assert_close(uv[0][live], card.uv_px[r][live], atol=1e-6, rtol=0)
        torch.testing.assert_close(depth[0], torch.full_like(depth[0], SCALE * F_PX))
        colors = sample_colors(image, uv)[0]
        torch.testing.assert_close(colors[live], tpl.colors[live], atol=1e-6, rtol=0)
        sc = score_poses(maps, tpl, card.rest_rotation[r][None], origin, F_PX, C_PX)
        assert sc.bhattacharyya.item() == pytest.approx(1.0, abs=1e-6)
        assert sc.agreement.item() == pytest.approx(1.0, abs=1e-6)
        assert sc.coverage.item() == pytest.approx(1.0, abs=1e-6)


def _random_poses(generator, n, joints, r, dtype=torch.float64):
    from torchtrack.skeleton import euler_to_matrix
    angles = (torch.rand(n, 3, generator=generator, dtype=dtype) - 0.5) * 1.2
    rot = euler_to_matrix(angles)
    origin = _origin(_parent_uv(r, joints)).expand(n, 3).clone()
    origin = origin + (torch.rand(n, 3, generator=generator, dtype=dtype) - 0.5) * 0.2
    return rot, origin


def _bilinear_by_hand(img, u, v):
    c, h, w = img.shape
    u = min(max(u, 0.0), w - 1.0)
    v = min(max(v, 0.0), h - 1.0)
    i0, j0 = int(math.floor(u)), int(math.floor(v))
    i1, j1 = min(i0 + 1, w - 1), min(j0 + 1, h - 1)
    a, b = u - i0, v - j0
    return ((1 - a) * (1 - b) * img[:, j0, i0] + a * (1 - b) * img[:, j0, i1]
            + (1 - a) * b * img[:, j1, i0] + a * b * img[:, j1, i1])


def test_renderer_matches_per_pixel_reference(generator):
    frame, card = _build(generator)
    joints = _joints()
    r = JOINT_INDEX["r_elbow"] - 1
    rot, origin = _random_poses(generator, 3, joints, r)
    tpl = card.segment(r)
    image = frame.permute(2, 0, 1).double() / 255
    uv, depth = deform_template(tpl.local, rot, origin, F_PX, C_PX)
    colors = sample_colors(image, uv)
    for n in range(3):
        for p in (0, 7, 40, 90):
            cam = origin[n] + rot[n] @ tpl.local[p]
            u_ref = F_PX * cam[0] / cam[2] + C_PX[0]
            v_ref = F_PX * cam[1] / cam[2] + C_PX[1]
            assert uv[n, p, 0].item() == pytest.approx(u_ref.item(), abs=1e-9)
            assert uv[n, p, 1].item() == pytest.approx(v_ref.item(), abs=1e-9)
            assert depth[n, p].item() == pytest.approx(cam[2].item(), abs=1e-12)
            ref = _bilinear_by_hand(image, u_ref.item(), v_ref.item())
            torch.testing.assert_close(colors[n, p], ref, atol=1e-9, rtol=0)


def test_fused_equals_deform_then_score(generator, dtype):
    frame, card = _build(generator, dtype=dtype)
    joints = _joints(dtype=dtype)
    r = JOINT_INDEX["l_knee"] - 1
    rot, origin = _random_poses(generator, 50, joints, r, dtype)
    tpl = card.segment(r)
    maps = prepare_frame(quantize_colors(frame))
    uv, depth = deform_template(tpl.local, rot, origin, F_PX, C_PX)
    a = score_candidates(maps, uv, tpl, depth)
    b = score_poses(maps, tpl, rot, origin, F_PX, C_PX)
    renderer = CardboardRenderer(card, F_PX, C_PX)
    c = renderer(maps, r, rot, origin)
    for f in ("bhattacharyya", "agreement", "coverage", "foreground", "explains"):
        torch.testing.assert_close(getattr(a, f), getattr(b, f))
        torch.testing.assert_close(getattr(b, f), getattr(c, f))


def test_fast_and_kornia_paths_agree_at_integer_shifts(generator):
    frame, card = _build(generator)
    joints = _joints()
    r = JOINT_INDEX["spine"] - 1
    tpl = card.segment(r)
    shifts = torch.tensor([[0, 0], [3, -2], [-5, 7], [77, 0], [0, -30]], dtype=torch.float64)
    origins = torch.stack([_origin(joints[0] + d) for d in shifts])
    rot = torch.eye(3, dtype=torch.float64).expand(len(shifts), 3, 3)
    uv, depth = deform_template(tpl.local, rot, origins, F_PX, C_PX)
    uv = uv.round()  # exact pixel centres: bilinear == nearest
    colors = sample_colors(frame, uv)
    ij = uv.long()
    inside = in_frame(uv, H, W)
    bins_fast = quantize_colors(frame)[ij[..., 1].clamp(0, H - 1), ij[..., 0].clamp(0, W - 1)]
    from torchtrack.histogram import color_bins
    assert torch.equal(color_bins(colors)[inside], bins_fast[inside])
    claimed = torch.zeros(H, W, dtype=torch.bool)
    claimed[:40, :] = True
    fg = torch.rand(H, W, generator=generator, dtype=torch.float64)
    maps = prepare_frame(quantize_colors(frame), claimed=claimed, fg=fg)
    fast = score_candidates(maps, uv, tpl, depth)
    ref = score_candidates_reference(frame, uv, tpl, depth=depth, claimed=claimed, fg=fg)
    for f in ("bhattacharyya", "agreement", "coverage"):
        torch.testing.assert_close(getattr(fast, f), getattr(ref, f), atol=1e-6, rtol=0)
    torch.testing.assert_close(fast.foreground, ref.foreground, atol=3e-3, rtol=0)  # uint8 fg
    torch.testing.assert_close(fast.explains, ref.explains, atol=3e-3, rtol=0)
    # Nothing placed: a pose explains its visible share, weighted by the foreground's
    # probability (1/2 where the background was never seen).
    for p, want in ((0.5, 128 / 255), (1.0, 1.0)):
        even = prepare_frame(quantize_colors(frame), claimed=claimed,
                             fg=torch.full((H, W), p, dtype=torch.float64))
        sc = score_candidates(even, uv, tpl, depth)
        torch.testing.assert_close(sc.explains, want * sc.coverage)
    assert fast.coverage[3] < 1 and fast.coverage[4] < 1   # partly outside / claimed


def test_out_of_frame_and_behind_camera(generator):
    frame, card = _build(generator)
    tpl = card.segment(JOINT_INDEX["r_knee"] - 1)
    maps = prepare_frame(quantize_colors(frame))
    rot = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    origin = torch.tensor([[0.0, 0.0, 2.0], [100.0, 0.0, 2.0], [0.0, 0.0, -2.0]],
                          dtype=torch.float64)
    sc = score_poses(maps, tpl, rot, origin, F_PX, C_PX)
    assert sc.coverage[0] == 1 and sc.coverage[1] == 0 and sc.coverage[2] == 0
    assert sc.bhattacharyya[1] == 0 and sc.agreement[2] == 0
    uv, _ = deform_template(tpl.local, rot, origin, F_PX, C_PX)
    assert not in_frame(uv[2], H, W).any()


def _half_occluded(generator):
    """The spine's template at its annotated pose, and an occluder 0.5 m nearer over the left
    half of its rectangle: ``(frame, template, uv, depth, left, depth buffer)``."""
    frame, card = _build(generator)
    joints = _joints()
    r = JOINT_INDEX["spine"] - 1
    tpl = card.segment(r)
    rot = card.rest_rotation[r][None]
    origin = _origin(joints[0])[None]
    uv, depth = deform_template(tpl.local, rot, origin, F_PX, C_PX)
    left = uv[0, :, 0] < joints[0, 0]
    buf = splat_depth(new_depth_buffer(H, W, depth), uv[0][left], depth[0][left] - 0.5, radius=0)
    return frame, tpl, uv, depth, left, buf


def test_occlusion_by_nearer_segment(generator):
    frame, tpl, uv, depth, left, buf = _half_occluded(generator)
    behind = splat_depth(new_depth_buffer(H, W, depth), uv[0][left], depth[0][left] + 0.5, radius=0)
    bins = quantize_colors(frame)
    occluded = score_candidates(prepare_frame(bins, depth_buffer=buf), uv, tpl, depth)
    visible = score_candidates(prepare_frame(bins, depth_buffer=behind), uv, tpl, depth)
    share = (tpl.weight * ~left).sum() / tpl.weight.sum()
    assert occluded.coverage.item() == pytest.approx(share.item(), abs=1e-6)
    assert visible.coverage.item() == pytest.approx(1.0, abs=1e-6)
    # A placed segment explains its pixels whether it lies in front or behind: only the right
    # half is left to explain either way (no foreground map: every pixel counts fully).
    assert occluded.explains.item() == pytest.approx(share.item(), abs=1e-6)
    assert visible.explains.item() == pytest.approx(share.item(), abs=1e-6)
    for buffer, fast in ((buf, occluded), (behind, visible)):
        ref = score_candidates_reference(frame, uv, tpl, depth=depth, depth_buffer=buffer)
        for f in ("bhattacharyya", "coverage", "explains"):
            torch.testing.assert_close(getattr(fast, f), getattr(ref, f), atol=1e-6, rtol=0)


def test_a_part_sees_through_an_occluder_where_the_pixel_shows_its_colours(generator):
    """An occluder in front over the left half that does not show its own colours there
    (``unshown``): a template scored with ``see_through`` sees the pixels that show one of
    its own colours (here all of them: it was cut from this frame) and may explain them;
    without it, or where the occluder shows itself, they stay hidden and covered."""
    frame, tpl, uv, depth, left, buf = _half_occluded(generator)
    unshown = torch.isfinite(buf)
    bins = quantize_colors(frame)
    share = ((tpl.weight * ~left).sum() / tpl.weight.sum()).item()
    own = tpl.part_bins[bins[uv[0, :, 1].round().long(), uv[0, :, 0].round().long()]]
    seen = ((tpl.weight * (~left | own)).sum() / tpl.weight.sum()).item()
    assert share < seen <= 1.0
    maps = prepare_frame(bins, depth_buffer=buf, unshown=unshown)
    cases = ((replace(maps, see_through=True), unshown, seen),     # seen through
             (maps, None, share),                                 # not asked: hidden
             (replace(prepare_frame(bins, depth_buffer=buf,       # the occluder shows itself
                                    unshown=torch.zeros_like(unshown)), see_through=True),
              torch.zeros_like(unshown), share))
    for frame_maps, mask, want in cases:
        fast = score_candidates(frame_maps, uv, tpl, depth)
        assert fast.coverage.item() == pytest.approx(want, abs=1e-6)
        assert fast.explains.item() == pytest.approx(want, abs=1e-6)
        ref = score_candidates_reference(frame, uv, tpl, depth=depth, depth_buffer=buf,
                                         unshown=mask)
        for f in ("bhattacharyya", "agreement", "coverage", "explains"):
            torch.testing.assert_close(getattr(fast, f), getattr(ref, f), atol=1e-6, rtol=0)


def test_splat_matches_loop(generator):
    uv = torch.rand(20, 2, generator=generator, dtype=torch.float64) * torch.tensor([W, H]) - 2
    depth = torch.rand(20, generator=generator, dtype=torch.float64) + 1
    buf = splat_depth(new_depth_buffer(H, W, depth), uv, depth, radius=1)
    ref = torch.full((H, W), math.inf, dtype=torch.float64)
    for m in range(20):
        cu, cv = math.floor(uv[m, 0] + 0.5), math.floor(uv[m, 1] + 0.5)
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                if 0 <= cu + du < W and 0 <= cv + dv < H and du * du + dv * dv <= 2:
                    ref[cv + dv, cu + du] = min(ref[cv + dv, cu + du], depth[m])
    assert torch.equal(buf, ref)
    claimed = splat_claimed(torch.zeros(H, W, dtype=torch.bool), uv, radius=1)
    assert torch.equal(claimed, torch.isfinite(ref))


def test_random_subset_is_reproducible_and_live(generator):
    _, card = _build(generator)
    tpl = card.segment(JOINT_INDEX["r_wrist"] - 1)
    a = random_subset(tpl, 20, torch.Generator().manual_seed(3))
    b = random_subset(tpl, 20, torch.Generator().manual_seed(3))
    assert a.num_pixels == 20 and torch.equal(a.local, b.local)
    assert bool((a.weight > 0).all())
    torch.testing.assert_close(a.ref_hist, tpl.ref_hist)


def test_user_errors(generator):
    frame = _frame(generator)
    joints = _joints()
    joints[JOINT_INDEX["r_elbow"]] = joints[JOINT_INDEX["r_shoulder"]]
    with pytest.raises(UserError, match="r_elbow"):
        build_cardboard(frame, joints, torch.full((S,), 8.0), SCALE)
    with pytest.raises(UserError):
        build_cardboard(frame, _joints(), torch.full((S,), -1.0), SCALE)
    with pytest.raises(UserError):
        build_cardboard(frame.float(), _joints(), torch.full((S,), 8.0), SCALE)


def test_splat_maps_equals_prepare_from_buffers(generator):
    frame, card = _build(generator)
    bins = quantize_colors(frame)
    fg = torch.rand(H, W, generator=generator, dtype=torch.float64)
    uv = torch.rand(30, 2, generator=generator, dtype=torch.float64) * torch.tensor([W, H]) - 1
    depth = torch.rand(30, generator=generator, dtype=torch.float64) + 1
    empty = new_depth_buffer(H, W, depth)
    maps = prepare_frame(bins, fg=fg, depth_buffer=empty, margin_m=0.05)
    placed = splat_maps(maps, uv, depth, radius=1, claim=True)
    claimed = splat_claimed(torch.zeros(H, W, dtype=torch.bool), uv, radius=1)
    ref = prepare_frame(bins, fg=fg, claimed=claimed, depth_buffer=splat_depth(empty, uv, depth),
                        margin_m=0.05)
    assert torch.equal(placed.bins, ref.bins) and torch.equal(placed.fg, ref.fg)
    assert torch.equal(placed.depth, ref.depth)
    assert torch.equal(maps.bins, prepare_frame(bins).bins)   # the input maps are unchanged


def test_reference_soft_path_is_differentiable(generator):
    frame, card = _build(generator, n_pixels=128)
    tpl = card.segment(JOINT_INDEX["r_elbow"] - 1).subset(torch.arange(6))
    image = torch.nn.functional.avg_pool2d(frame.permute(2, 0, 1).double()[None] / 255, 5,
                                           stride=1, padding=2)[0]
    uv0 = card.uv_px[JOINT_INDEX["r_elbow"] - 1, :6][None] + 0.3
    uv0 = uv0.clone().requires_grad_(True)

    def f(uv):
        return score_candidates_reference(image, uv, tpl, soft=True).bhattacharyya

    assert torch.autograd.gradcheck(f, (uv0,), atol=1e-5)


def test_non_finite_poses_score_zero(generator):
    frame, card = _build(generator)
    tpl = card.segment(JOINT_INDEX["r_knee"] - 1)
    maps = prepare_frame(quantize_colors(frame))
    rot = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
    rot[1, 0, 0] = math.nan
    origin = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0], [math.inf, 0.0, 2.0]],
                          dtype=torch.float64)
    sc = score_poses(maps, tpl, rot, origin, F_PX, C_PX)
    assert sc.coverage[0] == 1 and torch.all(sc.coverage[1:] == 0)
    assert torch.all(sc.bhattacharyya[1:] == 0)


def test_tiles_and_executor_match_one_batch(generator):
    from concurrent.futures import ThreadPoolExecutor
    frame, card = _build(generator)
    joints = _joints()
    r = JOINT_INDEX["l_elbow"] - 1
    rot, origin = _random_poses(generator, 37, joints, r)
    tpl = card.segment(r)
    maps = prepare_frame(quantize_colors(frame))
    whole = score_poses(maps, tpl, rot, origin, F_PX, C_PX, tile=0)
    with ThreadPoolExecutor(2) as pool:
        tiled = score_poses(maps, tpl, rot, origin, F_PX, C_PX, tile=8, executor=pool)
    for f in ("bhattacharyya", "agreement", "coverage", "foreground"):
        torch.testing.assert_close(getattr(whole, f), getattr(tiled, f))


def test_a_template_group_scores_as_one_call_per_template(generator):
    """Two segments in one call, each block against its own template and its own depth map,
    equal one call per segment with that segment's map (tiled or not)."""
    frame, card = _build(generator)
    joints = _joints()
    segs = (JOINT_INDEX["r_elbow"] - 1, JOINT_INDEX["l_elbow"] - 1)
    poses = [_random_poses(generator, 21, joints, r) for r in segs]
    bins = quantize_colors(frame)
    # Different occluders per group: group 0 sees a near blocker over the left half.
    near = torch.full((H, W), math.inf, dtype=torch.float64)
    near[:, : W // 2] = 0.5
    depths = [prepare_frame(bins, depth_buffer=near).depth,
              prepare_frame(bins, depth_buffer=torch.full((H, W), math.inf)).depth]
    maps = prepare_frame(bins, depth_buffer=near)
    grouped = replace(maps, depth=torch.cat(depths))
    group = TemplateGroup(tuple(card.segment(r) for r in segs))
    rot = torch.cat([p[0] for p in poses])
    origin = torch.cat([p[1] for p in poses])
    for tile in (0, 8):
        together = score_poses(grouped, group, rot, origin, F_PX, C_PX, tile=tile)
        for g, r in enumerate(segs):
            alone = score_poses(replace(maps, depth=depths[g]), card.segment(r), *poses[g],
                                F_PX, C_PX)
            for f in ("bhattacharyya", "agreement", "coverage", "foreground"):
                torch.testing.assert_close(getattr(together, f)[g * 21:(g + 1) * 21],
                                           getattr(alone, f))
    # The blocker hides part of group 0 only.
    assert together.coverage[:21].mean() < together.coverage[21:].mean()
    with pytest.raises(UserError, match="equal blocks"):
        score_poses(grouped, group, rot[:-1], origin[:-1], F_PX, C_PX)


def test_edge_pairs_tell_a_too_small_template_from_a_fitting_one():
    """A uniform bar on a plain background: the bar's template at the right scale and at half
    its size (the body twice as far) match its colours equally, but only the fitting one's
    edge pairs straddle the bar's outline; on a checkerboard none do. The edge share equals a
    by-hand lookup of the pairs."""
    from torchtrack.cardboard import EDGE_PAIRS, deform_template as deform

    frame = torch.full((H, W, 3), 40, dtype=torch.uint8)
    frame[..., 2] = 200
    left_thigh = JOINT_INDEX["l_knee"] - 1
    (x0, y0), (_, y1) = REST_UV["l_hip"], REST_UV["l_knee"]
    frame[y0 - 6:y1 + 7, x0 - 4:x0 + 5] = torch.tensor([30, 180, 60], dtype=torch.uint8)
    # Clutter: a checkerboard of two other colours, 2 px squares.
    yy, xx = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    board = (((yy // 2) + (xx // 2)) % 2 == 0) & (xx >= 115) & (yy < 70)
    frame[board] = torch.tensor([220, 220, 220], dtype=torch.uint8)
    frame[~board & (xx >= 115) & (yy < 70)] = torch.tensor([0, 0, 0], dtype=torch.uint8)
    widths = torch.full((S,), 9.0, dtype=torch.float64)
    card = build_cardboard(frame, _joints(), widths, SCALE, n_pixels=128)
    tpl = card.segment(left_thigh)
    assert tpl.edge_h.shape == (4, 4 * EDGE_PAIRS)
    bins = quantize_colors(frame)
    maps = prepare_frame(bins)
    rot = card.rest_rotation[left_thigh][None].expand(3, 3, 3)
    hip = torch.tensor(REST_UV["l_hip"], dtype=torch.float64)
    origin = torch.stack([_origin(hip), _origin(hip, z=2 * SCALE * F_PX),
                          _origin(torch.tensor([135.0, 20.0], dtype=torch.float64))])
    sc = score_poses(maps, tpl, rot, origin, F_PX, C_PX)
    assert sc.bhattacharyya[:2].tolist() == pytest.approx([1.0, 1.0], abs=1e-6)
    # Fitting: every pair straddles the outline; too small: none; on the clutter, whose
    # colours change everywhere but never from the bar's colour: none either.
    assert sc.edge.tolist() == pytest.approx([1.0, 0.0, 0.0])
    # By hand: the pairs' nearest pixels, the inner one of the part's colours, the outer not.
    uv, _ = deform(tpl.edge_h[:3].T, rot, origin, F_PX, C_PX)
    pix = torch.floor(uv + 0.5).long()
    got = bins[pix[..., 1], pix[..., 0]]                           # (3, 2 E)
    half = got.shape[1] // 2
    part = tpl.part_bins[got]
    expect = (part[:, :half] & ~part[:, half:]).double().mean(1)
    torch.testing.assert_close(sc.edge, expect)
    # Templates without edge points give no edge score.
    assert score_poses(maps, replace(tpl, edge_h=None), rot, origin, F_PX, C_PX).edge is None
