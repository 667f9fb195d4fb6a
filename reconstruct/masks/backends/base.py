"""The backend protocol and the registry."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hoicap.errors import InputError
from hoicap.reconstruct.masks.config import MaskConfig
from hoicap.reconstruct.masks.prompts import Prompt


@dataclass
class Clip:
    """What a backend reads: frame access (full size RGB uint8 [H, W, 3]), count, size, optional depth and K."""

    read: Callable[[int], np.ndarray]
    num_frames: int
    width: int
    height: int
    depth: Callable[[int], np.ndarray | None] | None = None
    K: np.ndarray | None = None
    source: str = ""
    #: hand landmarks given by the caller instead of running MediaPipe: float32 [F, 2, 21, 2] full-size pixels
    #: (hand 0 left, 1 right, MediaPipe joint order, NaN where the hand is not seen), e.g. from another hand
    #: detector or, in the benchmarks, from a synthetic capture's ground-truth joints
    landmarks: np.ndarray | None = None


class MaskBackend:
    """A mask tracker. Subclasses set ``name``, ``default_conf`` (its ``options`` with defaults) and
    ``required_inputs`` (``prompts``, ``path`` ...); :meth:`run` returns the pieces of a MaskTrack."""

    name: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}
    required_inputs: ClassVar[tuple[str, ...]] = ()

    def __init__(self, cfg: MaskConfig) -> None:
        unknown = sorted(set(cfg.options) - set(self.default_conf))
        if unknown:
            raise InputError(f"unknown option(s) {', '.join(unknown)} for mask backend '{self.name}'; known: "
                             f"{', '.join(self.default_conf) or 'none'}")
        self.cfg = cfg
        self.options = {**self.default_conf, **cfg.options}
        missing = [k for k in self.required_inputs if k in self.options and self.options[k] in (None, "")]
        if missing:
            raise InputError(f"mask backend '{self.name}' needs option(s) {', '.join(missing)}")

    def check_inputs(self, prompts: list[Prompt]) -> None:
        if "prompts" in self.required_inputs and not prompts:
            raise InputError(f"mask backend '{self.name}' needs at least one prompt (--object name:x0,y0,x1,y1@F)")

    def run(self, clip: Clip, prompts: list[Prompt]) -> dict[str, Any]:
        raise NotImplementedError


BACKENDS: dict[str, type[MaskBackend]] = {}


def register(cls: type[MaskBackend]) -> type[MaskBackend]:
    BACKENDS[cls.name] = cls
    return cls


def get_backend(name: str) -> type[MaskBackend]:
    """The backend class called ``name``."""
    from hoicap.reconstruct.masks.backends import classical, imported, sam2  # noqa: F401 - registration

    if name not in BACKENDS:
        raise InputError(f"unknown mask backend {name!r}; choose one of: {', '.join(sorted(BACKENDS))}")
    return BACKENDS[name]
