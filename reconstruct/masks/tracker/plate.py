"""A static camera's background plate: the clip's empty background, and what looks like it (the table, shadows)."""

from __future__ import annotations

import cv2
import numpy as np

from hoicap.reconstruct.masks.tracker.flow import Frames

#: a pixel matches the background plate when no colour channel differs from it by more than this
_PLATE_TOL = 16
#: a shadow: the plate's texture, darker (1 = shadows are not the plate)
_SHADOW_NCC = 0.8
#: a static camera: at least this fraction of the sampled pixels match the plate
_PLATE_STATIC = 0.7
#: an instance whose first mask matches the plate in fewer than this fraction of its pixels is not part of it
_PLATE_OWN = 0.3


def background_plate(frames: Frames, samples: int = 25) -> np.ndarray | None:
    """The clip's empty background (RGB [h, w, 3] at work size): the per-pixel median over up to ``samples``
    frames spread over the clip, when the camera is static (most pixels of most frames match it); None for
    a moving camera or a clip too short to tell (fewer than 5 frames)."""
    if frames.n < 5:
        return None
    idx = np.unique(np.linspace(0, frames.n - 1, min(samples, frames.n)).round().astype(int))
    stack = np.stack([frames.rgb(int(i)) for i in idx])
    plate = np.median(stack, axis=0).astype(np.uint8)
    match = np.mean([np.mean(_same_colour(im[::4, ::4], plate[::4, ::4])) for im in stack])
    return plate if match >= _PLATE_STATIC else None


def _same_colour(rgb: np.ndarray, plate: np.ndarray) -> np.ndarray:
    """Pixels where no colour channel differs from the plate's by more than ``_PLATE_TOL``."""
    d = cv2.absdiff(rgb, plate)
    return cv2.max(cv2.max(d[..., 0], d[..., 1]), d[..., 2]) <= _PLATE_TOL



def _search_region(above: np.ndarray | None, plated: bool, rgb: np.ndarray, plate: np.ndarray | None,
                   cache: list[np.ndarray]) -> np.ndarray | None:
    """Where a lost instance may be found again: with depth what stands on the table (``above``), for a hand
    kept off the background plate what is not the plate (computed once per frame into ``cache``), else None."""
    if above is not None or not plated or plate is None:
        return above
    if not cache:
        cache.append(~_on_plate(rgb, plate))
    return cache[0]


def _on_plate(rgb: np.ndarray, plate: np.ndarray) -> np.ndarray:
    """Pixels (bool [h, w]) of a frame that look like the background plate: the same colours, or the plate's
    texture darkened (a shadow keeps the texture it falls on; a hand in front of it hides it): normalised
    cross-correlation of the gray levels over 7x7 px above ``_SHADOW_NCC`` where the plate is textured."""
    on = _same_colour(rgb, plate)
    if _SHADOW_NCC < 1.0:
        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        q = cv2.cvtColor(plate, cv2.COLOR_RGB2GRAY).astype(np.float32)
        k = (7, 7)
        mg, mq = cv2.blur(g, k), cv2.blur(q, k)
        vg = cv2.blur(g * g, k) - mg * mg
        vq = cv2.blur(q * q, k) - mq * mq
        cov = cv2.blur(g * q, k) - mg * mq
        ncc = cov / np.sqrt(np.maximum(vg * vq, 1e-6))
        on |= (ncc > _SHADOW_NCC) & (vq > 8.0**2) & (mg < 1.05 * mq + 2)
    return on


def _shadow(rgb: np.ndarray, plate: np.ndarray) -> np.ndarray:
    """Pixels (bool [h, w]) that look like the plate in shadow: not brighter than it (gray level at most 0.9x the
    plate's + 6) with about its chromaticity (each of r, g, b over their sum within 0.06, offset by 10 levels so
    dark pixels are not pure noise): the shadow of a hand or of what it carries on the table."""
    x = rgb.astype(np.float32) + 10.0
    q = plate.astype(np.float32) + 10.0
    sx, sq = x.sum(axis=2), q.sum(axis=2)
    chroma = np.abs(x / sx[..., None] - q / sq[..., None]).max(axis=2)
    return (sx <= 0.9 * sq + 18.0) & (chroma < 0.06)

