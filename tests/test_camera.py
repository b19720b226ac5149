"""Camera against independent references: OpenCV's projectPoints, an exact pinhole camera for the
depth solver and the calibration, numpy's polynomial roots, gradcheck in float64."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from torchtrack.camera import (
    DEFAULT_HFOV_DEG, ScaledOrthoCamera, calibrate_k, focal_from_fov, project, solve_child_depth,
    unproject)
from torchtrack.errors import UserError

F64 = torch.float64


def random_bones(n, generator, dtype=F64):
    """Parents in front of the camera and children one bone length away in random directions."""
    parent = torch.rand(n, 3, generator=generator, dtype=F64) * torch.tensor([2.0, 2.0, 4.0],
                                                                             dtype=F64)
    parent = parent + torch.tensor([-1.0, -1.0, 2.0], dtype=F64)
    direction = torch.randn(n, 3, generator=generator, dtype=F64)
    length = 0.1 + 0.4 * torch.rand(n, generator=generator, dtype=F64)
    child = parent + length[:, None] * direction / direction.norm(dim=-1, keepdim=True)
    return parent.to(dtype), child.to(dtype), length.to(dtype)


def test_project_matches_opencv_and_unproject_inverts(generator):
    pts = torch.rand(40, 3, generator=generator, dtype=F64) + torch.tensor([-0.5, -0.5, 1.5],
                                                                           dtype=F64)
    f, c = 812.5, torch.tensor([319.5, 239.5], dtype=F64)
    uv = project(pts, f, c)
    cam = np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1]], dtype=np.float64)
    ref, _ = cv2.projectPoints(pts.numpy(), np.zeros(3), np.zeros(3), cam, None)
    np.testing.assert_allclose(uv.numpy(), ref[:, 0], atol=1e-9)
    torch.testing.assert_close(unproject(uv, pts[:, 2], f, c), pts)
    assert project(pts.reshape(4, 10, 3), f, c).shape == (4, 10, 2)


def test_depth_solver_recovers_pinhole_depth(device, generator):
    n = 5000
    parent, child, length = random_bones(n, generator)
    focal = 500.0 + 1000.0 * torch.rand(n, generator=generator, dtype=F64)
    uv_parent = focal[:, None] * parent[:, :2] / parent[:, 2:]  # centred pixels
    uv_child = focal[:, None] * child[:, :2] / child[:, 2:]
    s_parent = parent[:, 2] / focal
    args = [t.to(device) for t in (uv_parent, s_parent, uv_child, length, 1.0 / focal)]
    dz, feasible = solve_child_depth(*args)
    assert dz.shape == (n, 2) and feasible.shape == (n,) and bool(feasible.all())
    true_dz = (child[:, 2] - parent[:, 2]).to(device)
    err = (dz - true_dz[:, None]).abs().min(dim=-1).values
    assert float(err.max()) < 1e-6
    assert bool((dz[:, 0] <= dz[:, 1]).all())  # [nearer, farther]


def test_depth_solver_matches_numpy_roots_and_vertex(generator):
    """Slow reference: the quadratic written out per point and solved by np.roots."""
    n = 60
    uv_parent = torch.randn(n, 2, generator=generator, dtype=F64) * 100
    uv_child = uv_parent + torch.randn(n, 2, generator=generator, dtype=F64) * 60
    s_parent = torch.full((n,), 0.004, dtype=F64)
    length, k = 0.25, 1.0 / 700.0
    dz, feasible = solve_child_depth(uv_parent, s_parent, uv_child, length, k)
    assert 0 < int(feasible.sum()) < n  # the set mixes feasible and infeasible candidates
    for i in range(n):
        (ui, vi), (uj, vj), si = uv_parent[i].tolist(), uv_child[i].tolist(), 0.004
        # (si ui - (si + k z) uj)^2 + (si vi - (si + k z) vj)^2 + z^2 - L^2, as a polynomial in z.
        pu = np.polynomial.Polynomial([si * ui - si * uj, -k * uj])
        pv = np.polynomial.Polynomial([si * vi - si * vj, -k * vj])
        poly = pu ** 2 + pv ** 2 + np.polynomial.Polynomial([-length ** 2, 0, 1])
        roots = np.roots(poly.coef[::-1])
        if np.all(np.isreal(roots)):
            assert bool(feasible[i])
            np.testing.assert_allclose(dz[i].numpy(), np.sort(roots.real), atol=1e-9)
        else:
            assert not bool(feasible[i])
            vertex = -poly.coef[1] / (2 * poly.coef[2])
            np.testing.assert_allclose(dz[i].numpy(), [vertex, vertex], atol=1e-12)


def test_depth_solver_broadcasts(generator):
    uv_parent = torch.zeros(2)
    uv_child = torch.randn(7, 5, 2, generator=generator) * 20
    dz, feasible = solve_child_depth(uv_parent, torch.tensor(0.005), uv_child, 0.3,
                                     torch.tensor(1 / 800))
    assert dz.shape == (7, 5, 2) and feasible.shape == (7, 5) and dz.dtype == torch.float32


def test_depth_solver_gradcheck_and_finite_gradients(generator):
    n = 8
    uv_parent = (torch.randn(n, 2, generator=generator, dtype=F64) * 50).requires_grad_()
    uv_child = (uv_parent.detach() + torch.randn(n, 2, generator=generator, dtype=F64) * 40
                ).requires_grad_()
    s_parent = torch.full((n,), 0.004, dtype=F64, requires_grad=True)
    length = torch.full((n,), 0.2, dtype=F64, requires_grad=True)
    k = torch.tensor(1 / 600, dtype=F64, requires_grad=True)
    inputs = (uv_parent, s_parent, uv_child, length, k)
    _, feasible = solve_child_depth(*inputs)
    assert 0 < int(feasible.sum()) < n
    assert torch.autograd.gradcheck(lambda *x: solve_child_depth(*x)[0], inputs)
    # Tangent and far-infeasible candidates still give finite gradients.
    uv_c = torch.tensor([[0.0, 50.0], [0.0, 5000.0]], dtype=F64, requires_grad=True)
    dz, _ = solve_child_depth(torch.zeros(2, 2, dtype=F64), torch.tensor(0.004, dtype=F64), uv_c,
                              torch.tensor([0.2, 0.2], dtype=F64), 0.0)
    dz.sum().backward()
    assert bool(torch.isfinite(uv_c.grad).all())


def calibration_pose(focal, upper=(-0.1, 0.15, -0.2)):
    """Neck -> r_shoulder and r_elbow -> r_wrist parallel to the image plane; upper arm not."""
    neck = torch.tensor([0.05, -0.35, 3.2], dtype=F64)
    shoulder = neck + torch.tensor([-0.2, 0.02, 0.0], dtype=F64)
    upper = torch.tensor(upper, dtype=F64)
    upper = 0.31 * upper / upper.norm()
    elbow = shoulder + upper
    wrist = elbow + torch.tensor([0.15, 0.18, 0.0], dtype=F64)
    pts = torch.stack([neck, shoulder, elbow, wrist])
    uv = focal * pts[:, :2] / pts[:, 2:]  # centred pixels
    lengths = (pts[1:] - pts[:-1]).norm(dim=-1)
    return uv, lengths


def test_calibration_recovers_focal():
    for focal in (450.0, 800.0, 2000.0):
        uv, (l_ab, l_bc, l_cd) = calibration_pose(focal)
        k = calibrate_k(*uv, l_ab, l_bc, l_cd)
        assert k.dim() == 0
        assert 1.0 / float(k) == pytest.approx(focal, rel=1e-2)


def test_calibration_degenerate_cases():
    uv, (l_ab, l_bc, l_cd) = calibration_pose(800.0)
    with pytest.raises(UserError, match="upper arm"):  # image upper arm longer than possible
        calibrate_k(*uv, l_ab, 0.5 * l_bc, l_cd)
    flat, flat_lengths = calibration_pose(800.0, upper=(-0.1, 0.15, 0.0))
    with pytest.raises(UserError, match="parallel"):  # the whole arm in the image plane
        calibrate_k(*flat, *flat_lengths)
    with pytest.raises(UserError, match="longer than one pixel"):
        calibrate_k(uv[0], uv[0], uv[2], uv[3], l_ab, l_bc, l_cd)
    with pytest.raises(UserError, match="L_bc"):
        calibrate_k(*uv, l_ab, 0.0, l_cd)
    with pytest.raises(UserError, match="dimension 0 is 3"):
        calibrate_k(torch.zeros(3, dtype=F64), *uv[1:], l_ab, l_bc, l_cd)


def test_focal_from_fov():
    assert DEFAULT_HFOV_DEG == 60.0
    assert focal_from_fov(60.0, 640) == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    assert focal_from_fov(90.0, 1000) == pytest.approx(500.0)
    with pytest.raises(UserError, match="field of view"):
        focal_from_fov(180.0, 640)


def test_camera_module(device, dtype, generator):
    cam = ScaledOrthoCamera.for_image(640, 480, focal_px=700.0).to(device=device, dtype=dtype)
    torch.testing.assert_close(cam.principal_px, torch.tensor([319.5, 239.5], device=device,
                                                              dtype=dtype))
    assert set(cam.state_dict()) == {"focal_px", "principal_px"}
    torch.testing.assert_close(cam.k, torch.tensor(1 / 700, device=device, dtype=dtype))
    parent, child, length = random_bones(50, generator, dtype)
    parent, child, length = parent.to(device), child.to(device), length.to(device)
    uv_p, uv_c = cam.project(parent), cam(child)
    torch.testing.assert_close(cam.unproject(uv_p, parent[:, 2]), parent)
    dz, feasible = cam.child_depth(uv_p, cam.scale(parent[:, 2]), uv_c, length)
    ref_dz, ref_feasible = solve_child_depth(uv_p - cam.principal_px, parent[:, 2] / 700.0,
                                             uv_c - cam.principal_px, length, 1 / 700.0)
    torch.testing.assert_close(dz, ref_dz)
    assert dz.dtype == dtype and dz.device.type == device.type
    if dtype == F64:
        err = (dz - (child[:, 2] - parent[:, 2])[:, None]).abs().min(dim=-1).values
        assert float(err.max()) < 1e-6
    default = ScaledOrthoCamera.for_image(640, 480)
    assert float(default.focal_px) == pytest.approx(focal_from_fov(DEFAULT_HFOV_DEG, 640))


def test_bad_inputs_name_the_dimension():
    with pytest.raises(UserError, match="points_cam .*dimension 1 is 2, expected 3"):
        project(torch.zeros(4, 2), 800.0, torch.zeros(2))
    with pytest.raises(UserError, match="uv_child"):
        solve_child_depth(torch.zeros(4, 2), torch.ones(4), torch.zeros(4, 3), 0.3, 0.001)
    with pytest.raises(UserError, match="focal_px must be positive"):
        ScaledOrthoCamera(0.0, torch.zeros(2))
