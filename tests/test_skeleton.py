"""Skeleton kinematics against independent references: scipy rotations, a per-joint loop,
pytorch-kinematics built from skeleton_urdf, closed-form rest pose, IK/FK round trips."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchtrack.errors import UserError
from torchtrack.skeleton import (
    ANKLE_HEIGHT_FRACTION, BONE_FRACTIONS, JOINT_INDEX, JOINTS, PARENTS, REST_AXIS, REST_SIGN, J,
    S, SEGMENTS, FKResult, SkeletonFK, bone_lengths_from_annotation, euler_to_matrix,
    forward_kinematics, inverse_kinematics, segment_ik, skeleton_urdf)

F64 = torch.float64


def no_twist_angles(shape, generator, dtype=F64):
    """Random no-twist angles: z in (-3, 3), the other free angle in (-1.4, 1.4)."""
    z = (torch.rand(*shape, S, generator=generator, dtype=F64) * 2 - 1) * 3.0
    t = (torch.rand(*shape, S, generator=generator, dtype=F64) * 2 - 1) * 1.4
    along_y = torch.tensor(REST_AXIS) == 1
    zero = torch.zeros_like(t)
    angles = torch.stack([z, torch.where(along_y, zero, t), torch.where(along_y, t, zero)], -1)
    return angles.to(dtype)


def random_rotations(n, generator):
    q = torch.randn(n, 4, generator=generator, dtype=F64).numpy()
    return torch.from_numpy(Rotation.from_quat(q).as_matrix())


def lengths_m(height=1.7, dtype=F64):
    return torch.tensor(BONE_FRACTIONS, dtype=dtype) * height


def loop_fk(angles, lengths, root_pos, root_rot):
    """Plain reference: per batch element, per joint, scipy for the local rotations."""
    angles = angles.double().numpy()
    lengths = np.broadcast_to(lengths.double().numpy(), angles.shape[:2])
    out = np.zeros((angles.shape[0], J, 3))
    rots = np.zeros((angles.shape[0], J, 3, 3))
    for b in range(angles.shape[0]):
        rots[b, 0], out[b, 0] = root_rot[b].numpy(), root_pos[b].numpy()
        for j in range(1, J):
            s, p = j - 1, PARENTS[j]
            r_local = Rotation.from_euler("ZYX", angles[b, s]).as_matrix()  # intrinsic z, y, x
            rest = np.zeros(3)
            rest[REST_AXIS[s]] = REST_SIGN[s] * lengths[b, s]
            rots[b, j] = rots[b, p] @ r_local
            out[b, j] = out[b, p] + rots[b, j] @ rest
    return out, rots


def test_euler_to_matrix_matches_scipy(generator):
    angles = (torch.rand(50, 3, generator=generator, dtype=F64) * 2 - 1) * 3.1
    ref = Rotation.from_euler("ZYX", angles.numpy()).as_matrix()
    np.testing.assert_allclose(euler_to_matrix(angles).numpy(), ref, atol=1e-12)
    assert euler_to_matrix(angles.reshape(5, 10, 3)).shape == (5, 10, 3, 3)


def test_segment_ik_formulas_round_trip(generator):
    n = 200
    for axis in (0, 1):
        for sign in (-1, 1):
            angles = no_twist_angles((n,), generator)[:, 0]
            if axis == 0:  # no-twist angles for an x segment: (a, b, 0)
                angles = torch.stack([angles[:, 0], angles[:, 2], torch.zeros(n, dtype=F64)], -1)
            rest = torch.zeros(3, dtype=F64)
            rest[axis] = sign * 0.37
            bone = euler_to_matrix(angles) @ rest
            got, r_local = segment_ik(bone, axis, sign)
            torch.testing.assert_close(got, angles, atol=1e-10, rtol=0)
            torch.testing.assert_close(r_local @ rest, bone, atol=1e-12, rtol=0)


def test_segment_ik_hand_checked_directions():
    """y-down axes: a forearm (rest +y) pointing toward image left (-x) is a +90 deg z turn."""
    ang, _ = segment_ik(torch.tensor([-1.0, 0.0, 0.0], dtype=F64), 1, 1)
    torch.testing.assert_close(ang, torch.tensor([np.pi / 2, 0, 0], dtype=F64))
    # A forearm pointing at the camera (-z) is x = -90 deg.
    ang, _ = segment_ik(torch.tensor([0.0, 0.0, -1.0], dtype=F64), 1, 1)
    torch.testing.assert_close(ang, torch.tensor([0, 0, -np.pi / 2], dtype=F64))


def test_segment_ik_all_segments_in_one_call(generator):
    angles = no_twist_angles((30,), generator)  # (30, S, 3)
    rest = torch.zeros(S, 3, dtype=F64)
    rest[torch.arange(S), torch.tensor(REST_AXIS)] = torch.tensor(REST_SIGN, dtype=F64)
    bone = (euler_to_matrix(angles) @ rest[..., None])[..., 0] * 0.5
    got, _ = segment_ik(bone, torch.tensor(REST_AXIS), torch.tensor(REST_SIGN))
    torch.testing.assert_close(got, angles, atol=1e-10, rtol=0)


def test_segment_ik_one_axis_signs_per_row(generator):
    """One rest axis with a sign per row (a left / right pair in one call): the fast path
    equals the general one element for element."""
    bone = torch.randn(2, 5, 3, generator=generator, dtype=F64)
    sign = torch.tensor([-1.0, 1.0], dtype=F64).view(2, 1)
    for axis in (0, 1):
        fast, r_fast = segment_ik(bone, axis, sign)
        ref, r_ref = segment_ik(bone, torch.full((2, 5), axis), sign.expand(2, 5))
        torch.testing.assert_close(fast, ref, atol=1e-12, rtol=0)
        torch.testing.assert_close(r_fast, r_ref, atol=1e-12, rtol=0)


def test_rest_pose_closed_form(device, dtype):
    lengths = lengths_m(dtype=dtype).to(device)
    root = torch.tensor([[0.1, -0.2, 3.0]], dtype=dtype, device=device)
    res = forward_kinematics(torch.zeros(1, S, 3, dtype=dtype, device=device), lengths, root)
    assert isinstance(res, FKResult)
    for s, seg in enumerate(SEGMENTS):
        expected = torch.zeros(3, dtype=dtype, device=device)
        expected[REST_AXIS[s]] = REST_SIGN[s] * lengths[s]
        got = res.joints[0, s + 1] - res.joints[0, PARENTS[s + 1]]
        torch.testing.assert_close(got, expected, msg=seg)
    eye = torch.eye(3, dtype=dtype, device=device).expand(1, J, 3, 3)
    torch.testing.assert_close(res.rotations, eye)
    # Winter's proportions: head top 1.0 H above the floor, ankles 0.039 H.
    body = res.joints[0, JOINT_INDEX["r_ankle"], 1] - res.joints[0, JOINT_INDEX["head"], 1]
    torch.testing.assert_close(float(body), 1.7 * (1 - ANKLE_HEIGHT_FRACTION), atol=2e-3, rtol=0)


def test_fk_matches_loop_reference(generator):
    b = 16
    angles = (torch.rand(b, S, 3, generator=generator, dtype=F64) * 2 - 1) * 3  # with twist too
    lengths = lengths_m() * (0.8 + 0.4 * torch.rand(b, S, generator=generator, dtype=F64))
    root_pos = torch.randn(b, 3, generator=generator, dtype=F64)
    root_rot = random_rotations(b, generator)
    res = forward_kinematics(angles, lengths, root_pos, root_rot)
    ref_joints, ref_rots = loop_fk(angles, lengths, root_pos, root_rot)
    np.testing.assert_allclose(res.joints.numpy(), ref_joints, atol=1e-12)
    np.testing.assert_allclose(res.rotations.numpy(), ref_rots, atol=1e-12)


def test_fk_matches_pytorch_kinematics(generator):
    pk = pytest.importorskip("pytorch_kinematics")
    b = 32
    lengths = lengths_m(1.83)
    angles = (torch.rand(b, S, 3, generator=generator, dtype=F64) * 2 - 1) * 3
    root_pos = torch.randn(b, 3, generator=generator, dtype=F64)
    root_rot = random_rotations(b, generator)
    chain = pk.build_chain_from_urdf(skeleton_urdf(lengths)).to(dtype=F64)
    names = chain.get_joint_parameter_names()
    assert len(names) == 3 * S
    # Map our (segment, z/y/x) angles to the chain's joint-value order explicitly.
    column = torch.tensor([[names.index(f"{seg}_{ax}") for ax in "zyx"] for seg in SEGMENTS])
    th = torch.zeros(b, 3 * S, dtype=F64)
    th[:, column.flatten()] = angles.reshape(b, 3 * S)
    frames = chain.forward_kinematics(th)
    mats = torch.stack([frames[name].get_matrix() for name in JOINTS], 1)  # (b, J, 4, 4)
    joints_pk = (root_rot[:, None] @ mats[..., :3, 3:])[..., 0] + root_pos[:, None]
    rots_pk = root_rot[:, None] @ mats[..., :3, :3]
    res = SkeletonFK().double()(angles, lengths, root_pos, root_rot)
    assert float((res.joints - joints_pk).abs().max()) < 1e-5
    assert float((res.rotations - rots_pk).abs().max()) < 1e-5


def test_ik_of_fk_returns_angles(device, generator):
    b = 64
    angles = no_twist_angles((b,), generator)
    lengths = lengths_m()
    root_pos = torch.randn(b, 3, generator=generator, dtype=F64)
    root_rot = random_rotations(b, generator)
    module = SkeletonFK().to(device)
    args = [t.to(device) for t in (angles, lengths, root_pos, root_rot)]
    res = module(*args)
    got = module.inverse(res.joints, args[3])
    torch.testing.assert_close(got.cpu(), angles, atol=1e-9, rtol=0)
    torch.testing.assert_close(inverse_kinematics(res.joints, args[3]).cpu(), angles,
                               atol=1e-9, rtol=0)
    # FK of IK of arbitrary joints keeps every bone's direction (lengths from the joints).
    joints = torch.randn(b, J, 3, generator=generator, dtype=F64)
    bones = joints[:, 1:] - joints[:, list(PARENTS[1:])]
    refit = forward_kinematics(inverse_kinematics(joints), bones.norm(dim=-1), joints[:, 0])
    torch.testing.assert_close(refit.joints, joints, atol=1e-9, rtol=0)


def test_fk_batch_shapes_and_float32(device):
    angles = torch.zeros(4, 5, S, 3, device=device)
    res = SkeletonFK().to(device)(angles, lengths_m(dtype=torch.float32).to(device),
                                  torch.zeros(4, 5, 3, device=device))
    assert res.joints.shape == (4, 5, J, 3) and res.rotations.shape == (4, 5, J, 3, 3)
    assert res.joints.dtype == torch.float32 and res.joints.device.type == device.type


def test_fk_gradcheck():
    angles = torch.randn(2, S, 3, dtype=F64, requires_grad=True)
    lengths = lengths_m().requires_grad_(True)
    root = torch.randn(2, 3, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, l, r: forward_kinematics(a, l, r).joints,
                                    (angles, lengths, root))


def test_module_buffers():
    m = SkeletonFK()
    assert set(m.state_dict()) == {"rest_dirs"}
    assert m.parents.tolist() == list(PARENTS)


def test_bone_lengths_from_annotation():
    """An upright rest pose drawn at 200 px per metre gives back the lengths it was drawn with."""
    height = 1.8
    lengths = lengths_m(height)
    rest = forward_kinematics(torch.zeros(1, S, 3, dtype=F64), lengths, torch.zeros(1, 3, dtype=F64))
    uv = rest.joints[0, :, :2] * 200.0 + torch.tensor([320.0, 240.0], dtype=F64)
    got, scale = bone_lengths_from_annotation(uv.numpy(), height)
    body_px = float(uv[JOINT_INDEX["r_ankle"], 1] - uv[JOINT_INDEX["head"], 1])
    assert float(scale) == pytest.approx(height * (1 - ANKLE_HEIGHT_FRACTION) / body_px)
    torch.testing.assert_close(got, lengths * (1 - ANKLE_HEIGHT_FRACTION) / (
        body_px / 200.0 / height), atol=1e-12, rtol=0)
    # Winter's table puts the ankle height where the bone chain ends, to within 1 mm per metre.
    torch.testing.assert_close(got, lengths, atol=2e-3, rtol=0)


def test_bone_lengths_zero_length_bone_named():
    uv = torch.arange(J * 2, dtype=F64).reshape(J, 2) * 10
    uv[JOINT_INDEX["l_knee"]] = uv[JOINT_INDEX["l_hip"]]
    with pytest.raises(UserError, match="l_knee"):
        bone_lengths_from_annotation(uv, 1.7)
    with pytest.raises(UserError, match="height_m"):
        bone_lengths_from_annotation(torch.rand(J, 2) * 100, -1.0)


def test_bad_shapes_name_the_dimension():
    with pytest.raises(UserError, match="dimension 1 is 14, expected 15"):
        forward_kinematics(torch.zeros(2, 14, 3), torch.ones(15), torch.zeros(2, 3))
    with pytest.raises(UserError, match="root_pos"):
        forward_kinematics(torch.zeros(2, 15, 3), torch.ones(15), torch.zeros(2, 2))
    with pytest.raises(UserError, match="joints"):
        inverse_kinematics(torch.zeros(2, 15, 3))
    with pytest.raises(UserError, match="axis"):
        segment_ik(torch.ones(3), 2, 1)
    with pytest.raises(UserError, match="broadcast"):
        forward_kinematics(torch.zeros(2, 15, 3), torch.ones(15), torch.zeros(3, 3))
