"""DepthAI OAK cameras (depthai 3.x): RGB, stereo depth aligned to RGB, confidence, IMU, calibration.

* Devices are enumerated first (``dai.Device.getAllAvailableDevices()``, fast): with none attached the
  source says "no OAK device found" at once instead of waiting ~11 s in pipeline creation.
* Depth: ``StereoDepth`` aligned to the RGB camera (``setDepthAlign(CAM_A)``), uint16 millimetres, 0 = none.
* Confidence: depthai's stereo confidence map is uint8 with 0 = most confident and 255 = least; hoicap maps it
  to ``c = 1 - v / 255`` in [0, 1] (so hoicap's 0.5 threshold keeps depthai values <= 127), and 0 where depth
  is 0.
* Timestamps: ``getTimestamp()``, the device clock already mapped by depthai onto the host's steady clock, so
  several devices share one time base.
* Intrinsics and distortion from the device's EEPROM calibration (at the requested RGB size); extrinsics
  between devices are not known to a device: calibrate the rig with ``hoicap calibrate rig``.

The host-side conversions are plain functions (tested on recorded messages); only :class:`OakSource` needs a
device (tests marked ``hardware``).
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from hoicap.capture.sources.base import Frame, Source, SourceInfo
from hoicap.errors import DeviceError, InputError, MissingDependencyError
from hoicap.formats.session import CameraInfo, SessionWriter
from hoicap.log import get_logger

log = get_logger("capture")
CONFIDENCE_MEANING = "1 - depthai_confidence/255 (depthai: 0 = most confident); 0 where there is no depth"
G = 9.80665


def _dai() -> Any:
    os.environ.setdefault("DEPTHAI_LEVEL", "error")
    try:
        import depthai as dai
    except ImportError:
        raise MissingDependencyError("DepthAI", "pip install 'depthai>=3'") from None
    return dai


def timedelta_to_ns(td: _dt.timedelta) -> int:
    """A depthai timestamp (``datetime.timedelta``) -> int64 ns, exactly (no float rounding)."""
    return (td.days * 86_400 + td.seconds) * 1_000_000_000 + td.microseconds * 1_000


def depth_to_m(depth_mm: np.ndarray) -> np.ndarray:
    """depthai depth (uint16 mm, 0 = none) -> float32 metres with NaN."""
    d = depth_mm.astype(np.float32) / 1000.0
    d[depth_mm == 0] = np.nan
    return d


def confidence_to_unit(conf: np.ndarray, depth_mm: np.ndarray | None = None) -> np.ndarray:
    """depthai confidence map (uint8, 0 = most confident) -> [0, 1] (1 = most confident); 0 where no depth."""
    c = 1.0 - conf.astype(np.float32) / 255.0
    if depth_mm is not None:
        c[depth_mm == 0] = 0.0
    return c


def group_to_frame(group: Any, camera: str) -> Frame:
    """A synced ``dai.MessageGroup`` with ``rgb`` (RGB888i) and optional ``depth``/``confidence`` -> Frame."""
    rgb_msg = group["rgb"]
    rgb = np.asarray(rgb_msg.getFrame())
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DeviceError(f"expected an RGB888i frame, got {rgb_msg.getType()} with shape {rgb.shape}")
    names = set(group.getMessageNames()) if hasattr(group, "getMessageNames") else set()
    depth = conf = None
    if "depth" in names:
        raw = np.asarray(group["depth"].getFrame())
        depth = depth_to_m(raw)
        if "confidence" in names:
            conf = confidence_to_unit(np.asarray(group["confidence"].getFrame()), raw)
        else:
            conf = np.isfinite(depth).astype(np.float32)
        if depth.shape != rgb.shape[:2]:
            raise DeviceError(f"depth {depth.shape} is not aligned to RGB {rgb.shape[:2]}; set the output size")
    return Frame(camera, timedelta_to_ns(rgb_msg.getTimestamp()), np.ascontiguousarray(rgb), depth, conf)


def imu_to_array(imu_data: Any) -> np.ndarray:
    """``dai.IMUData`` -> [N, 7]: timestamp_ns, accelerometer xyz (m/s^2), gyroscope xyz (rad/s)."""
    rows = []
    for p in imu_data.packets:
        a, g = p.acceleroMeter, p.gyroscope
        rows.append([timedelta_to_ns(a.getTimestamp()), a.x, a.y, a.z, g.x, g.y, g.z])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 7)


def camera_info_from_calibration(calib: Any, width: int, height: int, name: str, serial: str = "",
                                 model: str = "", depth: bool = True, imu: bool = False,
                                 fps: float | None = None) -> CameraInfo:
    """Camera info of the RGB sensor (CAM_A) from a ``dai.CalibrationHandler``, intrinsics at ``width x height``."""
    dai = _dai()
    sock = dai.CameraBoardSocket.CAM_A
    K = np.asarray(calib.getCameraIntrinsics(sock, width, height), dtype=np.float64)
    dist = [float(v) for v in calib.getDistortionCoefficients(sock)]
    while len(dist) > 5 and dist[-1] == 0.0:  # depthai pads to 14 coefficients; OpenCV reads any prefix
        dist.pop()
    return SessionWriter.camera(name, width, height, K, depth=depth, confidence=depth, imu=imu, dist=dist,
                                serial=serial, model=model, fps=fps,
                                confidence_meaning=CONFIDENCE_MEANING if depth else "")


def find_devices(serials: list[str] | None = None) -> list[Any]:
    """The attached devices (``dai.DeviceInfo``), those with the given serials (MxIds) when asked; raises if none."""
    dai = _dai()
    infos = list(dai.Device.getAllAvailableDevices())
    if not infos:
        raise DeviceError("no OAK device found (check the USB cable and power; `lsusb | grep 03e7` lists them)")
    if not serials:
        return infos[:1]
    by_id = {i.getDeviceId(): i for i in infos}
    missing = [s for s in serials if s not in by_id]
    if missing:
        raise DeviceError(f"no OAK device with serial {', '.join(missing)}; attached: {', '.join(by_id)}")
    return [by_id[s] for s in serials]


class OakSource(Source):
    """One OAK device: RGB at ``width x height``, optional aligned stereo depth + confidence, optional IMU."""

    live = True

    def __init__(self, device_info: Any = None, serial: str | None = None, width: int = 1280, height: int = 720,
                 fps: float = 30.0, depth: bool = True, imu: bool = True, name: str | None = None) -> None:
        if width <= 0 or height <= 0 or fps <= 0:
            raise InputError(f"invalid OAK settings {width}x{height} @ {fps} fps")
        self.device_info, self.serial = device_info, serial
        self.width, self.height, self.fps = width, height, fps
        self.depth, self.imu = depth, imu
        self.name = name
        self.device: Any = None
        self.pipeline: Any = None
        self._queue: Any = None
        self._imu_queue: Any = None
        self._camera: CameraInfo | None = None

    def open(self) -> None:
        dai = _dai()
        info = self.device_info or find_devices([self.serial] if self.serial else None)[0]
        serial = info.getDeviceId()
        self.name = self.name or f"oak_{serial}"
        self.device = dai.Device(info)
        calib = self.device.readCalibration()
        self._camera = camera_info_from_calibration(calib, self.width, self.height, self.name, serial=serial,
                                                    model=self.device.getDeviceName(), depth=self.depth,
                                                    imu=self.imu, fps=self.fps)
        p = dai.Pipeline(self.device)
        cam = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
        rgb_out = cam.requestOutput((self.width, self.height), dai.ImgFrame.Type.RGB888i, fps=self.fps)
        sync = p.create(dai.node.Sync)
        sync.setSyncThreshold(_dt.timedelta(seconds=0.5 / self.fps))
        rgb_out.link(sync.inputs["rgb"])
        if self.depth:
            left = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
            right = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
            stereo = p.create(dai.node.StereoDepth).build(left.requestOutput((640, 400), fps=self.fps),
                                                          right.requestOutput((640, 400), fps=self.fps))
            stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)
            stereo.setOutputSize(self.width, self.height)
            stereo.setLeftRightCheck(True)
            stereo.setSubpixel(True)
            stereo.depth.link(sync.inputs["depth"])
            stereo.confidenceMap.link(sync.inputs["confidence"])
        self._queue = sync.out.createOutputQueue(maxSize=8, blocking=False)
        if self.imu:
            imu = p.create(dai.node.IMU)
            imu.enableIMUSensor([dai.IMUSensor.ACCELEROMETER_RAW, dai.IMUSensor.GYROSCOPE_RAW], 200)
            imu.setBatchReportThreshold(1)
            imu.setMaxBatchReports(20)
            self._imu_queue = imu.out.createOutputQueue(maxSize=50, blocking=False)
        p.start()
        self.pipeline = p

    def cameras(self) -> list[CameraInfo]:
        assert self._camera is not None, "open() first"
        return [self._camera]

    def frames(self) -> Iterator[Frame]:
        assert self.name is not None
        while self.pipeline is not None and self.pipeline.isRunning():
            group = self._queue.get()
            frame = group_to_frame(group, self.name)
            if self._imu_queue is not None:
                samples = [imu_to_array(m) for m in self._imu_queue.tryGetAll()]
                frame.imu = np.concatenate(samples) if samples else None
            yield frame

    def info(self) -> SourceInfo:
        return SourceInfo("oak", {"serial": self._camera.serial if self._camera else self.serial,
                                  "width": self.width, "height": self.height, "fps": self.fps, "depth": self.depth,
                                  "imu": self.imu, "confidence": CONFIDENCE_MEANING})

    def close(self) -> None:
        if self.pipeline is not None:
            try:
                self.pipeline.stop()
            finally:
                self.pipeline = None
        if self.device is not None:
            self.device.close()
            self.device = None
