"""Snapping masks to the image: GrabCut, colour histograms and the joint assignment of pixels to instances."""

from __future__ import annotations

import cv2
import numpy as np

from hoicap.reconstruct.masks.tracker.regions import _disc, _distance, _keep_overlapping, _largest, _main_parts, _within


def grabcut_refine(rgb: np.ndarray, prior: np.ndarray, band: int, iters: int, sure: np.ndarray | None = None,
                   forbid: np.ndarray | None = None, max_pixels: int = 6000) -> np.ndarray:
    """Snap a prior mask (bool [h, w]) to the image with GrabCut inside ``band`` px of its boundary.

    ``sure`` marks definite foreground (default: the prior eroded by band/3), ``forbid`` definite background
    (e.g. other instances). A region larger than ``max_pixels`` is refined at a reduced scale (speed).
    Returns bool [h, w]; the prior itself when GrabCut cannot run.
    """
    if iters <= 0 or not prior.any():
        return prior & ~forbid if forbid is not None else prior
    h, w = prior.shape
    pm = prior.astype(np.uint8)
    grown = _within(prior, band)
    ys, xs = np.nonzero(grown)
    m = band
    y0, y1 = max(0, ys.min() - m), min(h, ys.max() + m + 1)
    x0, x1 = max(0, xs.min() - m), min(w, xs.max() + m + 1)
    roi = (slice(y0, y1), slice(x0, x1))
    gc = np.full((y1 - y0, x1 - x0), cv2.GC_BGD, np.uint8)
    gc[grown[roi]] = cv2.GC_PR_BGD
    gc[prior[roi]] = cv2.GC_PR_FGD
    if sure is None:
        sure = cv2.erode(pm, _disc(max(1, band // 3))).astype(bool)
    gc[sure[roi] & prior[roi]] = cv2.GC_FGD
    if forbid is not None:
        gc[forbid[roi]] = cv2.GC_BGD
    fg_n = np.count_nonzero((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD))
    bg_n = np.count_nonzero((gc == cv2.GC_BGD) | (gc == cv2.GC_PR_BGD))
    if fg_n < 16 or bg_n < 16:
        return prior & ~forbid if forbid is not None else prior
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    img = np.ascontiguousarray(rgb[roi])
    rh, rw = gc.shape
    f = min(1.0, float(np.sqrt(max_pixels / (rh * rw))))
    if f < 1.0:
        small = (max(8, round(rw * f)), max(8, round(rh * f)))
        img = cv2.resize(img, small, interpolation=cv2.INTER_AREA)
        gc_small = cv2.resize(gc, small, interpolation=cv2.INTER_NEAREST)
    else:
        gc_small = gc
    cv2.setRNGSeed(0)  # GrabCut seeds its colour models with k-means: the same input gives the same mask
    try:
        cv2.grabCut(img, gc_small, None, bgd, fgd, iters, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return prior & ~forbid if forbid is not None else prior
    fg = ((gc_small == cv2.GC_FGD) | (gc_small == cv2.GC_PR_FGD)).astype(np.uint8)
    if f < 1.0:
        fg = cv2.resize(fg, (rw, rh), interpolation=cv2.INTER_LINEAR)
        fg = (fg > 0) & (gc != cv2.GC_BGD) | (gc == cv2.GC_FGD)
    out = np.zeros_like(prior)
    out[roi] = fg.astype(bool)
    return _keep_overlapping(out, prior)



def _grabcut(rgb: np.ndarray, gc: np.ndarray, iters: int, forbid: np.ndarray | None) -> np.ndarray | None:
    """Run GrabCut on the trimap ``gc`` (updated in place; ``forbid`` forced to background); the foreground
    bool [h, w], or None when OpenCV cannot fit its colour models."""
    if forbid is not None:
        gc[forbid] = cv2.GC_BGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # k-means inside GrabCut: the result depends on its input only, not on earlier calls
    try:
        cv2.grabCut(np.ascontiguousarray(rgb), gc, None, bgd, fgd, max(1, iters), cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return None
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


def grabcut_box(rgb: np.ndarray, box: tuple[int, int, int, int], iters: int = 5,
                forbid: np.ndarray | None = None) -> np.ndarray:
    """Segment the object inside a box (x0, y0, x1, y1, px) with GrabCut; bool [h, w]."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = max(0, box[0]), max(0, box[1]), min(w, box[2]), min(h, box[3])
    gc = np.full((h, w), cv2.GC_BGD, np.uint8)
    gc[y0:y1, x0:x1] = cv2.GC_PR_FGD
    m = _grabcut(rgb, gc, iters, forbid)
    if m is None:  # GrabCut cannot model the colours (e.g. a flat box): the box itself
        out = np.zeros((h, w), bool)
        out[y0:y1, x0:x1] = True
        return out
    return _largest(m) if m.any() else m


def grabcut_points(rgb: np.ndarray, points: np.ndarray, iters: int = 5,
                   forbid: np.ndarray | None = None) -> np.ndarray:
    """Segment the object under foreground points [N, 2] (px) with GrabCut around them; bool [h, w]."""
    h, w = rgb.shape[:2]
    pts = np.round(points).astype(int)
    span = max(24, int(np.ptp(pts, axis=0).max() * 2) if len(pts) > 1 else 24)
    c0, c1 = pts.min(0) - span, pts.max(0) + span
    gc = np.full((h, w), cv2.GC_BGD, np.uint8)
    gc[max(0, c0[1]):min(h, c1[1]), max(0, c0[0]):min(w, c1[0])] = cv2.GC_PR_BGD
    for x, y in pts:
        cv2.circle(gc, (int(x), int(y)), max(3, span // 6), cv2.GC_PR_FGD, -1)
        cv2.circle(gc, (int(x), int(y)), 2, cv2.GC_FGD, -1)
    m = _grabcut(rgb, gc, iters, forbid)
    if m is None:
        return gc == cv2.GC_FGD
    seeds = np.zeros((h, w), bool)
    seeds[np.clip(pts[:, 1], 0, h - 1), np.clip(pts[:, 0], 0, w - 1)] = True
    return _keep_overlapping(m, cv2.dilate(seeds.astype(np.uint8), _disc(2)).astype(bool))



def _hist(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h = cv2.calcHist([hsv], [0, 1], mask.astype(np.uint8), [30, 32], [0, 180, 0, 256])
    cv2.normalize(h, h, 0, 255, cv2.NORM_MINMAX)
    return h


_BINS = 16


def colour_hist(rgb: np.ndarray, mask: np.ndarray, floor: float = 0.05) -> np.ndarray:
    """Normalised RGB histogram [16**3] (float64) of the pixels of ``mask``.

    ``floor`` of the probability mass is spread evenly over all bins, the same for every model, so a colour
    that no model has seen scores the same under all of them (the spatial term decides), instead of going to
    the model learnt from the fewest pixels.
    """
    q = (rgb[mask] // (256 // _BINS)).astype(np.int64)
    if not len(q):
        return np.full(_BINS**3, 1.0 / _BINS**3)
    idx = (q[:, 0] * _BINS + q[:, 1]) * _BINS + q[:, 2]
    h = np.bincount(idx, minlength=_BINS**3).astype(np.float64)
    h /= h.sum()
    return (1.0 - floor) * h + floor / _BINS**3


def _bin_index(rgb: np.ndarray) -> np.ndarray:
    q = (rgb // (256 // _BINS)).astype(np.int64)
    return (q[..., 0] * _BINS + q[..., 1]) * _BINS + q[..., 2]


#: a mask completed by its colour takes the connected pixels its colour model explains this many nats better than
#: the frame's (the re-detection's margin: ~4.5x as likely), up to this many times its own area (more: the colour
#: is everywhere, e.g. a table, and the mask is kept as it is)
_COMPLETE_RATIO, _COMPLETE_MAX = 1.5, 4.0


def complete_by_colour(rgb: np.ndarray, mask: np.ndarray, forbid: np.ndarray) -> np.ndarray:
    """A mask (bool [h, w]) that covers part of a uniformly coloured thing, completed to all of it: the mask
    and the pixels connected to it (8-connected, not ``forbid``) that its colour model explains
    ``_COMPLETE_RATIO`` nats better than the frame's (``rgb`` [h, w, 3]). A seed on the lit side of a red cup
    becomes the cup; pixels of the table or the wall, common in the frame, are not taken. Kept as it is when
    the completion would exceed ``_COMPLETE_MAX`` times its area."""
    if not mask.any():
        return mask
    idx = _bin_index(rgb)
    ratio = np.log(colour_hist(rgb, mask)[idx]) - np.log(colour_hist(rgb, ~forbid)[idx])
    cand = cv2.morphologyEx(((ratio > _COMPLETE_RATIO) & ~forbid).astype(np.uint8), cv2.MORPH_OPEN, _disc(1))
    n, cc = cv2.connectedComponents((cand.astype(bool) | mask).astype(np.uint8), connectivity=8)
    keep = np.unique(cc[mask])
    out = np.isin(cc, keep[keep > 0])
    return out if out.sum() <= _COMPLETE_MAX * mask.sum() else mask


def refine_joint(rgb: np.ndarray, priors: dict[int, np.ndarray], models: dict[int, np.ndarray], band: int,
                 background: np.ndarray | None = None, above: np.ndarray | None = None,
                 spatial: float = 4.0, limits: dict[int, tuple[float, float]] | None = None,
                 veto: dict[int, np.ndarray] | None = None) -> dict[int, np.ndarray]:
    """Assign the pixels near the priors (bool [h, w] per label) to one label or background at once.

    Score of label k at a pixel: log p_k(colour) - ``spatial`` * distance to prior k / band; the background
    competes with a colour model from the ring around all priors. With depth, table/wall pixels
    (``background``) are background and pixels standing on the table (``above``) are not. ``limits`` {label:
    (min, max) area in px}: a label over its max gives up the pixels it wins by the least margin (to the next
    best label), one under its min takes the pixels it loses by the least, but never by more than
    ``_AREA_GAP`` (a hand cannot double in a frame, nor let the other hand take half of it). ``veto`` {label:
    bool [h, w]}: pixels that label may not take (e.g. the empty background plate of a static camera).
    Works inside the priors' bounding box grown by 3 bands. Returns {label: bool [h, w]}.
    """
    h, w = rgb.shape[:2]
    union = np.zeros((h, w), bool)
    for m in priors.values():
        union |= m
    if not union.any():
        return {k: m.copy() for k, m in priors.items()}
    rows, cols = np.nonzero(union.any(axis=1))[0], np.nonzero(union.any(axis=0))[0]
    g = 3 * band + 2
    win = (slice(max(0, rows[0] - g), min(h, rows[-1] + g + 1)), slice(max(0, cols[0] - g), min(w, cols[-1] + g + 1)))
    crop = _refine_joint_crop(np.ascontiguousarray(rgb[win]), {k: m[win] for k, m in priors.items()}, models, band,
                              None if background is None else background[win], None if above is None else above[win],
                              spatial, limits, None if veto is None else {k: v[win] for k, v in veto.items()})
    out = {}
    for k, m in crop.items():
        full = np.zeros((h, w), bool)
        full[win] = m
        out[k] = full
    return out


def _refine_joint_crop(rgb: np.ndarray, priors: dict[int, np.ndarray], models: dict[int, np.ndarray], band: int,
                       background: np.ndarray | None, above: np.ndarray | None,
                       spatial: float, limits: dict[int, tuple[float, float]] | None = None,
                       veto: dict[int, np.ndarray] | None = None) -> dict[int, np.ndarray]:
    """:func:`_refine_joint` inside its window; the priors' union is not empty (the caller checked)."""
    h, w = rgb.shape[:2]
    union = np.zeros((h, w), bool)
    for m in priors.values():
        union |= m
    d_union = _distance(union)
    zone = d_union <= band
    ring = (d_union <= 2 * band) & (d_union > max(2, band // 2))
    if background is not None:
        ring |= background & zone
    if ring.sum() < 16:
        ring = ~union
    bg_model = colour_hist(rgb, ring)
    ys, xs = np.nonzero(zone)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    sub = (slice(y0, y1), slice(x0, x1))
    idx = _bin_index(rgb[sub])
    labels = list(priors)
    scores = np.empty((len(labels) + 1, y1 - y0, x1 - x0), np.float32)
    inside = (~union[sub]).astype(np.uint8)
    d_bg = cv2.distanceTransform(1 - inside, cv2.DIST_L2, 3)  # distance into the priors
    scores[0] = np.log(bg_model[idx]) - spatial * 0.5 * d_bg / band
    for n, k in enumerate(labels, start=1):
        d = np.minimum(cv2.distanceTransform((~priors[k][sub]).astype(np.uint8), cv2.DIST_L2, 3), 1e4)
        scores[n] = np.log(models[k][idx]) - spatial * d / band
    if background is not None:
        scores[1:, background[sub]] = -np.inf
    for n, k in enumerate(labels, start=1):
        if veto is not None and k in veto:
            scores[n][veto[k][sub]] = -np.inf
    if above is not None:
        scores[0][above[sub]] -= 1.0
    scores[:, ~zone[sub]] = -np.inf
    scores[0, ~zone[sub]] = 0.0
    if limits:
        _area_limits(scores, [limits.get(k) for k in labels])
    arg = np.argmax(scores, axis=0).astype(np.uint8)
    arg = cv2.medianBlur(arg, 3)
    out = {}
    for n, k in enumerate(labels, start=1):
        m = np.zeros((h, w), bool)
        m[sub] = arg == n
        out[k] = _main_parts(_keep_overlapping(m, priors[k]) if priors[k].any() else m, reach=2 * band)
    if above is not None:
        _grow_in_depth_blobs(rgb, out, models, bg_model, above, 3 * band)
    return out



#: nats by which a label under its minimal area may lose a pixel and still take it (same-coloured hands)
_AREA_GAP = 2.0


def _area_limits(scores: np.ndarray, limits: list[tuple[float, float] | None]) -> None:
    """Shift the scores [1 + K, h, w] of labels 1..K (in place) so each label's argmax area falls within its
    limits (min, max px) where the margins allow: see :func:`refine_joint`."""
    for n, lim in enumerate(limits, start=1):
        if lim is None:
            continue
        lo, hi = lim
        others = np.delete(scores, n, axis=0).max(axis=0)
        margin = scores[n] - others  # > 0 where label n wins
        win = margin > 0
        count = int(win.sum())
        if count > hi:
            drop = count - int(hi)
            cut = np.partition(margin[win], drop - 1)[drop - 1]
            scores[n] -= cut + 1e-4
        elif count < lo:
            gap = -margin[~win & np.isfinite(margin)]
            need = min(int(lo) - count, len(gap))
            if need > 0:
                t = min(float(np.partition(gap, need - 1)[need - 1]), _AREA_GAP)
                scores[n] += t + 1e-4



def _grow_in_depth_blobs(rgb: np.ndarray, masks: dict[int, np.ndarray], models: dict[int, np.ndarray],
                         bg_model: np.ndarray, above: np.ndarray, reach: int) -> None:
    """Give each instance the unclaimed pixels of the on-table blobs it touches (within ``reach`` px) whose colour
    it explains at least as well as the background does: a hand that moved faster than the flow followed is
    recovered from depth. Changes ``masks`` in place."""
    claimed = np.zeros(above.shape, bool)
    for m in masks.values():
        claimed |= m
    free = above & ~claimed
    if not free.any():
        return
    n, cc = cv2.connectedComponents(cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_CLOSE, _disc(1)), 8)
    idx = _bin_index(rgb)
    for k, m in masks.items():
        if not m.any():
            continue
        blobs = np.unique(cc[m])
        blobs = blobs[blobs > 0]
        if not len(blobs):
            continue
        near = _within(m, reach)
        add = free & np.isin(cc, blobs) & near & (np.log(models[k][idx]) >= np.log(bg_model[idx]))
        masks[k] = m | add
        free &= ~add

