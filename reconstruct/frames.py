"""Frame selection: resampling by timestamps, sharpness (variance of Laplacian), motion, SfM keyframes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hoicap.errors import InputError


def resample(timestamps_ns: np.ndarray, fps: float | None, max_frames: int | None = None) -> list[int]:
    """Indices of the frames nearest to a regular ``fps`` grid (by timestamp, never every n-th frame).

    ``timestamps_ns``: int64 [F], increasing. ``fps=None`` keeps every frame. Returns unique, increasing indices.
    """
    ts = np.asarray(timestamps_ns, dtype=np.int64)
    if len(ts) == 0:
        raise InputError("the input holds no frames")
    if fps is None:
        idx = list(range(len(ts)))
    else:
        grid = ts[0] + np.rint(np.arange(0, (ts[-1] - ts[0]) * fps / 1e9 + 1) * 1e9 / fps).astype(np.int64)
        j = np.searchsorted(ts, grid).clip(1, max(len(ts) - 1, 1)) if len(ts) > 1 else np.zeros(len(grid), int)
        if len(ts) > 1:
            j = np.where(np.abs(ts[j - 1] - grid) <= np.abs(ts[j] - grid), j - 1, j)
        idx = sorted(set(int(v) for v in j))
    return idx[:max_frames] if max_frames else idx


def sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian of a grayscale image [H, W] (higher = sharper)."""
    import cv2

    return float(cv2.Laplacian(np.asarray(gray, dtype=np.float32), cv2.CV_32F).var())


def to_gray_small(rgb: np.ndarray, long_side: int = 320) -> np.ndarray:
    """RGB uint8 [H, W, 3] -> grayscale uint8 with the long side at most ``long_side`` pixels."""
    import cv2

    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    s = long_side / max(g.shape)
    return cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else g


def motion(prev: np.ndarray, cur: np.ndarray) -> float:
    """Median image motion (pixels of the given images) between two grayscale frames, by KLT tracking."""
    import cv2

    pts = cv2.goodFeaturesToTrack(prev, 300, 0.01, 7)
    if pts is None or len(pts) < 8:
        return float(np.abs(prev.astype(np.float32) - cur.astype(np.float32)).mean())
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts, None)
    ok = st.ravel() == 1
    if ok.sum() < 8:
        return float(prev.shape[1])  # lost track: a large motion
    return float(np.median(np.linalg.norm((nxt - pts)[ok].reshape(-1, 2), axis=1)))


def select_keyframes(read_rgb: Callable[[int], np.ndarray], n: int, max_keyframes: int,
                     blur_fraction: float = 0.35) -> tuple[list[int], dict[str, object]]:
    """SfM keyframes among frames ``0..n-1``: equal steps of accumulated motion, the sharpest in each step.

    Frames whose sharpness is below ``blur_fraction`` x the median are skipped when a sharper one is near.
    Returns the keyframe indices and what was measured (sharpness per frame, motion, rejected as blurry).
    """
    grays = [to_gray_small(read_rgb(i)) for i in range(n)]
    sharp = np.array([sharpness(g) for g in grays])
    steps = np.array([0.0] + [motion(grays[i - 1], grays[i]) for i in range(1, n)])
    cum = np.cumsum(steps)
    blurry = sharp < blur_fraction * float(np.median(sharp))
    if n <= max_keyframes:
        keys = [i for i in range(n) if not blurry[i]] or list(range(n))
    else:
        edges = np.linspace(0, cum[-1] + 1e-9, max_keyframes + 1)
        keys = []
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            seg = np.flatnonzero((cum >= a) & (cum < b))
            if len(seg):
                keys.append(int(seg[np.argmax(sharp[seg])]))
        keys = sorted(set(keys))
    info = {"sharpness": [round(float(s), 2) for s in sharp], "motion_px": round(float(cum[-1]), 1),
            "blurry": [int(i) for i in np.flatnonzero(blurry)], "keyframes": len(keys)}
    return keys, info
