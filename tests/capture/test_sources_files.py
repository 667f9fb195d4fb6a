"""File sources: videos (VFR), image folders, TUM, 7-Scenes, TACO egocentric, calibrated rigs, bad input."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

import hoicap
from hoicap.capture.record import record
from hoicap.capture.sources.files import FileSource, parse_intrinsics
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.geometry import invert_pose
from hoicap.video import VideoReader, write_video

from .helpers import REAL, decoded_frame_count, pattern, write_depth_video, write_vfr_video

needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real is not present")


def test_vfr_video_keeps_container_timestamps(tmp_path):
    times = [0, 40, 100, 130, 250, 260, 400]  # ms, irregular
    video = write_vfr_video(tmp_path / "v.mp4", times)
    r = record(FileSource(video), tmp_path / "s")
    s = hoicap.load(r.path)
    np.testing.assert_array_equal(s.timestamps_ns(), np.asarray(times) * 1_000_000)
    assert s.num_frames() == decoded_frame_count(video)
    assert np.abs(s.rgb(None, 3).astype(int) - pattern(3)).mean() < 6  # the right frame, lossy codec
    assert s.doc.source["layout"] == "video" and s.cameras[0].K is None


def test_fps_resampling_chooses_frames_by_timestamp(tmp_path):
    video = tmp_path / "v.mp4"
    write_video(video, [pattern(i) for i in range(40)], fps=20)
    r = record(FileSource(video), tmp_path / "s", fps=5)
    ts = hoicap.load(r.path).timestamps_ns()
    np.testing.assert_allclose(np.diff(ts), 200_000_000, atol=1e6)
    assert len(ts) == 10
    r = record(FileSource(video), tmp_path / "d", duration_s=0.5)
    assert hoicap.load(r.path).num_frames() == 10  # 0, 50, ..., 450 ms


def test_image_folder_is_frames_with_fps_or_time_names_else_a_photo_collection(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"img_{i}.png"), pattern(i)[..., ::-1])
    c = hoicap.load(record(FileSource(folder), tmp_path / "c").path)  # no time: a collection, nominal 1 s apart
    assert c.camera().collection and c.camera().fps is None
    np.testing.assert_array_equal(c.timestamps_ns(), np.arange(4) * 1_000_000_000)
    np.testing.assert_array_equal(c.rgb(None, 3), pattern(3))
    r = record(FileSource(folder, fps=10), tmp_path / "s")
    s = hoicap.load(r.path)
    np.testing.assert_array_equal(s.timestamps_ns(), np.arange(4) * 100_000_000)
    np.testing.assert_array_equal(s.rgb(None, 2), pattern(2))
    tum_named = tmp_path / "tum_named"
    tum_named.mkdir()
    for k, t in enumerate(["1305031102.175304", "1305031102.211214", "1305031102.243211"]):
        cv2.imwrite(str(tum_named / f"{t}.png"), pattern(k)[..., ::-1])
    ts = hoicap.load(record(FileSource(tum_named), tmp_path / "t").path).timestamps_ns()
    np.testing.assert_allclose(ts, [0, 35_910_000, 67_907_000], atol=2000)


def test_taco_egocentric_depth_scale(tmp_path):
    folder = tmp_path / "taco"
    folder.mkdir()
    write_video(folder / "color.mp4", [pattern(i, 64, 48) for i in range(5)], fps=30)
    depth = [np.full((48, 64), 2800 + i, np.uint16) for i in range(5)]  # 0.7 m at 4000 per metre
    depth[0][0, 0] = 0
    write_depth_video(folder / "egocentric_depth.mkv", depth)
    src = FileSource(folder, K=parse_intrinsics("60,60,32,24"))
    s = hoicap.load(record(src, tmp_path / "s").path)
    assert s.doc.source["layout"] == "taco-ego" and s.num_frames() == 5
    d = s.depth(None, 2)
    assert d[5, 5] == pytest.approx(2802 / 4000, abs=5e-4)  # stored as mm in the session
    assert np.isnan(s.depth(None, 0)[0, 0]) and s.confidence(None, 0)[0, 0] == 0


def test_calibrated_rig_from_calibration_json(tmp_path):
    folder = tmp_path / "rig"
    folder.mkdir()
    for name in ("22070938", "22139905"):
        write_video(folder / f"{name}.mp4", [pattern(i) for i in range(6)], fps=30)
    R1 = cv2.Rodrigues(np.array([0.1, -0.4, 0.05]))[0]
    calib = {"22070938": {"K": [[60, 0, 32], [0, 60, 24], [0, 0, 1]], "R": np.eye(3).tolist(), "T": [0, 0, 1000]},
             "22139905": {"K": [[61, 0, 31], [0, 61, 23], [0, 0, 1]], "R": R1.tolist(), "T": [300, -20, 900],
                          "dist": [0.01, 0, 0, 0, 0]}}
    (folder / "calibration.json").write_text(json.dumps(calib))
    s = hoicap.load(record(FileSource(folder, calibration_units="mm"), tmp_path / "s").path)
    assert s.camera_names == ["22070938", "22139905"]
    T0, T1 = np.eye(4), np.eye(4)
    T0[:3, 3] = [0, 0, 1.0]
    T1[:3, :3], T1[:3, 3] = R1, [0.3, -0.02, 0.9]
    np.testing.assert_allclose(s.camera("22139905").rig_pose, T1 @ invert_pose(T0), atol=1e-9)
    np.testing.assert_allclose(s.camera("22070938").rig_pose, np.eye(4), atol=1e-12)
    assert s.camera("22139905").dist == [0.01, 0, 0, 0, 0]
    assert s.doc.sync["cameras"]["22139905"]["matched_fraction"] == 1.0


@needs_real
def test_seven_scenes_depth_scale_poses_and_intrinsics(tmp_path):
    src_dir = REAL / "rgbd" / "7scenes"
    s = hoicap.load(record(FileSource(src_dir), tmp_path / "s", max_frames=3).path)
    first = sorted(src_dir.glob("frame-*.color.jpg"))[1]
    n = first.name.split(".")[0]
    raw = cv2.imread(str(src_dir / f"{n}.depth.png"), cv2.IMREAD_UNCHANGED)
    d = s.depth(None, 1)
    v, u = 240, 320
    assert raw[v, u] > 0 and d[v, u] == pytest.approx(raw[v, u] / 1000.0, abs=1e-6)
    assert np.isnan(d[raw == 0]).all()
    np.testing.assert_allclose(s.cameras[0].intrinsics, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    pose = np.loadtxt(src_dir / f"{n}.pose.txt")
    np.testing.assert_allclose(s.poses()[1], invert_pose(pose), atol=1e-9)
    # 7-Scenes frame numbers are 30 Hz ticks: every 4th frame is 133.3 ms apart
    np.testing.assert_allclose(np.diff(s.timestamps_ns()), 4e9 / 30, atol=1)


@needs_real
def test_tum_layout_depth_scale(tmp_path):
    src = REAL / "rgbd" / "tum"
    folder = tmp_path / "tum"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    shutil.copy(src / "TUM_color.png", folder / "rgb" / "1305031102.175304.png")
    shutil.copy(src / "TUM_depth.png", folder / "depth" / "1305031102.160407.png")
    (folder / "rgb.txt").write_text("# color images\n1305031102.175304 rgb/1305031102.175304.png\n")
    (folder / "depth.txt").write_text("# depth maps\n1305031102.160407 depth/1305031102.160407.png\n")
    s = hoicap.load(record(FileSource(folder, K=parse_intrinsics(src / "camera_primesense.json")),
                           tmp_path / "s").path)
    raw = cv2.imread(str(src / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    v, u = np.argwhere(raw > 0)[len(np.argwhere(raw > 0)) // 2]
    # the session stores millimetres: TUM's 1/5000 m steps round to the nearest mm
    assert s.depth(None, 0)[v, u] == pytest.approx(raw[v, u] / 5000.0, abs=5e-4)
    np.testing.assert_allclose(s.cameras[0].intrinsics, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])


@needs_real
@pytest.mark.slow
def test_real_clip_frame_count_and_timestamps_agree_with_pyav(tmp_path):
    video = REAL / "handheld" / "teddy.mp4"
    s = hoicap.load(record(FileSource(video), tmp_path / "s", rgb_format="jpg").path)
    assert s.num_frames() == decoded_frame_count(video)
    ts = np.array([t for t, _ in VideoReader(video).frames()])  # PyAV's decoded frames and their pts
    np.testing.assert_array_equal(s.timestamps_ns(), ts - ts[0])


def test_bad_inputs(tmp_path):
    with pytest.raises(NotFoundError, match="input not found"):
        record(FileSource(tmp_path / "missing.mp4"), tmp_path / "s")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="is not a video"):
        record(FileSource(tmp_path / "notes.txt"), tmp_path / "s")
    (tmp_path / "fake.mp4").write_text("this is not a video")
    with pytest.raises(FormatError, match="cannot be opened as a video"):
        record(FileSource(tmp_path / "fake.mp4"), tmp_path / "s")
    import av

    c = av.open(str(tmp_path / "zero.mp4"), "w")  # zero frames: MP4 keeps no track without a packet
    st = c.add_stream("libx264", rate=20)
    st.width, st.height, st.pix_fmt = 64, 48, "yuv420p"
    c.start_encoding()
    c.close()
    with pytest.raises(FormatError, match="has no video stream"):
        record(FileSource(tmp_path / "zero.mp4"), tmp_path / "s")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no video, images"):
        record(FileSource(tmp_path / "empty"), tmp_path / "s")
    with pytest.raises(InputError, match="unknown layout"):
        FileSource(tmp_path, layout="kinect")
    with pytest.raises(InputError, match="fx,fy,cx,cy"):
        parse_intrinsics("500,500")
    assert not (tmp_path / "s" / "session.json").exists()  # nothing that looks like a session was left
