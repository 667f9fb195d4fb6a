"""DAVIS-style mask metrics: region similarity J (IoU) and boundary F-measure.

Both follow the DAVIS 2016/2017 evaluation (Perazzi et al., CVPR 2016): J is the
intersection over union of the two masks; F matches the one-pixel boundaries of
the two masks within a tolerance of ``bound_th`` times the image diagonal
(0.008 by default, as DAVIS) and returns the harmonic mean of boundary
precision and recall. Two empty masks score 1 for both.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

#: DAVIS boundary tolerance, as a fraction of the image diagonal
BOUND_TH = 0.008


def _check(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.ndim != 2 or pred.shape != gt.shape:
        raise ValueError(f"masks must be 2D of the same shape, got {pred.shape} and {gt.shape}")
    return pred.astype(bool), gt.astype(bool)


def region_similarity(pred: np.ndarray, gt: np.ndarray) -> float:
    """J: |pred & gt| / |pred | gt| of two boolean masks [H, W]; 1.0 when both are empty."""
    p, g = _check(pred, gt)
    union = np.count_nonzero(p | g)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(p & g) / union)


def boundary(mask: np.ndarray) -> np.ndarray:
    """One-pixel boundary of a boolean mask [H, W]: mask pixels with a 4-neighbour outside it (or on the border)."""
    m = np.asarray(mask, dtype=bool)
    pad = np.pad(m, 1, mode="constant", constant_values=False)
    inner = pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
    return m & ~inner


def _dilate(b: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    if radius <= 0:
        return b
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(b.astype(np.uint8), k).astype(bool)


def boundary_f(pred: np.ndarray, gt: np.ndarray, bound_th: float = BOUND_TH) -> float:
    """F: harmonic mean of boundary precision and recall of two boolean masks [H, W].

    A boundary pixel of one mask counts as matched when the other mask's boundary lies within
    ``r = ceil(bound_th * diagonal)`` pixels (a disc, as DAVIS). 1.0 when both masks are empty, 0.0 when one is.
    """
    p, g = _check(pred, gt)
    bp, bg = boundary(p), boundary(g)
    n_p, n_g = np.count_nonzero(bp), np.count_nonzero(bg)
    if n_p == 0 and n_g == 0:
        return 1.0
    if n_p == 0 or n_g == 0:
        return 0.0
    r = int(np.ceil(bound_th * np.hypot(*p.shape))) if bound_th >= 1e-12 else 0
    precision = np.count_nonzero(bp & _dilate(bg, r)) / n_p
    recall = np.count_nonzero(bg & _dilate(bp, r)) / n_g
    if precision + recall == 0:
        return 0.0
    return float(2 * precision * recall / (precision + recall))


def label_scores(pred: np.ndarray, gt: np.ndarray, labels: Iterable[int],
                 bound_th: float = BOUND_TH) -> dict[int, tuple[float, float]]:
    """{label: (J, F)} for label maps uint8 [H, W] (one entry per requested label)."""
    return {int(k): (region_similarity(pred == k, gt == k), boundary_f(pred == k, gt == k, bound_th))
            for k in labels}


def summarize(per_frame: Iterable[Mapping[int, tuple[float, float]]]) -> dict[int, dict[str, float]]:
    """Mean J and F per label over frames: {label: {"J": mean, "F": mean, "frames": n}}."""
    acc: dict[int, list[tuple[float, float]]] = {}
    for scores in per_frame:
        for k, jf in scores.items():
            acc.setdefault(int(k), []).append(jf)
    return {k: {"J": float(np.mean([a for a, _ in v])), "F": float(np.mean([b for _, b in v])), "frames": len(v)}
            for k, v in sorted(acc.items())}
