"""The clip at work size and the dense optical flow between its frames (OpenCV DIS)."""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np

_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


class Frames:
    """The clip at work size: RGB [h, w, 3] and gray [h, w] per frame, read lazily and kept."""

    def __init__(self, read: Callable[[int], np.ndarray], n: int, size: tuple[int, int], work_size: int) -> None:
        self.read, self.n = read, n
        self.W, self.H = size
        self.scale = min(1.0, work_size / max(self.W, self.H))
        self.w, self.h = max(1, round(self.W * self.scale)), max(1, round(self.H * self.scale))
        self._rgb: dict[int, np.ndarray] = {}
        self._gray: dict[int, np.ndarray] = {}

    def full(self, i: int) -> np.ndarray:
        return self.read(i)

    def rgb(self, i: int) -> np.ndarray:
        if i not in self._rgb:
            im = self.read(i)
            if im.shape[:2] != (self.H, self.W):
                raise ValueError(f"frame {i} is {im.shape[1]}x{im.shape[0]}, expected {self.W}x{self.H}")
            if self.scale < 1.0:
                im = cv2.resize(im, (self.w, self.h), interpolation=cv2.INTER_AREA)
            self._rgb[i] = np.ascontiguousarray(im)
            self._gray[i] = cv2.cvtColor(self._rgb[i], cv2.COLOR_RGB2GRAY)
        return self._rgb[i]

    def gray(self, i: int) -> np.ndarray:
        self.rgb(i)
        return self._gray[i]


class FlowCache:
    """Dense DIS flow between neighbouring frames, computed once per ordered pair."""

    def __init__(self, frames: Frames, preset: str) -> None:
        self.frames = frames
        self.dis = cv2.DISOpticalFlow_create(_PRESETS[preset])
        self._cache: dict[tuple[int, int], np.ndarray] = {}
        grid = np.mgrid[0:frames.h, 0:frames.w].astype(np.float32)
        self._gx, self._gy = grid[1], grid[0]
        self.seconds = 0.0

    def flow(self, i: int, j: int) -> np.ndarray:
        """Flow [h, w, 2] (px) from frame ``i`` to ``j``: pixel x of i moves to x + flow(x) in j."""
        key = (i, j)
        if key not in self._cache:
            t = time.perf_counter()
            self._cache[key] = self.dis.calc(self.frames.gray(i), self.frames.gray(j), None)
            self.seconds += time.perf_counter() - t
            if len(self._cache) > 8:
                self._cache.pop(next(iter(self._cache)))
        return self._cache[key]

    def background_speed(self, samples: int = 12) -> float:
        """How fast the camera moves: the median, over up to ``samples`` neighbouring frame pairs spread over
        the clip, of the length of the frame's median flow (px per frame at work size; 0 for one frame)."""
        if self.frames.n < 2:
            return 0.0
        idx = np.unique(np.linspace(0, self.frames.n - 2, min(samples, self.frames.n - 1)).round().astype(int))
        return float(np.median([np.linalg.norm(np.median(self.flow(int(i), int(i) + 1).reshape(-1, 2), axis=0))
                                for i in idx]))

    def warp(self, mask: np.ndarray, src: int, dst: int) -> np.ndarray:
        """A mask (uint8 [h, w]) of frame ``src`` carried to frame ``dst`` (backward warping with flow dst->src)."""
        f = self.flow(dst, src)
        return cv2.remap(mask, self._gx + f[..., 0], self._gy + f[..., 1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

