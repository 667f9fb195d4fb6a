"""HOIDiffusion-style 2D condition maps: surface normals, segmentation, 2D hand skeleton.

All maps are RGB uint8 images of the source frame's size; :class:`hoicap.condition.frames.Fit` brings them to
the clip size like the RGB frames (label-like maps with nearest-neighbour interpolation).
"""

from __future__ import annotations

import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_JOINT_PARENTS, LABEL_LEFT_HAND, LABEL_RIGHT_HAND

#: segmentation colours: background black, left hand red-ish, right hand blue-ish, objects from a fixed palette
LEFT_COLOR = (230, 60, 60)
RIGHT_COLOR = (60, 110, 240)
OBJECT_PALETTE = ((60, 200, 90), (240, 200, 40), (200, 80, 220), (40, 210, 210), (250, 140, 40), (150, 150, 150),
                  (120, 70, 30), (255, 255, 255))


def label_color(label: int) -> tuple[int, int, int]:
    """RGB of a label in segmentation maps (and the report): 0 black, hands fixed, objects cycle a palette."""
    if label == LABEL_LEFT_HAND:
        return LEFT_COLOR
    if label == LABEL_RIGHT_HAND:
        return RIGHT_COLOR
    if label >= FIRST_OBJECT_LABEL:
        return OBJECT_PALETTE[(label - FIRST_OBJECT_LABEL) % len(OBJECT_PALETTE)]
    return (0, 0, 0)


def segmentation_map(labels: np.ndarray) -> np.ndarray:
    """Label map uint8 [H, W] -> RGB uint8 [H, W, 3] with :func:`label_color`."""
    lut = np.array([label_color(i) for i in range(256)], dtype=np.uint8)
    return lut[np.asarray(labels, dtype=np.uint8)]


def normals_from_depth(depth_m: np.ndarray, K: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame unit normals float32 [H, W, 3] from a depth map [H, W] (m, NaN/0 = none); NaN where unknown.

    Central differences of the back-projected points; normals face the camera (n . ray < 0). OpenCV axes.
    Computed only on the bounding box of the pixels with depth (sparse depth, e.g. hand-lift's, costs what its
    pixels cost; the result is the same as on the whole frame).
    """
    from hoicap.geometry import backproject_depth

    d = np.asarray(depth_m, dtype=np.float64)
    H, W = d.shape
    ok = np.isfinite(d) & (d > 0)
    if valid is not None:
        ok &= valid
    out = np.full((H, W, 3), np.nan, np.float32)
    rows, cols = np.nonzero(ok.any(axis=1))[0], np.nonzero(ok.any(axis=0))[0]
    if len(rows) == 0:
        return out
    y0, y1, x0, x1 = max(rows[0] - 1, 0), min(rows[-1] + 2, H), max(cols[0] - 1, 0), min(cols[-1] + 2, W)
    Kc = np.asarray(K, dtype=np.float64).copy()
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    P = backproject_depth(np.where(ok[y0:y1, x0:x1], d[y0:y1, x0:x1], np.nan), Kc)  # [h, w, 3]
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.empty_like(P)  # dx x dy, written out (np.cross is several times slower on images)
    n[..., 0] = dx[..., 1] * dy[..., 2] - dx[..., 2] * dy[..., 1]
    n[..., 1] = dx[..., 2] * dy[..., 0] - dx[..., 0] * dy[..., 2]
    n[..., 2] = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    norm = np.sqrt(np.einsum("...i,...i->...", n, n))[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    flip = np.einsum("...i,...i->...", n, P) > 0
    n[flip] *= -1
    out[y0:y1, x0:x1] = n
    return out


def normal_map(normals: np.ndarray) -> np.ndarray:
    """Unit normals [H, W, 3] (NaN = none) -> RGB uint8 ``(n + 1) / 2 * 255`` (OpenCV camera axes), black = none."""
    n = np.asarray(normals, dtype=np.float32)
    ok = np.all(np.isfinite(n), axis=-1)
    out = np.zeros((*n.shape[:2], 3), np.uint8)
    if ok.any():
        out[ok] = np.clip(np.rint((n[ok] + 1) * 127.5), 0, 255).astype(np.uint8)
    return out


def skeleton_map(landmarks_2d: np.ndarray, size: tuple[int, int], thickness: int = 2) -> np.ndarray:
    """2D hand skeletons: landmarks float [2, 21, 2] pixels (hand 0 left, 1 right; NaN = absent) -> RGB [H, W, 3].

    Bones in the hand's segmentation colour, joints as white dots; ``size`` is (w, h).
    """
    import cv2

    w, h = size
    out = np.zeros((h, w, 3), np.uint8)
    for hand, color in ((0, LEFT_COLOR), (1, RIGHT_COLOR)):
        pts = np.asarray(landmarks_2d[hand], dtype=np.float64)
        if not np.all(np.isfinite(pts)):
            continue
        q = np.rint(pts).astype(np.int32)
        for j, parent in enumerate(HAND_JOINT_PARENTS):
            if parent >= 0:
                cv2.line(out, tuple(int(v) for v in q[parent]), tuple(int(v) for v in q[j]), color, thickness,
                         cv2.LINE_AA)
        for p in q:
            cv2.circle(out, (int(p[0]), int(p[1])), max(1, thickness - 1), (255, 255, 255), -1, cv2.LINE_AA)
    return out


def scale_landmarks(landmarks_2d: np.ndarray, fit_scale: tuple[float, float], offset: tuple[int, int]) -> np.ndarray:
    """Pixel landmarks [..., 2] mapped like a fitted image: ``x' = sx (x + 0.5) - 0.5 + ox``."""
    sx, sy = fit_scale
    lm = np.asarray(landmarks_2d, dtype=np.float64).copy()
    lm[..., 0] = sx * (lm[..., 0] + 0.5) - 0.5 + offset[0]
    lm[..., 1] = sy * (lm[..., 1] + 0.5) - 0.5 + offset[1]
    return lm
