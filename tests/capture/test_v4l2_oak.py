"""V4L2 (the OpenCV capture path, exercised on a video file) and DepthAI host-side logic (recorded messages)."""

from __future__ import annotations

import datetime as dt
import glob
import time

import cv2
import numpy as np
import pytest

import hoicap
from hoicap.capture.record import record
from hoicap.capture.sources import oak
from hoicap.capture.sources.v4l2 import V4L2Source
from hoicap.errors import DeviceError, InputError
from hoicap.video import write_video

from .helpers import decoded_frame_count, pattern

dai = pytest.importorskip("depthai")


def test_v4l2_capture_path_on_a_file(tmp_path):
    video = tmp_path / "v.mp4"
    write_video(video, [pattern(i) for i in range(12)], fps=20)
    src = V4L2Source(str(video), api=cv2.CAP_FFMPEG, pixel_format="yuyv")
    s = hoicap.load(record(src, tmp_path / "s").path)
    assert s.num_frames() == decoded_frame_count(video) == 12
    assert np.all(np.diff(s.timestamps_ns()) > 0)  # host monotonic clock
    assert abs(s.timestamps_ns()[0] - time.monotonic_ns()) < 120e9
    assert np.abs(s.rgb(None, 4).astype(int) - pattern(4)).mean() < 6  # RGB order, not BGR
    assert s.doc.source["kind"] == "v4l2" and s.cameras[0].width == 64


def test_v4l2_bad_input(tmp_path):
    with pytest.raises(InputError, match="unknown pixel format 'H264'"):
        V4L2Source("/dev/video0", pixel_format="H264")
    with pytest.raises(DeviceError, match="no V4L2 device at /dev/video97"):
        V4L2Source("/dev/video97").open()
    with pytest.raises(DeviceError, match="cannot open"):
        V4L2Source(str(tmp_path / "nothing.mp4"), api=cv2.CAP_FFMPEG).open()
    assert not (tmp_path / "s").exists()


@pytest.mark.hardware
@pytest.mark.skipif(not glob.glob("/dev/video*"), reason="no V4L2 device attached")
def test_v4l2_device_records(tmp_path):
    s = hoicap.load(record(V4L2Source("/dev/video0"), tmp_path / "s", max_frames=5).path)
    assert s.num_frames() == 5


def test_timestamps_are_exact_ns():
    assert oak.timedelta_to_ns(dt.timedelta(days=1, seconds=3, microseconds=7)) == 86_403_000_007_000
    assert oak.timedelta_to_ns(dt.timedelta(seconds=12345.678901)) == 12_345_678_901_000


def test_depth_and_confidence_conversion():
    depth = np.array([[0, 700, 1500]], np.uint16)
    conf = np.array([[0, 0, 255]], np.uint8)
    np.testing.assert_allclose(oak.depth_to_m(depth), [[np.nan, 0.7, 1.5]])
    # depthai: 0 = most confident; hoicap: 1 = most confident, and 0 where there is no depth
    np.testing.assert_allclose(oak.confidence_to_unit(conf, depth), [[0.0, 1.0, 0.0]])
    assert oak.confidence_to_unit(np.array([[127]], np.uint8))[0, 0] >= 0.5


def _img(arr, kind, t):
    f = dai.ImgFrame()
    f.setCvFrame(arr, kind)
    f.setTimestamp(t)
    return f


def test_message_group_to_frame():
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 200  # red, in RGB order
    g = dai.MessageGroup()
    t = dt.timedelta(seconds=5, microseconds=250)
    g["rgb"] = _img(np.ascontiguousarray(rgb[..., ::-1]), dai.ImgFrame.Type.RGB888i, t)  # setCvFrame takes BGR
    g["depth"] = _img(np.full((4, 6), 800, np.uint16), dai.ImgFrame.Type.RAW16, t)
    g["confidence"] = _img(np.full((4, 6), 51, np.uint8), dai.ImgFrame.Type.GRAY8, t)
    f = oak.group_to_frame(g, "oak_x")
    assert f.timestamp_ns == 5_000_250_000 and f.camera == "oak_x"
    np.testing.assert_array_equal(f.rgb, rgb)
    np.testing.assert_allclose(f.depth, 0.8)
    np.testing.assert_allclose(f.confidence, 0.8, atol=1e-6)


def test_calibration_parsing():
    calib = dai.CalibrationHandler()
    K = [[1000.0, 0, 960], [0, 1001.0, 540], [0, 0, 1]]
    calib.setCameraIntrinsics(dai.CameraBoardSocket.CAM_A, K, 1920, 1080)
    calib.setDistortionCoefficients(dai.CameraBoardSocket.CAM_A, [0.1, -0.05, 0.001, 0.002, 0.01] + [0.0] * 9)
    cam = oak.camera_info_from_calibration(calib, 1280, 720, "oak_1", serial="1944301011", imu=True)
    np.testing.assert_allclose(cam.intrinsics, [[1000 * 2 / 3, 0, 640], [0, 1001 * 2 / 3, 360], [0, 0, 1]],
                               atol=0.6)  # depthai scales to the output size (pixel-centre conventions differ)
    assert cam.dist == pytest.approx([0.1, -0.05, 0.001, 0.002, 0.01])
    assert set(cam.streams) == {"rgb", "depth", "confidence", "imu"}
    assert "1 - depthai_confidence/255" in cam.streams["confidence"].meaning


def test_no_device_is_reported_at_once():
    if dai.Device.getAllAvailableDevices():
        pytest.skip("an OAK device is attached")
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="no OAK device found"):
        oak.OakSource().open()
    assert time.monotonic() - t0 < 5  # not depthai's ~11 s pipeline time-out


@pytest.mark.hardware
def test_oak_device_records(tmp_path):
    if not dai.Device.getAllAvailableDevices():
        pytest.skip("no OAK device attached")
    s = hoicap.load(record(oak.OakSource(width=640, height=400), tmp_path / "s", max_frames=10).path)
    assert s.num_frames() == 10 and s.depth(None, 5) is not None and s.cameras[0].K is not None
