"""histogram.py against numpy, closed forms and gradcheck."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchtrack.errors import UserError
from torchtrack.histogram import (HistogramBhattacharyya, bhattacharyya, color_bins,
                                  color_features, hard_histogram, num_bins, quantize_colors,
                                  soft_histogram)

K = num_bins()


def _numpy_bins(colors_bgr: np.ndarray) -> np.ndarray:
    """Plain per-pixel reference of the colour space (module docstring)."""
    out = np.zeros(colors_bgr.shape[:-1], dtype=np.int64)
    flat = colors_bgr.reshape(-1, 3).astype(np.float64)
    res = out.reshape(-1)
    for n, (b, g, r) in enumerate(flat):
        tot = r + g + b
        lum = tot / 3
        damp = 1 - np.exp(-lum / 0.04)
        cr = 1 / 3 + ((r + 1e-4) / (tot + 3e-4) - 1 / 3) * damp
        cg = 1 / 3 + ((g + 1e-4) / (tot + 3e-4) - 1 / 3) * damp
        li, ri, gi = (min(int(x * m), m - 1) for x, m in ((lum, 4), (cr, 10), (cg, 10)))
        gi = min(gi, 9 - ri)
        res[n] = li * 55 + sum(10 - a for a in range(ri)) + gi
    return out


def test_num_bins_fits_uint8_with_sentinel():
    assert K == 220 and K < 255


def test_color_bins_match_numpy(generator):
    colors = torch.rand(500, 3, generator=generator, dtype=torch.float64)
    colors[:50] *= 0.03  # dark pixels
    colors[50:60] = colors[50:60, :1]  # greys
    ours = color_bins(colors).numpy()
    np.testing.assert_array_equal(ours, _numpy_bins(colors.numpy()))
    assert ours.min() >= 0 and ours.max() < K


def test_chroma_survives_brightness_change(generator):
    colors = 0.3 + 0.4 * torch.rand(200, 3, generator=generator)
    feat = color_features(colors)
    feat2 = color_features(colors * 1.2)
    assert torch.allclose(feat[:, 1:], feat2[:, 1:], atol=1e-3)


def test_quantize_uint8_and_float_agree(generator):
    img = torch.randint(0, 256, (12, 9, 3), generator=generator, dtype=torch.uint8)
    a = quantize_colors(img)
    b = quantize_colors(img.permute(2, 0, 1).float() / 255)
    assert a.shape == (12, 9) and a.dtype == torch.long
    assert torch.equal(a, b)
    rgb = quantize_colors(img.flip(-1), order="rgb")
    assert torch.equal(a, rgb)


def test_hard_histogram_matches_numpy(generator, dtype, device):
    n, p = 5, 300
    bins = torch.randint(0, K, (n, p), generator=generator)
    w = torch.rand(n, p, generator=generator, dtype=dtype)
    hist = hard_histogram(bins.to(device), w.to(device), K).cpu()
    for i in range(n):
        ref, _ = np.histogram(bins[i].numpy(), bins=K, range=(0, K), weights=w[i].numpy())
        np.testing.assert_allclose(hist[i].numpy(), ref / ref.sum(), rtol=1e-5, atol=1e-7)


def test_hard_histogram_masks_and_sentinel(generator):
    bins = torch.randint(0, K, (3, 50), generator=generator)
    w = torch.rand(50, generator=generator)
    mask = torch.rand(3, 50, generator=generator) > 0.5
    sentinel = torch.where(mask, bins, torch.full_like(bins, K))
    a = hard_histogram(bins, w, K, mask=mask)
    b = hard_histogram(sentinel, w, K)
    ref = np.zeros((3, K))
    for i in range(3):
        np.add.at(ref[i], bins[i][mask[i]].numpy(), w[mask[i]].numpy())
    ref /= ref.sum(1, keepdims=True)
    np.testing.assert_allclose(a.numpy(), ref, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(a, b)
    empty = hard_histogram(bins, torch.zeros(50), K)
    assert torch.all(empty == 0) and torch.all(bhattacharyya(empty, a[0]) == 0)


def test_bhattacharyya_closed_forms(generator):
    bins = torch.randint(0, K, (4, 64), generator=generator)
    h = hard_histogram(bins, None, K)
    torch.testing.assert_close(bhattacharyya(h, h), torch.ones(4))
    lo = hard_histogram(torch.randint(0, K // 2, (2, 64), generator=generator), None, K)
    hi = hard_histogram(torch.randint(K // 2, K, (1, 64), generator=generator), None, K)[0]
    assert torch.all(bhattacharyya(lo, hi) == 0)
    b = bhattacharyya(h, h[0])
    assert torch.all((b >= 0) & (b <= 1)) and b[0] == pytest.approx(1.0, abs=1e-6)


def test_soft_histogram_tends_to_hard(generator):
    # Colours away from bin edges: a narrow kernel must reproduce the hard histogram.
    colors = torch.rand(3, 80, 3, generator=generator, dtype=torch.float64) * 0.8 + 0.1
    hard = hard_histogram(color_bins(colors), None, K)
    soft = soft_histogram(colors, None, bandwidth=0.02)
    close = (soft - hard).abs().sum(-1)
    assert torch.all(close < 0.15)
    torch.testing.assert_close(soft.sum(-1), torch.ones(3, dtype=torch.float64))


def test_gradcheck_soft_histogram_bhattacharyya(generator):
    colors = (0.2 + 0.6 * torch.rand(2, 6, 3, generator=generator, dtype=torch.float64))
    colors.requires_grad_(True)
    w = torch.rand(6, generator=generator, dtype=torch.float64).requires_grad_(True)
    ref = hard_histogram(torch.randint(0, K, (1, 40), generator=generator), None, K)[0]
    ref = ref.double()
    module = HistogramBhattacharyya(bandwidth=1.0)

    def f(c, wt):
        return module(c, wt, ref)

    assert torch.autograd.gradcheck(f, (colors, w))


def test_module_hard_path_and_errors(generator):
    module = HistogramBhattacharyya()
    img = torch.randint(0, 256, (6, 7, 3), generator=generator, dtype=torch.uint8)
    bins = module.quantize(img).reshape(1, -1)
    ref = module.histogram(bins)[0]
    assert module(bins, None, ref).item() == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(UserError):
        HistogramBhattacharyya(order="hsv")
    with pytest.raises(UserError):
        bhattacharyya(torch.zeros(2, K), torch.zeros(K + 1))
