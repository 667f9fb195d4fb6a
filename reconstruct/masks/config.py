"""Typed, frozen configurations of the mask stage; unknown keys are rejected with the list of known ones."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from hoicap.config import as_dict as to_dict  # noqa: F401 - the stage's config API
from hoicap.config import from_dict
from hoicap.errors import InputError


@dataclass(frozen=True)
class HandConfig:
    """Hand detection (MediaPipe) and hand masks from landmarks."""

    #: "mediapipe" (the hand landmarker, when installed), "prompt" (only hands given as prompts), "off"
    detector: str = "mediapipe"
    #: palm-detection score threshold in [0, 1]
    min_detection_confidence: float = 0.3
    #: landmark presence threshold in [0, 1] (tracking mode)
    min_tracking_confidence: float = 0.5
    #: run MediaPipe in its video (tracking) mode; off = every frame on its own, slower but its handedness
    #: does not stick to an early mistake
    video_mode: bool = False
    #: 0 (lite) or 1 (full) landmark model
    model_complexity: int = 1
    #: the input is mirrored (selfie camera); MediaPipe's handedness assumes mirrored images
    mirrored: bool = False
    #: finger thickness as a fraction of the wrist-to-middle-MCP length
    finger_width: float = 0.28
    #: the hand mask includes the wrist: this many palm lengths (wrist to middle MCP) beyond the wrist
    #: landmark, where the forearm is cut (0 = cut at the wrist landmark)
    wrist_length: float = 0.6
    #: width of the wrist as a fraction of the palm length
    wrist_width: float = 0.45
    #: refine the landmark mask with GrabCut (else the skeleton/hull mask is used as is)
    refine: bool = True
    #: frames a hand identity is kept (by position) after its detection was lost
    keep_frames: int = 5
    #: weight of the detector's handedness vs the hand's position (which side of the other hand it is on)
    #: when a tracklet gets its side (0..1)
    handedness_weight: float = 0.5

    def __post_init__(self) -> None:
        if self.detector not in ("mediapipe", "prompt", "off"):
            raise InputError(f"hands.detector must be mediapipe, prompt or off, got {self.detector!r}")
        for name in ("min_detection_confidence", "min_tracking_confidence", "handedness_weight"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"hands.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.model_complexity not in (0, 1):
            raise InputError(f"hands.model_complexity must be 0 or 1, got {self.model_complexity}")


@dataclass(frozen=True)
class ObjectConfig:
    """Object discovery and propagation."""

    #: "prompt" (only prompted objects), "auto" (regions in contact with a hand that move with it), "both"
    mode: str = "both"
    #: also look for objects automatically when the clip has no depth (optical flow, frame differencing, the
    #: background plate of a static camera, and checks against skin, shadows, the forearm and the hand's edge;
    #: see docs/masks.md. On a handheld clip, without a plate, it can still take clothes next to the hand)
    auto_without_depth: bool = True
    #: without depth, new objects are looked for on every this many frames (speed: each frame costs a flow
    #: analysis of every region moving with a hand; 2 lost the lifted mug of a synthetic clip, so 1)
    search_every: int = 1
    #: a refined mask larger than this factor times its anchor's area is replaced by its warped mask
    max_growth: float = 2.5
    #: at most this many automatically found objects
    max_auto: int = 3
    #: minimal object area as a fraction of the image
    min_area: float = 0.0015
    #: an object is searched for again (re-detection) when its area drops below this fraction of its
    #: reference area; what is found replaces the mask only when it is larger
    lost_ratio: float = 0.4
    #: frames after which a lost object is searched for again (re-detection)
    redetect_every: int = 1
    #: colour-histogram similarity (Bhattacharyya, lower = closer) accepted for a re-detection
    redetect_max_distance: float = 0.45
    #: with depth: table-plane RANSAC inlier distance (m) and height above it that counts as an object (m)
    plane_distance: float = 0.008
    min_height: float = 0.012

    def __post_init__(self) -> None:
        if self.mode not in ("prompt", "auto", "both"):
            raise InputError(f"objects.mode must be prompt, auto or both, got {self.mode!r}")
        if self.search_every < 1:
            raise InputError(f"objects.search_every must be >= 1, got {self.search_every}")


@dataclass(frozen=True)
class QualityConfig:
    """Per-frame checks; a frame with a flag is listed in the scan manifest."""

    #: flag when the area changes by more than this factor from the previous frame
    area_jump: float = 2.0
    #: flag when the IoU with the previous frame drops below this
    min_iou: float = 0.3
    #: ignore area jumps of masks smaller than this many pixels
    min_pixels: int = 64


@dataclass(frozen=True)
class MaskConfig:
    """The mask stage: backend name, its options, hands, objects, quality checks."""

    #: "classical" (offline default), "sam2" (the sam2 video predictor), "import" (label maps from another tool)
    backend: str = "classical"
    #: processing size: the long image side is scaled to at most this many pixels (masks come back at full size)
    work_size: int = 640
    #: DIS optical flow preset: "ultrafast", "fast" or "medium"
    flow: str = "fast"
    #: how a warped mask is snapped to the frame: "grabcut" (per instance), "colour" (all instances at once,
    #: each with the colour model of its anchors; better when instances touch), "auto" (= colour)
    refine: str = "auto"
    #: GrabCut iterations per refinement (0 = flow warping only)
    grabcut_iters: int = 2
    #: larger refinement regions are refined at a reduced scale (pixels; speed vs boundary detail)
    grabcut_pixels: int = 6000
    #: margin around a mask (pixels at work size) inside which the refinement may move its boundary
    band: int = 12
    #: backend-specific options (see each backend's ``default_conf``)
    options: dict[str, Any] = field(default_factory=dict)
    hands: HandConfig = field(default_factory=HandConfig)
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)

    def __post_init__(self) -> None:
        if self.flow not in ("ultrafast", "fast", "medium"):
            raise InputError(f"flow must be ultrafast, fast or medium, got {self.flow!r}")
        if self.refine not in ("grabcut", "colour", "auto"):
            raise InputError(f"refine must be grabcut, colour or auto, got {self.refine!r}")
        if self.work_size < 64:
            raise InputError(f"work_size must be at least 64 pixels, got {self.work_size}")
        if self.grabcut_iters < 0:
            raise InputError(f"grabcut_iters must be >= 0, got {self.grabcut_iters}")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> MaskConfig:
        return from_dict(cls, data)

    def replace(self, **changes: Any) -> MaskConfig:
        return dataclasses.replace(self, **changes)
