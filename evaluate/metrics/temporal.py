"""Temporal metrics of the HVG-3D supplement: ST-SSIM (eqs. 9-10) and GMSD-Temporal (eqs. 11-13).

No public reference implementation exists; the definitions below are the ones hoicap fixes where the
supplement is silent (``docs/evaluate.md`` gives the reasoning), and the tests check them on hand-computed
cases.

* ST-SSIM: ``SSIM_3D`` of a block of ``w = 3`` frames is SSIM with a spatio-temporal window: the 11 x 11
  Gaussian (sigma 1.5) of :func:`~hoicap.evaluate.metrics.pixel.ssim` in space times a uniform 3-frame window
  in time, so the local moments are the means over the 3 frames of the per-frame Gaussian moments. Inside a
  block of 3 frames the window has one temporal position; the block's value is the mean of the SSIM map over
  the valid spatial positions and the channels. ST-SSIM is the mean over the ``T - 2`` blocks (eq. 10).
* GMSD-T: frames are converted to luma ``Y = 0.2989 R + 0.5870 G + 0.1140 B`` (0-255). The gradient of eq. (11)
  is spatio-temporal, which is why eq. (13) runs over ``t = 2..T``: ``g_t = sqrt(Gx^2 + Gy^2 + Gt^2)`` with
  GMSD's Prewitt derivatives ``Gx = Y * [1 0 -1]/3`` (summed over 3 rows; ``Gy`` likewise) and the backward
  difference ``Gt = Y_t - Y_{t-1}``, on the ``(H-2) x (W-2)`` pixels where the 3 x 3 stencil fits. ``eps`` of
  eq. (12) is GMSD's ``c = 170`` (8-bit scale). ``Var_{x,y}`` in eq. (13) is the sum of squared deviations
  from the frame's mean GMS (so dividing by ``HW`` gives the variance); GMSD-T is
  ``sqrt(mean_{t=2..T} var_{x,y}(GMS_t))``, the RMS of the per-frame GMSDs.
"""

from __future__ import annotations

import torch

from hoicap.errors import InputError
from hoicap.evaluate.metrics.pixel import SSIM_RADIUS, check_pair, ssim_from_stats, ssim_stats

ST_SSIM_WINDOW = 3
GMSD_C = 170.0
LUMA = (0.2989, 0.5870, 0.1140)


class SsimStream:
    """Per-frame SSIM and per-block SSIM_3D of a video fed a few frames at a time (bounded memory).

    Only the Gaussian moments of the last ``window - 1`` frames are carried between calls, so feeding a
    video in any number of consecutive pieces gives exactly the values of one call on the whole video.

    Example:
        >>> s = SsimStream(); x = torch.rand(4, 3, 16, 16) * 255
        >>> [tuple(v.shape) for v in s.update(x[:2], x[:2])] + [tuple(v.shape) for v in s.update(x[2:], x[2:])]
        [(2,), (0,), (2,), (2,)]
    """

    def __init__(self, data_range: float = 255.0, window: int = ST_SSIM_WINDOW, chunk: int = 8) -> None:
        self.data_range, self.window, self.chunk = data_range, window, chunk
        self._prev: torch.Tensor | None = None  # the last window-1 frames' moments [5, <window, C, h, w]

    def update(self, pred: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The next frames ``[t, C, H, W]`` -> their SSIM ``[t]`` and the SSIM_3D of the blocks they complete.

        Returns:
            ``([t], [b])`` float64; ``b`` = number of blocks whose last frame is among these ``t`` frames.
        """
        check_pair(pred, gt)
        window = self.window
        per_frame: list[torch.Tensor] = [torch.empty(0, dtype=torch.float64)]
        per_block: list[torch.Tensor] = [torch.empty(0, dtype=torch.float64)]
        for s in range(0, gt.shape[0], self.chunk):
            st = ssim_stats(pred[s:s + self.chunk], gt[s:s + self.chunk], self.data_range)  # [5, t, C, h, w]
            per_frame.append(ssim_from_stats(st).mean(dim=(2, 3), dtype=torch.float64).mean(1).cpu())
            full = st if self._prev is None else torch.cat([self._prev, st], dim=1)
            n = full.shape[1] - window + 1
            if n > 0:
                acc = full[:, 0:n] + full[:, 1:1 + n] if window > 1 else full[:, 0:n].clone()
                for k in range(2, window):
                    acc += full[:, k:k + n]
                acc /= window
                per_block.append(ssim_from_stats(acc).mean(dim=(2, 3), dtype=torch.float64).mean(1).cpu())
            self._prev = full[:, -(window - 1):] if window > 1 else None
        return torch.cat(per_frame), torch.cat(per_block)


def ssim_and_st_ssim(pred: torch.Tensor, gt: torch.Tensor, data_range: float = 255.0, window: int = ST_SSIM_WINDOW,
                     chunk: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame SSIM ``[T]`` and per-block SSIM_3D ``[T - window + 1]`` from one pass of Gaussian filtering.

    Shape:
        pred, gt: ``[T, C, H, W]`` in ``[0, data_range]``; ``T >= window``.
    """
    check_pair(pred, gt)
    T = gt.shape[0]
    if T < window:
        raise InputError(f"ST-SSIM needs at least {window} frames, got {T}")
    return SsimStream(data_range, window, chunk).update(pred, gt)


def st_ssim(pred: torch.Tensor, gt: torch.Tensor, data_range: float = 255.0,
            window: int = ST_SSIM_WINDOW) -> torch.Tensor:
    """SSIM_3D of every block of ``window`` consecutive frames, eq. (9): ``[T - window + 1]`` float64.

    The clip's ST-SSIM (eq. 10) is the mean of this vector.
    """
    return ssim_and_st_ssim(pred, gt, data_range, window)[1]


def luma(video: torch.Tensor) -> torch.Tensor:
    """``[T, 3, H, W]`` RGB -> ``[T, H, W]`` luma (BT.601 weights, same range as the input)."""
    if video.ndim != 4 or video.shape[1] != 3:
        raise InputError(f"expected RGB video [T, 3, H, W], got {tuple(video.shape)}")
    w = torch.tensor(LUMA, dtype=torch.float32, device=video.device).view(1, 3, 1, 1)
    return (video.to(torch.float32) * w).sum(1)


def spatiotemporal_gradient(y: torch.Tensor) -> torch.Tensor:
    """Gradient magnitude ``g_t`` of eq. (11) for ``t = 2..T``.

    Shape:
        y: ``[T, H, W]`` luma; output ``[T - 1, H - 2, W - 2]``.
    """
    T, H, W = y.shape
    if T < 2 or H < 3 or W < 3:
        raise InputError(f"GMSD-T needs at least 2 frames of 3x3 pixels, got {T} frames of {H}x{W}")
    yt = y[1:]
    dx = yt[:, :, 2:] - yt[:, :, :-2]  # Prewitt = central differences summed over 3 rows (or columns), / 3
    gx = (dx[:, :-2] + dx[:, 1:-1] + dx[:, 2:]) / 3
    dy = yt[:, 2:] - yt[:, :-2]
    gy = (dy[:, :, :-2] + dy[:, :, 1:-1] + dy[:, :, 2:]) / 3
    gt = (y[1:] - y[:-1])[:, 1:H - 1, 1:W - 1]
    return torch.sqrt(gx * gx + gy * gy + gt * gt)


def gmsd_t_frames(pred: torch.Tensor, gt: torch.Tensor, c: float = GMSD_C) -> torch.Tensor:
    """Per-frame variance of the gradient-magnitude similarity, ``var_{x,y}(GMS_t)`` for ``t = 2..T``.

    Shape:
        pred, gt: ``[T, 3, H, W]`` in 0-255; output ``[T - 1]`` float64. GMSD-T of the clip (eq. 13) is
        ``sqrt(mean(output))``.
    """
    check_pair(pred, gt)
    g = spatiotemporal_gradient(luma(gt))
    gh = spatiotemporal_gradient(luma(pred))
    gms = (2 * g * gh + c) / (g * g + gh * gh + c)
    return gms.flatten(1).double().var(dim=1, unbiased=False)


class GmsdStream:
    """:func:`gmsd_t_frames` of a video fed a few frames at a time: the last frame pair is carried over.

    Feeding a video in consecutive pieces gives exactly the values of one call on the whole video.
    """

    def __init__(self, c: float = GMSD_C) -> None:
        self.c = c
        self._last: tuple[torch.Tensor, torch.Tensor] | None = None  # previous piece's last frames [1, 3, H, W]

    def update(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        """The next frames ``[t, 3, H, W]`` -> ``var_{x,y}(GMS)`` of each of them that has a predecessor ``[<=t]``."""
        check_pair(pred, gt)
        if gt.shape[0] == 0:
            return torch.empty(0, dtype=torch.float64)
        p, g = (pred, gt) if self._last is None else (torch.cat([self._last[0], pred]), torch.cat([self._last[1], gt]))
        self._last = (pred[-1:], gt[-1:])
        if p.shape[0] < 2:
            return torch.empty(0, dtype=torch.float64)
        return gmsd_t_frames(p, g, self.c).cpu()


def gmsd_t(pred: torch.Tensor, gt: torch.Tensor, c: float = GMSD_C) -> float:
    """GMSD-Temporal of one clip, eq. (13): ``sqrt(mean_{t=2..T} var_{x,y}(GMS_t))`` (lower is better)."""
    return float(gmsd_t_frames(pred, gt, c).mean().sqrt())


__all__ = ["ST_SSIM_WINDOW", "GMSD_C", "SsimStream", "GmsdStream", "ssim_and_st_ssim", "st_ssim", "gmsd_t",
           "gmsd_t_frames", "luma", "spatiotemporal_gradient", "SSIM_RADIUS"]
