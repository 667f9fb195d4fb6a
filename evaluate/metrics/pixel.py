"""Per-frame pixel metrics of the HVG-3D supplement: L1 (eq. 1), PSNR (eqs. 2-3), SSIM (eqs. 4-5).

All functions take a generated and a ground-truth video as float tensors ``[T, C, H, W]`` with values in
``[0, data_range]`` (``data_range`` = 255 for 8-bit frames, as the equations use) and return one value per
frame ``[T]``; a clip's score is the mean of its frames (eqs. 1, 3 averaged, 5). They run on whatever
device the tensors live on.

Masked region (see ``docs/evaluate.md``): the caller zeroes pixels outside the ground-truth mask in both
videos; L1 and PSNR then take the mean over the masked pixels (``mask``), not over the whole frame, so the
value describes the region and not its area.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from hoicap.errors import InputError

#: PSNR of a frame whose MSE is 0 (identical frames): the value is capped here instead of +inf.
PSNR_MAX_DB = 100.0

#: SSIM window of Wang et al. 2004 (and skimage's ``gaussian_weights=True``): Gaussian, sigma 1.5, radius 5.
SSIM_SIGMA = 1.5
SSIM_RADIUS = 5
SSIM_K1 = 0.01
SSIM_K2 = 0.03


def check_pair(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> None:
    """Raise :class:`InputError` unless pred and gt are equal-shaped ``[T, C, H, W]`` (mask ``[T, 1, H, W]``)."""
    if pred.ndim != 4 or gt.ndim != 4:
        raise InputError(f"videos must be [T, C, H, W], got pred {tuple(pred.shape)} and gt {tuple(gt.shape)}")
    if pred.shape != gt.shape:
        raise InputError(f"pred and gt shapes differ: {tuple(pred.shape)} vs {tuple(gt.shape)}")
    if mask is not None:
        T, _, H, W = gt.shape
        if tuple(mask.shape) != (T, 1, H, W):
            raise InputError(f"mask must be [T, 1, H, W] = {(T, 1, H, W)}, got {tuple(mask.shape)}")


def _pixel_count(gt: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    C, H, W = gt.shape[1:]
    if mask is None:
        return torch.full((gt.shape[0],), float(C * H * W), device=gt.device, dtype=torch.float64)
    return mask.flatten(1).to(torch.float64).sum(1) * C


def l1(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute error per frame, eq. (1) before the average over frames.

    Args:
        pred, gt: ``[T, C, H, W]`` in ``[0, data_range]``.
        mask: optional bool ``[T, 1, H, W]``; the mean is then over the masked pixels (frames with an empty
            mask give NaN).

    Returns:
        ``[T]`` float64, in the units of the input (0-255 for 8-bit frames).
    """
    check_pair(pred, gt, mask)
    err = (pred.double() - gt.double()).abs()
    if mask is not None:
        err = err * mask
    n = _pixel_count(gt, mask)
    return err.flatten(1).sum(1) / n


def mse(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error per frame, eq. (2): ``[T]`` float64 (mask as in :func:`l1`)."""
    check_pair(pred, gt, mask)
    err = (pred.double() - gt.double()) ** 2
    if mask is not None:
        err = err * mask
    return err.flatten(1).sum(1) / _pixel_count(gt, mask)


def psnr(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None,
         data_range: float = 255.0) -> torch.Tensor:
    """PSNR per frame in dB, eq. (3): ``20 log10(data_range / sqrt(MSE_t))``; average it over frames.

    Frames with MSE 0 get :data:`PSNR_MAX_DB` (100 dB) instead of +inf.

    Returns:
        ``[T]`` float64 dB.

    Example:
        >>> x = torch.zeros(1, 3, 4, 4); y = x + 1.0
        >>> round(float(psnr(x, y)[0]), 4)  # 20 log10(255 / 1)
        48.1308
    """
    m = mse(pred, gt, mask)
    out = 20.0 * torch.log10(data_range / m.sqrt())
    return torch.where(m > 0, out, torch.full_like(out, PSNR_MAX_DB)).clamp(max=PSNR_MAX_DB)


def gaussian_kernel1d(sigma: float = SSIM_SIGMA, radius: int = SSIM_RADIUS, device: torch.device | None = None,
                      dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Normalised 1-D Gaussian ``[2 radius + 1]`` (scipy.ndimage's kernel for ``truncate = radius / sigma``)."""
    x = torch.arange(-radius, radius + 1, dtype=torch.float64)
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    return (w / w.sum()).to(device=device, dtype=dtype)


def filter_valid(x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """Separable 2-D filtering of every plane, keeping only windows fully inside the image.

    On CPU the planes go through OpenCV's SIMD ``sepFilter2D`` (about 4x faster here than torch's conv2d);
    on other devices a depthwise ``conv2d``. Both give the same values up to float32 rounding.

    Shape:
        x: ``[N, H, W]`` float32; kernel: ``[K]``; output ``[N, H - K + 1, W - K + 1]``.
    """
    K = kernel.numel()
    r = K // 2
    N, H, W = x.shape
    if x.device.type == "cpu":
        import cv2
        import numpy as np

        xn = x.detach().contiguous().numpy()
        kn = kernel.detach().cpu().numpy().astype(np.float32)
        out = np.empty((N, H - 2 * r, W - 2 * r), np.float32)
        for i in range(N):
            out[i] = cv2.sepFilter2D(xn[i], -1, kn, kn, borderType=cv2.BORDER_REFLECT)[r:H - r, r:W - r]
        return torch.from_numpy(out)
    y = F.conv2d(x.unsqueeze(0), kernel.view(1, 1, 1, K).expand(N, 1, 1, K), groups=N)
    return F.conv2d(y, kernel.view(1, 1, K, 1).expand(N, 1, K, 1), groups=N)[0]


def ssim_stats(pred: torch.Tensor, gt: torch.Tensor, data_range: float = 255.0,
               sigma: float = SSIM_SIGMA, radius: int = SSIM_RADIUS) -> torch.Tensor:
    """Local Gaussian-weighted moments of each channel plane: E[x], E[y], E[x^2], E[y^2], E[xy].

    Values are scaled to ``[0, 1]`` first. Only window positions fully inside the frame are kept (the same
    positions skimage averages after cropping its ``reflect``-padded maps).

    Shape:
        pred, gt: ``[T, C, H, W]``; output ``[5, T, C, H - 2 radius, W - 2 radius]`` float32.
    """
    check_pair(pred, gt)
    T, C, H, W = gt.shape
    if H <= 2 * radius or W <= 2 * radius:
        raise InputError(f"frames of {H}x{W} are too small for the {2 * radius + 1}-pixel SSIM window")
    x = pred.to(torch.float32) / data_range
    y = gt.to(torch.float32) / data_range
    planes = torch.stack([x, y, x * x, y * y, x * y]).reshape(5 * T * C, H, W)
    k = gaussian_kernel1d(sigma, radius, device=x.device)
    return filter_valid(planes, k).reshape(5, T, C, H - 2 * radius, W - 2 * radius)


def ssim_from_stats(stats: torch.Tensor) -> torch.Tensor:
    """The SSIM map from local moments ``[5, ...]`` (population covariance, K1 = 0.01, K2 = 0.03, range 1)."""
    ux, uy, uxx, uyy, uxy = stats.unbind(0)
    c1, c2 = SSIM_K1**2, SSIM_K2**2
    a = ux * uy
    b = ux * ux
    b.addcmul_(uy, uy)  # ux^2 + uy^2
    num = (2 * a).add_(c1)
    num.mul_((uxy - a).mul_(2).add_(c2))
    den = (uxx + uyy).sub_(b).add_(c2)
    den.mul_(b.add_(c1))
    return num.div_(den)


def ssim(pred: torch.Tensor, gt: torch.Tensor, data_range: float = 255.0, chunk: int = 8) -> torch.Tensor:
    """SSIM per frame, eqs. (4)-(5): the mean over channels of each channel's mean SSIM map.

    Wang et al. 2004: Gaussian window sigma 1.5 (11 x 11), K1 = 0.01, K2 = 0.03, population covariance;
    equals ``skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=255, channel_axis=-1)`` frame by frame.

    Args:
        pred, gt: ``[T, C, H, W]`` in ``[0, data_range]``.
        chunk: frames filtered at once (bounds memory: about 20 planes of ``H x W`` float32 per frame).

    Returns:
        ``[T]`` float64.
    """
    check_pair(pred, gt)
    out = []
    for s in range(0, gt.shape[0], chunk):
        m = ssim_from_stats(ssim_stats(pred[s:s + chunk], gt[s:s + chunk], data_range))
        out.append(m.mean(dim=(2, 3), dtype=torch.float64).mean(1))
    return torch.cat(out)


def psnr_from_mse(m: float, data_range: float = 255.0) -> float:
    """PSNR in dB of one MSE value, capped at :data:`PSNR_MAX_DB`."""
    return PSNR_MAX_DB if m <= 0 else min(PSNR_MAX_DB, 20.0 * math.log10(data_range / math.sqrt(m)))
