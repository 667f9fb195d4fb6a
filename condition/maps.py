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
    """
    from hoicap.geometry import backproject_depth

    d = np.asarray(depth_m, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    if valid is not None:
        ok &= valid
    P = backproject_depth(np.where(ok, d, np.nan), K)  # [H, W, 3]
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    flip = np.sum(n * P, axis=-1) > 0
    n[flip] *= -1
    return n.astype(np.float32)


def normal_map(normals: np.ndarray) -> np.ndarray:
    """Unit normals [H, W, 3] (NaN = none) -> RGB uint8 ``(n + 1) / 2 * 255`` (OpenCV camera axes), black = none."""
    n = np.nan_to_num(np.asarray(normals, dtype=np.float32), nan=np.nan)
    ok = np.all(np.isfinite(n), axis=-1)
    out = np.zeros((*n.shape[:2], 3), np.uint8)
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
