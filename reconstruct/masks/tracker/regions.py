"""Bool masks [h, w]: growing, distances, connected components, windows."""

from __future__ import annotations

import cv2
import numpy as np


def _within(mask: np.ndarray, r: float) -> np.ndarray:
    """Pixels within ``r`` px (Euclidean) of a bool mask [h, w]: a dilation by a disc, at a cost independent of r."""
    if not mask.any():
        return np.zeros(mask.shape, bool)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3) <= r


def _distance(mask: np.ndarray) -> np.ndarray:
    """Distance (px, float32 [h, w]) of every pixel to the nearest pixel of a bool mask (large when it is empty)."""
    if not mask.any():
        return np.full(mask.shape, 1e4, np.float32)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)


def _disc(r: int) -> np.ndarray:
    r = max(1, int(r))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))



def _keep_overlapping(mask: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """The connected components of ``mask`` that overlap ``prior`` by at least 30% of their area."""
    n, cc, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    overlap = np.bincount(cc[prior], minlength=n)
    keep = overlap >= 0.3 * stats[:, cv2.CC_STAT_AREA]
    keep[0] = False
    return keep[cc]



def _largest(mask: np.ndarray) -> np.ndarray:
    n, cc, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    return cc == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))



def _window(masks: list[np.ndarray], grow: int) -> tuple[slice, slice] | None:
    """The bounding box of the union of bool masks [h, w], grown by ``grow`` px (None when all are empty)."""
    if not masks:
        return None
    rows, cols = np.zeros(masks[0].shape[0], bool), np.zeros(masks[0].shape[1], bool)
    for m in masks:
        rows |= m.any(axis=1)
        cols |= m.any(axis=0)
    if not rows.any():
        return None
    r, c = np.nonzero(rows)[0], np.nonzero(cols)[0]
    h, w = masks[0].shape
    return (slice(max(0, r[0] - grow), min(h, r[-1] + grow + 1)), slice(max(0, c[0] - grow), min(w, c[-1] + grow + 1)))



def _holes(mask: np.ndarray) -> np.ndarray:
    """Pixels outside a bool mask [h, w] that it encloses (not connected to the image border around it)."""
    n, cc = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    border = np.unique(np.concatenate([cc[0], cc[-1], cc[:, 0], cc[:, -1]]))
    return ~mask & ~np.isin(cc, border)


def _main_parts(mask: np.ndarray, frac: float = 0.2, reach: float | None = None) -> np.ndarray:
    """The largest connected component of ``mask`` and those at least ``frac`` of its size within ``reach`` px
    of it (drops slivers that leaked onto the background and pieces left behind on a same-coloured surface far
    away, keeps a hand split in two by an occluder)."""
    n, cc, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.concatenate([[False], areas >= frac * areas.max()])
    if reach is not None and keep.sum() > 1:
        near = np.unique(cc[_within(cc == 1 + int(np.argmax(areas)), reach)])
        keep &= np.isin(np.arange(n), near)
    return keep[cc]

