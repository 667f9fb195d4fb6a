"""Does a generated video's motion follow its condition? Hand positions and their distances, frame by frame.

The generator benchmark (``bench/bench_generate.py``, docs/generate.md) asks where the hands of a generated
video are and whether they are nearer the hand points of the condition it was given than those of another
motion. These are its measures; they take numpy arrays, positions in pixels of the video (``[T, 2]`` as
``(x, y)``, NaN where a frame has no hand), and know nothing of the generator:

* where the hands should be: :func:`hand_centroids_from_points` (projected condition points);
* where they are: :func:`mask_centroids` (label maps, e.g. a tracker's or the ground truth's), or the
  detector-free proxy :func:`change_centroids` (the pixels that changed from frame 0);
* how they compare: :func:`distances_to` (to one path against another), :func:`hand_motion` (how far from
  frame 0), :func:`change_energy` (how much a region changed);
* :func:`frame_scores`: full-frame PSNR / SSIM and the masked-region PSNR (docs/evaluate.md's policy).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

HAND_LABELS = (1, 2)  #: left and right hand in label maps and condition labels
CHANGE_THR = 30.0  #: the change proxy: RGB distance (0-255) from frame 0 that counts as changed


def nanstat(f: Callable[[np.ndarray], float], d: np.ndarray) -> float:
    """``f(d)`` (``np.nanmean``, ``np.nanmedian``, ...) as a float, NaN when ``d`` holds no finite value."""
    return float(f(d)) if np.isfinite(d).any() else float("nan")


def hand_centroids_from_points(uv: np.ndarray, labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Per frame centroid (pixels of ``size = (w, h)``) of projected hand points: ``uv`` [T, P, 2] fractions of
    the image, ``labels`` [T, P]; points off the image are left out; NaN when none: [T, 2]."""
    w, h = size
    out = np.full((uv.shape[0], 2), np.nan)
    for t in range(uv.shape[0]):
        m = np.isin(labels[t], HAND_LABELS) & (uv[t, :, 0] >= 0) & (uv[t, :, 0] < 1) & (uv[t, :, 1] >= 0) & \
            (uv[t, :, 1] < 1)
        if m.any():
            out[t] = uv[t, m].mean(0) * (w, h) - 0.5
    return out


def mask_centroids(masks: np.ndarray) -> np.ndarray:
    """Per frame centroid of the hand labels (1, 2) of label maps [T, h, w]; NaN when none: [T, 2]."""
    out = np.full((len(masks), 2), np.nan)
    for t, m in enumerate(masks):
        ys, xs = np.nonzero(np.isin(m, HAND_LABELS))
        if len(xs):
            out[t] = (xs.mean(), ys.mean())
    return out


def distances_to(tracked: np.ndarray, to: np.ndarray, away: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-frame distances of ``tracked`` centroids [T, 2] to ``to`` and to ``away`` (NaN where either is NaN),
    and the fraction of the frames with both where ``tracked`` is closer to ``to`` (NaN when none)."""
    d_to = np.linalg.norm(tracked - to, axis=1)
    d_away = np.linalg.norm(tracked - away, axis=1)
    both = np.isfinite(d_to) & np.isfinite(d_away)
    return d_to, d_away, float((d_to[both] < d_away[both]).mean()) if both.any() else float("nan")


def hand_motion(cents: np.ndarray, sel: slice) -> float:
    """Mean distance (frames ``sel``) of the hand centroid [T, 2] from its frame-0 position: how far the hands
    move."""
    return nanstat(np.nanmean, np.linalg.norm(cents[sel] - cents[:1], axis=1))


def change_centroids(video: np.ndarray, thr: float = CHANGE_THR) -> np.ndarray:
    """Proxy hand detector: per frame of ``video`` (uint8 [T, h, w, 3]) the centroid of the pixels that differ
    from frame 0 by more than ``thr`` (RGB distance, 0-255); NaN when fewer than 3 pixels: [T, 2]."""
    d = np.linalg.norm(video.astype(np.float64) - video[:1].astype(np.float64), axis=-1)
    out = np.full((len(video), 2), np.nan)
    for t in range(len(video)):
        ys, xs = np.nonzero(d[t] > thr)
        if len(xs) >= 3:
            out[t] = (xs.mean(), ys.mean())
    return out


def change_energy(video: np.ndarray, inside: np.ndarray, outside: np.ndarray) -> float:
    """Mean change from frame 0 (RGB distance) of ``video`` [T, h, w, 3] over the pixels in ``inside`` and not in
    ``outside`` (bool [T, h, w]); NaN when there are none."""
    d = np.linalg.norm(video.astype(np.float64) - video[:1].astype(np.float64), axis=-1)
    m = inside & ~outside
    return float(d[m].mean()) if m.any() else float("nan")


def frame_scores(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """``psnr``, ``ssim`` (full frame, mean over frames) and ``psnr_masked`` (pixels outside ``mask`` zeroed in
    both, PSNR over the masked pixels, mean over the frames that have any; NaN when none) of uint8 videos
    ``pred`` and ``gt`` [T, h, w, 3] and a mask [T, h, w] (> 0 = inside)."""
    import torch

    from hoicap.evaluate.metrics.pixel import psnr, ssim

    p = torch.from_numpy(pred).permute(0, 3, 1, 2).double()
    g = torch.from_numpy(gt).permute(0, 3, 1, 2).double()
    m = torch.from_numpy(mask > 0)[:, None]
    keep = m.flatten(1).any(1)
    masked = psnr(p * m, g * m, m)[keep]
    return {"psnr": float(psnr(p, g).mean()), "ssim": float(ssim(p.float(), g.float()).mean()),
            "psnr_masked": float(masked.mean()) if len(masked) else float("nan")}
