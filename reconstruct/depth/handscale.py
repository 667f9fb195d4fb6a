"""Hand-lift on a moving camera posed by SfM: one metric factor per clip puts the metric hands into SfM's units.

SfM of one RGB video has an arbitrary scale, video-MVS gives depth only to what is still relative to the scene
(a moving hand gets low confidence), and hand-lift (:mod:`hoicap.reconstruct.depth.handlift`) gives metric
camera-frame hand depth in every frame MediaPipe sees a hand. The clip's factor ``m`` (metres per scan unit) is
measured where a hand is still, from two kinds of clue (log m each):

* ``mvs`` (:func:`mvs_clues`): per frame and hand, the hand-lift pixels (confidence >= ``hand_min_confidence``,
  :func:`hoicap.reconstruct.depth.metric_fit.hand_clues`) where video-MVS is confident (>=
  :data:`MVS_MIN_CONFIDENCE`: the hand was still there): the median log(hand-lift depth / MVS depth);
* ``still`` (:func:`still_hand_clues`): windows of :data:`WINDOW` posed frames where a lifted hand stays put in the
  world while the camera moves: least squares for its world point and 1 / m.

Clues further than :data:`REJECT_MADS` robust standard deviations (1.4826 MAD, floored at :data:`SPREAD_FLOOR`)
from their median are rejected; ``m`` is the exponential of the median of the rest, with relative standard error
``se`` = their spread / sqrt(count) (:func:`estimate_scale`).

With ``m``, the hand pixels get hand-lift's depth divided by ``m`` and the confidence
``c_lift x 2^-(se / SCALE_SE_HALF)^2`` (a factor known to 15 % halves it, to 4.7 % costs 6 %), MVS keeps
the rest, but for objects held in a hand (:func:`held_objects`): an object a lifted hand touches on which
video-MVS is sure of less than half of the pixels (it moves with the hand) gets the touching hand pixels' median
depth plus a finger's thickness, as on a static camera (:mod:`hoicap.reconstruct.depth.tabletop`, held), and
keeps it in the frames before and after while it stays still in the world (the static camera's held memory,
judged after the camera's motion: :class:`~hoicap.reconstruct.depth.tabletop.Carry`, :func:`remembered_objects`).
With fewer than :data:`MIN_CLUES` clues no scale is invented: the depth stays video-MVS's, and one warning says
why.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.errors import MissingDependencyError
from hoicap.log import get_logger
from hoicap.reconstruct.config import MetricFitConfig, TableConfig
from hoicap.reconstruct.depth import tabletop as tt
from hoicap.reconstruct.depth.tabletop import FINGER_THICKNESS_M, HELD_WEIGHT, Memory, Touch, frame_runs, touches

log = get_logger("reconstruct")
#: one frame's depth and confidence [H, W]
Frame = tuple[np.ndarray, np.ndarray]

#: video-MVS pixels with at least this confidence measure the factor (the points stage's threshold)
MVS_MIN_CONFIDENCE = 0.5
#: fewer kept hand-frame clues than this: no factor (no hand points from hand-lift)
MIN_CLUES = 3
#: clues further than this many robust standard deviations of the clues' log ratios from their median: rejected
REJECT_MADS = 3.0
#: floor of the clues' robust standard deviation (log ratio) in the rejection: agreeing clues are not rejected
#: for differing by MediaPipe's per-frame size jitter
SPREAD_FLOOR = 0.03
#: still-hand windows: frames per window, start every this many frames, the largest misfit RMS (m) of a still
#: hand, the largest relative standard error of a window's factor
WINDOW = 5
WINDOW_STEP = 2
STILL_RMS_M = 0.008
WINDOW_MAX_SE = 0.15
#: a relative standard error of the factor of this size halves the hands' confidence. MediaPipe's hand-size prior
#: (off by 3-5 % per hand, not in hand-lift's confidence) cancels in SfM's units, as m is measured on the same
#: hands: the factor's error takes its place, so an se within that band costs little (4.7 %: 6 %), 15 % halves
SCALE_SE_HALF = 0.15


@dataclass(frozen=True)
class HandScale:
    """The clip's factor: ``m`` metres per scan unit (None: too little evidence, ``why`` says so), its relative
    standard error ``se``, the clues' robust spread ``spread`` (1.4826 MAD of their log ratios), and the counts
    of hand-frame clues found / kept."""

    m: float | None
    se: float
    spread: float
    clues: int
    kept: int
    why: str

    @property
    def confidence_factor(self) -> float:
        """What the hands' confidence is multiplied by: ``2^-(se / SCALE_SE_HALF)^2`` (0 without a factor)."""
        return float(2.0 ** -((self.se / SCALE_SE_HALF) ** 2)) if self.m is not None else 0.0

    def as_info(self) -> dict[str, Any]:
        """The manifest's record (depth stage info ``hand_scale``)."""
        return {"applied": self.m is not None, "metres_per_unit": None if self.m is None else round(self.m, 6),
                "relative_se": round(self.se, 5), "spread_log": round(self.spread, 5), "clues": self.clues,
                "clues_kept": self.kept, "confidence_factor": round(self.confidence_factor, 4), "why": self.why}


def _clue_log_ratio(clue: Any, mvs: np.ndarray) -> float:
    """Median log(metric / MVS) of one clue's pixels (NaN where MVS gives none)."""
    p = mvs[clue.v, clue.u].astype(np.float64)
    ok = np.isfinite(p) & (p > 0)
    return float(np.median(np.log(clue.z[ok] / p[ok]))) if ok.sum() >= 10 else float("nan")


def mvs_clues(lifted: Callable[[int], Frame], mvs: Callable[[int], Frame], F: int,
              labels: Callable[[int], np.ndarray | None], cfg: MetricFitConfig) -> list[float]:
    """Log m per hand-frame (:func:`hoicap.reconstruct.depth.metric_fit.hand_clues`) where video-MVS is
    confident on at least 10 of its lifted pixels: the median log(hand-lift depth / MVS depth) there. Inputs:
    per-frame hand-lift (metric depth, confidence) and video-MVS (scan-unit depth, confidence) maps [H, W] of scan
    frames k < F (``lifted(k)``, ``mvs(k)``); ``labels(k)``: the label map (or None)."""
    from hoicap.reconstruct.depth.metric_fit import hand_clues

    out = []
    for k in range(F):
        dl, cl = lifted(k)
        if not np.isfinite(dl).any():
            continue
        d, c = mvs(k)
        p = np.where(c >= MVS_MIN_CONFIDENCE, d, np.nan)
        for clue in hand_clues([(dl, cl)], lambda _, k=k: labels(k), cfg.hand_min_confidence, cfg.samples_per_frame):
            lr = _clue_log_ratio(clue, p)
            if np.isfinite(lr):
                out.append(lr)
    return out


def still_hand_clues(joints: np.ndarray, conf: np.ndarray, cam_from_world: np.ndarray, min_confidence: float
                     ) -> list[float]:
    """Log m per window of :data:`WINDOW` consecutive posed frames where a lifted hand is still in the world.

    ``joints`` [F, 2, 21, 3] hand-lift's camera-frame joints (m), ``conf`` [F, 2], ``cam_from_world`` [F, 4, 4]
    (SfM units). A hand still in the world at X (scan units) has palm centre ``p_k`` (m, camera frame) with
    ``X = o_k + s R_k^T p_k`` (``o_k`` the camera centre, ``s = 1 / m``): linear least squares for (X, s) per
    window. Kept where s > 0, its relative standard error <= :data:`WINDOW_MAX_SE` (the camera moved enough)
    and the misfit RMS <= :data:`STILL_RMS_M` metres (the hand did not move). Windows start every
    :data:`WINDOW_STEP` frames.
    """
    from hoicap.reconstruct.depth.handlift import PALM

    out = []
    posed = np.isfinite(cam_from_world).all((1, 2))
    R, t = cam_from_world[:, :3, :3], cam_from_world[:, :3, 3]
    o = -np.einsum("kji,kj->ki", np.nan_to_num(R), np.nan_to_num(t))  # camera centres R^T (-t)
    A = np.zeros((3 * WINDOW, 4))
    A[:, :3] = np.tile(np.eye(3), (WINDOW, 1))
    for h in range(joints.shape[1]):
        palm = joints[:, h][:, list(PALM)].mean(axis=1)  # [F, 3] m (NaN where the hand is absent)
        ok = posed & np.isfinite(palm).all(1) & (conf[:, h] >= min_confidence)
        q = np.einsum("kji,kj->ki", np.nan_to_num(R), np.nan_to_num(palm))  # R^T p: world-oriented, metres
        for k0 in range(0, len(joints) - WINDOW + 1, WINDOW_STEP):
            w = slice(k0, k0 + WINDOW)
            if not ok[w].all():
                continue
            A[:, 3] = -q[w].ravel()
            b = o[w].ravel()
            sol, *_ = np.linalg.lstsq(A, b, rcond=None)
            s = float(sol[3])
            if s <= 0:
                continue
            r = A @ sol - b
            sigma2 = float(r @ r) / (3 * WINDOW - 4)
            cov = np.linalg.pinv(A.T @ A) * max(sigma2, (1e-3 * s) ** 2)  # a noise floor of 1 mm
            if np.sqrt(cov[3, 3]) / s <= WINDOW_MAX_SE and np.sqrt(sigma2) / s <= STILL_RMS_M:
                out.append(-float(np.log(s)))
    return out


def estimate_scale(evidence: dict[str, list[float]]) -> HandScale:
    """The clip's factor from log m clues by source ('mvs': :func:`mvs_clues`, 'still': :func:`still_hand_clues`):
    clues further than :data:`REJECT_MADS` x max(1.4826 MAD, :data:`SPREAD_FLOOR`) from the median rejected, m =
    exp(median of the rest), ``se`` = their 1.4826 MAD (floored) / sqrt(count). Too few: ``m`` None."""
    lr = np.array([x for v in evidence.values() for x in v], np.float64)
    counts = ", ".join(f"{len(v)} {k}" for k, v in evidence.items())
    if len(lr) < MIN_CLUES:
        return HandScale(None, float("inf"), float("nan"), len(lr), 0,
                         f"{len(lr)} clue(s) for the hands' scale ({counts}; < {MIN_CLUES}: hands nowhere still "
                         "for video-MVS or against the camera's motion): no metric factor for SfM's units")
    med = float(np.median(lr))
    spread = max(1.4826 * float(np.median(np.abs(lr - med))), SPREAD_FLOOR)
    kept = lr[np.abs(lr - med) <= REJECT_MADS * spread]
    if len(kept) < MIN_CLUES:
        return HandScale(None, float("inf"), spread, len(lr), len(kept),
                         f"{len(kept)} of {len(lr)} clues ({counts}) agree (< {MIN_CLUES}): no metric factor")
    mk = float(np.median(kept))
    spread = 1.4826 * float(np.median(np.abs(kept - mk)))
    se = max(spread, SPREAD_FLOOR) / np.sqrt(len(kept))
    return HandScale(float(np.exp(mk)), float(se), spread, len(lr), len(kept),
                     f"{len(kept)} of {len(lr)} clues agree ({counts})")


def fuse_frame(mvs: tuple[np.ndarray, np.ndarray], lifted: tuple[np.ndarray, np.ndarray], lab: np.ndarray | None,
               scale: HandScale) -> tuple[np.ndarray, np.ndarray]:
    """Depth (scan units) and confidence [H, W]: the hand pixels (labels 1, 2; without labels: where hand-lift
    has depth) from hand-lift / ``m`` (NaN where it has none), every other pixel from video-MVS."""
    assert scale.m is not None
    dl, cl = lifted
    hand = np.isin(lab, list(HAND_LABELS)) if lab is not None else np.isfinite(dl)
    d = np.where(hand, dl / scale.m, mvs[0]).astype(np.float32)
    c = np.where(hand, np.where(np.isfinite(dl), cl * scale.confidence_factor, 0.0), mvs[1]).astype(np.float32)
    return d, c


def held_objects(frame: Frame, lifted: Frame, lab: np.ndarray | None, scale: HandScale, cfg: TableConfig,
                 touch: dict[int, Touch] | None = None) -> tuple[Frame, list[int]]:
    """A moving camera's objects held in a hand, in one frame (depth in scan units and confidence [H, W] after
    :func:`fuse_frame`; ``lifted``: hand-lift's metric depth and confidence): each object a lifted hand touches
    (:func:`~hoicap.reconstruct.depth.tabletop.touches`, or ``touch`` when already measured) on which video-MVS
    is sure (>= ``MVS_MIN_CONFIDENCE``) of fewer than half of its pixels gets, on all of them, the touching hand
    pixels' median depth + a finger's thickness (/ ``m``) and ``HELD_WEIGHT x`` their confidence ``x`` the
    factor's. Returns the new frame and the labels placed."""
    if lab is None or scale.m is None or not (lab >= FIRST_OBJECT_LABEL).any():
        return frame, []
    d, c = frame[0].copy(), frame[1].copy()
    placed = []
    touch = touches(lifted[0], lifted[1], lab, cfg) if touch is None else touch
    for o, t in touch.items():
        obj = lab == o
        if (c[obj] >= MVS_MIN_CONFIDENCE).mean() >= 0.5:
            continue  # video-MVS sees it still: its own depth
        d[obj] = (t.depth + FINGER_THICKNESS_M) / scale.m
        c[obj] = HELD_WEIGHT * t.confidence * scale.confidence_factor
        placed.append(int(o))
    return (d, c), placed


def remembered_objects(frame: Frame, lab: np.ndarray | None, memory: dict[int, Memory], scale: HandScale
                       ) -> tuple[Frame, list[int]]:
    """A moving camera's held memory in one frame (depth in scan units and confidence [H, W]; ``memory``:
    :func:`~hoicap.reconstruct.depth.tabletop.held_memory` with a
    :class:`~hoicap.reconstruct.depth.tabletop.Carry`, depths in scan units, none for an object a hand touches
    here): each remembered object on which video-MVS is sure of fewer than half of its pixels takes, on all of
    them, the remembered depth with the memory's confidence ``x`` the factor's, facing the camera, where that is
    at least :data:`MVS_MIN_CONFIDENCE` (a memory less sure than video-MVS's sure pixels would only take them
    away). Returns the new frame and the labels remembered."""
    if lab is None or not memory:
        return frame, []
    d, c = frame[0].copy(), frame[1].copy()
    took = []
    for o, mem in memory.items():
        obj = lab == o
        cm = mem.confidence * scale.confidence_factor
        if cm < MVS_MIN_CONFIDENCE or not obj.any() or (c[obj] >= MVS_MIN_CONFIDENCE).mean() >= 0.5:
            continue  # less sure than video-MVS's sure pixels, or MVS sees it: the frame's own depth
        d[obj], c[obj] = mem.depth, cm
        took.append(int(o))
    return (d, c), took


def _frame_evidence(sparse: list[Any], lifted: Callable[[int], Frame], labels: Any, cfg: TableConfig
                    ) -> tuple[list[dict[int, np.ndarray]], list[dict[int, Touch]]]:
    """Per frame, the objects' :func:`~hoicap.reconstruct.depth.tabletop.mask_place` and the lifted hands'
    touches of them (none in a frame without lifted hands)."""
    places: list[dict[int, np.ndarray]] = []
    contacts: list[dict[int, Touch]] = []
    for k, sp in enumerate(sparse):
        lab = labels.labels_for_frame(k)
        objs = np.unique(lab[lab >= FIRST_OBJECT_LABEL]) if lab is not None else []
        places.append({int(o): tt.mask_place(lab == o) for o in objs})
        contacts.append(touches(*lifted(k), lab, cfg) if len(sp[0]) and len(objs) else {})
    return places, contacts


def scale_hands(session: Any, camera: str, frames: list[int], writer: Any, labels: Any, cfg: MetricFitConfig,
                table: TableConfig | None = None) -> dict[str, Any]:
    """After video-MVS wrote the depth stage's maps (``writer``'s current depth/confidence folders): lift the
    hands, measure the factor and rewrite the frames with lifted hands (:func:`fuse_frame`), with the objects
    they hold (:func:`held_objects`, given ``table``: ``depth.objects=table``) and, with ``table.memory``, the
    frames (lifted hands or not) where a touched object keeps a contact's depth carried by the camera's motion
    (:func:`remembered_objects`). Returns the manifest's record (:meth:`HandScale.as_info`, plus ``hand_lift``:
    the track's numbers, ``held`` and ``remembered``: per object label the frames it was placed in the hand /
    by the memory, as [first, last] runs of depth-stage indices, and ``memory``:
    :func:`~hoicap.reconstruct.depth.tabletop.memory_info`)."""
    from hoicap.reconstruct.depth.handlift import hand_lift_depth

    hand_info: dict[str, Any] = {}
    W, H = writer.doc.image_size
    try:  # kept sparse (the lifted pixels only): a clip's full maps would not fit in memory
        sparse = [_sparse(d, c) for d, c in hand_lift_depth(
            session, camera, frames, np.asarray(writer.doc.K), labels=labels.labels_for_frame,
            landmarks=getattr(labels, "root", writer.root / "masks"), info=hand_info,
            frame_names=writer.doc.frame_names)]
    except MissingDependencyError as e:
        log.warning("video-mvs: hands keep video-MVS's depth (moving hands get none): no hand landmarks in the "
                    "masks and %s", e)
        return {"applied": False, "why": f"no hand landmarks: {e}"}
    names = writer.doc.frame_names
    if not any(len(sp[0]) for sp in sparse):  # a video without hands: nothing to say beyond the info
        log.info("video-mvs: no hand lifted in any frame; the depth stays video-MVS's")
        return {"applied": False, "metres_per_unit": None, "why": "no hand lifted in any frame",
                "hand_lift": {k: v for k, v in hand_info.items() if k != "track"}}

    def read(k: int) -> Frame:  # the frame's video-MVS depth as written
        d = hio.depth_from_png(hio.read_gray(writer.folder("depth") / f"{names[k]}.png"))
        return d, hio.confidence_from_png(hio.read_gray(writer.folder("confidence") / f"{names[k]}.png"))

    def lifted(k: int) -> Frame:
        return _dense(sparse[k], (H, W))
    track = hand_info["track"]
    scale = estimate_scale({"mvs": mvs_clues(lifted, read, len(frames), labels.labels_for_frame, cfg),
                            "still": still_hand_clues(track.joints, track.confidence, writer.cam_from_world,
                                                      cfg.hand_min_confidence)})
    info = {**scale.as_info(), "hand_lift": {k: v for k, v in hand_info.items() if k != "track"}}
    if scale.m is None:
        log.warning("video-mvs: hands keep video-MVS's depth (moving hands get none): %s", scale.why)
        return info
    log.info("video-mvs: hand-lift hands in SfM units: %.4g m per unit (+-%.1f %%, %s)", scale.m, 100 * scale.se,
             scale.why)
    n, placed_in = 0, {"held": {}, "remembered": {}}
    places, contacts = _frame_evidence(sparse, lifted, labels, table) if table is not None else ([], [])
    memory = (tt.held_memory(places, contacts, table, tt.Carry(np.asarray(writer.doc.K), writer.cam_from_world,
                                                               1.0 / scale.m))
              if table is not None and table.memory else [{} for _ in sparse])
    used: dict[int, set[int]] = {}  # object -> the contacts its remembered depths came from
    for k, sp in enumerate(sparse):
        if not len(sp[0]) and not memory[k]:
            continue  # video-MVS's depth as written
        lab, frame, placed = labels.labels_for_frame(k), read(k), []
        if len(sp[0]):
            lk = lifted(k)
            frame = fuse_frame(frame, lk, lab, scale)
            if table is not None:
                frame, placed = held_objects(frame, lk, lab, scale, table, contacts[k])
            n += 1
        frame, took = remembered_objects(frame, lab, memory[k], scale)
        for key, objs in (("held", placed), ("remembered", took)):
            for o in objs:
                placed_in[key].setdefault(o, []).append(k)
        for o in took:
            used.setdefault(o, set()).add(memory[k][o].contact)
        writer.write_depth(k, *frame)
    info["frames_with_lifted_hands"] = n
    for key, by in placed_in.items():
        info[key] = {str(o): frame_runs(f) for o, f in sorted(by.items())} if table is not None else "off"
    if table is not None:
        n_of = {"remembered": sum(len(f) for f in placed_in["remembered"].values()), "fused": 0}
        info["memory"] = tt.memory_info(memory, used, n_of) if table.memory else "off"
    return info


def held_frames(info: dict[str, Any], F: int) -> list[set[int]]:
    """Per depth-stage frame (``F`` of them), the object labels :func:`scale_hands` placed in a hand or by the
    held memory (its record ``info``'s ``held`` and ``remembered`` runs): their depth is a hand's (here, or
    carried from a contact), one value facing the camera that neighbouring frames' video-MVS cannot confirm, so
    the points stage does not check them against neighbouring frames (like the hands)."""
    out: list[set[int]] = [set() for _ in range(F)]
    for key in ("held", "remembered"):
        placed = info.get(key)
        for o, runs in (placed.items() if isinstance(placed, dict) else ()):
            for a, b in runs:
                for k in range(a, min(b, F - 1) + 1):
                    out[k].add(int(o))
    return out


def _sparse(d: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flat indices, depth, confidence) of the finite pixels of a depth map."""
    i = np.flatnonzero(np.isfinite(d))
    return i, d.ravel()[i].astype(np.float32), c.ravel()[i].astype(np.float32)


def _dense(sp: tuple[np.ndarray, np.ndarray, np.ndarray], shape: tuple[int, int]) -> Frame:
    d, c = np.full(shape[0] * shape[1], np.nan, np.float32), np.zeros(shape[0] * shape[1], np.float32)
    d[sp[0]], c[sp[0]] = sp[1], sp[2]
    return d.reshape(shape), c.reshape(shape)
