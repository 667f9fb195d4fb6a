"""V4L2 webcams through OpenCV (``cv2.CAP_V4L2``): resolution, fps, pixel format, exposure and white balance.

Timestamps are the host's monotonic clock at ``grab()`` (int64 ns). The same
code opens a video file when given ``api=cv2.CAP_FFMPEG`` — the tests exercise
the capture path that way, without a device.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.capture.sources.base import Frame, Source, SourceInfo
from hoicap.errors import DeviceError, InputError
from hoicap.formats.session import CameraInfo, SessionWriter
from hoicap.log import get_logger

log = get_logger("capture")
PIXEL_FORMATS = ("MJPG", "YUYV")


def _device_arg(device: str | int) -> str | int:
    if isinstance(device, int):
        return device
    if device.isdigit():
        return int(device)
    return device


class V4L2Source(Source):
    """One V4L2 device (``/dev/video0`` or an index)."""

    live = True

    def __init__(self, device: str | int = 0, width: int | None = None, height: int | None = None,
                 fps: float | None = None, pixel_format: str = "MJPG", exposure: float | None = None,
                 white_balance: float | None = None, K: np.ndarray | None = None, name: str = "cam0",
                 api: int | None = None) -> None:
        fmt = pixel_format.upper()
        if fmt not in PIXEL_FORMATS:
            raise InputError(f"unknown pixel format {pixel_format!r}; V4L2 sources take {', '.join(PIXEL_FORMATS)}")
        self.device = _device_arg(device)
        self.width, self.height, self.fps = width, height, fps
        self.pixel_format = fmt
        self.exposure, self.white_balance = exposure, white_balance
        self.K, self.name, self.api = K, name, api
        self.cap: Any = None
        self._camera: CameraInfo | None = None
        self._first: np.ndarray | None = None
        self._first_t: int = 0
        self._settings: dict[str, Any] = {}

    def open(self) -> None:
        import cv2

        api = cv2.CAP_V4L2 if self.api is None else self.api
        if api == cv2.CAP_V4L2 and isinstance(self.device, str) and not Path(self.device).exists():
            raise DeviceError(f"no V4L2 device at {self.device} (list them with `ls /dev/video*` or "
                              "`v4l2-ctl --list-devices`)")
        cap = cv2.VideoCapture(self.device, api)
        if not cap.isOpened():
            raise DeviceError(f"cannot open {self.device!r} as a camera (is it in use by another program, "
                              "or not a capture device?)")
        self.cap = cap
        if api == cv2.CAP_V4L2:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.pixel_format))
        if self.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        if self.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        if self.exposure is not None:  # V4L2: auto-exposure 1 = manual
            self._settings["auto_exposure_off"] = bool(cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1))
            self._settings["exposure"] = bool(cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure))
        if self.white_balance is not None:
            self._settings["auto_wb_off"] = bool(cap.set(cv2.CAP_PROP_AUTO_WB, 0))
            self._settings["wb_temperature"] = bool(cap.set(cv2.CAP_PROP_WB_TEMPERATURE, self.white_balance))
        refused = [k for k, ok in self._settings.items() if not ok]
        if refused:
            log.warning("the device refused: %s (it may not allow locking them)", ", ".join(refused))
        t, frame = self._read()
        if frame is None:
            self.close()
            raise DeviceError(f"{self.device!r} opened but delivered no frame (zero frames)")
        self._first, self._first_t = frame, t
        h, w = frame.shape[:2]
        if (self.width and self.width != w) or (self.height and self.height != h):
            log.warning("asked for %sx%s, the device gives %dx%d", self.width, self.height, w, h)
        actual_fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        self._camera = SessionWriter.camera(self.name, w, h, self.K, fps=actual_fps,
                                            model=f"v4l2 {cap.getBackendName()}")

    def _read(self) -> tuple[int, np.ndarray | None]:
        import cv2

        if not self.cap.grab():
            return 0, None
        t = time.monotonic_ns()
        ok, bgr = self.cap.retrieve()
        if not ok or bgr is None:
            return 0, None
        if bgr.ndim == 2:
            bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
        return t, np.ascontiguousarray(bgr[..., ::-1])

    def cameras(self) -> list[CameraInfo]:
        assert self._camera is not None, "open() first"
        return [self._camera]

    def frames(self) -> Iterator[Frame]:
        if self._first is not None:
            yield Frame(self.name, self._first_t, self._first)
            self._first = None
        last = self._first_t
        while True:
            t, rgb = self._read()
            if rgb is None:
                return  # end of stream (a file) or the device stopped; the recorder finalises what it has
            t = max(t, last + 1)
            last = t
            yield Frame(self.name, t, rgb)

    def info(self) -> SourceInfo:
        return SourceInfo("v4l2", {"device": self.device, "width": self.width, "height": self.height,
                                   "fps": self.fps, "pixel_format": self.pixel_format, "exposure": self.exposure,
                                   "white_balance": self.white_balance, "settings_applied": self._settings})

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None
