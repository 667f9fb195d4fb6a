"""Automatic objects: regions in contact with a hand that move with it (flow; on a moving camera also those
moving as the hand does, a held object) or stand on the table next to it (depth), each tracked through the
clip as soon as it is found."""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from hoicap.conventions import LABEL_LEFT_HAND, LABEL_RIGHT_HAND
from hoicap.log import get_logger
from hoicap.reconstruct.masks.auto_checks import body_behind_wrists, touched_not_by_fingers
from hoicap.reconstruct.masks.config import HandConfig
from hoicap.reconstruct.masks.hands import landmark_mask
from hoicap.reconstruct.masks.tracker.colour import _bin_index, colour_hist, complete_by_colour, grabcut_refine
from hoicap.reconstruct.masks.tracker.flow import FlowCache, Frames
from hoicap.reconstruct.masks.tracker.plane import _above_table
from hoicap.reconstruct.masks.tracker.plate import _on_plate, _shadow
from hoicap.reconstruct.masks.tracker.propagate import track_all
from hoicap.reconstruct.masks.tracker.regions import _disc, _distance, _largest, _within
from hoicap.reconstruct.masks.tracker.state import _Clip, _Instance

log = get_logger("masks")

#: an automatic object without depth: at most this fraction of its pixels may be coloured like the hand, and at
#: least half of them must lie farther than ``_SLIVER`` px (work size) from it
_SKIN_MAX, _SLIVER = 0.35, 6.0
#: ... and, tracked through the clip, show apart from the hands on at least this many frames
_APART_FRAMES = 3
#: ... and match the background plate in at most this fraction of its tracked pixels (a table patch: nearly all)
_PLATE_OBJECT = 0.85
#: ... and lie on the forearms beyond the wrists in at most this fraction of its tracked pixels (the sleeve)
_ARM_MAX = 0.15
#: the forearm beyond a hand's wrist, in palm lengths (wrist to middle MCP): how far and how wide
_FOREARM_LENGTH, _FOREARM_WIDTH = 4.0, 1.2
#: on a moving camera (no background plate), a held object is searched for as the pixels whose flow is the
#: hand's own (within this fraction of the hand's speed relative to the background), when the hand moves at
#: least ``_HELD_SPEED`` px per frame relative to the background; such an object may fill up to ``_HELD_AREA``
#: of the frame (a teddy bear in the lap of a person filmed from close by)
_HELD_TOL, _HELD_SPEED, _HELD_AREA = 0.35, 2.0, 0.4
#: the camera moves when the median flow of its frames is at least this long (px per frame at work size;
#: measured: the handheld teddy clip 4.9, the static 02_cups 0.13, which may miss its plate, and 03_blocks 0.00)
_CAMERA_SPEED = 1.0
#: on a moving camera, an automatic object whose colour region continues to the image border on more than this
#: fraction of its sampled frames is a piece of a surface that goes on out of view (the trousers, the floor)
_BEYOND_MAX = 0.3
#: a candidate carried by the hand: the next frame warped back by the flow matches its pixels with at most this
#: fraction of the error of the next frame as it is, and at most this many grey levels (medians over its pixels)
_CARRIED, _CARRIED_MAX = 0.6, 12.0
#: on a moving camera, the pixels an object's colour completion adds must move with its first mask: on one of the
#: next ``_WITH_FRAMES`` frames their median flow lies within this fraction of the mask's speed relative to the
#: background from the mask's (measured, :func:`_apart_from_seed`: teddy's bear pieces 0.14 and 0.03, the
#: trousers patch beside the paw 0.86; on the static clips, where it is not applied, cups 0.12 and 0.06, blocks
#: 0.05, 0.06 and 0.83)
_WITH_SEED, _WITH_FRAMES = 0.5, 3


def _continues_to_border(rgb: np.ndarray, obj: np.ndarray, hands: np.ndarray) -> bool:
    """Whether an object's colour region reaches the image border: the pixels (RGB [h, w, 3], bool masks [h, w])
    whose colour is likelier under the object's colour model than under the rest's (hands left out), connected
    to the object (8-connected). A held object ends at its outline; the trousers or the floor a piece of which
    the flow took go on to the border."""
    idx = _bin_index(rgb)
    like = colour_hist(rgb, obj)[idx] > colour_hist(rgb, ~obj & ~hands)[idx]
    _, cc = cv2.connectedComponents(((like & ~hands) | obj).astype(np.uint8), connectivity=8)
    ids = np.unique(cc[obj])
    region = np.isin(cc, ids[ids > 0])
    return bool(region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any())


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


def _drawn_hands(hc: HandConfig, landmarks: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The landmark drawings (bool [h, w]) of the hands seen on a frame (landmarks [2, 21, 2] px at work size,
    NaN = not seen)."""
    out = np.zeros(shape, bool)
    for xy in landmarks:
        if np.isfinite(xy).all():
            out |= landmark_mask(xy, shape, hc.finger_width, 1.0, hc.wrist_length, hc.wrist_width).astype(bool)
    return out


def _carry_errors(rgb0: np.ndarray, rgb1: np.ndarray, flow: np.ndarray, comp: np.ndarray) -> tuple[float, float]:
    """How well the flow (px [h, w, 2], frame 0 to 1) explains the change of the region ``comp`` (bool [h, w]) of
    frame 0 (RGB [h, w, 3]): the median over its pixels of the largest channel difference (grey levels) to frame
    1 sampled at x + flow(x), and to frame 1 at x (standing still)."""
    ys, xs = np.nonzero(comp)
    dst = np.stack([xs + flow[ys, xs, 0], ys + flow[ys, xs, 1]], axis=1).astype(np.float32)
    moved = cv2.remap(rgb1, dst[:, None, 0], dst[:, None, 1], cv2.INTER_LINEAR)[:, 0]
    a = rgb0[ys, xs].astype(np.int16)
    warp_err = float(np.median(np.abs(moved.astype(np.int16) - a).max(axis=1)))
    still_err = float(np.median(np.abs(rgb1[ys, xs].astype(np.int16) - a).max(axis=1)))
    return warp_err, still_err


def _flow_explains(rgb0: np.ndarray, rgb1: np.ndarray, flow: np.ndarray, comp: np.ndarray) -> bool:
    """Whether the flow carries the region ``comp`` from frame 0 to frame 1 (:func:`_carry_errors`): the
    warped error is at most ``_CARRIED`` of the still one and at most ``_CARRIED_MAX``. A thing carried along
    keeps its colours where the flow takes it; the motion blur trailing a fast hand over a still background,
    the shading that moves along an arm, or the clothes an arm slides over (the flow there is the arm's, bled
    over) are not explained by it."""
    warp_err, still_err = _carry_errors(rgb0, rgb1, flow, comp)
    return warp_err <= min(_CARRIED * still_err, _CARRIED_MAX)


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


def _apart_from_seed(flows: FlowCache, n: int, seed: np.ndarray, added: np.ndarray, i: int) -> float:
    """How far the pixels ``added`` to an object's first mask ``seed`` (bool [h, w], frame ``i`` of ``n``) move
    from it: the least, over frames i .. i + ``_WITH_FRAMES`` - 1, of the distance between their median flows in
    units of the seed's speed relative to the background (the frame's median flow), both carried on by their
    own flow. The rest of a held thing moves with the part the flow saw; the trousers beside a paw, which the
    hand's flow bled onto a patch of, stay with the background. NaN when no frame follows ``i`` (the clip's last
    frame): nothing to judge by."""
    s, a = seed.astype(np.uint8), added.astype(np.uint8)
    best = np.inf
    for j in range(i, min(n - 1, i + _WITH_FRAMES)):
        if not s.any() or not a.any():
            break
        f = flows.flow(j, j + 1)
        bg = np.median(f.reshape(-1, 2), axis=0)
        vs, va = np.median(f[s > 0], axis=0), np.median(f[a > 0], axis=0)
        best = min(best, float(np.linalg.norm(va - vs) / (np.linalg.norm(vs - bg) + 1e-6)))
        s, a = flows.warp(s, j, j + 1), flows.warp(a, j, j + 1)
    return best if np.isfinite(best) else float("nan")


def _stands_apart(hc: HandConfig, tracked: np.ndarray, maps: np.ndarray, label: int, landmarks: np.ndarray | None,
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
            hands |= _drawn_hands(hc, landmarks[j], shape)
        if float(np.mean(_distance(hands)[obj] > 2 * _SLIVER)) >= 0.5:
            apart += 1
            if apart >= _APART_FRAMES:
                return True
    return False


@dataclass
class _Look:
    """One frame searched for objects: the candidate pixels and what the component tests read."""

    i: int
    hands: np.ndarray
    #: pixels near the hands (a candidate must touch them)
    near: np.ndarray
    #: the flow to the next frame relative to the background's (px [h, w, 2]), the hands' median of it
    rel: np.ndarray
    hand_v: np.ndarray
    hand_speed: float
    hand_area: int
    #: pixels coloured more like the hands than like their surroundings
    skin: np.ndarray
    #: distance (px) to the hands (and their landmark drawings, without depth)
    hand_dist: np.ndarray
    use_depth: bool
    cand: np.ndarray
    why: str
    #: without depth, on a static camera: pixels that do not look like the background plate
    off_plate: np.ndarray | None
    #: on a moving camera: the candidates are the pixels moving like the hand (a held object), not just moving
    held: bool = False
    #: pixels an object may not take: the hands and (without depth) their landmark drawings grown by half a band
    hand_zone: np.ndarray | None = None


class _AutoObjects:
    """The automatic object search of one clip; ``rejected`` counts why candidates were refused."""

    def __init__(self, clip: _Clip) -> None:
        self.clip, self.cfg, self.plate = clip, clip.cfg, clip.plate
        self.rejected: collections.Counter[str] = collections.Counter()
        self._skin_models: tuple[np.ndarray, np.ndarray] | None = None  # this clip's, made on first use
        #: a moving camera (where a held object is searched for): no depth, no background plate, and the
        #: background moves by at least ``_CAMERA_SPEED`` px per frame
        self.moving = (clip.plate is None and all(a is None for a in clip.above)
                       and clip.flows.background_speed() >= _CAMERA_SPEED)

    def find(self, maps: np.ndarray, depth: Callable[[int], np.ndarray | None] | None, K: np.ndarray | None,
             first_label: int, landmarks: np.ndarray | None = None) -> tuple[list[tuple[_Instance, str]], np.ndarray]:
        """Regions in contact with a hand that move with it (flow), or stand on the table next to it (depth).

        Without depth, on a static camera's background plate, a candidate must also not look like the plate
        (the table's texture the flow slid over, a shadow) and lie off the forearm: the band beyond each
        hand's wrist (``landmarks`` [F, 2, 21, 2] at work size) is the arm or the sleeve, not an object.
        On a moving camera (no plate, no depth) each frame is searched again for a held object: the pixels
        whose flow is the hand's own (:meth:`_held`), which may be much larger than the hand.
        Returns the objects found (with why) and ``maps`` [F, h, w] with them tracked through the clip."""
        cfg, frames = self.cfg.objects, self.clip.frames
        min_px = cfg.min_area * frames.h * frames.w
        found: list[tuple[_Instance, str]] = []
        claimed = maps.copy()
        label = first_label
        plane = None
        step = 1 if depth is not None else max(1, cfg.search_every)
        for i in range(0, frames.n - 1, step):
            if len(found) >= cfg.max_auto:
                break
            look, plane = self._look(i, maps, claimed, depth, K, plane, landmarks)
            if look is None:
                continue
            # the moving candidates; on a moving camera then those moving as the hand does (a held object)
            for searched in (look, self._held(look)):
                if searched is not None and len(found) < cfg.max_auto:
                    label, claimed = self._search_look(searched, maps, claimed, found, label, first_label, landmarks,
                                                       min_px)
        return found, claimed

    def _held(self, look: _Look) -> _Look | None:
        """On a moving camera (no plate, no depth), frame ``look.i`` searched again for a held object: of the
        candidates, the pixels whose flow is the hand's own (within ``_HELD_TOL`` of its speed relative to the
        background); None on a static camera or when the hand moves too little to tell them apart."""
        if not self.moving or look.use_depth or look.hand_speed < _HELD_SPEED:
            return None
        like_hand = np.linalg.norm(look.rel - look.hand_v, axis=2) < _HELD_TOL * look.hand_speed
        return dataclasses.replace(look, cand=look.cand & like_hand, held=True,
                                   why="held: in contact with the hand and moving as the hand does (optical flow)")

    def _search_look(self, look: _Look, maps: np.ndarray, claimed: np.ndarray, found: list[tuple[_Instance, str]],
                     label: int, first_label: int, landmarks: np.ndarray | None, min_px: float
                     ) -> tuple[int, np.ndarray]:
        """The candidates of one searched frame: each accepted one is tracked through the clip, checked and added
        to ``found``. Returns the next free label and the label maps [F, h, w] with what was found."""
        cfg = self.cfg.objects
        cand = cv2.morphologyEx(look.cand.astype(np.uint8), cv2.MORPH_OPEN, _disc(2))
        n, cc, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=8)
        i = look.i
        for k in range(1, n):
            m, why_not = self._candidate(look, cc, stats[k], k, claimed, bool(found), first_label, min_px)
            if m is None:
                self.rejected[("held: " if look.held else "") + why_not] += 1
                continue
            name = f"object_{label - first_label + 1}"
            inst = _Instance(label, name, {i: (m, None)}, auto=True)
            # track it through the clip now, so later candidates that are this object are not taken again
            tracked = track_all(self.clip, [inst], claimed)
            why_not = "" if look.use_depth else self._tracked_not_object(tracked, maps, label, landmarks, min_px)
            if why_not:
                self.rejected[("held: " if look.held else "") + why_not] += 1
                continue
            if not look.use_depth:
                done = self._completed(look, inst, claimed, tracked)
                if done is None:
                    self.rejected[("held: " if look.held else "") + "completed: the rest of its colour stays"] += 1
                    continue
                inst, tracked = done
            found.append((inst, look.why))
            claimed = tracked
            label += 1
            if len(found) >= cfg.max_auto:
                break
        return label, claimed

    def _look(self, i: int, maps: np.ndarray, claimed: np.ndarray, depth: Callable[[int], np.ndarray | None] | None,
              K: np.ndarray | None, plane: np.ndarray | None, landmarks: np.ndarray | None
              ) -> tuple[_Look | None, np.ndarray | None]:
        """Frame ``i``'s candidate pixels (None without a hand, or a still one without depth) and the table
        plane (fitted on the first frame with depth, then kept)."""
        cfg, frames = self.cfg.objects, self.clip.frames
        hands = (maps[i] == LABEL_LEFT_HAND) | (maps[i] == LABEL_RIGHT_HAND)
        if not hands.any():
            return None, plane
        near = _within(hands, max(3, int(0.03 * max(frames.w, frames.h))))
        f = self.clip.flows.flow(i, i + 1)
        rel = f - np.median(f.reshape(-1, 2), axis=0)  # motion relative to the background (camera motion)
        hand_v = np.median(rel[hands], axis=0)
        hand_speed = float(np.linalg.norm(hand_v))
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
        off_plate, hand_zone = None, hands
        if not use_depth:
            if hand_speed < 1.0:  # a still hand moves nothing
                return None, plane
            cand = (np.linalg.norm(rel, axis=2) > 0.4 * hand_speed) & (claimed[i] == 0)
            why = "in contact with the hand and moving with it (optical flow)"
            if self.plate is not None:
                off_plate = ~_on_plate(frames.rgb(i), self.plate)
                cand &= off_plate
                why += ", not the background plate"
            if landmarks is not None:
                cand &= ~_forearms(landmarks[i], (frames.h, frames.w))
                drawn = _drawn_hands(self.cfg.hands, landmarks[i], (frames.h, frames.w))
                hand_zone = hands | _within(drawn, max(2, self.cfg.band // 2))
                cand &= ~hand_zone
                hand_dist = _distance(hands | drawn)
        return _Look(i, hands, near, rel, hand_v, hand_speed, int(hands.sum()), skin, hand_dist, use_depth, cand,
                     why, off_plate, hand_zone=hand_zone), plane

    def _candidate(self, look: _Look, cc: np.ndarray, stats: np.ndarray, k: int, claimed: np.ndarray, after: bool,
                   first_label: int, min_px: float) -> tuple[np.ndarray | None, str]:
        """Component ``k`` of the candidates (``stats``: its row of connectedComponentsWithStats) as an object's
        first mask, refined; or None and why it is none. ``after``: objects were found before."""
        frames, i = self.clip.frames, look.i
        area = stats[cv2.CC_STAT_AREA]
        largest = _HELD_AREA * frames.h * frames.w if look.held else min(0.25 * frames.h * frames.w, 3 * look.hand_area)
        if area < min_px or area > largest:
            return None, "size"
        x, y, bw, bh = stats[:4]
        edges = (x == 0) + (y == 0) + (x + bw >= frames.w) + (y + bh >= frames.h)
        if edges >= 2 or (edges and not look.use_depth):
            return None, "enters from the border"  # background or an arm, not an object in the hand
        comp = cc == k
        if not (comp & look.near).any():
            return None, "not touching a hand"
        if after and (comp & cv2.dilate((claimed[i] >= first_label).astype(np.uint8), _disc(3)) > 0).any():
            return None, "a piece of an object found before"  # touches an object found before: a piece of it
        if float(np.mean(look.skin[comp])) > (0.5 if look.use_depth else _SKIN_MAX):
            return None, "skin-coloured"  # coloured like the hand: a part of it the hand mask missed, or the arm
        if not look.use_depth:
            why_not = self._not_carried(look, comp)
            if why_not:
                return None, why_not
        m = grabcut_refine(frames.rgb(i), comp, self.cfg.band, max(1, self.cfg.grabcut_iters), None, claimed[i] > 0)
        m, why_not = self._refined_object(look, m, min_px)
        return (None, why_not) if why_not else (m, "")

    def _completed(self, look: _Look, inst: _Instance, claimed: np.ndarray, tracked: np.ndarray
                   ) -> tuple[_Instance, np.ndarray] | None:
        """Without depth, an object accepted: its first mask completed by its colour (the part the flow saw
        move, a cup's lit side, becomes the cup: :func:`complete_by_colour`) and tracked through the clip
        again from there; as it is when nothing is added. The checks ran on the mask the flow found: completed
        first, a patch of the trousers next to a hand grew and passed them (teddy). On a moving camera None
        when the added pixels do not move with the mask (:func:`_apart_from_seed`): the mask is a patch of a
        surface the hand's flow bled onto, the rest of which stays with the background; found on the clip's
        last frame (no flow to judge by), the object is kept as found, not completed."""
        i = look.i
        m = inst.anchors[i][0]
        whole = complete_by_colour(self.clip.frames.rgb(i), m, (claimed[i] > 0) | look.hand_zone)
        if whole.sum() <= m.sum():
            return inst, tracked
        if self.moving:
            apart = _apart_from_seed(self.clip.flows, self.clip.frames.n, m, whole & ~m, i)
            if apart > _WITH_SEED:
                return None
            if not np.isfinite(apart):  # found on the last frame: the completion cannot be judged, not made
                return inst, tracked
        inst = _Instance(inst.label, inst.name, {i: (whole, None)}, auto=True)
        return inst, track_all(self.clip, [inst], claimed)

    def _not_carried(self, look: _Look, comp: np.ndarray) -> str:
        """Without depth: why the component ``comp`` (bool [h, w]) is not carried along by the hand, or ""."""
        frames, flows, i = self.clip.frames, self.clip.flows, look.i
        v = np.median(look.rel[comp], axis=0)
        cos = float(v @ look.hand_v / (np.linalg.norm(v) * look.hand_speed + 1e-9))
        ratio = float(np.linalg.norm(v) / (look.hand_speed + 1e-9))
        if cos < 0.7 or not 0.4 <= ratio <= 2.5:
            return "does not move with the hand"
        diff = cv2.absdiff(frames.gray(i), frames.gray(i + 1))
        if float(np.mean(diff[comp])) < 10.0:
            return "the image does not change"  # the image does not change there: flow bled over from the hand
        if not _moves_on(frames, flows, comp, i, 2 * look.hand_speed, 0.4 * look.hand_speed):
            return "does not move on"  # a flicker of the flow, not an object carried along
        if not _flow_explains(frames.rgb(i), frames.rgb(i + 1), flows.flow(i, i + 1), comp):
            return "the flow does not carry its pixels"  # motion blur or shading along the hand, not a thing
        return ""

    def _refined_object(self, look: _Look, m: np.ndarray, min_px: float) -> tuple[np.ndarray, str]:
        """The refined first mask ``m`` (bool [h, w]) cut to the off-plate pixels (on a static camera), and why
        it is no object, or ""."""
        frames = self.clip.frames
        if look.off_plate is not None:
            m &= look.off_plate
            m = _largest(m) if m.any() else m
            if m.any() and float(np.mean(_shadow(frames.rgb(look.i), self.plate)[m])) > 0.5:
                return m, "a shadow"  # the plate darkened: the shadow of the hand or of what it carries
        if m.sum() < min_px or (not look.use_depth and float(np.mean(look.skin[m])) > _SKIN_MAX):
            return m, "refined: too small or skin-coloured"
        if not look.use_depth:
            ys, xs = np.nonzero(m)
            if ys.min() == 0 or xs.min() == 0 or ys.max() == frames.h - 1 or xs.max() == frames.w - 1:
                return m, "refined: reaches the border"  # the arm or the sleeve the refinement followed out of view
            if float(np.mean(look.hand_dist[m] > _SLIVER)) < 0.5:
                return m, "a sliver along the hand"  # the hand's own edge (mixed pixels, its shadowed side)
        return m, ""

    def _tracked_not_object(self, tracked: np.ndarray, maps: np.ndarray, label: int, landmarks: np.ndarray | None,
                            min_px: float) -> str:
        """Without depth: why the object ``label``, tracked through the clip (``tracked`` [F, h, w]), is none."""
        if not _stands_apart(self.cfg.hands, tracked, maps, label, landmarks, min_px):
            return "never apart from the hand"  # the hand's own edge or its shadow, which moves with it all along
        return self._tracked_unlike_object(tracked, maps, label, landmarks)

    def _tracked_unlike_object(self, tracked: np.ndarray, maps: np.ndarray, label: int,
                               landmarks: np.ndarray | None = None) -> str:
        """Why an automatic object tracked through the clip (``label`` in ``tracked`` [F, h, w]) is no object, or
        "": over every 4th frame, most of its pixels coloured like the clip's hands (the skin model of all hand
        masks, against everything else: fingertips the detector missed), or, on a static camera, most of its
        pixels matching the background plate (a patch of the table the flow slid over), or touching the image border
        on most frames or lying along the forearms beyond the wrists (``landmarks`` [F, 2, 21, 2] px at work
        size; more than ``_ARM_MAX`` of its pixels): the sleeve or the clothes the flow followed from the arm; or the
        body behind the wrists, or a region the hands touch but not with the fingertips (the lap, the trousers:
        :mod:`hoicap.reconstruct.masks.auto_checks`); on a moving camera, one whose colour region goes on to the
        image border on more than ``_BEYOND_MAX`` of the frames (:func:`_continues_to_border`)."""
        frames = self.clip.frames
        sample = [j for j in range(0, frames.n, 4) if (tracked[j] == label).any()]
        if not sample:
            return "empty when tracked"
        skin_model, rest_model = self._skin(maps)
        skin_px = plate_px = total = border = arm_px = beyond = 0
        for j in sample:
            obj = tracked[j] == label
            border += int(obj[0].any() or obj[-1].any() or obj[:, 0].any() or obj[:, -1].any())
            if self.moving:  # what goes on out of view is no object in the hand
                hands = (maps[j] == LABEL_LEFT_HAND) | (maps[j] == LABEL_RIGHT_HAND)
                beyond += int(_continues_to_border(frames.rgb(j), obj, hands))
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
        if beyond > _BEYOND_MAX * len(sample):
            return "tracked: continues out of view"  # the trousers, the floor
        if landmarks is not None and body_behind_wrists(tracked, maps, label, landmarks, sample):
            return "tracked: the body behind the wrists"  # the torso, a sleeve, the lap
        if landmarks is not None and touched_not_by_fingers(tracked, label, landmarks, sample):
            return "tracked: touched by the hand but not by the fingers"  # the lap, the trousers, a sleeve
        log.debug("automatic object %d: skin %.2f, plate %.2f", label, skin_px / total, plate_px / total)
        if plate_px > _PLATE_OBJECT * total:
            return "tracked: mostly the background plate"
        return ""

    def _skin(self, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The clip's skin model (the colours of every 4th frame's hand masks) and the model of the rest."""
        if self._skin_models is None:
            frames = self.clip.frames
            hand_px = [(frames.rgb(j), (maps[j] == LABEL_LEFT_HAND) | (maps[j] == LABEL_RIGHT_HAND))
                       for j in range(0, frames.n, 4)]
            skin = np.concatenate([im[m] for im, m in hand_px]) if hand_px else np.zeros((0, 3), np.uint8)
            rest = np.concatenate([im[~m][::7] for im, m in hand_px]) if hand_px else np.zeros((0, 3), np.uint8)
            self._skin_models = (colour_hist(skin[None], np.ones((1, len(skin)), bool)),
                                 colour_hist(rest[None], np.ones((1, len(rest)), bool)))
        return self._skin_models
