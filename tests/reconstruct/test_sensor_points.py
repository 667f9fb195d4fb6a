"""Sensor depth + rig poses + points on synthetic captures, measured against their ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.reconstruct.gt_eval import evaluate_scan
from hoicap.reconstruct.pipeline import run

from .helpers import synthetic


@pytest.fixture(scope="module")
def rgbd_static():
    return synthetic(scene="pour", cameras=1, frames=8, width=160, height=120, depth=True, seed=1)


def test_sensor_chamfer_per_label_within_5mm(tmp_path, rgbd_static):
    out = run(rgbd_static, tmp_path / "scan", {"masks": "gt"})
    scan = Scan.read(out)
    assert scan.stages["poses"].inputs["source"] == "rig"
    assert scan.stages["depth"].inputs["source"] == "sensor" and scan.stages["depth"].inputs["why"]
    assert scan.stages["masks"].inputs["kind"] == "gt"
    res = evaluate_scan(scan, Session.read(rgbd_static))
    names = set(Session.read(rgbd_static).gt.label_names.values())
    assert set(res["chamfer_mean_m"]) == names  # every hand and object got points
    for name, d in res["chamfer_max_frame_m"].items():
        assert d <= 0.005, (name, d)
    assert res["depth_abs_rel"] < 0.01
    p = scan.points(0)
    assert p.confidence.min() >= 0.5 and len(p) <= 50_000
    assert set(np.unique(p.labels).tolist()) >= {0, *scan.label_names}
    assert scan.summary()["points_per_frame"]["min"] > 1000


def test_labels_match_gt_masks_and_colours_match_rgb(tmp_path, rgbd_static):
    """Each point's label and colour come from its own pixel: re-project and compare."""
    from hoicap.geometry import project_points

    scan = Scan.read(run(rgbd_static, tmp_path / "scan", {"masks": "gt", "points": {"outlier_neighbors": 0}}))
    session = Session.read(rgbd_static)
    p = scan.points(3)
    uv, _ = project_points(scan.K, scan.cam_from_world[3], p.xyz)
    u, v = np.rint(uv).astype(int).T
    assert np.array_equal(session.gt.masks("cam0", 3)[v, u], p.labels)
    assert np.abs(session.rgb("cam0", 3)[v, u].astype(int) - p.colors).max() == 0


def test_resume_skips_finished_stages_and_reruns_changed(tmp_path, rgbd_static):
    out = tmp_path / "scan"
    run(rgbd_static, out, {"masks": "gt"})
    first = Scan.read(out).stages
    run(rgbd_static, out, {"masks": "gt"})
    again = Scan.read(out).stages
    assert all(again[k].started == first[k].started for k in first)
    import time

    time.sleep(1.1)  # stage timestamps have 1 s resolution
    run(rgbd_static, out, {"masks": "gt", "points": {"min_confidence": 0.8}})
    changed = Scan.read(out)
    assert changed.stages["poses"].started == first["poses"].started
    assert changed.stages["points"].started != first["points"].started
    assert changed.points(0).confidence.min() >= 0.8
    run(rgbd_static, out, {"masks": "gt"}, overwrite=True)
    assert Scan.read(out).stages["poses"].started != first["poses"].started


def test_stages_of_another_hoicap_version_rerun(tmp_path, rgbd_static, monkeypatch):
    import time

    import hoicap

    out = tmp_path / "scan"
    run(rgbd_static, out, {"masks": "gt"})
    first = Scan.read(out).stages
    assert {r.version for r in first.values()} == {hoicap.__version__}
    time.sleep(1.1)  # stage timestamps have 1 s resolution
    monkeypatch.setattr(hoicap, "__version__", hoicap.__version__ + ".post1")
    run(rgbd_static, out, {"masks": "gt"})
    again = Scan.read(out).stages
    assert all(again[k].started != first[k].started for k in first)
    assert {r.version for r in again.values()} == {hoicap.__version__}


def test_no_masks_still_reconstructs(tmp_path, rgbd_static):
    scan = Scan.read(run(rgbd_static, tmp_path / "scan"))
    assert "masks" not in scan.stages
    p = scan.points(0)
    assert len(p) > 1000 and not p.labels.any()
