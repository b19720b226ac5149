"""Colour histograms and the Bhattacharyya coefficient (paper section 2.2, 4).

Colour space (chosen here, used everywhere a colour is binned)
---------------------------------------------------------------
Each colour ``(R, G, B)`` in ``[0, 1]`` becomes three features:

* luminance ``l = (R + G + B) / 3``, cut into ``L_BINS = 4`` coarse bins;
* chromaticity ``r = R / (R + G + B)``, ``g = G / (R + G + B)``, cut into ``C_BINS = 10`` bins
  each. ``r + g <= 1``, so only the ``T = C (C + 1) / 2 = 55`` cells of the lower triangle can
  occur; they are numbered compactly (a cell that rounding pushes past the diagonal is folded
  back onto it), giving ``K = L_BINS * T = 220`` bins.

Why: the tracker compares a segment's first-frame histogram with frames seconds later, under
lighting that drifts and with shading that changes as the limb turns. Chromaticity does not
change when the light only gets brighter or darker (it divides the intensity out), so it carries
the fine bins; luminance still separates black from white clothes, but a coarse cut tolerates
drift. In the dark chromaticity is noise (a ratio of tiny numbers), so it is pulled towards grey
by ``1 - exp(-l / L_DARK)``: black pixels share the grey chroma bin instead of scattering.
``K = 220 < 255`` also lets a per-frame bin map be ``uint8`` with one spare value, ``K``, that
means "not sampled" (outside the frame, claimed, hidden) — see :mod:`torchtrack.cardboard`.

Bin index: ``bin = l_bin * T + tri(r_bin, g_bin)``, ``tri(i, j) = i C - i (i - 1) / 2 + j``.

Convention: histograms are ``(N, K)``, non-negative, normalised to sum 1 (all zero where a
candidate has no weight at all). ``bhattacharyya(h, ref) = sum_k sqrt(h_k ref_k)`` is in
``[0, 1]``, 1 for identical histograms and 0 for disjoint ones.
"""
from __future__ import annotations

import torch
from torch import nn

from .errors import UserError, check_tensor

L_BINS = 4
C_BINS = 10
L_DARK = 0.04   # luminance (0..1) below which chromaticity is pulled to grey
_EPS_CHROMA = 1e-4


def num_bins(l_bins: int = L_BINS, c_bins: int = C_BINS) -> int:
    """Number of histogram bins ``K`` for the given cuts (220 by default)."""
    return l_bins * c_bins * (c_bins + 1) // 2


def _channels(colors: torch.Tensor, order: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    if order == "bgr":
        return colors[..., 2], colors[..., 1], colors[..., 0]
    if order == "rgb":
        return colors[..., 0], colors[..., 1], colors[..., 2]
    raise UserError(f"colour order must be 'bgr' or 'rgb', got {order!r}")


def color_features(colors: torch.Tensor, order: str = "bgr") -> torch.Tensor:
    """Luminance and dark-damped chromaticity of colours.

    Args:
        colors: ``(*, 3)`` float in ``[0, 1]``, channels in ``order``.
        order: ``"bgr"`` (OpenCV frames, the project's default) or ``"rgb"``.

    Returns:
        ``(*, 3)``: ``(l, r, g)``, each in ``[0, 1]`` (differentiable).
    """
    return torch.stack(_features(colors, order), dim=-1)


def _features(colors: torch.Tensor, order: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    red, green, blue = _channels(colors, order)
    total = red + green + blue
    lum = total / 3
    damp = 1 - torch.exp(-lum / L_DARK)
    denom = total + 3 * _EPS_CHROMA
    r = 1 / 3 + ((red + _EPS_CHROMA) / denom - 1 / 3) * damp
    g = 1 / 3 + ((green + _EPS_CHROMA) / denom - 1 / 3) * damp
    return lum, r, g


def _features_nograd(colors: torch.Tensor, order: str
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_features` for binning (no gradients): the same operations in the same order,
    but in place on fresh tensors, since every new full-frame tensor costs page faults."""
    red, green, blue = _channels(colors, order)
    total = red + green + blue
    lum = total / 3
    damp = torch.neg(lum).div_(L_DARK).exp_().neg_().add_(1)      # 1 - exp(-lum / L_DARK)
    denom = total.add_(3 * _EPS_CHROMA)
    r = torch.add(red, _EPS_CHROMA).div_(denom).sub_(1 / 3).mul_(damp).add_(1 / 3)
    g = torch.add(green, _EPS_CHROMA).div_(denom).sub_(1 / 3).mul_(damp).add_(1 / 3)
    return lum, r, g


def _tri_index(i: torch.Tensor, j: torch.Tensor, c_bins: int) -> torch.Tensor:
    j = torch.minimum(j, (c_bins - 1) - i)  # fold a cell past the diagonal back onto it
    return i * c_bins - (i * (i - 1)) // 2 + j


def color_bins(colors: torch.Tensor, order: str = "bgr", *, l_bins: int = L_BINS,
               c_bins: int = C_BINS) -> torch.Tensor:
    """Hard bin of each colour.

    Args:
        colors: ``(*, 3)`` float in ``[0, 1]``, channels in ``order``.

    Returns:
        ``(*,)`` long in ``[0, K)``.
    """
    lum, r, g = _features_nograd(colors.detach(), order)
    # Grid cell (l, r, g) in float (exact: < 2^24 cells), then one table lookup to the bin.
    li = (lum * l_bins).floor_().clamp_(0, l_bins - 1)
    ri = (r * c_bins).floor_().clamp_(0, c_bins - 1)
    gi = (g * c_bins).floor_().clamp_(0, c_bins - 1)
    cell = (li.mul_(c_bins).add_(ri)).mul_(c_bins).add_(gi).long()
    return _bin_table(l_bins, c_bins, colors.device).take(cell)


def _bin_table(l_bins: int, c_bins: int, device: torch.device) -> torch.Tensor:
    """``(L * C * C,)`` long: grid cell ``(l, r, g)`` -> compact bin (module docstring)."""
    i = torch.arange(c_bins, device=device).repeat_interleave(c_bins)
    j = torch.arange(c_bins, device=device).repeat(c_bins)
    tri = _tri_index(i, j, c_bins)                                      # (C * C,)
    lum = torch.arange(l_bins, device=device)[:, None] * (c_bins * (c_bins + 1) // 2)
    return (lum + tri).reshape(-1)


def quantize_colors(image: torch.Tensor, order: str = "bgr", *, l_bins: int = L_BINS,
                    c_bins: int = C_BINS) -> torch.Tensor:
    """Bin map of a whole frame; done once per frame, then gathered by every candidate.

    Args:
        image: ``(H, W, 3)`` uint8 (0..255, a video frame), or ``(3, H, W)`` float in ``[0, 1]``
            (kornia's layout); channels in ``order``.

    Returns:
        ``(H, W)`` long in ``[0, K)``.
    """
    if image.dtype == torch.uint8:
        check_tensor(image, "image", ["H", "W", 3])
        colors = image.float().div_(255)
    else:
        check_tensor(image, "image", [3, "H", "W"])
        colors = image.permute(1, 2, 0)
    return color_bins(colors, order, l_bins=l_bins, c_bins=c_bins)


def hard_histogram(bins: torch.Tensor, weights: torch.Tensor | None, num_bins: int, *,
                   mask: torch.Tensor | None = None) -> torch.Tensor:
    """Normalised weighted histograms of binned pixels, all candidates at once.

    Args:
        bins: ``(N, P)`` long in ``[0, K]``; the value ``K`` means "not sampled" and is dropped.
        weights: ``(N, P)`` or ``(P,)`` non-negative float, or None for all ones.
        num_bins: ``K``.
        mask: optional ``(N, P)`` bool, False drops the pixel.

    Returns:
        ``(N, K)`` float, each row summing to 1 (all zero where no pixel has weight).
    """
    check_tensor(bins, "bins", ["N", "P"])
    n, p = bins.shape
    if weights is None:
        dtype = torch.get_default_dtype()
        src = torch.ones((), dtype=dtype, device=bins.device).expand(n, p)
    else:
        src = weights.expand(n, p)
    if mask is not None:
        src = src * mask
    counts = torch.zeros((n, num_bins + 1), dtype=src.dtype, device=bins.device)
    counts = counts.scatter_add_(1, bins, src)[:, :num_bins]
    return counts / counts.sum(-1, keepdim=True).clamp_min(torch.finfo(src.dtype).tiny)


def _fold_matrix(c_bins: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(C*C, T)`` 0/1 matrix sending each chroma grid cell to its triangle bin."""
    i = torch.arange(c_bins, device=device).repeat_interleave(c_bins)
    j = torch.arange(c_bins, device=device).repeat(c_bins)
    tri = _tri_index(i, j, c_bins)
    return nn.functional.one_hot(tri, c_bins * (c_bins + 1) // 2).to(dtype)


def _axis_kernel(x: torch.Tensor, n_bins: int, bandwidth: float) -> torch.Tensor:
    """``(*,) -> (*, n_bins)`` Gaussian memberships over bin centres, summing to 1."""
    centres = (torch.arange(n_bins, dtype=x.dtype, device=x.device) + 0.5) / n_bins
    sigma = bandwidth / n_bins
    return torch.softmax(-((x[..., None] - centres) ** 2) / (2 * sigma ** 2), dim=-1)


def soft_histogram(colors: torch.Tensor, weights: torch.Tensor | None = None, *,
                   order: str = "bgr", l_bins: int = L_BINS, c_bins: int = C_BINS,
                   bandwidth: float = 0.5, fold: torch.Tensor | None = None) -> torch.Tensor:
    """Differentiable histograms by kernel binning (the reference for gradients).

    Each pixel spreads its weight over the bins with a separable Gaussian kernel of width
    ``bandwidth`` bin widths per feature axis, normalised per axis so that a pixel adds exactly
    its weight; as ``bandwidth -> 0`` this becomes :func:`hard_histogram` of :func:`color_bins`.
    Memory is ``O(N P C^2)``: meant for gradients and tests, not the tracker's hot loop.

    Args:
        colors: ``(N, P, 3)`` float in ``[0, 1]``, channels in ``order``.
        weights: ``(N, P)`` or ``(P,)`` non-negative, or None for all ones.
        fold: the ``(C*C, T)`` fold matrix, if precomputed (the module passes its buffer).

    Returns:
        ``(N, K)``, rows summing to 1 (zero where no weight).
    """
    check_tensor(colors, "colors", ["N", "P", 3])
    n, p, _ = colors.shape
    lum, r, g = _features(colors, order)                           # (N, P) each
    k_l = _axis_kernel(lum, l_bins, bandwidth)                     # (N, P, L)
    k_r = _axis_kernel(r, c_bins, bandwidth)                       # (N, P, C)
    k_g = _axis_kernel(g, c_bins, bandwidth)                       # (N, P, C)
    if fold is None:
        fold = _fold_matrix(c_bins, colors.dtype, colors.device)
    chroma = (k_r[..., :, None] * k_g[..., None, :]).reshape(n, p, c_bins * c_bins)
    chroma = chroma @ fold                                         # (N, P, T)
    w = colors.new_ones(()).expand(n, p) if weights is None else weights.expand(n, p)
    hist = torch.einsum("np,npl,npt->nlt", w, k_l, chroma).reshape(n, -1)  # (N, K)
    return hist / hist.sum(-1, keepdim=True).clamp_min(torch.finfo(hist.dtype).tiny)


def bhattacharyya(hist: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Bhattacharyya coefficient ``sum_k sqrt(h_k ref_k)``.

    Computed as ``sqrt(h) . sqrt(ref)`` so that the gradient stays finite where ``ref`` is 0.

    Args:
        hist: ``(N, K)`` normalised histograms.
        ref: ``(K,)`` or ``(N, K)`` normalised reference.

    Returns:
        ``(N,)`` in ``[0, 1]``, 1 for identical histograms, 0 for disjoint ones.
    """
    check_tensor(hist, "hist", ["N", "K"])
    check_tensor(ref, "ref", ["*", hist.shape[-1]])
    coeff = (hist.clamp_min(0).sqrt() * ref.clamp_min(0).sqrt()).sum(-1)
    return coeff.clamp(0, 1)


def histogram_bhattacharyya(x: torch.Tensor, weights: torch.Tensor | None, ref: torch.Tensor, *,
                            order: str = "bgr", l_bins: int = L_BINS, c_bins: int = C_BINS,
                            bandwidth: float = 0.5,
                            fold: torch.Tensor | None = None) -> torch.Tensor:
    """Histogram each candidate's pixels and compare with the reference.

    Args:
        x: ``(N, P)`` long bins (hard path; ``K`` = not sampled), or ``(N, P, 3)`` float
            colours in ``[0, 1]`` (soft, differentiable path).
        weights: ``(N, P)`` or ``(P,)``, or None.
        ref: ``(K,)`` or ``(N, K)`` normalised reference histogram.

    Returns:
        ``(N,)`` Bhattacharyya coefficients in ``[0, 1]``.
    """
    if x.is_floating_point():
        hist = soft_histogram(x, weights, order=order, l_bins=l_bins, c_bins=c_bins,
                              bandwidth=bandwidth, fold=fold)
    else:
        hist = hard_histogram(x, weights, num_bins(l_bins, c_bins))
    return bhattacharyya(hist, ref)


class HistogramBhattacharyya(nn.Module):
    """Colour-histogram similarity of candidates to a reference (see the module docstring).

    Args:
        order: channel order of colours and frames, ``"bgr"`` (default) or ``"rgb"``.
        l_bins, c_bins: luminance and chromaticity cuts (``K = l_bins * c_bins (c_bins+1) / 2``).
        bandwidth: soft-binning kernel width in bins.

    ``forward(x, weights, ref) -> (N,)``: see :func:`histogram_bhattacharyya`.
    """

    def __init__(self, order: str = "bgr", l_bins: int = L_BINS, c_bins: int = C_BINS,
                 bandwidth: float = 0.5):
        super().__init__()
        _channels(torch.zeros(3), order)  # validates order
        self.order, self.l_bins, self.c_bins, self.bandwidth = order, l_bins, c_bins, bandwidth
        self.num_bins = num_bins(l_bins, c_bins)
        self.register_buffer("fold", _fold_matrix(c_bins, torch.get_default_dtype(),
                                                  torch.device("cpu")), persistent=False)

    def quantize(self, image: torch.Tensor) -> torch.Tensor:
        """``(H, W, 3)`` uint8 or ``(3, H, W)`` float frame -> ``(H, W)`` long bins."""
        return quantize_colors(image, self.order, l_bins=self.l_bins, c_bins=self.c_bins)

    def histogram(self, x: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, P)`` bins or ``(N, P, 3)`` colours -> ``(N, K)`` normalised histograms."""
        if x.is_floating_point():
            return soft_histogram(x, weights, order=self.order, l_bins=self.l_bins,
                                  c_bins=self.c_bins, bandwidth=self.bandwidth,
                                  fold=self.fold.to(x.dtype))
        return hard_histogram(x, weights, self.num_bins)

    def forward(self, x: torch.Tensor, weights: torch.Tensor | None,
                ref: torch.Tensor) -> torch.Tensor:
        fold = self.fold.to(x.dtype) if x.is_floating_point() else None
        return histogram_bhattacharyya(x, weights, ref, order=self.order, l_bins=self.l_bins,
                                       c_bins=self.c_bins, bandwidth=self.bandwidth, fold=fold)
