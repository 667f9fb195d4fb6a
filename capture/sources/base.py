"""The source protocol every capture source implements.

A source describes its cameras (:class:`~hoicap.formats.session.CameraInfo`)
once opened, then yields :class:`Frame` objects, each with an int64 ns
timestamp, RGB, and optional depth, confidence and IMU samples. The recorder
(:mod:`hoicap.capture.record`) writes them into a Session; it does not care
where they came from.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hoicap.formats.session import CameraInfo


@dataclass
class Frame:
    """One frame of one camera."""

    camera: str
    #: int64 nanoseconds (device clock mapped to the host clock for live sources, container time for files)
    timestamp_ns: int
    #: RGB uint8 [H, W, 3]
    rgb: np.ndarray
    #: metres float32 [H, W], NaN = no measurement
    depth: np.ndarray | None = None
    #: [0, 1] float32 [H, W]
    confidence: np.ndarray | None = None
    #: IMU samples [N, 7] since the previous frame (timestamp_ns, accel m/s^2, gyro rad/s)
    imu: np.ndarray | None = None
    #: ``cam_from_world`` [4, 4] given by the input (datasets with tracked poses)
    pose: np.ndarray | None = None


@dataclass
class SourceInfo:
    """What a source records into ``session.json``'s ``source`` field."""

    kind: str
    params: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.params}


class Source(abc.ABC):
    """A capture source. Use as a context manager: ``with source: for frame in source.frames(): ...``."""

    #: True for devices that produce frames in real time (the recorder then honours --duration by the clock)
    live: bool = False

    @abc.abstractmethod
    def open(self) -> None:
        """Open files or devices; raises with one clear line when that is impossible."""

    @abc.abstractmethod
    def cameras(self) -> list[CameraInfo]:
        """The cameras this source produces (valid after :meth:`open`)."""

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]:
        """Frames in time order per camera (cameras may interleave)."""

    @abc.abstractmethod
    def info(self) -> SourceInfo:
        """Kind and every parameter, for the session's provenance."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release files or devices."""

    def __enter__(self) -> Source:
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
