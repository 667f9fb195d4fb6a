"""Scan format: round trip, resume, and the bad-input cases."""

from __future__ import annotations

import json

import numpy as np
import pytest

import hoicap
from hoicap.errors import FormatError, InputError, NotFoundError, SchemaVersionError
from hoicap.formats.scan import Scan, ScanWriter

from .factories import make_scan


def test_round_trip(tmp_path):
    w = make_scan(tmp_path / "scan", frames=3)
    s = hoicap.load(tmp_path / "scan")
    assert isinstance(s, Scan)
    assert s.cam_from_world.shape == (3, 4, 4)
    np.testing.assert_allclose(s.cam_from_world, w.cam_from_world)
    np.testing.assert_array_equal(s.timestamps_ns, [0, 50_000_000, 100_000_000])
    assert s.frame_names == ["000000", "000001", "000002"]
    assert s.label_names == {1: "left_hand", 2: "right_hand", 3: "mug"}
    p = s.points(1)
    assert p.xyz.dtype == np.float32 and p.xyz.shape == (100, 3)
    assert p.colors.dtype == np.uint8 and p.labels.dtype == np.uint8
    assert 0 <= p.confidence.min() and p.confidence.max() <= 1
    m = s.masks(2)
    assert m.shape == (24, 32) and m.dtype == np.uint8
    assert s.stages["points"].status == "done"
    assert s.summary()["points_per_frame"]["median"] == 100


def test_unposed_frames_are_nan_and_masks_none_before_mask_stage(tmp_path):
    w = ScanWriter.create(tmp_path / "scan", K=np.eye(3) * [1, 1, 1], image_size=(8, 6),
                          frame_names=["a", "b"], timestamps_ns=np.array([0, 1]), input={})
    poses = np.full((2, 4, 4), np.nan)
    poses[0] = np.eye(4)
    w.set_poses(poses)
    w.save()
    s = Scan.read(tmp_path / "scan")
    assert np.isnan(s.cam_from_world[1]).all() and np.allclose(s.cam_from_world[0], np.eye(4))
    assert s.masks(0) is None and s.depth(0) is None
    with pytest.raises(NotFoundError, match="points stage has not run"):
        s.points(0)


def test_partly_nan_pose_is_an_error(tmp_path):
    w = make_scan(tmp_path / "scan")
    poses = w.cam_from_world.copy()
    poses[1, 0, 3] = np.nan
    with pytest.raises(FormatError, match="partly NaN"):
        w.set_poses(poses)


def test_reopen_resumes(tmp_path):
    make_scan(tmp_path / "scan")
    w = ScanWriter.open(tmp_path / "scan")
    assert w.stage_done("points") and not w.stage_done("masks")
    w.start_stage("masks", {"backend": "classical"})
    assert Scan.read(tmp_path / "scan").stages["masks"].status == "running"


def test_nan_points_rejected_by_writer_and_reader(tmp_path):
    w = make_scan(tmp_path / "scan")
    xyz = np.zeros((5, 3))
    xyz[2, 1] = np.nan
    with pytest.raises(FormatError, match="field 'xyz': holds 1 NaN"):
        w.write_points(0, xyz, np.zeros((5, 3)), np.ones(5), np.ones(5))
    path = tmp_path / "scan" / "points" / "000000.npz"
    np.savez(path, xyz=xyz.astype(np.float32), colors=np.zeros((5, 3), np.uint8),
             confidence=np.ones(5, np.float32), labels=np.ones(5, np.uint8))
    with pytest.raises(FormatError, match="000000.npz: field 'xyz': holds 1 NaN"):
        Scan.read(tmp_path / "scan").points(0)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("xyz", np.zeros((5, 2), np.float32), r"field 'xyz': expected shape \[N, 3\]"),
    ("xyz", np.zeros((5, 3), np.float64), r"field 'xyz': expected dtype float32"),
    ("labels", np.full(5, 9, np.uint8), r"field 'labels': labels \[9\] are not in label_names"),
    ("confidence", np.full(5, 1.5, np.float32), r"field 'confidence': must lie in \[0, 1\]"),
    ("colors", None, r"field 'colors': missing"),
])
def test_bad_points_file(tmp_path, field, value, message):
    make_scan(tmp_path / "scan")
    arrays = {"xyz": np.zeros((5, 3), np.float32), "colors": np.zeros((5, 3), np.uint8),
              "confidence": np.ones(5, np.float32), "labels": np.ones(5, np.uint8)}
    if value is None:
        del arrays[field]
    else:
        arrays[field] = value
    np.savez(tmp_path / "scan" / "points" / "000001.npz", **arrays)
    with pytest.raises(FormatError, match=message):
        Scan.read(tmp_path / "scan").points(1)


def test_truncated_points_file(tmp_path):
    make_scan(tmp_path / "scan")
    path = tmp_path / "scan" / "points" / "000001.npz"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(FormatError, match="truncated or corrupt"):
        Scan.read(tmp_path / "scan").points(1)


def test_truncated_frames_file(tmp_path):
    make_scan(tmp_path / "scan")
    path = tmp_path / "scan" / "frames.npz"
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(FormatError, match="frames.npz.*truncated or corrupt"):
        Scan.read(tmp_path / "scan")


def test_manifest_errors(tmp_path):
    make_scan(tmp_path / "scan")
    man = tmp_path / "scan" / "manifest.json"
    doc = json.loads(man.read_text())
    man.write_text(json.dumps({**doc, "schema_version": 3}))
    with pytest.raises(SchemaVersionError):
        Scan.read(tmp_path / "scan")
    man.write_text(json.dumps({**doc, "frame_names": doc["frame_names"][:2]}))
    with pytest.raises(FormatError, match=r"field 'timestamps_ns': expected shape \[2\], got \(3,\)"):
        Scan.read(tmp_path / "scan")
    man.write_text(json.dumps({**doc, "K": [[0, 0, 0], [0, 1, 0], [0, 0, 1]]}))
    with pytest.raises(FormatError, match="field 'K'"):
        Scan.read(tmp_path / "scan")


def test_bad_mask_rejected(tmp_path):
    w = make_scan(tmp_path / "scan")
    with pytest.raises(InputError, match=r"mask must be \[24, 32\]"):
        w.write_mask(0, np.zeros((5, 5), np.uint8))
    with pytest.raises(FormatError, match="not in label_names"):
        w.write_mask(0, np.full((24, 32), 7, np.uint8))


def test_create_over_an_old_scan_does_not_read_its_poses(tmp_path):
    make_scan(tmp_path / "scan", frames=3)
    w = ScanWriter.create(tmp_path / "scan", K=np.eye(3), image_size=(8, 6), frame_names=["a", "b"],
                          timestamps_ns=np.array([0, 1]), input={})
    assert w.cam_from_world.shape == (2, 4, 4) and np.isnan(w.cam_from_world).all()
    assert Scan.read(tmp_path / "scan").frame_names == ["a", "b"]
