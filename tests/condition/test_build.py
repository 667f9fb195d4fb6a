"""The condition stage on scans of synthetic captures, measured against their ground truth."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap.condition.build import ConditionConfig, build_clips, gt_clips
from hoicap.condition.gt_eval import evaluate_clip, evaluate_scan_clips
from hoicap.config import as_dict
from hoicap.errors import InputError
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import Scan, ScanWriter

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
SMALL = {"frames": 12, "width": 96, "height": 64}


@pytest.fixture(scope="module")
def gt_scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fixtures/pour_rgbd_1cam (12 RGB-D frames, 160x120) reconstructed with its ground-truth masks."""
    from hoicap.reconstruct.pipeline import run

    out = tmp_path_factory.mktemp("scan") / "scan"
    run(FIXTURES / "pour_rgbd_1cam", out, {"masks": "gt"})
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_clip_points_lie_on_the_gt_surface_of_their_label(gt_scan, tmp_path):
    scan = _copy(gt_scan, tmp_path / "s")
    (path,) = build_clips(scan, SMALL)
    clip = ConditionClip.read(path)
    assert clip.points.shape == (12, 8192, 3) and clip.points.dtype == np.float32
    assert clip.labels.shape == (12, 8192) and clip.colors.shape == (12, 8192, 3)
    assert np.abs(clip.points).max() <= 1 + 1e-6  # one unit-sphere normalisation per clip
    assert clip.image_size == (96, 64) and clip.fps == 20.0
    res = evaluate_scan_clips(scan, hoicap.load(FIXTURES / "pour_rgbd_1cam"))["clips"]["clip_000"]
    assert set(res["chamfer_mean_m"]) >= {"right_hand", "mug", "kettle"}
    for name, d in res["chamfer_mean_m"].items():
        assert d <= 0.005, (name, d)  # the reconstruct issue's target: 5 mm
    # every point comes from the scan's confident labelled points of its source frame
    s = Scan.read(scan)
    for t in (0, 11):
        p = s.points(clip.provenance["source_frames"][t])
        ok = (p.labels > 0) & (p.confidence >= 0.5)
        from scipy.spatial import cKDTree

        d, j = cKDTree(p.xyz[ok]).query(clip.world_points()[t])
        assert d.max() < 1e-6
        assert np.array_equal(p.labels[ok][j], clip.labels[t])
    # the reference, the video and the maps are there, at the clip size
    from hoicap.video import read_video

    assert hoicap.io.read_rgb(clip.reference).shape == (64, 96, 3)
    for suffix in ("", "_normals", "_segmentation", "_skeleton", "_tracking"):
        v = read_video(path.with_name(f"clip_000{suffix}.mp4"))
        assert v.shape == (12, 64, 96, 3), suffix
    rec = Scan.read(scan).stages["condition"]
    assert rec.status == "done" and rec.info["clips"] == 1


def test_same_input_and_seed_give_identical_files_and_rerun_skips(gt_scan, tmp_path):
    a, b = _copy(gt_scan, tmp_path / "a"), _copy(gt_scan, tmp_path / "b")
    cfg = {**SMALL, "maps": False}
    (pa,) = build_clips(a, cfg)
    first = hashlib.sha256(pa.read_bytes()).digest()
    (pa,) = build_clips(a, cfg, overwrite=True)  # redone from scratch: the same bytes
    assert hashlib.sha256(pa.read_bytes()).digest() == first
    (pb,) = build_clips(b, cfg)  # another copy of the scan: the same arrays (provenance names the folder)
    ca, cb = ConditionClip.read(pa), ConditionClip.read(pb)
    for name in ("points", "labels", "colors", "n_real", "K", "cam_from_world", "timestamps_ns"):
        assert np.array_equal(getattr(ca, name), getattr(cb, name)), name
    mtime = pa.stat().st_mtime_ns
    build_clips(a, cfg)  # done with the same config: skipped
    assert pa.stat().st_mtime_ns == mtime
    (pc,) = build_clips(a, {**cfg, "seed": 1})  # another seed: redone, other samples
    assert not np.array_equal(ConditionClip.read(pc).points, cb.points)


def test_killed_run_keeps_finished_clips(gt_scan, tmp_path):
    scan = _copy(gt_scan, tmp_path / "s")
    cfg = {"frames": 6, "stride": 6, "width": 96, "height": 64, "maps": False}
    paths = build_clips(scan, cfg)
    assert [p.name for p in paths] == ["clip_000.npz", "clip_001.npz"]
    # as if killed while writing clip_001: the stage is 'running', its clips so far are in .conditions.partial
    w = ScanWriter.open(scan)
    config = as_dict(ConditionConfig.from_dict(cfg))
    w.start_stage("condition", config, fingerprint=w.fingerprint(config, "points"))
    (scan / "conditions").rename(scan / ".conditions.partial")
    (scan / ".conditions.partial" / "clip_001.npz").unlink()
    m0 = (scan / ".conditions.partial" / "clip_000.npz").stat().st_mtime_ns
    again = build_clips(scan, cfg)
    assert [p.name for p in again] == ["clip_000.npz", "clip_001.npz"]
    assert paths[0].stat().st_mtime_ns == m0  # kept, not redone
    assert not (scan / ".conditions.partial").exists()
    assert Scan.read(scan).stages["condition"].status == "done"


def test_masks_empty_everywhere_is_one_clear_error(tmp_path):
    from hoicap.reconstruct.pipeline import run

    scan = tmp_path / "s"
    run(FIXTURES / "pour_rgbd_1cam", scan, {"masks": "none"})
    with pytest.raises(InputError, match=r"the masks are empty: 0 hand/object pixels in the 12 frames checked "
                                         r"\(the mask stage did not run"):
        build_clips(scan, SMALL)
    assert not list((scan / "conditions").glob("*.npz"))
    assert Scan.read(scan).stages["condition"].status == "failed"


def test_frames_without_points_are_flagged_not_filled(gt_scan, tmp_path):
    scan = _copy(gt_scan, tmp_path / "s")
    for name in ("000003", "000004"):
        (scan / "points" / f"{name}.npz").unlink()
    (path,) = build_clips(scan, {**SMALL, "maps": False})
    clip = ConditionClip.read(path)
    assert clip.flags["empty_frames"] == [3, 4]
    assert list(clip.n_real[[3, 4]]) == [0, 0] and np.all(clip.labels[[3, 4]] == 0)
    assert clip.n_real[2] > 0
    assert "000003" in Scan.read(scan).doc.flags


def test_short_input_is_one_flagged_clip(gt_scan, tmp_path):
    scan = _copy(gt_scan, tmp_path / "s")
    (path,) = build_clips(scan, {"width": 96, "height": 64, "maps": False})  # 49 frames wanted, 12 there
    assert ConditionClip.read(path).flags["short"] == {"frames": 12, "expected": 49}


def test_disk_full_leaves_no_finished_looking_clip(gt_scan, tmp_path, monkeypatch):
    scan = _copy(gt_scan, tmp_path / "s")
    import hoicap.io as hio

    real = hio.atomic_save_npz

    def full(path, arrays, compress=True):
        if "conditions" in str(path):
            raise OSError(28, "No space left on device")
        return real(path, arrays, compress)

    monkeypatch.setattr(hio, "atomic_save_npz", full)
    with pytest.raises(OSError):
        build_clips(scan, {**SMALL, "maps": False})
    monkeypatch.undo()
    assert not list((scan / "conditions").glob("*.npz"))
    assert not list((scan / "conditions").glob(".*tmp"))
    assert Scan.read(scan).stages["condition"].status == "failed"
    (path,) = build_clips(scan, {**SMALL, "maps": False})  # and it recovers
    assert path.is_file()


def test_gt_clips_match_the_scan_path(gt_scan, tmp_path):
    session = hoicap.load(FIXTURES / "pour_rgbd_1cam")
    (path,) = gt_clips(session, tmp_path / "gt", {**SMALL, "maps": False})
    clip = ConditionClip.read(path)
    res = evaluate_clip(clip, session)
    for name, d in res["chamfer_mean_m"].items():
        assert d < 1e-4, (name, d)  # GT points on the GT surface (up to float32 storage)
    assert clip.provenance["visible_only"] is True
    (scan_path,) = build_clips(_copy(gt_scan, tmp_path / "s"), {**SMALL, "maps": False})
    assert np.allclose(ConditionClip.read(scan_path).K, clip.K)


def test_config_rejects_bad_values():
    with pytest.raises(InputError, match="min_confidence"):
        ConditionConfig(min_confidence=5.0)
    with pytest.raises(InputError, match="resize"):
        ConditionConfig(resize="stretch")
    with pytest.raises(InputError, match="unknown"):
        ConditionConfig.from_dict({"frame": 49})


def test_points_all_below_the_cutoff_is_told_apart_from_empty_masks(gt_scan, tmp_path):
    scan = _copy(gt_scan, tmp_path / "s")
    with pytest.raises(InputError, match="hand/object points have confidence below the cutoff"):
        build_clips(scan, {**SMALL, "maps": False, "min_confidence": 1.0})
    (path,) = build_clips(scan, {**SMALL, "maps": False, "confidence_mode": "percentile",
                                 "confidence_percentile": 90.0})
    clip = ConditionClip.read(path)
    assert 0.5 < clip.params["confidence_cutoff"] < 1.0  # the resolved cutoff is recorded
    assert clip.n_real.max() < 8192
