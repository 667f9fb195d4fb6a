"""Per-frame point selection for condition clips: label and confidence filter, cap, exact-size FPS.

HVG-3D's recipe (DESIGN.md): keep points inside the hand and object masks, confidence >= 0.5, at most
50,000 per frame, then farthest point sampling to exactly 8,192 per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoicap.errors import InputError


@dataclass(frozen=True)
class Selected:
    """The points of one condition frame, exactly ``n`` of them (world metres)."""

    xyz: np.ndarray  # float64 [n, 3]
    colors: np.ndarray  # uint8 [n, 3]
    labels: np.ndarray  # uint8 [n]
    #: distinct real points among the n (fewer than n: the rest are repeats, drawn with replacement)
    n_real: int


def resolve_cutoff(confidences: list[np.ndarray], mode: str, value: float, percentile: float) -> float:
    """The confidence cutoff: ``value`` in ``absolute`` mode, else the ``percentile`` of the clip's confidences.

    ``confidences``: per-frame float arrays (hand and object points only). Percentile mode suits sources
    whose confidence has another scale (e.g. raw VGGT 1 + exp(x)); the resolved cutoff is recorded.
    """
    if mode == "absolute":
        return float(value)
    if mode != "percentile":
        raise InputError(f"confidence mode must be 'absolute' or 'percentile', got {mode!r}")
    allc = np.concatenate([c for c in confidences if len(c)]) if any(len(c) for c in confidences) else np.zeros(0)
    return float(np.percentile(allc, percentile)) if len(allc) else float(value)


def keep_mask(labels: np.ndarray, confidence: np.ndarray, cutoff: float, keep_labels: set[int] | None) -> np.ndarray:
    """Boolean [N]: inside a hand/object mask (label > 0, or in ``keep_labels``) and confidence >= ``cutoff``."""
    inside = labels > 0 if keep_labels is None else np.isin(labels, sorted(keep_labels))
    return inside & (confidence >= cutoff)


def cap(n_points: int, max_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of a seeded subsample without replacement of at most ``max_points`` out of ``n_points``, sorted."""
    if n_points <= max_points:
        return np.arange(n_points)
    return np.sort(rng.choice(n_points, max_points, replace=False))


def farthest_points(xyz: np.ndarray, n: int, height: int = 6, start: int = 0) -> np.ndarray:
    """Indices [n] of ``n`` farthest-point samples of ``xyz`` [N, 3] (N >= n), deterministic from ``start``.

    fpsample's ``bucket_fps_kdline_sampling`` (QuickFPS): ``height`` is the KD-tree height (bucket size
    2**height); it is passed explicitly because fpsample 1.0.2's default ``None`` raises.
    """
    import fpsample

    N = len(xyz)
    if N < n:
        raise InputError(f"farthest point sampling needs at least {n} points, got {N}")
    if N == n:
        return np.arange(n)
    pts = np.ascontiguousarray(xyz, dtype=np.float32)
    return np.asarray(fpsample.bucket_fps_kdline_sampling(pts, n, h=height, start_idx=int(start)), dtype=np.int64)


def select_frame(xyz: np.ndarray, colors: np.ndarray, labels: np.ndarray, confidence: np.ndarray, *,
                 cutoff: float, max_points: int, n: int, rng: np.random.Generator, fps_height: int = 6,
                 keep_labels: set[int] | None = None) -> Selected | None:
    """Filter, cap and sample one frame's world points to exactly ``n``; None when no point survives.

    ``xyz`` [N, 3] world metres, ``colors`` uint8 [N, 3], ``labels`` uint8 [N], ``confidence`` [N] in [0, 1].
    Fewer than ``n`` real points: all of them plus repeats drawn with replacement (``n_real`` says how many
    are real). The FPS start point and the repeats come from ``rng``, so a seed fixes the output.
    """
    keep = np.flatnonzero(keep_mask(labels, confidence, cutoff, keep_labels))
    if len(keep) == 0:
        return None
    keep = keep[cap(len(keep), max_points, rng)]
    if len(keep) >= n:
        start = int(rng.integers(len(keep)))
        idx = keep[farthest_points(xyz[keep], n, fps_height, start)]
        n_real = n
    else:
        extra = rng.choice(keep, n - len(keep), replace=True)
        idx = np.concatenate([keep, extra])
        n_real = len(keep)
    return Selected(np.asarray(xyz[idx], np.float64), np.asarray(colors[idx], np.uint8),
                    np.asarray(labels[idx], np.uint8), int(n_real))
