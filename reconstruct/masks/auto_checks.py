"""Checks that refuse automatic objects which are parts of the person, not things in the hand.

Without depth, the automatic object search (:mod:`hoicap.reconstruct.masks.classical`) takes regions that touch
a hand and move with it. The person's own body moves with the hands too: the torso behind the arms (a shirt
the flow follows when the arms move), the sleeves, the lap. Those lie on the *arm's* side of the wrists and
are larger than the hands; an object a hand holds or pushes lies at the fingers or the palm. The checks work
on MediaPipe's 21 landmarks per hand (px) and label maps at the mask stage's work size.
"""

from __future__ import annotations

import cv2
import numpy as np

from hoicap.conventions import LABEL_LEFT_HAND, LABEL_RIGHT_HAND

#: MediaPipe hand landmark indices: the wrist and the middle finger's MCP (the palm's axis)
WRIST, MIDDLE_MCP = 0, 9
#: a pixel lies behind a wrist when it is farther than this many palm lengths (wrist to middle MCP) beyond the
#: wrist, against the palm's axis (the arm's side)
BEHIND_PALMS = 0.5
#: an automatic object is the body behind the arms when, on at least this fraction of the frames that show it
#: with a hand, it is larger than the frame's largest hand and more than half of it lies behind the wrist of the
#: hand nearest to it (measured: the torso of the real 02_cups clip 0.44; the true objects of the synthetic
#: presets with ground-truth masks and landmarks at most 0.31; the real clips' cups at most 0.21)
BODY_FRAMES = 0.4


def behind_wrist_fraction(obj: np.ndarray, landmarks: np.ndarray) -> float | None:
    """The fraction of the object's pixels (bool [h, w]) behind the wrist of the hand nearest to it.

    ``landmarks`` [2, 21, 2] px (x, y) of the frame's hands, NaN where a hand is not seen. Behind: beyond the
    wrist by more than ``BEHIND_PALMS`` palm lengths along the direction from the middle MCP to the wrist. The
    nearest hand is the one whose landmarks come closest to the object's pixels. None when no hand is seen or
    the object is empty.
    """
    v, u = np.nonzero(obj)
    if len(v) == 0:
        return None
    p = np.stack([u, v], 1).astype(np.float64)
    if len(p) > 4000:  # a sample is enough for a fraction
        p = p[np.linspace(0, len(p) - 1, 4000).astype(int)]
    best: tuple[float, float] | None = None
    for xy in np.asarray(landmarks, np.float64):
        if not np.isfinite(xy).all():
            continue
        axis = xy[MIDDLE_MCP] - xy[WRIST]
        palm = float(np.linalg.norm(axis))
        if palm < 2.0:
            continue
        axis /= palm
        near = float(np.min(np.linalg.norm(p[:, None, :] - xy[None, :, :], axis=2)))
        behind = float(np.mean((p - xy[WRIST]) @ axis < -BEHIND_PALMS * palm))
        if best is None or near < best[0]:
            best = (near, behind)
    return None if best is None else best[1]


def body_behind_wrists(tracked: np.ndarray, maps: np.ndarray, label: int, landmarks: np.ndarray,
                       frames: list[int]) -> bool:
    """Whether automatic object ``label`` (label maps ``tracked`` [F, h, w]) is the person's body behind the
    arms (the torso, a sleeve, the lap the flow followed when the arms moved): on at least ``BODY_FRAMES`` of
    ``frames`` that show it and a hand, it is larger than the largest hand of ``maps`` [F, h, w] and more than
    half of it lies behind the nearest hand's wrist (:func:`behind_wrist_fraction`; ``landmarks``
    [F, 2, 21, 2] px at the maps' size). A held or pushed object lies at the fingers or the palm."""
    hits = n = 0
    for j in frames:
        obj = tracked[j] == label
        f = behind_wrist_fraction(obj, landmarks[j])
        if f is None:
            continue
        n += 1
        hand = max(int((maps[j] == LABEL_LEFT_HAND).sum()), int((maps[j] == LABEL_RIGHT_HAND).sum()))
        hits += int(f > 0.5 and obj.sum() > hand)
    return n > 0 and hits >= BODY_FRAMES * n


#: MediaPipe's fingertip landmarks (thumb to little finger)
FINGERTIPS = (4, 8, 12, 16, 20)
#: a hand touches an object on a frame when one of its landmarks lies within this many palm lengths of the
#: object's pixels; its fingertips touch it when one of the fingertips does
TOUCH_PALMS = 0.5
#: an automatic object is a part of the body the hand rests on (the lap, the trousers, a sleeve) when, of the
#: frames on which a hand touches it, fewer than this fraction have the fingertips on it (measured on the real
#: clips: the teddy clip's trousers and sleeve 0.00-0.44, 03_blocks' mat between the blocks 0.22; the real
#: cups and blocks 0.57-0.88), over at least ``TOUCH_FRAMES`` touching frames
FINGERTIP_SHARE, TOUCH_FRAMES = 0.5, 2


def hand_contact(obj: np.ndarray, landmarks: np.ndarray) -> tuple[bool, bool] | None:
    """Whether the hands of a frame (``landmarks`` [2, 21, 2] px, NaN where a hand is not seen) touch the object
    (bool [h, w]) with any landmark, and with a fingertip: within ``TOUCH_PALMS`` palm lengths (wrist to middle
    MCP) of its pixels. None when no hand is seen or the object is empty."""
    if not obj.any():
        return None
    h, w = obj.shape
    dist = cv2.distanceTransform((~obj).astype(np.uint8), cv2.DIST_L2, 3)
    touch = tip = False
    seen = False
    for xy in np.asarray(landmarks, np.float64):
        if not np.isfinite(xy).all():
            continue
        palm = float(np.linalg.norm(xy[MIDDLE_MCP] - xy[WRIST]))
        if palm < 2.0:
            continue
        seen = True
        x, y = np.clip(np.round(xy).astype(int), [0, 0], [w - 1, h - 1]).T
        near = dist[y, x] < TOUCH_PALMS * palm
        touch |= bool(near.any())
        tip |= bool(near[list(FINGERTIPS)].any())
    return (touch, tip) if seen else None


def touched_not_by_fingers(tracked: np.ndarray, label: int, landmarks: np.ndarray, frames: list[int]) -> bool:
    """Whether automatic object ``label`` (label maps ``tracked`` [F, h, w]) is touched by the hands but not
    held: on at least ``TOUCH_FRAMES`` of ``frames`` a hand touches it (:func:`hand_contact`; ``landmarks``
    [F, 2, 21, 2] px at the maps' size), and on fewer than ``FINGERTIP_SHARE`` of those the fingertips do. An
    object the hand holds, pushes or turns lies at the fingers; the lap, the trousers or the sleeve the flow
    followed from the arm touches the hand at the wrist or the heel of the palm."""
    touch = tip = 0
    for j in frames:
        c = hand_contact(tracked[j] == label, landmarks[j])
        if c is not None and c[0]:
            touch += 1
            tip += int(c[1])
    return touch >= TOUCH_FRAMES and tip < FINGERTIP_SHARE * touch
