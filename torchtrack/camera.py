"""The camera: a pinhole written as a scaled orthographic camera whose scale varies with depth.

Convention (owned here, used everywhere):

* Pixels ``(u, v)``: u right, v down; the centre of the pixel in column i, row j is ``(i, j)``.
  The principal point ``c`` defaults to ``((W - 1) / 2, (H - 1) / 2)``. *Centred* pixels are
  ``(u - cx, v - cy)``; the depth solver and the calibration take centred pixels.
* Camera space: x right, y down, z forward (away from the camera), metres, origin at the centre.
* A point at depth z has scale ``s = z / f`` metres per pixel (f = focal length in pixels), so
  ``x = s (u - cx)``, ``y = s (v - cy)``; a depth change dz changes s by ``k dz`` with ``k = 1 / f``.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .errors import UserError, check_tensor

DEFAULT_HFOV_DEG = 60.0


def project(points_cam: torch.Tensor, focal_px: float | torch.Tensor,
            principal_px: torch.Tensor) -> torch.Tensor:
    """Pinhole projection to pixels.

    Args:
        points_cam: ``(*, 3)`` camera space, metres, z > 0.
        focal_px: focal length in pixels, a float or a tensor broadcasting with ``(*,)``.
        principal_px: ``(2,)`` or ``(*, 2)`` pixels.

    Returns:
        ``(*, 2)`` pixels ``(u, v)``.
    """
    check_tensor(points_cam, "points_cam", ["*", 3], finite=False)
    focal = torch.as_tensor(focal_px, dtype=points_cam.dtype, device=points_cam.device)
    principal = torch.as_tensor(principal_px, dtype=points_cam.dtype, device=points_cam.device)
    return focal[..., None] * points_cam[..., :2] / points_cam[..., 2:] + principal


def unproject(uv_px: torch.Tensor, z: torch.Tensor, focal_px: float | torch.Tensor,
              principal_px: torch.Tensor) -> torch.Tensor:
    """Camera-space points at depth ``z`` that project to ``uv_px``.

    Args:
        uv_px: ``(*, 2)`` pixels.
        z: ``(*,)`` depths, metres.
        focal_px: focal length in pixels, a float or a tensor broadcasting with ``(*,)``.
        principal_px: ``(2,)`` or ``(*, 2)`` pixels.

    Returns:
        ``(*, 3)`` camera space, metres.
    """
    check_tensor(uv_px, "uv_px", ["*", 2], finite=False)
    z = torch.as_tensor(z, dtype=uv_px.dtype, device=uv_px.device)
    focal = torch.as_tensor(focal_px, dtype=uv_px.dtype, device=uv_px.device)
    principal = torch.as_tensor(principal_px, dtype=uv_px.dtype, device=uv_px.device)
    xy = (uv_px - principal) * (z / focal)[..., None]
    return torch.cat([xy, z[..., None].expand(xy.shape[:-1] + (1,))], -1)


def solve_child_depth(uv_parent: torch.Tensor, s_parent: torch.Tensor, uv_child: torch.Tensor,
                      bone_length: float | torch.Tensor, k: float | torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth of a child joint relative to its parent from the bone length (ALGORITHM.md eq. 3).

    Solves ``(s_i u_i - (s_i + k z) u_j)^2 + (s_i v_i - (s_i + k z) v_j)^2 + z^2 = L^2`` for
    ``z = z_child - z_parent``, i.e. ``A z^2 + B z + C = 0`` with ``a = s_i (u_i - u_j)``,
    ``b = s_i (v_i - v_j)``, ``A = k^2 (u_j^2 + v_j^2) + 1``, ``B = -2 k (a u_j + b v_j)``,
    ``C = a^2 + b^2 - L^2``. All inputs broadcast; candidates are just a batch dimension.

    Args:
        uv_parent: ``(*, 2)`` parent joint, centred pixels.
        s_parent: ``(*,)`` parent scale, metres per pixel.
        uv_child: ``(*, 2)`` child candidate, centred pixels.
        bone_length: ``(*,)`` or a scalar, metres.
        k: ``1 / f`` (per pixel), a scalar or a tensor broadcasting with ``(*,)``.

    Returns:
        ``(dz, feasible)``: ``(*, 2)`` the two roots ``[nearer, farther]`` (metres) and ``(*,)``
        bool, False where the candidate is longer on the image than the bone can be; there both
        roots are the vertex ``-B / 2A``. Gradients are finite everywhere.
    """
    check_tensor(uv_parent, "uv_parent", ["*", 2], finite=False)
    check_tensor(uv_child, "uv_child", ["*", 2], finite=False)
    like = dict(dtype=uv_child.dtype, device=uv_child.device)
    s_parent = torch.as_tensor(s_parent, **like)
    length = torch.as_tensor(bone_length, **like)
    k = torch.as_tensor(k, **like)
    uj, vj = uv_child.unbind(-1)
    a = s_parent * (uv_parent[..., 0] - uj)
    b = s_parent * (uv_parent[..., 1] - vj)
    quad_a = k * k * (uj * uj + vj * vj) + 1.0
    quad_b = -2.0 * k * (a * uj + b * vj)
    quad_c = a * a + b * b - length * length
    disc = quad_b * quad_b - 4.0 * quad_a * quad_c
    feasible = disc >= 0
    # Double where: sqrt only ever sees positive values, so no inf/NaN gradient at disc <= 0.
    positive = disc > 0
    root = torch.where(positive, torch.sqrt(torch.where(positive, disc, torch.ones_like(disc))),
                       torch.zeros_like(disc))
    dz = torch.stack([-quad_b - root, -quad_b + root], -1) / (2.0 * quad_a)[..., None]
    return dz, feasible


def calibrate_k(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, d: torch.Tensor,
                L_ab: float | torch.Tensor, L_bc: float | torch.Tensor,
                L_cd: float | torch.Tensor) -> torch.Tensor:
    """``k = 1 / f`` from three chained segments a-b, b-c, c-d (ALGORITHM.md eq. 2).

    a-b and c-d must be parallel to the image plane (the paper: neck -> r_shoulder and
    r_elbow -> r_wrist) and b-c must not be. Then ``s_ab = L_ab / |ab|``, ``s_cd = L_cd / |cd|``,
    ``dz^2 = L_bc^2 - (s_cd c_u - s_ab b_u)^2 - (s_cd c_v - s_ab b_v)^2`` and
    ``k = |s_cd - s_ab| / |dz|``.

    Args:
        a, b, c, d: ``(2,)`` joints, centred pixels.
        L_ab, L_bc, L_cd: segment lengths, metres.

    Returns:
        ``k`` as a 0-d tensor (per pixel).
    """
    for name, p in (("a", a), ("b", b), ("c", c), ("d", d)):
        check_tensor(p, name, [2])
    like = dict(dtype=a.dtype, device=a.device)
    l_ab, l_bc, l_cd = (torch.as_tensor(v, **like) for v in (L_ab, L_bc, L_cd))
    for name, v in (("L_ab", l_ab), ("L_bc", l_bc), ("L_cd", l_cd)):
        if not (bool(torch.isfinite(v)) and float(v) > 0):
            raise UserError(f"calibration needs a positive length {name}, got {float(v)}")
    len_ab = torch.linalg.vector_norm(b - a)
    len_cd = torch.linalg.vector_norm(d - c)
    if float(len_ab) < 1.0 or float(len_cd) < 1.0:
        raise UserError("calibration frame: the shoulder (neck -> r_shoulder) and the forearm "
                        "(r_elbow -> r_wrist) must both be visible, longer than one pixel")
    s_ab, s_cd = l_ab / len_ab, l_cd / len_cd
    planar2 = (s_cd * c - s_ab * b).square().sum()
    dz2 = l_bc * l_bc - planar2
    if float(dz2) <= (1e-3 * float(l_bc)) ** 2:
        raise UserError("calibration frame: the upper arm (r_shoulder -> r_elbow) looks parallel "
                        "to the image plane or longer than it can be; pick a frame where it "
                        "points towards or away from the camera, or give focal_px")
    k = (s_cd - s_ab).abs() / torch.sqrt(dz2)
    if not float(k) > 0:
        raise UserError("calibration frame: the shoulder and the forearm appear at the same "
                        "scale, so no focal length follows; pick another frame or give focal_px")
    return k


def focal_from_fov(fov_deg: float, width_px: float) -> float:
    """Focal length in pixels from the horizontal field of view: ``(W / 2) / tan(fov / 2)``."""
    if not (math.isfinite(fov_deg) and 0 < fov_deg < 180):
        raise UserError(f"the field of view must be between 0 and 180 degrees, got {fov_deg}")
    if not (math.isfinite(width_px) and width_px > 0):
        raise UserError(f"the image width must be positive, got {width_px}")
    return 0.5 * width_px / math.tan(math.radians(fov_deg) / 2)


def _float_tensor(x: object) -> torch.Tensor:
    """A floating tensor keeps its dtype and device; anything else gets the default dtype."""
    if isinstance(x, torch.Tensor) and x.is_floating_point():
        return x.detach().clone()
    return torch.as_tensor(x, dtype=torch.get_default_dtype())


class ScaledOrthoCamera(nn.Module):
    """The pinhole camera of the convention above, as scales: ``s = z / f``, ``k = 1 / f``.

    Buffers: ``focal_px`` (0-d) and ``principal_px`` ``(2,)``. Methods that take pixels
    (``project``, ``unproject``, ``child_depth``) use absolute pixels and centre them here.
    """

    def __init__(self, focal_px: float | torch.Tensor, principal_px: torch.Tensor) -> None:
        super().__init__()
        focal, principal = _float_tensor(focal_px), _float_tensor(principal_px)
        check_tensor(focal, "focal_px", [])
        check_tensor(principal, "principal_px", [2])
        if not float(focal) > 0:
            raise UserError(f"focal_px must be positive, got {float(focal)}")
        self.register_buffer("focal_px", focal)
        self.register_buffer("principal_px", principal)

    @classmethod
    def for_image(cls, width_px: int, height_px: int, focal_px: float | None = None,
                  hfov_deg: float = DEFAULT_HFOV_DEG) -> "ScaledOrthoCamera":
        """Principal point at the image centre; focal from ``focal_px`` or the field of view."""
        focal = focal_from_fov(hfov_deg, width_px) if focal_px is None else focal_px
        return cls(focal, torch.tensor([(width_px - 1) / 2, (height_px - 1) / 2]))

    @property
    def k(self) -> torch.Tensor:
        """``1 / f`` (0-d tensor, per pixel)."""
        return 1.0 / self.focal_px

    def scale(self, z: torch.Tensor) -> torch.Tensor:
        """``(*,)`` depths (metres) -> ``(*,)`` scales ``z / f`` (metres per pixel)."""
        return z / self.focal_px

    def centre(self, uv_px: torch.Tensor) -> torch.Tensor:
        """``(*, 2)`` pixels -> ``(*, 2)`` centred pixels."""
        return uv_px - self.principal_px

    def project(self, points_cam: torch.Tensor) -> torch.Tensor:
        """``(*, 3)`` camera space -> ``(*, 2)`` pixels."""
        return project(points_cam, self.focal_px, self.principal_px)

    def unproject(self, uv_px: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``(*, 2)`` pixels, ``(*,)`` depths -> ``(*, 3)`` camera space."""
        return unproject(uv_px, z, self.focal_px, self.principal_px)

    def child_depth(self, uv_parent_px: torch.Tensor, s_parent: torch.Tensor,
                    uv_child_px: torch.Tensor, bone_length: float | torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`solve_child_depth` on absolute pixels ``(*, 2)``: ``(dz (*, 2), feasible (*,))``."""
        return solve_child_depth(self.centre(uv_parent_px), s_parent, self.centre(uv_child_px),
                                 bone_length, self.k)

    def forward(self, points_cam: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`project`."""
        return self.project(points_cam)
