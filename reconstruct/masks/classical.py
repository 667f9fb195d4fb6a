"""The classical tracker: DIS optical flow propagation, GrabCut refinement, MediaPipe hands, re-detection.

Every mask is carried from frame to frame by warping it with dense optical flow and
snapping the warped mask to the image: with GrabCut inside a narrow band (``refine =
grabcut``), or jointly for all instances with their colour models and, when the clip
has depth, the RANSAC table plane (``refine = colour``). Anchors (a prompt, a hand's
landmarks, an automatic detection, a re-detection) restart the propagation, forward
and backward. All processing happens at ``work_size``; label maps come back at full size.
The pieces live in :mod:`hoicap.reconstruct.masks.tracker`; this module makes the instances and runs them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS, LABEL_LEFT_HAND, LABEL_RIGHT_HAND
from hoicap.log import get_logger, progress
from hoicap.reconstruct.masks.config import MaskConfig
from hoicap.reconstruct.masks.hands import HandIdentities, MediaPipeHands, landmark_mask, mediapipe_available
from hoicap.reconstruct.masks.prompts import Prompt
from hoicap.reconstruct.masks.tracker.auto import _AutoObjects
from hoicap.reconstruct.masks.tracker.colour import (
    colour_hist,
    grabcut_box,
    grabcut_points,
    grabcut_refine,
    refine_joint,
)
from hoicap.reconstruct.masks.tracker.flow import FlowCache, Frames
from hoicap.reconstruct.masks.tracker.plane import _above_table, ransac_plane
from hoicap.reconstruct.masks.tracker.plate import _PLATE_OWN, _on_plate, background_plate
from hoicap.reconstruct.masks.tracker.propagate import track_all
from hoicap.reconstruct.masks.tracker.regions import _disc, _holes, _largest, _within
from hoicap.reconstruct.masks.tracker.state import _Clip, _Instance

#: the tracker and the public pieces callers used to import from here
__all__ = ["ClassicalTracker", "FlowCache", "Frames", "background_plate", "colour_hist", "grabcut_box",
           "grabcut_points", "grabcut_refine", "ransac_plane", "refine_joint"]

log = get_logger("masks")


class ClassicalTracker:
    """Hands and objects through a clip; see the module docstring."""

    def __init__(self, cfg: MaskConfig) -> None:
        self.cfg = cfg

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
        clip = self._clip(frames, flows, depth, K)
        has_depth = any(a is not None for a in clip.above)
        instances, names = self._hand_instances(clip, prompts, l2)
        empty = np.zeros((frames.n, frames.h, frames.w), np.uint8)
        objs, label = self._object_instances(clip, prompts, empty, names)
        maps = track_all(clip, instances + objs, empty)
        maps, auto_info = self._auto(clip, maps, depth, K, label, l2 * frames.scale, has_depth, names)
        full = self._to_full(frames, maps)
        return {"label_maps": full, "label_names": names, "landmarks_2d": l2, "landmarks_3d": l3,
                "hand_scores": sc,
                "info": {"hands": hand_info, "objects": auto_info, "work_size": [frames.w, frames.h],
                         "refine": clip.refine,
                         "seconds": round(time.perf_counter() - t0, 3), "flow_seconds": round(flows.seconds, 3)}}

    def _clip(self, frames: Frames, flows: FlowCache, depth: Callable[[int], np.ndarray | None] | None,
              K: np.ndarray | None) -> _Clip:
        """What is known of the clip before tracking: the table support (with depth), else a static camera's
        background plate, and the refinement."""
        above, background = self._support(frames, depth, K)
        has_depth = any(a is not None for a in above)
        return _Clip(self.cfg, frames, flows, above, background,
                     background_plate(frames) if not has_depth else None,
                     self.cfg.refine if self.cfg.refine != "auto" else "colour")

    def _hand_instances(self, clip: _Clip, prompts: list[Prompt], l2: np.ndarray
                        ) -> tuple[list[_Instance], dict[int, str]]:
        """The hands: landmark anchors (``l2`` [F, 2, 21, 2] full-size px), plus prompts naming a hand; and their
        label names."""
        cfg, frames = self.cfg, clip.frames
        names: dict[int, str] = {}
        instances: list[_Instance] = []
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
                anchors[p.frame] = (self._prompt_mask(clip, p, clip.forbid(p.frame, None)), None)
            if anchors:
                names[label] = HAND_LABELS[label]
                reach = None if prompted else cfg.hands.keep_frames
                # a hand known from its landmarks stays close to them: skin-coloured surroundings (a teddy bear,
                # wooden blocks) must not be taken for it
                leash = None if prompted else max(2, cfg.band // 3)
                instances.append(_Instance(label, HAND_LABELS[label], anchors, reach, redetect=bool(prompted),
                                           leash=leash))
        return instances, names

    def _object_instances(self, clip: _Clip, prompts: list[Prompt], empty: np.ndarray, names: dict[int, str]
                          ) -> tuple[list[_Instance], int]:
        """The objects from prompts (their names added to ``names``) and the next free label."""
        label = FIRST_OBJECT_LABEL
        objs: dict[str, _Instance] = {}
        for p in prompts:
            if p.is_hand:
                continue
            if p.name not in objs:
                objs[p.name] = _Instance(label, p.name, {})
                names[label] = p.name
                label += 1
            forbid = clip.forbid(p.frame, empty)
            objs[p.name].anchors[p.frame] = (self._prompt_mask(clip, p, forbid), None)
        return list(objs.values()), label

    def _auto(self, clip: _Clip, maps: np.ndarray, depth: Callable[[int], np.ndarray | None] | None,
              K: np.ndarray | None, label: int, landmarks: np.ndarray, has_depth: bool, names: dict[int, str]
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Automatic objects (``objects.mode`` auto or both) from ``label`` on, tracked into ``maps`` [F, h, w] and
        named in ``names``; and what the search found and refused (``landmarks`` at work size)."""
        oc = self.cfg.objects
        auto_info: dict[str, Any] = {"mode": oc.mode}
        if oc.mode in ("auto", "both") and not has_depth and not oc.auto_without_depth:
            auto_info["skipped"] = ("no depth: automatic objects from optical flow alone are off by default "
                                    "(objects.auto_without_depth = true turns them on); prompt the objects")
        elif oc.mode in ("auto", "both"):
            search = _AutoObjects(clip)
            found, maps = search.find(maps, depth, K, label, landmarks)
            auto_info["found"] = [{"name": a.name, "frame": next(iter(a.anchors)), "why": w} for a, w in found]
            auto_info["rejected"] = dict(search.rejected)
            for inst, _ in found:
                names[inst.label] = inst.name
        return maps, auto_info

    def _support(self, frames: Frames, depth: Callable[[int], np.ndarray | None] | None, K: np.ndarray | None
                 ) -> tuple[list[np.ndarray | None], list[np.ndarray | None]]:
        """With depth: per frame, pixels standing on the table (hand or object) and pixels on the table plane or
        far behind it (never hand/object). Without depth both are None."""
        above: list[np.ndarray | None] = [None] * frames.n
        background: list[np.ndarray | None] = [None] * frames.n
        if depth is None or K is None:
            return above, background
        plane = None
        oc = self.cfg.objects
        for i in range(frames.n):
            d = depth(i)
            if d is None:
                continue
            above_i, bg, plane = _above_table(d, K, frames, oc.plane_distance, oc.min_height, plane)
            if above_i is None:
                continue
            # pixels without depth count as background unless they lie next to something on the table; what
            # the on-table regions enclose (a bowl's inside, the coffee in a mug, table seen through a handle)
            # is left to the colour models
            near = _within(above_i, max(3, self.cfg.band // 2))
            above[i], background[i] = above_i, (bg | ~near) & ~_holes(above_i)
        return above, background

    @staticmethod
    def _to_full(frames: Frames, maps: np.ndarray) -> np.ndarray:
        """Label maps [F, h, w] at full size [F, H, W] (nearest)."""
        if frames.scale >= 1.0:
            return maps
        return np.stack([cv2.resize(m, (frames.W, frames.H), interpolation=cv2.INTER_NEAREST) for m in maps])

    def _prompt_mask(self, clip: _Clip, p: Prompt, forbid: np.ndarray | None) -> np.ndarray:
        """A prompt's mask (bool [h, w] at work size): with depth what stands on the table inside its box, else
        GrabCut in the box (with a static camera's plate, for a hand) or around its points."""
        rgb = clip.frames.rgb(p.frame)
        s = clip.frames.scale
        if p.box is None:
            return grabcut_points(rgb, np.asarray(p.points) * s, 5, forbid)
        x0, y0, x1, y1 = p.region()
        box = (int(x0 * s), int(y0 * s), int(np.ceil(x1 * s)), int(np.ceil(y1 * s)))
        above = clip.above[p.frame]
        inside = np.zeros(rgb.shape[:2], bool)
        inside[box[1]:box[3], box[0]:box[2]] = True
        if above is not None and (above & inside).sum() > 0.1 * inside.sum():
            # depth: what stands on the table inside the box, snapped to the image
            cand = cv2.morphologyEx((above & inside).astype(np.uint8), cv2.MORPH_CLOSE, _disc(2)).astype(bool)
            sure = cv2.erode((above & inside).astype(np.uint8), _disc(1)).astype(bool)
            out = forbid | ~inside if forbid is not None else ~inside
            return grabcut_refine(rgb, _largest(cand & ~out), max(3, self.cfg.band // 2), 5, sure, out)
        plate = clip.plate
        off = None if plate is None else ~_on_plate(rgb, plate) & inside
        m = grabcut_box(rgb, box, 5, forbid)
        if off is not None and p.is_hand and off.sum() > _PLATE_OWN * inside.sum():
            # a static camera's plate: what looks like the empty background inside the box is background
            # (GrabCut alone splits a hand into its lit and shaded halves)
            if forbid is not None:
                off &= ~forbid
            n, cc, stats, _ = cv2.connectedComponentsWithStats(off.astype(np.uint8), connectivity=8)
            overlap = np.bincount(cc[m & off], minlength=n)
            keep = overlap >= 0.1 * stats[:, cv2.CC_STAT_AREA]
            keep[0] = False
            m |= keep[cc]  # the off-plate pieces GrabCut's mask lies on
        return m
