"""The tracker's typed state: what it knows of the clip, each instance it tracks and where that instance is."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from hoicap.reconstruct.masks.config import MaskConfig
from hoicap.reconstruct.masks.tracker.flow import FlowCache, Frames

#: frames of area history: an instance that grew past 1.25x its largest area over them (or its reference
#: area) took another's pixels, which a re-detection of that other may take back
_AREA_MEMORY = 15


@dataclass
class _Clip:
    """The clip being tracked and what is known of it before any instance is tracked (per-clip, read-only)."""

    cfg: MaskConfig
    frames: Frames
    flows: FlowCache
    #: per frame, with depth: pixels standing on the table (hand or object), bool [h, w]; None without depth
    above: list[np.ndarray | None]
    #: per frame, with depth: table, walls and pixels without depth away from the table (never hand/object)
    background: list[np.ndarray | None]
    #: a static camera's empty background, RGB [h, w, 3] at work size (None: moving camera, or depth)
    plate: np.ndarray | None = None
    #: how warped masks are snapped to the image: "colour" (joint assignment) or "grabcut"
    refine: str = "colour"

    def forbid(self, i: int, base: np.ndarray | None) -> np.ndarray:
        """Pixels an instance on frame ``i`` may not take: other labels of ``base`` [F, h, w] (None: none) and
        (with depth) table and walls. bool [h, w]."""
        f = base[i] > 0 if base is not None else np.zeros((self.frames.h, self.frames.w), bool)
        bg = self.background[i]
        return f | bg if bg is not None else f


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


@dataclass
class _Reference:
    """What the instance's last anchor showed: its area (px, >= 1) and HSV histogram (re-detection)."""

    area: int
    hist: np.ndarray


@dataclass
class _TrackState:
    """Where one instance is in a sweep. ``prev``, ``since``, ``lost`` and ``areas`` restart with each sweep;
    ``ref``, ``peak`` and ``centre`` carry over from the forward sweep to the backward one."""

    #: its mask on the previous frame of the sweep (bool [h, w]); None = not tracked there
    prev: np.ndarray | None = None
    #: frames since its last anchor
    since: int = 0
    #: lost: the next frame looks for it again instead of warping ``prev``
    lost: bool = False
    ref: _Reference | None = None
    #: its areas (px) over the last ``_AREA_MEMORY`` frames
    areas: tuple[int, ...] = ()
    #: its largest area (px) so far
    peak: int = 0
    #: where it was last seen whole: centroid (x, y) px at work size
    centre: tuple[float, float] | None = None

    @property
    def ref_area(self) -> int:
        """The reference area (px), 0 before any anchor."""
        return self.ref.area if self.ref is not None else 0

    def restart(self) -> None:
        """A new sweep: nothing tracked yet."""
        self.prev, self.since, self.lost, self.areas = None, 0, False, ()

    def keep(self, mask: np.ndarray) -> None:
        """Its mask (bool [h, w]) on this frame: carried to the next one, its area remembered."""
        self.prev = mask
        self.areas = (self.areas + (int(mask.sum()),))[-_AREA_MEMORY:]
        self.peak = max(self.peak, int(mask.sum()))


class _Prior(NamedTuple):
    """An instance's prior on one frame: the mask (bool [h, w]) where it should be, the definite part of it
    (None = none) and where it comes from: "anchor", "warp" (the previous mask carried by the flow) or "lost"
    (the last mask, to be found again)."""

    mask: np.ndarray
    sure: np.ndarray | None
    kind: str


@dataclass
class _Sweep:
    """One pass over the clip (``direction`` 1 forward, -1 backward) of all instances, painted onto ``out``."""

    clip: _Clip
    base: np.ndarray
    out: np.ndarray
    firsts: dict[int, int]
    states: dict[int, _TrackState]
    #: colour model (:func:`~hoicap.reconstruct.masks.tracker.colour.colour_hist`) per label
    models: dict[int, np.ndarray] = field(default_factory=dict)
    #: hands that are not part of the background plate where first seen: they never take what looks like it
    off_plate: set[int] = field(default_factory=set)
    direction: int = 1
