"""Atomic writes, image encodings and video IO."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hoicap import io as hio
from hoicap.errors import FormatError, NotFoundError
from hoicap.video import VideoReader, read_video, write_video


def test_atomic_write_keeps_old_file_when_writer_crashes(tmp_path):
    path = tmp_path / "f.json"
    hio.atomic_write_json(path, {"a": 1})
    with pytest.raises(RuntimeError), hio.atomic_open(path) as f:
        f.write(b'{"a": 2, "half')
        raise RuntimeError("crash mid-write")
    assert hio.read_json(path) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["f.json"]  # no temporary left behind


def test_json_rejects_nan(tmp_path):
    with pytest.raises(ValueError):
        hio.atomic_write_json(tmp_path / "x.json", {"v": float("nan")})
    assert not (tmp_path / "x.json").exists()


def test_depth_and_confidence_encoding():
    d = np.array([[0.7, np.nan, -1.0, 70.0, 0.0005]])
    png = hio.depth_to_png(d)
    assert png.dtype == np.uint16
    np.testing.assert_array_equal(png, [[700, 0, 0, 0, 0]])  # 0.0005 m rounds to 0 mm = no measurement
    back = hio.depth_from_png(png)
    assert back[0, 0] == pytest.approx(0.7) and np.isnan(back[0, 1:]).all()
    c = hio.confidence_to_png(np.array([[0.0, 0.5, 1.0, 2.0, np.nan]]))
    np.testing.assert_array_equal(c, [[0, 128, 255, 255, 0]])
    assert hio.confidence_from_png(c)[0, 1] >= 0.5  # 0.5 survives the round trip as >= 0.5


def test_rgb_round_trip(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (7, 9, 3), dtype=np.uint8)
    hio.write_rgb(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(hio.read_rgb(tmp_path / "a.png"), rgb)
    with pytest.raises(ValueError, match="uint8"):
        hio.write_rgb(tmp_path / "b.png", rgb.astype(np.float32))
    with pytest.raises(NotFoundError):
        hio.read_rgb(tmp_path / "missing.png")


def test_video_round_trip(tmp_path):
    T, H, W = 10, 48, 64
    frames = np.zeros((T, H, W, 3), np.uint8)
    for t in range(T):
        frames[t, :, : 6 * (t + 1)] = (200, 60, 30)
    write_video(tmp_path / "v.mp4", frames, fps=20)
    back = read_video(tmp_path / "v.mp4")
    assert back.shape == frames.shape
    assert np.abs(back.astype(int) - frames).mean() < 3  # lossy, crf 18
    r = VideoReader(tmp_path / "v.mp4")
    ts = r.timestamps_ns()
    np.testing.assert_allclose(np.diff(ts), 50_000_000, atol=1e6)
    assert np.abs(r.frame(7).astype(int) - frames[7]).mean() < 3
    assert np.abs(r.frame(2).astype(int) - frames[2]).mean() < 3  # backwards: reopens


def test_odd_sized_video_and_bad_files(tmp_path):
    write_video(tmp_path / "odd.mp4", np.zeros((3, 25, 33, 3), np.uint8), fps=10)
    assert read_video(tmp_path / "odd.mp4").shape[0] == 3
    (tmp_path / "text.mp4").write_text("not a video")
    with pytest.raises(FormatError, match="cannot be opened as a video"):
        VideoReader(tmp_path / "text.mp4")
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())
    os.sync()


def test_atomic_files_get_ordinary_permissions(tmp_path):
    hio.atomic_write_bytes(tmp_path / "f.bin", b"x")
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "f.bin").stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's private 0600


def test_atomic_directory_replaces_whole_or_not_at_all(tmp_path):
    import os

    from hoicap.io import atomic_directory

    target = tmp_path / "export"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_directory(target) as tmp:
            (tmp / "new.txt").write_text("half")
            raise RuntimeError("killed")
    assert [p.name for p in target.iterdir()] == ["old.txt"]  # untouched
    assert [p.name for p in tmp_path.iterdir()] == ["export"]  # no partial folder left
    with atomic_directory(target) as tmp:
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in target.iterdir()] == ["new.txt"]
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o777 & ~mask
