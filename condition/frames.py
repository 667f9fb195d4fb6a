"""Clip timing and image geometry: windows on a regular fps grid, and fitting frames to the clip size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoicap.errors import InputError


@dataclass(frozen=True)
class Window:
    """One clip: for each of its frames, the source frame nearest to the fps grid."""

    #: source frame index of each clip frame (may repeat when the source is slower than the clip fps)
    frames: list[int]
    #: the clip's timestamps: the regular grid (ns), strictly increasing
    timestamps_ns: np.ndarray
    #: largest |source timestamp - grid timestamp| in the window (s)
    max_offset_s: float

    @property
    def repeated(self) -> int:
        """How many clip frames repeat the previous one's source frame."""
        return int(np.sum(np.diff(self.frames) == 0)) if len(self.frames) > 1 else 0


def windows(timestamps_ns: np.ndarray, fps: float, length: int, stride: int) -> list[Window]:
    """Sliding windows of ``length`` frames at ``fps`` over source frames with ``timestamps_ns`` int64 [F].

    The grid starts at the first timestamp; each grid time takes the nearest source frame (by timestamp,
    never every n-th frame). Windows start every ``stride`` grid steps; a source shorter than one window
    gives one shorter window (the caller flags it).
    """
    ts = np.asarray(timestamps_ns, dtype=np.int64)
    if len(ts) == 0:
        raise InputError("no frames to make clips from")
    if not fps > 0 or length < 1 or stride < 1:
        raise InputError(f"clip fps, frames and stride must be positive, got {fps}, {length}, {stride}")
    period = 1e9 / fps
    n_grid = int(np.floor((ts[-1] - ts[0]) / period + 1e-6)) + 1
    grid = ts[0] + np.rint(np.arange(n_grid) * period).astype(np.int64)
    j = np.searchsorted(ts, grid).clip(0, len(ts) - 1)
    prev = (j - 1).clip(0)
    nearest = np.where(np.abs(ts[prev] - grid) <= np.abs(ts[j] - grid), prev, j)
    starts = list(range(0, max(n_grid - length, 0) + 1, stride)) if n_grid >= length else [0]
    out = []
    for s in starts:
        sl = slice(s, min(s + length, n_grid))
        off = np.abs(ts[nearest[sl]] - grid[sl]).max() / 1e9
        out.append(Window([int(v) for v in nearest[sl]], grid[sl].copy(), float(off)))
    return out


@dataclass(frozen=True)
class Fit:
    """How a source image of ``src`` (w, h) becomes the clip's ``dst`` (w, h): scale, then crop or pad."""

    src: tuple[int, int]
    dst: tuple[int, int]
    policy: str  # "crop" (fill, centre-crop the excess) or "pad" (fit inside, black borders)

    @property
    def resized(self) -> tuple[int, int]:
        """(w, h) of the source after scaling, before the crop or pad."""
        sx, sy = self.dst[0] / self.src[0], self.dst[1] / self.src[1]
        s = max(sx, sy) if self.policy == "crop" else min(sx, sy)
        return max(1, round(self.src[0] * s)), max(1, round(self.src[1] * s))

    @property
    def offset(self) -> tuple[int, int]:
        """Integer pixel offset (x, y) of the resized image in the clip frame (negative = cropped)."""
        rw, rh = self.resized
        return (self.dst[0] - rw) // 2, (self.dst[1] - rh) // 2

    def K(self, K: np.ndarray) -> np.ndarray:
        """The intrinsics [3, 3] of the fitted image (pixel centres: x' = sx (x + 0.5) - 0.5 + ox)."""
        (rw, rh), (ox, oy) = self.resized, self.offset
        sx, sy = rw / self.src[0], rh / self.src[1]
        A = np.array([[sx, 0, ox + (sx - 1) / 2], [0, sy, oy + (sy - 1) / 2], [0, 0, 1.0]])
        return A @ np.asarray(K, dtype=np.float64)

    def image(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        """Fit an image [h, w(, C)] to ``dst``: resize (area when shrinking; ``nearest`` for label maps), then
        centre-crop or pad with black."""
        import cv2

        if img.shape[1] != self.src[0] or img.shape[0] != self.src[1]:
            raise InputError(f"expected a {self.src[0]}x{self.src[1]} image, got {img.shape[1]}x{img.shape[0]}")
        (rw, rh), (ox, oy) = self.resized, self.offset
        interp = cv2.INTER_NEAREST if nearest else (cv2.INTER_AREA if rw < self.src[0] else cv2.INTER_LINEAR)
        r = cv2.resize(img, (rw, rh), interpolation=interp) if (rw, rh) != self.src else img
        out = np.zeros((self.dst[1], self.dst[0], *img.shape[2:]), dtype=img.dtype)
        # place r at (ox, oy): negative offsets crop r, positive ones pad
        x0, y0 = max(ox, 0), max(oy, 0)
        rx0, ry0 = max(-ox, 0), max(-oy, 0)
        w, h = min(self.dst[0] - x0, rw - rx0), min(self.dst[1] - y0, rh - ry0)
        out[y0:y0 + h, x0:x0 + w] = r[ry0:ry0 + h, rx0:rx0 + w]
        return out


def check_policy(policy: str) -> str:
    if policy not in ("crop", "pad"):
        raise InputError(f"resize policy must be 'crop' or 'pad', got {policy!r}")
    return policy
