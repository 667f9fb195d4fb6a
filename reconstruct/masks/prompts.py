"""Object prompts: a box or points on one frame, ``name:x0,y0,x1,y1@F`` or ``name:x,y;x,y@F``.

Coordinates are pixels of the full-size frame; ``@F`` is the frame index (default 0).
The names ``left_hand`` and ``right_hand`` prompt a hand (labels 1 and 2) instead of an object.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from hoicap.conventions import HAND_LABELS
from hoicap.errors import InputError

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
HAND_NAMES = {v: k for k, v in HAND_LABELS.items()}


@dataclass(frozen=True)
class Prompt:
    """One prompt: a box (x0, y0, x1, y1) or points [(x, y), ...] in pixels on ``frame``."""

    name: str
    frame: int = 0
    box: tuple[float, float, float, float] | None = None
    points: tuple[tuple[float, float], ...] = ()

    @property
    def is_hand(self) -> bool:
        return self.name in HAND_NAMES

    def region(self) -> tuple[int, int, int, int]:
        """Bounding box (x0, y0, x1, y1) of the prompt, in integer pixels (x1, y1 exclusive)."""
        if self.box is not None:
            x0, y0, x1, y1 = self.box
        else:
            pts = np.asarray(self.points)
            x0, y0 = pts.min(0)
            x1, y1 = pts.max(0)
        return int(np.floor(x0)), int(np.floor(y0)), int(np.ceil(x1)) + (1 if self.box is None else 0), \
            int(np.ceil(y1)) + (1 if self.box is None else 0)

    def check(self, width: int, height: int, num_frames: int) -> None:
        """Raise :class:`InputError` when the prompt lies outside a ``width`` x ``height`` frame or the clip."""
        if not 0 <= self.frame < num_frames:
            raise InputError(f"prompt '{self.name}' is on frame {self.frame}, but the clip has {num_frames} frames "
                             f"(0..{num_frames - 1}); use @F with F in that range")
        coords = [(self.box[0], self.box[1]), (self.box[2], self.box[3])] if self.box is not None else self.points
        for x, y in coords:
            if not (0 <= x <= width and 0 <= y <= height):
                raise InputError(f"prompt '{self.name}': point ({x:g}, {y:g}) lies outside the {width}x{height} "
                                 f"frame; give pixel coordinates with 0 <= x <= {width}, 0 <= y <= {height}")
        if self.box is not None and (self.box[2] - self.box[0] < 2 or self.box[3] - self.box[1] < 2):
            raise InputError(f"prompt '{self.name}': box {self.box} is empty or smaller than 2 pixels; "
                             "write x0,y0,x1,y1 with x1 > x0 and y1 > y0")


def parse_prompt(text: str) -> Prompt:
    """Parse ``name:x0,y0,x1,y1@F`` (box) or ``name:x,y[;x,y...]@F`` (points)."""
    how = "write name:x0,y0,x1,y1@F (a box) or name:x,y;x,y@F (points), e.g. mug:120,80,200,170@0"
    name, sep, rest = text.strip().partition(":")
    if not sep or not _NAME.match(name):
        raise InputError(f"cannot read the prompt {text!r}: {how}")
    coords, at, frame_text = rest.partition("@")
    try:
        frame = int(frame_text) if at else 0
    except ValueError:
        raise InputError(f"cannot read the frame index {frame_text!r} of prompt {text!r}: {how}") from None
    try:
        groups = [[float(v) for v in g.split(",")] for g in coords.split(";") if g.strip()]
    except ValueError:
        raise InputError(f"cannot read the coordinates of prompt {text!r}: {how}") from None
    if len(groups) == 1 and len(groups[0]) == 4:
        x0, y0, x1, y1 = groups[0]
        return Prompt(name, frame, box=(x0, y0, x1, y1))
    if groups and all(len(g) == 2 for g in groups):
        return Prompt(name, frame, points=tuple((g[0], g[1]) for g in groups))
    raise InputError(f"cannot read the coordinates of prompt {text!r}: {how}")


def prompt_from_mask(name: str, mask: np.ndarray, frame: int = 0) -> Prompt:
    """A box prompt around a boolean mask [H, W] (used to prompt from ground truth in evaluations)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise InputError(f"cannot make a prompt for '{name}' on frame {frame}: its mask is empty")
    return Prompt(name, frame, box=(float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)))
