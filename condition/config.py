"""The condition stage's configuration: a frozen dataclass (unknown keys rejected), light to import so the CLI
reads its defaults by name (``hoicap condition --help`` and ``hoicap scan --help`` show them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hoicap.condition.frames import check_policy
from hoicap.config import from_dict
from hoicap.conventions import CONDITION_POINTS, CONFIDENCE_THRESHOLD, MAX_POINTS_PER_FRAME
from hoicap.errors import InputError


@dataclass(frozen=True)
class ConditionConfig:
    """Every parameter of the condition stage (recorded in each clip's ``params``)."""

    #: keep points with confidence >= this (``absolute``) ...
    min_confidence: float = CONFIDENCE_THRESHOLD
    #: ... or ``percentile``: the cutoff is this percentile of the clip's hand/object point confidences
    confidence_mode: str = "absolute"
    confidence_percentile: float = 50.0
    #: points per frame kept at most before sampling (seeded subsample)
    max_points: int = MAX_POINTS_PER_FRAME
    #: points per frame in the clip, exactly (farthest point sampling)
    points: int = CONDITION_POINTS
    #: fpsample KD-tree height (bucket size 2**h)
    fps_height: int = 6
    #: which points: "all" (hands and objects), "hands", "objects"
    labels: str = "all"
    #: clip frame rate (Hz), frames per clip, and the window stride (frames)
    fps: float = 20.0
    frames: int = 49
    stride: int = 49
    #: clip image size (pixels) and how another aspect gets there: "crop" (centre) or "pad" (black borders)
    width: int = 720
    height: int = 480
    resize: str = "crop"
    #: "auto": a portrait source (taller than wide) gets the clip size turned portrait (720x480 -> 480x720),
    #: a landscape one landscape, so no half of the frame is cropped away; "keep": exactly width x height
    orientation: str = "auto"
    #: write the 2D condition maps and the tracking video beside each clip
    maps: bool = True
    #: seed of the cap subsample, the FPS start points and the repeats
    seed: int = 0
    #: the clips' text prompt; empty = the session's task description
    prompt: str = ""

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_confidence <= 1.0:
            raise InputError(f"min_confidence must be in [0, 1] (every depth source's scale), got "
                             f"{self.min_confidence}; use confidence_mode='percentile' for another scale")
        if self.confidence_mode not in ("absolute", "percentile"):
            raise InputError(f"confidence_mode must be 'absolute' or 'percentile', got {self.confidence_mode!r}")
        if not 0.0 <= self.confidence_percentile <= 100.0:
            raise InputError(f"confidence_percentile must be in [0, 100], got {self.confidence_percentile}")
        if self.points < 1 or self.max_points < self.points:
            raise InputError(f"need 1 <= points <= max_points, got points={self.points}, "
                             f"max_points={self.max_points}")
        if self.labels not in ("all", "hands", "objects"):
            raise InputError(f"labels must be all, hands or objects, got {self.labels!r}")
        if not self.fps > 0 or self.frames < 1 or self.stride < 1:
            raise InputError(f"fps, frames and stride must be positive, got {self.fps}, {self.frames}, "
                             f"{self.stride}")
        if self.width < 8 or self.height < 8:
            raise InputError(f"clip size must be at least 8x8, got {self.width}x{self.height}")
        check_policy(self.resize)
        if self.orientation not in ("auto", "keep"):
            raise InputError(f"orientation must be 'auto' (follow the video's) or 'keep' (exactly width x height), "
                             f"got {self.orientation!r}")

    def clip_size(self, source: tuple[int, int]) -> tuple[int, int]:
        """The clip's (w, h) pixels for a ``source`` (w, h): the configured size, turned to the source's
        orientation when ``orientation`` is "auto" (a square source keeps the configured size)."""
        w, h = self.width, self.height
        sw, sh = source
        if self.orientation == "auto" and sw != sh and w != h and (sh > sw) != (h > w):
            return h, w
        return w, h

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> ConditionConfig:
        return from_dict(cls, data)
