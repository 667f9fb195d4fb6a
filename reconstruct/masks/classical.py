"""The classical tracker: DIS optical flow propagation, GrabCut refinement, MediaPipe hands, re-detection.

Every mask is carried from frame to frame by warping it with dense optical flow and
snapping the warped mask to the image: with GrabCut inside a narrow band (``refine =
grabcut``), or jointly for all instances with their colour models and, when the clip
has depth, the RANSAC table plane (``refine = colour``). Anchors (a prompt, a hand's
landmarks, an automatic detection, a re-detection) restart the propagation, forward
and backward. All processing happens at ``work_size``; label maps come back at full size.
"""

from __future__ import annotations

import collections
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS, LABEL_LEFT_HAND, LABEL_RIGHT_HAND
from hoicap.log import get_logger, progress
from hoicap.reconstruct.masks.auto_checks import body_behind_wrists
from hoicap.reconstruct.masks.config import MaskConfig
from hoicap.reconstruct.masks.hands import HandIdentities, MediaPipeHands, landmark_mask, mediapipe_available
from hoicap.reconstruct.masks.prompts import Prompt

log = get_logger("masks")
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

    def warp(self, mask: np.ndarray, src: int, dst: int) -> np.ndarray:
        """A mask (uint8 [h, w]) of frame ``src`` carried to frame ``dst`` (backward warping with flow dst->src)."""
        f = self.flow(dst, src)
        return cv2.remap(mask, self._gx + f[..., 0], self._gy + f[..., 1], cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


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


def _keep_overlapping(mask: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """The connected components of ``mask`` that overlap ``prior`` by at least 30% of their area."""
    n, cc, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    overlap = np.bincount(cc[prior], minlength=n)
    keep = overlap >= 0.3 * stats[:, cv2.CC_STAT_AREA]
    keep[0] = False
    return keep[cc]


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


def _largest(mask: np.ndarray) -> np.ndarray:
    n, cc, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    return cc == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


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
#: a tracked hand's area from one frame to the next, at least / at most this factor of the previous one
_HAND_SHRINK, _HAND_GROWTH = 0.8, 1.2
#: frames of area history: an instance that grew past 1.25x its largest area over them (or its reference
#: area) took another's pixels, which a re-detection of that other may take back
_AREA_MEMORY = 15
#: with depth, a re-detection may take the pixels of an instance that grew past this factor of its largest area
_TAKE_BACK = 1.25
#: a colour re-detection keeps a piece of at least this fraction of the instance's reference area: a hand coming
#: back from behind an object or the other hand shows its fingertips first, an object most of itself
_FOUND_HAND, _FOUND_OBJECT = 0.1, 0.3


def _taken(forbid: np.ndarray, priors: dict[int, np.ndarray], held: dict[int, np.ndarray],
           largest: dict[int, float], label: int, with_depth: bool, painted: np.ndarray | None = None
           ) -> np.ndarray:
    """What a re-detection of ``label`` may not take (bool [h, w]): ``forbid``, the pixels of other labels in
    ``painted`` (the frame's label map so far: instances tracked there already, e.g. in the forward sweep
    when this one is carried backward) and every other instance's prior and the pixels it holds (``held``),
    except, with depth, those of an instance that has grown past ``_TAKE_BACK`` times its ``largest`` area."""
    taken = forbid.copy() if painted is None else forbid | ((painted > 0) & (painted != label))
    for k, p in priors.items():
        if k != label and (not with_depth or held[k].sum() <= _TAKE_BACK * largest[k]):
            taken |= p | held[k]
    return taken


def _hand_area_limits(prev: float, largest: float | None = None) -> tuple[float, float]:
    """A tracked hand's (min, max) area (px) in the joint assignment from its previous area: it neither doubles
    nor halves in one frame; ``largest`` given (with depth), it may always grow back to that area."""
    lo, hi = _HAND_SHRINK * prev, _HAND_GROWTH * prev + 16
    return lo, hi if largest is None else max(hi, float(largest))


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


#: a hand drawn from landmarks whose skeleton core lies more than this fraction under other instances' cores is
#: being swallowed by them (an object's warped mask slid over it), not partly hidden behind what it holds
_SWALLOWED = 0.2
#: an automatic object without depth: at most this fraction of its pixels may be coloured like the hand, and at
#: least half of them must lie farther than ``_SLIVER`` px (work size) from it
_SKIN_MAX, _SLIVER = 0.35, 6.0
#: ... and, tracked through the clip, show apart from the hands on at least this many frames
_APART_FRAMES = 3
#: ... and match the background plate in at most this fraction of its tracked pixels (a table patch: nearly all)
_PLATE_OBJECT = 0.85
#: ... and lie on the forearms beyond the wrists in at most this fraction of its tracked pixels (the sleeve)
_ARM_MAX = 0.15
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


@dataclass
class _Instance:
    """One tracked label: anchors (frame -> prior mask + optional sure mask) and how far to propagate."""

    label: int
    name: str
    anchors: dict[int, tuple[np.ndarray, np.ndarray | None]]
    #: frames a mask is propagated beyond its last anchor (None = unlimited)
    reach: int | None = None
    redetect: bool = True
    #: how far (px) a refined mask may reach beyond its prior (None = the refinement band)
    leash: int | None = None
    #: found automatically: never takes what a hand's landmark drawing covers (the hand's own edge)
    auto: bool = False


class ClassicalTracker:
    """Hands and objects through a clip; see the module docstring."""

    def __init__(self, cfg: MaskConfig) -> None:
        self.cfg = cfg
        self.plate: np.ndarray | None = None  #: the background plate of the clip being tracked (run sets it)

    # -- hands ------------------------------------------------------------------------------------
    def detect_hands(self, frames: Frames) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """MediaPipe on every frame (full size): landmarks 2D [F, 2, 21, 2] px, 3D [F, 2, 21, 3], scores [F, 2]."""
        from hoicap.reconstruct.masks.result import empty_landmarks

        l2, l3, sc = empty_landmarks(frames.n)
        info: dict[str, Any] = {"detector": "none"}
        if self.cfg.hands.detector != "mediapipe":
            info["why"] = f"hands.detector = {self.cfg.hands.detector}"
            return l2, l3, sc, info
        if not mediapipe_available():
            info["why"] = "MediaPipe is not installed; hands come from prompts only"
            log.warning("MediaPipe is not installed: hands come from prompts only (%s)", info["why"])
            return l2, l3, sc, info
        det = MediaPipeHands(self.cfg.hands, static=not self.cfg.hands.video_mode)
        ids = HandIdentities(self.cfg.hands)
        per_frame = []
        t = time.perf_counter()
        try:
            for i in progress(range(frames.n), "hand landmarks", total=frames.n):
                dets = det.detect(frames.rgb(i))  # at work size; landmarks scaled back to full-size pixels
                for d in dets:
                    d.xy = d.xy / frames.scale
                per_frame.append(dets)
        finally:
            det.close()
        for i, pair in enumerate(ids.assign_clip(per_frame)):
            for s, d in enumerate(pair):
                if d is not None:
                    l2[i, s], l3[i, s], sc[i, s] = d.xy, d.xyz, d.score
        info = {"detector": "mediapipe", "frames_with_detection": sum(bool(d) for d in per_frame),
                "tracklets": ids.tracklets, "handedness_overruled": ids.overruled,
                "orientation": getattr(ids, "orientation", None),
                "seconds": round(time.perf_counter() - t, 3)}
        return l2, l3, sc, info

    @staticmethod
    def _given_hands(frames: Frames, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                     dict[str, Any]]:
        """Landmarks given by the caller (float [F, 2, 21, 2] px, shape checked by :func:`track_clip`) as the
        tracker's hands (3D unknown: NaN)."""
        from hoicap.reconstruct.masks.result import empty_landmarks

        lm = np.asarray(landmarks, np.float32)
        l2, l3, sc = empty_landmarks(frames.n)
        seen = np.isfinite(lm).all(axis=(2, 3))
        l2[seen] = lm[seen]
        sc[seen] = 1.0
        return l2, l3, sc, {"detector": "given", "frames_with_detection": int(seen.any(axis=1).sum())}

    # -- the whole clip -------------------------------------------------------------------------------
    def run(self, frames: Frames, prompts: list[Prompt], depth: Callable[[int], np.ndarray | None] | None = None,
            K: np.ndarray | None = None, landmarks: np.ndarray | None = None) -> dict[str, Any]:
        """Track everything; returns label maps at full size, label names, landmarks and info.

        ``landmarks`` (float32 [F, 2, 21, 2] full-size px, NaN = hand not seen): hand landmarks from the caller,
        used instead of MediaPipe's (unless ``hands.detector`` is off)."""
        cfg = self.cfg
        t0 = time.perf_counter()
        flows = FlowCache(frames, cfg.flow)
        if landmarks is not None and cfg.hands.detector != "off":
            l2, l3, sc, hand_info = self._given_hands(frames, landmarks)
        else:
            l2, l3, sc, hand_info = self.detect_hands(frames)
        self._support(frames, depth, K)
        has_depth = any(a is not None for a in self.above)
        self.plate = background_plate(frames) if not has_depth else None
        self.refine = cfg.refine if cfg.refine != "auto" else "colour"
        names: dict[int, str] = {}
        instances: list[_Instance] = []
        # hands: landmark anchors, plus prompts naming a hand
        for label, s in ((LABEL_LEFT_HAND, 0), (LABEL_RIGHT_HAND, 1)):
            anchors: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
            for i in np.nonzero(~np.isnan(l2[:, s, 0, 0]))[0]:
                xy = l2[i, s] * frames.scale
                hc = cfg.hands
                prior = landmark_mask(xy, (frames.h, frames.w), hc.finger_width, 1.0, hc.wrist_length,
                                      hc.wrist_width).astype(bool)
                sure = landmark_mask(xy, (frames.h, frames.w), hc.finger_width, 0.35, 0.5 * hc.wrist_length,
                                     hc.wrist_width).astype(bool)
                anchors[int(i)] = (prior, sure)
            prompted = [p for p in prompts if p.name == HAND_LABELS[label]]
            for p in prompted:
                anchors[p.frame] = (self._prompt_mask(frames, p, self._forbid(p.frame, None, frames)), None)
            if anchors:
                names[label] = HAND_LABELS[label]
                reach = None if prompted else cfg.hands.keep_frames
                # a hand known from its landmarks stays close to them: skin-coloured surroundings (a teddy bear,
                # wooden blocks) must not be taken for it
                leash = None if prompted else max(2, cfg.band // 3)
                instances.append(_Instance(label, HAND_LABELS[label], anchors, reach, redetect=bool(prompted),
                                           leash=leash))
        empty = np.zeros((frames.n, frames.h, frames.w), np.uint8)
        # objects from prompts
        label = FIRST_OBJECT_LABEL
        objs: dict[str, _Instance] = {}
        for p in prompts:
            if p.is_hand:
                continue
            if p.name not in objs:
                objs[p.name] = _Instance(label, p.name, {})
                names[label] = p.name
                label += 1
            forbid = self._forbid(p.frame, empty)
            objs[p.name].anchors[p.frame] = (self._prompt_mask(frames, p, forbid), None)
        maps = self._track_all(frames, flows, instances + list(objs.values()), empty)
        auto_info: dict[str, Any] = {"mode": cfg.objects.mode}
        if cfg.objects.mode in ("auto", "both") and not has_depth and not cfg.objects.auto_without_depth:
            auto_info["skipped"] = ("no depth: automatic objects from optical flow alone are off by default "
                                    "(objects.auto_without_depth = true turns them on); prompt the objects")
        elif cfg.objects.mode in ("auto", "both"):
            found, maps = self._auto_objects(frames, flows, maps, depth, K, label, l2 * frames.scale)
            auto_info["found"] = [{"name": a.name, "frame": next(iter(a.anchors)), "why": w} for a, w in found]
            auto_info["rejected"] = dict(self.auto_rejected)
            for inst, _ in found:
                names[inst.label] = inst.name
        full = self._to_full(frames, maps)
        return {"label_maps": full, "label_names": names, "landmarks_2d": l2, "landmarks_3d": l3,
                "hand_scores": sc,
                "info": {"hands": hand_info, "objects": auto_info, "work_size": [frames.w, frames.h],
                         "refine": self.refine,
                         "seconds": round(time.perf_counter() - t0, 3), "flow_seconds": round(flows.seconds, 3)}}

    def _support(self, frames: Frames, depth: Callable[[int], np.ndarray | None] | None,
                 K: np.ndarray | None) -> None:
        """With depth: per frame, pixels on the table plane or far behind it (never hand/object) and pixels
        standing on the table (hand or object). Without depth both are None."""
        self.background: list[np.ndarray | None] = [None] * frames.n
        self.above: list[np.ndarray | None] = [None] * frames.n
        if depth is None or K is None:
            return
        plane = None
        oc = self.cfg.objects
        for i in range(frames.n):
            d = depth(i)
            if d is None:
                continue
            above, bg, plane = _above_table(d, K, frames, oc.plane_distance, oc.min_height, plane)
            if above is None:
                continue
            # pixels without depth count as background unless they lie next to something on the table; what
            # the on-table regions enclose (a bowl's inside, the coffee in a mug, table seen through a handle)
            # is left to the colour models
            near = _within(above, max(3, self.cfg.band // 2))
            self.above[i], self.background[i] = above, (bg | ~near) & ~_holes(above)
        self.plane = plane

    def _forbid(self, i: int, base: np.ndarray | None, frames: Frames | None = None) -> np.ndarray:
        """Pixels instance ``i`` may not take: other labels of ``base`` and (with depth) table and walls."""
        f = base[i] > 0 if base is not None else np.zeros((frames.h, frames.w), bool)  # type: ignore[union-attr]
        bg = self.background[i] if hasattr(self, "background") else None
        return f | bg if bg is not None else f

    def _to_full(self, frames: Frames, maps: np.ndarray) -> np.ndarray:
        if frames.scale >= 1.0:
            return maps
        return np.stack([cv2.resize(m, (frames.W, frames.H), interpolation=cv2.INTER_NEAREST) for m in maps])

    def _prompt_mask(self, frames: Frames, p: Prompt, forbid: np.ndarray | None) -> np.ndarray:
        rgb = frames.rgb(p.frame)
        s = frames.scale
        if p.box is not None:
            x0, y0, x1, y1 = p.region()
            box = (int(x0 * s), int(y0 * s), int(np.ceil(x1 * s)), int(np.ceil(y1 * s)))
            above = self.above[p.frame] if hasattr(self, "above") else None
            inside = np.zeros(rgb.shape[:2], bool)
            inside[box[1]:box[3], box[0]:box[2]] = True
            if above is not None and (above & inside).sum() > 0.1 * inside.sum():
                # depth: what stands on the table inside the box, snapped to the image
                cand = cv2.morphologyEx((above & inside).astype(np.uint8), cv2.MORPH_CLOSE, _disc(2)).astype(bool)
                sure = cv2.erode((above & inside).astype(np.uint8), _disc(1)).astype(bool)
                out = forbid | ~inside if forbid is not None else ~inside
                m = grabcut_refine(rgb, _largest(cand & ~out), max(3, self.cfg.band // 2), 5, sure, out)
            else:
                plate = self.plate
                off = None if plate is None else ~_on_plate(rgb, plate) & inside
                if off is not None and p.is_hand and off.sum() > _PLATE_OWN * inside.sum():
                    # a static camera's plate: what looks like the empty background inside the box is background
                    # (GrabCut alone splits a hand into its lit and shaded halves)
                    m = grabcut_box(rgb, box, 5, forbid)
                    if forbid is not None:
                        off &= ~forbid
                    n, cc, stats, _ = cv2.connectedComponentsWithStats(off.astype(np.uint8), connectivity=8)
                    overlap = np.bincount(cc[m & off], minlength=n)
                    keep = overlap >= 0.1 * stats[:, cv2.CC_STAT_AREA]
                    keep[0] = False
                    m |= keep[cc]  # the off-plate pieces GrabCut's mask lies on
                else:
                    m = grabcut_box(rgb, box, 5, forbid)
        else:
            m = grabcut_points(rgb, np.asarray(p.points) * s, 5, forbid)
        return m

    # -- propagation ----------------------------------------------------------------------------------
    def _track_all(self, frames: Frames, flows: FlowCache, instances: list[_Instance], base: np.ndarray) -> np.ndarray:
        """Track all instances jointly through the clip and paint them onto a copy of ``base`` (its labels win).

        A forward sweep carries each instance from its first anchor to the end, a backward sweep from its first
        anchor to the start. In each frame every instance's prior is its anchor or its warped previous mask;
        GrabCut refines each prior while the other instances' cores and (with depth) the table are background.
        """
        out = base.copy()
        insts = [x for x in instances if x.anchors]
        if not insts:
            return out
        firsts = {x.label: min(x.anchors) for x in insts}
        state: dict[int, dict[str, Any]] = {x.label: {"prev": None, "since": 0, "lost": False, "ref": {},
                                                      "areas": (), "peak": 0} for x in insts}
        models: dict[int, np.ndarray] = {}
        # static camera without depth: a hand that is not part of the background plate where it was first seen
        # (it moves) never takes pixels that look like the plate (its shadow, the table, a wall it passed)
        plate = self.plate
        off_plate: set[int] = set()
        if plate is not None:
            for x in insts:
                first = x.anchors[firsts[x.label]][0]
                if x.label in HAND_LABELS and first.any() and \
                        np.mean(_on_plate(frames.rgb(firsts[x.label]), plate)[first]) < _PLATE_OWN:
                    off_plate.add(x.label)
        for direction, order in ((1, range(frames.n)), (-1, range(frames.n - 1, -1, -1))):
            for st in state.values():
                st.update(prev=None, since=0, lost=False, areas=())
            for i in order:
                active = [x for x in insts if (i >= firsts[x.label]) == (direction == 1)
                          or (direction == -1 and i == firsts[x.label])]
                if direction == -1:
                    for x in active:  # the backward sweep starts from the forward result at the first anchor
                        if i == firsts[x.label]:
                            st = state[x.label]
                            st["prev"] = out[i] == x.label
                            st["lost"] = False
                    active = [x for x in active if i < firsts[x.label]]
                if not active:
                    continue
                priors: dict[int, tuple[np.ndarray, np.ndarray | None, str]] = {}
                for x in active:
                    st = state[x.label]
                    if i in x.anchors:
                        prior, sure = x.anchors[i]
                        priors[x.label] = (prior, sure, "anchor")
                    elif st["prev"] is None or (x.reach is not None and st["since"] >= x.reach):
                        st["prev"] = None
                    elif st["lost"]:
                        priors[x.label] = (st["prev"], None, "lost")
                    else:
                        warped = flows.warp(st["prev"].astype(np.uint8), i - direction, i).astype(bool)
                        priors[x.label] = (warped, None, "warp")
                rgb = frames.rgb(i)
                bg = self._forbid(i, base)
                veto = None
                if off_plate & set(priors):  # the plate test where the refinement looks (the whole frame below,
                    # only for a re-detection)
                    win = _window([p[0] for p in priors.values()], 3 * self.cfg.band + 2)
                    on_plate = np.zeros(rgb.shape[:2], bool)
                    if win is not None:
                        on_plate[win] = _on_plate(rgb[win], plate[win])
                    veto = {k: on_plate for k in off_plate & set(priors)}
                plate_full: list[np.ndarray] = []
                above_i = self.above[i] if hasattr(self, "above") else None
                motion = functools.partial(self._motion, flows, i, i - direction)
                cores = {k: cv2.erode(p[0].astype(np.uint8), _disc(2)).astype(bool) for k, p in priors.items()}
                # a hand drawn from its landmarks on this frame that another instance's core swallows (an object
                # whose warped mask slid over the hand) keeps its skeleton's core: the others may not take it.
                # A hand only partly covered (fingers behind the object it holds) is left to the refinement.
                drawn = []
                for k, p in priors.items():
                    if k in HAND_LABELS and p[2] == "anchor" and p[1] is not None and p[1].any():
                        covered = np.zeros(rgb.shape[:2], bool)
                        for k2, c in cores.items():
                            if k2 != k:
                                covered |= c
                        if np.mean(covered[p[1]]) > _SWALLOWED:
                            drawn.append(k)
                if drawn:
                    held_by_hand = np.zeros(rgb.shape[:2], bool)
                    for k in drawn:
                        held_by_hand |= priors[k][1]
                    for k in cores:
                        if k not in drawn:
                            cores[k] &= ~held_by_hand
                    veto = dict(veto or {})
                    for k in priors:
                        if k not in drawn:
                            veto[k] = held_by_hand | veto[k] if k in veto else held_by_hand
                # a hand carried by the flow (its landmarks lost) never takes what another hand's landmark drawing
                # covers on this frame: the drawing is this frame's evidence, the carried mask is stale (the two
                # are the same colour, and a tie went to the carried hand, which then swallowed the seen one)
                drawings = {k: p[0] for k, p in priors.items() if k in HAND_LABELS and p[2] == "anchor"
                            and p[1] is not None}
                for k, p in priors.items():
                    others = [d for k2, d in drawings.items() if k2 != k]
                    if k in HAND_LABELS and p[2] == "warp" and others:
                        seen = np.logical_or.reduce(others)
                        veto = dict(veto or {})
                        veto[k] = seen | veto[k] if k in veto else seen
                        cores[k] &= ~seen
                # an object found automatically never takes what a hand's landmark drawing covers (grown by half a
                # band): the hand's own edge the hand mask missed is skin, not the object
                guarded = [x.label for x in active if x.auto and x.label in priors]
                hand_drawn = [p[0] for k, p in priors.items() if k in HAND_LABELS and p[2] == "anchor"
                              and p[1] is not None]
                if guarded and hand_drawn:
                    near_hand = _within(np.logical_or.reduce(hand_drawn), max(2, self.cfg.band // 2))
                    veto = dict(veto or {})
                    for k in guarded:
                        veto[k] = near_hand | veto[k] if k in veto else near_hand
                    for k in guarded:
                        cores[k] &= ~near_hand
                results: dict[int, np.ndarray] = {}
                joint: dict[int, np.ndarray] = {}
                if self.refine == "colour":
                    todo = {k: p[0] & ~bg for k, p in priors.items()
                            if p[2] == "warp" or (p[2] == "anchor" and p[1] is not None)}
                    todo = {k: v for k, v in todo.items() if k in models}
                    # hands drawn from landmarks (without depth too) are assigned jointly with the others: their
                    # colour model is refreshed from every landmark frame (half old, half new), so it follows the
                    # light; the joint assignment keeps a hand's mask off the objects and the other hand, where
                    # GrabCut per hand (the previous choice without depth) let them overlap (RGB-only hands J
                    # 0.784 -> 0.821 on the tuning seed 3)
                    # a hand keeps near its last area: it cannot double in one frame (spill onto its shadow or a
                    # skin-coloured surface), nor lose most of itself to the other, same-coloured hand
                    # (with depth, table and walls are background already: a hand that comes out from behind the
                    # object it holds may grow back to its largest area in the clip at once)
                    limits = {k: _hand_area_limits(a, max(state[k]["ref"].get("area", 0), state[k]["peak"])
                                                   if above_i is not None else None)
                              for k in todo if k in HAND_LABELS and priors[k][2] == "warp"
                              and (a := float(state[k]["prev"].sum())) > 0}
                    if todo:
                        joint = refine_joint(rgb, todo, models, self.cfg.band,
                                             self.background[i] if hasattr(self, "background") else None,
                                             self.above[i] if hasattr(self, "above") else None, limits=limits,
                                             veto=veto)
                # each instance's largest area: its reference area or, recently, more
                largest = {k: max((state[k]["ref"].get("area", 0), *state[k]["areas"])) for k in priors}
                for x in active:
                    if x.label not in priors:
                        continue
                    prior, sure, kind = priors[x.label]
                    st = state[x.label]
                    forbid = bg.copy()
                    for k, c in cores.items():
                        if k != x.label:
                            forbid |= c
                    # a re-detection takes nothing another instance holds, is about to hold or was given on this
                    # frame by the forward sweep (a hidden hand would otherwise come back as the fingers of the
                    # other hand, a hand carried backward as the other hand or the bottle), unless, with depth, that
                    # instance has grown well beyond its largest area (it took this one's pixels when they
                    # touched; without depth the same-coloured pixels a re-detection would take back from the
                    # other hand are as often that hand's own)
                    held = {k: joint.get(k, p[0]) | results.get(k, p[0]) for k, p in priors.items()}
                    taken = _taken(forbid, {k: p[0] for k, p in priors.items()}, held, largest, x.label,
                                   above_i is not None, out[i])
                    # where it may be found again: with depth what stands on the table, with a background plate
                    # what is not the plate
                    fg = functools.partial(_search_region, above_i, x.label in (veto or {}), rgb, plate, plate_full)
                    found_frac = _FOUND_HAND if x.label in HAND_LABELS else _FOUND_OBJECT
                    if kind == "lost":
                        m = None
                        if x.redetect:
                            m = self._redetect_colour(rgb, models.get(x.label), st, taken, fg(), motion,
                                                      found_frac)
                            if m is None:
                                m = self._redetect(rgb, st["ref"], forbid)
                        if m is None:
                            continue
                        st["lost"] = False
                    elif kind == "anchor" and sure is None:
                        m = prior & ~forbid
                    elif x.label in joint:
                        m = joint[x.label] & ~bg
                    else:
                        m = grabcut_refine(rgb, prior & ~forbid, self.cfg.band, self.cfg.grabcut_iters, sure, forbid,
                                       self.cfg.grabcut_pixels)
                    if x.auto and veto is not None and x.label in veto:
                        m = m & ~veto[x.label]
                    if kind == "anchor":
                        st["since"] = 0
                        st["lost"] = False  # an anchor says where it is: carry it on from here
                        st["ref"] = {"area": max(int(m.sum()), 1), "hist": _hist(rgb, m)}
                        if m.any():
                            models[x.label] = colour_hist(rgb, m) if x.label not in models else \
                                0.5 * models[x.label] + 0.5 * colour_hist(rgb, m)
                    else:
                        st["since"] += 1
                        # an object shows new faces as it turns: its model follows slowly; skin looks the same in
                        # every pose, and a hand's model that followed its mask would learn its shadow and the
                        # surfaces it touches, and creep onto them
                        if m.any() and x.label in models and x.label not in HAND_LABELS:
                            models[x.label] = 0.9 * models[x.label] + 0.1 * colour_hist(rgb, m)
                    if kind == "warp" and st["ref"] and m.sum() > self.cfg.objects.max_growth * st["ref"]["area"]:
                        m = prior & ~forbid  # the refinement spilled onto the surroundings: keep the warped mask
                    if st["ref"] and m.sum() < self.cfg.objects.lost_ratio * st["ref"]["area"] and x.redetect:
                        # mostly hidden or lost: look for it again, keep the remainder meanwhile
                        found = self._redetect_colour(rgb, models.get(x.label), st, taken, fg(), motion,
                                                      found_frac)
                        if found is not None and found.sum() > m.sum():
                            m = found
                    if m.sum() < 8:
                        st["lost"] = True
                        continue
                    if m.sum() >= self.cfg.objects.lost_ratio * st["ref"].get("area", 0):
                        ys, xs = np.nonzero(m)
                        st["centre"] = (float(xs.mean()), float(ys.mean()))
                    if x.leash is not None:
                        m &= _within(prior, x.leash)
                    results[x.label] = m
                    st["prev"] = m
                    st["areas"] = (st["areas"] + (int(m.sum()),))[-_AREA_MEMORY:]
                    st["peak"] = max(st["peak"], int(m.sum()))
                # paint: a pixel claimed twice goes to the instance whose prior holds it
                for k, m in results.items():
                    free = out[i] == 0
                    contested = np.zeros_like(m)
                    for k2, m2 in results.items():
                        if k2 != k:
                            contested |= m2
                    mine = m & (~contested | priors[k][0])
                    out[i][mine & free] = k
        return out

    @staticmethod
    def _motion(flows: FlowCache, i: int, j: int) -> np.ndarray:
        """How far (px [h, w]) each pixel of frame ``i`` moves towards frame ``j`` against the background (the
        median flow), or zeros outside the clip."""
        if not 0 <= j < flows.frames.n:
            return np.zeros((flows.frames.h, flows.frames.w), np.float32)
        f = flows.flow(i, j)
        return np.linalg.norm(f - np.median(f.reshape(-1, 2), axis=0), axis=2)

    @staticmethod
    def _moves_on(frames: Frames, flows: FlowCache, comp: np.ndarray, i: int, steps: int, speed: float) -> bool:
        """Whether the region ``comp`` of frame ``i`` keeps moving (relative to the background) over the next
        two frames: most of it, carried by the flow, still moves faster than ``speed``."""
        m = comp.astype(np.uint8)
        for j in range(i + 1, min(frames.n - 1, i + 3)):
            m = flows.warp(m, j - 1, j)
            if m.sum() < 0.3 * comp.sum():
                return False
            f = flows.flow(j, j + 1)
            rel = np.linalg.norm(f - np.median(f.reshape(-1, 2), axis=0), axis=2)
            if np.median(rel[m > 0]) < speed:
                return False
        return True

    def _redetect_colour(self, rgb: np.ndarray, model: np.ndarray | None, st: dict[str, Any],
                         forbid: np.ndarray, above: np.ndarray | None = None,
                         motion: Callable[[], np.ndarray] | None = None, min_frac: float = _FOUND_OBJECT
                         ) -> np.ndarray | None:
        """Find a lost instance by its colour model: unclaimed pixels that it explains much better than the rest
        of the frame does (with ``above``, from depth what stands on the table or from a background plate what
        is not the plate: unclaimed pixels of it that it explains better than the whole frame does), as a
        component of at least ``min_frac`` of its reference area near where it was last seen.
        Without ``above`` the component must also move against the background (``motion()``: px [h, w]) or lie
        where the instance was last seen: a still, skin-coloured patch of wall is not a hand coming back."""
        ref = st.get("ref") or {}
        if model is None or not ref:
            return None
        idx = _bin_index(rgb)
        if above is not None:
            ratio = np.log(model[idx]) - np.log(colour_hist(rgb, np.ones(forbid.shape, bool))[idx])
            cand = (ratio > 0.5) & above & ~forbid
        else:
            ratio = np.log(model[idx]) - np.log(colour_hist(rgb, ~forbid)[idx])
            cand = (ratio > 1.5) & ~forbid
        cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, _disc(1))
        n, cc, stats, cents = cv2.connectedComponentsWithStats(cand, connectivity=8)
        h, w = forbid.shape
        centre = st.get("centre")
        reach = 0.35 * max(h, w)
        best, moving = None, None
        for k in range(1, n):
            area = stats[k, cv2.CC_STAT_AREA]
            if not min_frac * ref["area"] <= area <= 3.0 * ref["area"]:
                continue
            dist = 0.0 if centre is None else float(np.hypot(*(cents[k] - np.asarray(centre))))
            if dist > reach:
                continue
            if above is None and motion is not None and dist > 2 * self.cfg.band:
                moving = motion() if moving is None else moving
                if float(np.median(moving[cc == k])) < 0.5:
                    continue
            score = area / ref["area"] - dist / reach
            if best is None or score > best[0]:
                best = (score, k)
        if best is None:
            return None
        comp = cc == best[1]
        return refine_joint(rgb, {1: comp}, {1: model}, self.cfg.band)[1] & ~forbid

    def _redetect(self, rgb: np.ndarray, ref: dict[str, Any], forbid: np.ndarray) -> np.ndarray | None:
        """Find a lost object again by its colour histogram (back-projection, then GrabCut); None if not found."""
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        bp = cv2.calcBackProject([hsv], [0, 1], ref["hist"], [0, 180, 0, 256], 1)
        bp[forbid] = 0
        cand = cv2.morphologyEx((bp > 64).astype(np.uint8), cv2.MORPH_OPEN, _disc(1))
        n, cc, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=8)
        best = None
        for k in range(1, n):
            area = stats[k, cv2.CC_STAT_AREA]
            if not 0.3 * ref["area"] <= area <= 3.0 * ref["area"]:
                continue
            comp = cc == k
            d = cv2.compareHist(ref["hist"], _hist(rgb, comp), cv2.HISTCMP_BHATTACHARYYA)
            if d <= self.cfg.objects.redetect_max_distance and (best is None or d < best[0]):
                best = (d, comp)
        if best is None:
            return None
        return grabcut_refine(rgb, best[1], self.cfg.band, max(1, self.cfg.grabcut_iters), None, forbid)

    def _stands_apart(self, tracked: np.ndarray, maps: np.ndarray, label: int, landmarks: np.ndarray | None,
                      min_px: float) -> bool:
        """Whether an automatic object (``label`` in the label maps ``tracked`` [F, h, w]) shows apart from the
        hands on at least ``_APART_FRAMES`` frames: at least half of its pixels farther than 2 x ``_SLIVER`` px
        from the hand masks of ``maps`` and their landmark drawings. An object held or moved by a hand does
        (it stood somewhere before, it is put down, or it is larger than the hand's edge); a strip of the
        hand's shaded edge or its shadow, moving with it all along, never does."""
        apart = 0
        shape = tracked.shape[1:]
        for j in range(len(tracked)):
            obj = tracked[j] == label
            if obj.sum() < min_px:
                continue
            hands = (maps[j] == LABEL_LEFT_HAND) | (maps[j] == LABEL_RIGHT_HAND)
            if landmarks is not None:
                hands |= self._drawn_hands(landmarks[j], shape)
            if float(np.mean(_distance(hands)[obj] > 2 * _SLIVER)) >= 0.5:
                apart += 1
                if apart >= _APART_FRAMES:
                    return True
        return False

    def _tracked_unlike_object(self, frames: Frames, tracked: np.ndarray, maps: np.ndarray, label: int,
                               landmarks: np.ndarray | None = None) -> str:
        """Why an automatic object tracked through the clip (``label`` in ``tracked`` [F, h, w]) is no object, or
        "": over every 4th frame, most of its pixels coloured like the clip's hands (the skin model of all hand
        masks, against everything else: fingertips the detector missed), or, on a static camera, most of its
        pixels matching the background plate (a patch of the table the flow slid over), or touching the image border
        on most frames or lying along the forearms beyond the wrists (``landmarks`` [F, 2, 21, 2] px at work
        size; more than ``_ARM_MAX`` of its pixels): the sleeve or the clothes the flow followed from the arm."""
        sample = [j for j in range(0, frames.n, 4) if (tracked[j] == label).any()]
        if not sample:
            return "empty when tracked"
        if self._skin_models is None:
            hand_px = [(frames.rgb(j), (maps[j] == LABEL_LEFT_HAND) | (maps[j] == LABEL_RIGHT_HAND))
                       for j in range(0, frames.n, 4)]
            skin = np.concatenate([im[m] for im, m in hand_px]) if hand_px else np.zeros((0, 3), np.uint8)
            rest = np.concatenate([im[~m][::7] for im, m in hand_px]) if hand_px else np.zeros((0, 3), np.uint8)
            self._skin_models = (colour_hist(skin[None], np.ones((1, len(skin)), bool)),
                                 colour_hist(rest[None], np.ones((1, len(rest)), bool)))
        skin_model, rest_model = self._skin_models
        skin_px = plate_px = total = border = arm_px = 0
        for j in sample:
            obj = tracked[j] == label
            border += int(obj[0].any() or obj[-1].any() or obj[:, 0].any() or obj[:, -1].any())
            if landmarks is not None:
                arm_px += int((obj & _forearms(landmarks[j], obj.shape)).sum())
            rgb = frames.rgb(j)
            idx = _bin_index(rgb[obj])
            skin_px += int((skin_model[idx] > rest_model[idx]).sum())
            if self.plate is not None:
                plate_px += int(_on_plate(rgb, self.plate)[obj].sum())
            total += int(obj.sum())
        if skin_px > _SKIN_MAX * total:
            return "tracked: skin-coloured"
        if border > 0.5 * len(sample):
            return "tracked: enters from the border"  # the arm, the sleeve, the clothes
        if arm_px > _ARM_MAX * total:
            return "tracked: along the forearm"
        if landmarks is not None and body_behind_wrists(tracked, maps, label, landmarks, sample):
            return "tracked: the body behind the wrists"  # the torso, a sleeve, the lap
        log.debug("automatic object %d: skin %.2f, plate %.2f", label, skin_px / total, plate_px / total)
        if plate_px > _PLATE_OBJECT * total:
            return "tracked: mostly the background plate"
        return ""

    def _drawn_hands(self, landmarks: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """The landmark drawings (bool [h, w]) of the hands seen on a frame (landmarks [2, 21, 2] px at work
        size, NaN = not seen)."""
        hc = self.cfg.hands
        out = np.zeros(shape, bool)
        for xy in landmarks:
            if np.isfinite(xy).all():
                out |= landmark_mask(xy, shape, hc.finger_width, 1.0, hc.wrist_length, hc.wrist_width).astype(bool)
        return out

    # -- automatic objects ----------------------------------------------------------------------------
    def _auto_objects(self, frames: Frames, flows: FlowCache, maps: np.ndarray,
                      depth: Callable[[int], np.ndarray | None] | None, K: np.ndarray | None,
                      first_label: int, landmarks: np.ndarray | None = None
                      ) -> tuple[list[tuple[_Instance, str]], np.ndarray]:
        """Regions in contact with a hand that move with it (flow), or stand on the table next to it (depth).

        Without depth, on a static camera's background plate, a candidate must also not look like the plate
        (the table's texture the flow slid over, a shadow) and lie off the forearm: the band beyond each
        hand's wrist (``landmarks`` [F, 2, 21, 2] at work size) is the arm or the sleeve, not an object."""
        cfg = self.cfg.objects
        hw = frames.h * frames.w
        min_px = cfg.min_area * hw
        found: list[tuple[_Instance, str]] = []
        claimed = maps.copy()
        label = first_label
        plane = None
        rejected: collections.Counter[str] = collections.Counter()
        self.auto_rejected = rejected  # why candidates were refused (the stage's info)
        self._skin_models: tuple[np.ndarray, np.ndarray] | None = None  # this clip's, made on first use
        step = 1 if depth is not None else max(1, cfg.search_every)
        for i in range(0, frames.n - 1, step):
            if len(found) >= cfg.max_auto:
                break
            hands = (maps[i] == LABEL_LEFT_HAND) | (maps[i] == LABEL_RIGHT_HAND)
            if not hands.any():
                continue
            near = _within(hands, max(3, int(0.03 * max(frames.w, frames.h))))
            f = flows.flow(i, i + 1)
            rel = f - np.median(f.reshape(-1, 2), axis=0)  # motion relative to the background (camera motion)
            mag = np.linalg.norm(rel, axis=2)
            hand_v = np.median(rel[hands], axis=0)
            hand_speed = float(np.linalg.norm(hand_v))
            hand_area = int(hands.sum())
            idx = _bin_index(frames.rgb(i))
            skin = colour_hist(frames.rgb(i), hands)[idx] > colour_hist(frames.rgb(i), ~near)[idx]
            hand_dist = _distance(hands)
            use_depth = False
            d = depth(i) if depth is not None else None
            if d is not None and K is not None:
                above, _, plane = _above_table(d, K, frames, cfg.plane_distance, cfg.min_height, plane)
                if above is not None:
                    cand = above & (claimed[i] == 0) & ~hands
                    why = "stands above the table plane next to the hand (depth, RANSAC)"
                    use_depth = True
            off_plate = None
            if not use_depth:
                if hand_speed < 1.0:  # a still hand moves nothing
                    continue
                cand = (mag > 0.4 * hand_speed) & (claimed[i] == 0)
                why = "in contact with the hand and moving with it (optical flow)"
                if self.plate is not None:
                    off_plate = ~_on_plate(frames.rgb(i), self.plate)
                    cand &= off_plate
                    why += ", not the background plate"
                if landmarks is not None:
                    cand &= ~_forearms(landmarks[i], (frames.h, frames.w))
                    drawn = self._drawn_hands(landmarks[i], (frames.h, frames.w))
                    cand &= ~_within(drawn, max(2, self.cfg.band // 2))
                    hand_dist = _distance(hands | drawn)
            cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, _disc(2))
            n, cc, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=8)
            for k in range(1, n):
                area = stats[k, cv2.CC_STAT_AREA]
                if area < min_px or area > min(0.25 * hw, 3 * hand_area):
                    rejected["size"] += 1
                    continue
                x, y, bw, bh = stats[k, :4]
                edges = (x == 0) + (y == 0) + (x + bw >= frames.w) + (y + bh >= frames.h)
                if edges >= 2 or (edges and not use_depth):
                    rejected["enters from the border"] += 1
                    continue  # enters from the border: background or an arm, not an object in the hand
                comp = cc == k
                if not (comp & near).any():
                    rejected["not touching a hand"] += 1
                    continue
                if found and (comp & cv2.dilate((claimed[i] >= first_label).astype(np.uint8), _disc(3)) > 0).any():
                    rejected["a piece of an object found before"] += 1
                    continue  # touches an object found before: a piece of it, not a new object
                if float(np.mean(skin[comp])) > (0.5 if use_depth else _SKIN_MAX):
                    rejected["skin-coloured"] += 1
                    continue  # coloured like the hand: a part of it the hand mask missed, or the arm
                if not use_depth:
                    v = np.median(rel[comp], axis=0)
                    cos = float(v @ hand_v / (np.linalg.norm(v) * hand_speed + 1e-9))
                    ratio = float(np.linalg.norm(v) / (hand_speed + 1e-9))
                    if cos < 0.7 or not 0.4 <= ratio <= 2.5:
                        rejected["does not move with the hand"] += 1
                        continue  # does not move with the hand
                    diff = cv2.absdiff(frames.gray(i), frames.gray(i + 1))
                    if float(np.mean(diff[comp])) < 10.0:
                        rejected["the image does not change"] += 1
                        continue  # the image does not change there: flow bled over from the hand
                    if not self._moves_on(frames, flows, comp, i, 2 * hand_speed, 0.4 * hand_speed):
                        rejected["does not move on"] += 1
                        continue  # a flicker of the flow, not an object carried along
                m = grabcut_refine(frames.rgb(i), comp, self.cfg.band, max(1, self.cfg.grabcut_iters), None,
                                   claimed[i] > 0)
                if off_plate is not None:
                    m &= off_plate
                    m = _largest(m) if m.any() else m
                    if m.any() and float(np.mean(_shadow(frames.rgb(i), self.plate)[m])) > 0.5:
                        rejected["a shadow"] += 1
                        continue  # the plate darkened: the shadow of the hand or of what it carries
                if m.sum() < min_px or (not use_depth and float(np.mean(skin[m])) > _SKIN_MAX):
                    rejected["refined: too small or skin-coloured"] += 1
                    continue
                if not use_depth:
                    ys, xs = np.nonzero(m)
                    if ys.min() == 0 or xs.min() == 0 or ys.max() == frames.h - 1 or xs.max() == frames.w - 1:
                        rejected["refined: reaches the border"] += 1
                        continue  # the arm or the sleeve the refinement followed out of the image
                    if float(np.mean(hand_dist[m] > _SLIVER)) < 0.5:
                        rejected["a sliver along the hand"] += 1
                        continue  # the hand's own edge (mixed pixels, its shadowed side), not an object
                name = f"object_{label - first_label + 1}"
                inst = _Instance(label, name, {i: (m, None)}, auto=True)
                # track it through the clip now, so later candidates that are this object are not taken again
                tracked = self._track_all(frames, flows, [inst], claimed)
                if not use_depth:
                    if not self._stands_apart(tracked, maps, label, landmarks, min_px):
                        rejected["never apart from the hand"] += 1
                        continue  # the hand's own edge or its shadow, which moves with it all along
                    why_not = self._tracked_unlike_object(frames, tracked, maps, label, landmarks)
                    if why_not:
                        rejected[why_not] += 1
                        continue
                found.append((inst, why))
                claimed = tracked
                label += 1
                if len(found) >= cfg.max_auto:
                    break
        return found, claimed


#: the forearm beyond a hand's wrist, in palm lengths (wrist to middle MCP): how far and how wide
_FOREARM_LENGTH, _FOREARM_WIDTH = 4.0, 1.2


def _forearms(landmarks: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixels (bool [h, w]) of the forearms beyond the wrists of the hands seen on a frame (landmarks [2, 21, 2]
    px, NaN = not seen): a band from each wrist away from its middle MCP, where the arm or sleeve is."""
    m = np.zeros(shape, np.uint8)
    for xy in landmarks:
        if not np.isfinite(xy).all():
            continue
        palm = max(4.0, float(np.linalg.norm(xy[9] - xy[0])))
        d = (xy[0] - xy[9]) / palm
        a = np.round(xy[0] + 0.3 * palm * d).astype(np.int32)
        b = np.round(xy[0] + _FOREARM_LENGTH * palm * d).astype(np.int32)
        cv2.line(m, tuple(a), tuple(b), 1, max(1, int(round(_FOREARM_WIDTH * palm))))
    return m.astype(bool)


@functools.lru_cache(maxsize=4)
def _ray_dot(h: int, w: int, K: tuple[float, ...], plane: tuple[float, ...]) -> np.ndarray:
    """n . (x/z, y/z, 1) per pixel [h, w] for the plane normal n and intrinsics K (row-major 9-tuple)."""
    v, u = _pixel_grid(h, w)
    return (plane[0] * (u - K[2]) / K[0] + plane[1] * (v - K[5]) / K[4] + plane[2]).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column index arrays [h, w] (float32)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return v, u


def ransac_plane(pts: np.ndarray, dist: float, iters: int = 200, seed: int = 0) -> np.ndarray:
    """The dominant plane [4] (unit normal n, offset d: n . x + d = 0) of points [N, 3] (m): RANSAC over
    ``iters`` triples drawn with a fixed ``seed`` (the same points give the same plane, run after run; Open3D's
    multi-threaded RANSAC does not, even seeded), the triple with the most points within ``dist``, refitted to
    those inliers by least squares."""
    pts = np.asarray(pts, np.float64)
    rng = np.random.default_rng(seed)
    tri = pts[rng.integers(0, len(pts), size=(iters, 3))]  # [iters, 3, 3]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    counts = np.zeros(iters, np.int64)
    p32 = pts.astype(np.float32)
    for s in range(0, iters, 50):  # [N, 50] distances at a time
        e = slice(s, min(iters, s + 50))
        counts[e] = (np.abs(p32 @ normals[e].T.astype(np.float32) + offsets[e].astype(np.float32)) < dist).sum(0)
    counts[~ok] = -1
    b = int(np.argmax(counts))
    inliers = pts[np.abs(pts @ normals[b] + offsets[b]) < dist]
    if len(inliers) < 3:
        return np.array([*normals[b], offsets[b]])
    c = inliers.mean(axis=0)
    n = np.linalg.svd(inliers - c, full_matrices=False)[2][-1]
    return np.array([*n, -float(n @ c)])


def _above_table(depth_m: np.ndarray, K: np.ndarray, frames: Frames, dist: float, min_height: float,
                 plane: np.ndarray | None, max_height: float = 0.35
                 ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Pixels (work size, bool) between ``min_height`` and ``max_height`` above the dominant plane
    (:func:`ransac_plane`, fitted once), pixels with depth that are not (table, walls), and the plane [4]."""
    d = cv2.resize(depth_m, (frames.w, frames.h), interpolation=cv2.INTER_NEAREST)
    Ks = K.copy()
    Ks[:2] *= frames.scale
    v, u = _pixel_grid(frames.h, frames.w)
    ok = np.isfinite(d) & (d > 0)
    if ok.sum() < 100:
        return None, None, plane
    z = d[ok]
    if plane is not None:  # height = z * (n . ray) + d, with the per-pixel ray dot product cached
        ray = _ray_dot(frames.h, frames.w, tuple(Ks.ravel()), tuple(plane))
        h = z * ray[ok] + plane[3]
        above = np.zeros((frames.h, frames.w), bool)
        above[ok] = (h > min_height) & (h < max_height)
        background = np.zeros_like(above)
        background[ok] = (h <= min_height) | (h >= max_height)
        return above, background, plane
    pts = np.stack([(u[ok] - Ks[0, 2]) * z / Ks[0, 0], (v[ok] - Ks[1, 2]) * z / Ks[1, 1], z], 1)
    if plane is None:
        plane = ransac_plane(pts[:: max(1, len(pts) // 20000)], dist, 200)
        if plane[2] > 0:  # normal towards the camera (camera looks along +z)
            plane = -plane
    h = pts @ plane[:3] + plane[3]
    above = np.zeros((frames.h, frames.w), bool)
    # only what stands on the table, not the walls far behind it
    above[ok] = (h > min_height) & (h < max_height)
    background = np.zeros_like(above)
    background[ok] = (h <= min_height) | (h >= max_height)
    return above, background, plane
