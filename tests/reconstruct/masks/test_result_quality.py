"""MaskTrack files, scan writing, quality flags and the contact sheet."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap import io as hio
from hoicap.errors import InputError
from hoicap.reconstruct.masks import MaskTrack, QualityConfig
from hoicap.reconstruct.masks.quality import compute_quality, contact_sheet
from hoicap.reconstruct.masks.result import empty_landmarks


def _track(n: int = 4, h: int = 24, w: int = 32) -> MaskTrack:
    maps = np.zeros((n, h, w), np.uint8)
    for i in range(n):
        maps[i, 2:10, 2 + i:10 + i] = 1
        maps[i, 12:20, 20:28] = 3
    maps[2, 12:20, 20:28] = 0  # the object vanishes on frame 2
    l2, l3, sc = empty_landmarks(n)
    l2[1, 0] = np.arange(42).reshape(21, 2)
    l3[1, 0] = 0.01
    sc[1, 0] = 0.9
    names = {1: "left_hand", 3: "mug"}
    return MaskTrack(maps, names, [f"{i:06d}" for i in range(n)], l2, l3, sc,
                     compute_quality(maps, names, QualityConfig(min_pixels=1)), {"backend": "test"})


def test_quality_flags() -> None:
    maps = np.zeros((4, 20, 20), np.uint8)
    maps[0, 0:4, 0:4] = 3
    maps[1, 0:4, 0:4] = 3
    maps[2, 0:10, 0:10] = 3   # area x6.25, IoU 0.16
    maps[3] = 0               # empty
    q = compute_quality(maps, {3: "mug"}, QualityConfig(min_pixels=1))
    assert q[0][3] == {"area": 16, "iou_prev": None, "flags": []}
    assert q[1][3]["iou_prev"] == 1.0 and q[1][3]["flags"] == []
    assert q[2][3]["flags"] == ["area jump x6.25", "iou 0.16 with previous"]
    assert q[3][3]["flags"] == ["empty"] and q[3][3]["area"] == 0


def test_save_load_roundtrip(tmp_path) -> None:
    t = _track()
    t.save(tmp_path / "m")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == [
        "000000.png", "000001.png", "000002.png", "000003.png", "landmarks.npz", "quality.json"]
    u = MaskTrack.load(tmp_path / "m")
    np.testing.assert_array_equal(u.label_maps, t.label_maps)
    np.testing.assert_array_equal(u.landmarks_2d, t.landmarks_2d)
    assert u.label_names == t.label_names and u.quality == t.quality
    assert u.flagged_frames() == {2: ["mug: empty"]}
    assert u.hands_present()[:, 0].tolist() == [False, True, False, False]
    with pytest.raises(InputError, match="out of range"):
        u.labels(4)


def test_write_to_scan(tmp_path) -> None:
    from hoicap.formats.scan import Scan, ScanWriter

    t = _track()
    w = ScanWriter.create(tmp_path / "scan", K=np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]]),
                          image_size=(32, 24), frame_names=t.frame_names,
                          timestamps_ns=np.arange(4, dtype=np.int64) * 50_000_000, input={"kind": "test"})
    t.write_to_scan(w)
    s = Scan.read(tmp_path / "scan")
    np.testing.assert_array_equal(s.masks(1), t.labels(1))
    assert s.label_names == {1: "left_hand", 3: "mug"}
    assert s.doc.flags == {"000002": ["masks: mug: empty"]}
    assert s.stages["masks"].status == "done"
    # a stage the caller started before tracking keeps its start time; the tracking seconds are recorded
    w.start_stage("masks", {"backend": "classical"})
    w.doc.stages["masks"].started = "2026-01-01T00:00:00+00:00"
    t.info.update({"seconds": 12.5, "config": {"backend": "classical", "x": 1}})
    t.write_to_scan(w)
    rec = Scan.read(tmp_path / "scan").stages["masks"]
    assert rec.started == "2026-01-01T00:00:00+00:00" and rec.finished > rec.started
    assert rec.status == "done" and rec.info["seconds"] == 12.5 and rec.config == {"backend": "classical", "x": 1}
    other = ScanWriter.create(tmp_path / "scan2", K=np.eye(3), image_size=(32, 24), frame_names=["a"],
                              timestamps_ns=np.zeros(1, np.int64), input={})
    with pytest.raises(InputError, match="the scan has 1 frames"):
        t.write_to_scan(other)


def test_contact_sheet(tmp_path) -> None:
    t = _track()
    frames = [np.full((24, 32, 3), 100, np.uint8) for _ in range(4)]
    p = contact_sheet(frames, list(t.label_maps), t.label_names, ["0", "1", "2 !", "3"], tmp_path / "s.png",
                      columns=2, tile_width=64, landmarks=list(t.landmarks_2d))
    img = hio.read_rgb(p)
    assert img.shape == (22 + 2 * 48, 128, 3)
    tile = img[22:70, :64]
    assert (tile[10, 10] != 100).any()  # the hand is tinted
