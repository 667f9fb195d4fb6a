"""ST-SSIM and GMSD-T against hand-computed cases (no public reference implementation exists)."""

import numpy as np
import pytest
import torch

from hoicap.errors import InputError
from hoicap.evaluate.metrics.temporal import GMSD_C, LUMA, gmsd_t, gmsd_t_frames, ssim_and_st_ssim, st_ssim

C1, C2 = 0.01**2, 0.03**2


def _gauss11() -> np.ndarray:
    x = np.arange(-5, 6)
    g = np.exp(-0.5 * (x / 1.5) ** 2)
    g /= g.sum()
    return np.outer(g, g)


def _ssim3d_bruteforce(x: np.ndarray, y: np.ndarray) -> float:
    """x, y: [3, C, H, W] in [0, 1]. Mean over channels and 11x11 positions of SSIM with weights g(x,y)/3."""
    w = _gauss11() / 3.0
    _, C, H, W = x.shape
    vals = []
    for c in range(C):
        for i in range(H - 10):
            for j in range(W - 10):
                a, b = x[:, c, i:i + 11, j:j + 11], y[:, c, i:i + 11, j:j + 11]
                mx, my = (w * a).sum(), (w * b).sum()
                vx, vy = (w * a * a).sum() - mx**2, (w * b * b).sum() - my**2
                cxy = (w * a * b).sum() - mx * my
                vals.append(((2 * mx * my + C1) * (2 * cxy + C2)) / ((mx**2 + my**2 + C1) * (vx + vy + C2)))
    return float(np.mean(vals))


def test_st_ssim_single_window_by_hand():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0, 255, (3, 1, 11, 11))
    pred = np.clip(gt + rng.normal(0, 30, gt.shape), 0, 255)
    ours = st_ssim(torch.tensor(pred), torch.tensor(gt))
    assert ours.shape == (1,)
    assert float(ours[0]) == pytest.approx(_ssim3d_bruteforce(pred / 255, gt / 255), abs=1e-5)


def test_st_ssim_blocks_by_hand_and_chunking():
    rng = np.random.default_rng(1)
    gt = rng.uniform(0, 255, (6, 2, 13, 12))
    pred = np.clip(gt + rng.normal(0, 20, gt.shape), 0, 255)
    expected = [_ssim3d_bruteforce(pred[t:t + 3] / 255, gt[t:t + 3] / 255) for t in range(4)]
    for chunk in (1, 2, 8):  # the moments carried between chunks must give the same blocks
        _, blocks = ssim_and_st_ssim(torch.tensor(pred), torch.tensor(gt), chunk=chunk)
        np.testing.assert_allclose(blocks.numpy(), expected, atol=1e-5)


def test_st_ssim_sees_temporal_order_that_per_frame_ssim_cannot():
    """Swapping frames within the prediction lowers ST-SSIM even when every frame still appears once."""
    rng = np.random.default_rng(2)
    gt = rng.uniform(0, 255, (3, 1, 11, 11))
    pred = gt[[0, 2, 1]]
    assert float(st_ssim(torch.tensor(gt), torch.tensor(gt))[0]) == pytest.approx(1.0)
    assert float(st_ssim(torch.tensor(pred), torch.tensor(gt))[0]) < 0.9


def _gmsd_t_bruteforce(pred: np.ndarray, gt: np.ndarray) -> float:
    """pred, gt: [T, 3, H, W] 0-255; loops over pixels with the documented stencils."""
    def lum(v):
        return sum(LUMA[k] * v[:, k] for k in range(3))

    def grad(Y, t, i, j):
        gx = sum(Y[t, i + di, j + 1] - Y[t, i + di, j - 1] for di in (-1, 0, 1)) / 3
        gy = sum(Y[t, i + 1, j + dj] - Y[t, i - 1, j + dj] for dj in (-1, 0, 1)) / 3
        gt_ = Y[t, i, j] - Y[t - 1, i, j]
        return np.sqrt(gx * gx + gy * gy + gt_ * gt_)

    Yp, Yg = lum(pred), lum(gt)
    T, H, W = Yg.shape
    variances = []
    for t in range(1, T):
        gms = []
        for i in range(1, H - 1):
            for j in range(1, W - 1):
                a, b = grad(Yg, t, i, j), grad(Yp, t, i, j)
                gms.append((2 * a * b + GMSD_C) / (a * a + b * b + GMSD_C))
        gms = np.array(gms)
        variances.append(((gms - gms.mean()) ** 2).sum() / gms.size)
    return float(np.sqrt(np.mean(variances)))


def test_gmsd_t_by_hand():
    rng = np.random.default_rng(3)
    gt = rng.uniform(0, 255, (3, 3, 6, 7))
    pred = np.clip(gt + rng.normal(0, 40, gt.shape), 0, 255)
    ours = gmsd_t(torch.tensor(pred), torch.tensor(gt))
    assert ours == pytest.approx(_gmsd_t_bruteforce(pred, gt), rel=1e-5)
    assert gmsd_t_frames(torch.tensor(pred), torch.tensor(gt)).shape == (2,)


def test_gmsd_t_zero_cases():
    rng = np.random.default_rng(4)
    gt = torch.tensor(rng.uniform(0, 255, (4, 3, 8, 8)))
    assert gmsd_t(gt, gt) == pytest.approx(0.0, abs=1e-7)
    # a uniform degradation (flat prediction of a static linear ramp): GMS is the same everywhere -> deviation 0
    ramp = torch.arange(8.0).mul(10).view(1, 1, 1, 8).expand(3, 3, 8, 8).clone()
    flat = torch.full_like(ramp, 100.0)
    assert gmsd_t(flat, ramp) == pytest.approx(0.0, abs=1e-7)


def test_temporal_input_errors():
    with pytest.raises(InputError, match="at least 3 frames"):
        st_ssim(torch.zeros(2, 3, 16, 16), torch.zeros(2, 3, 16, 16))
    with pytest.raises(InputError, match="at least 2 frames"):
        gmsd_t(torch.zeros(1, 3, 16, 16), torch.zeros(1, 3, 16, 16))
