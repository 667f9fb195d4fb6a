"""The points stage's multi-view consistency check: hand-computed two-camera geometry, and the pipeline's
'views' mode on a synthetic RGB-D rig measured against its ground truth."""

from __future__ import annotations

import numpy as np

from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.reconstruct.config import PointsConfig
from hoicap.reconstruct.gt_eval import evaluate_scan
from hoicap.reconstruct.pipeline import run
from hoicap.reconstruct.points import consistency, consistent_pixels

from .helpers import synthetic

K = np.array([[100.0, 0, 39.5], [0, 100.0, 29.5], [0, 0, 1]])


def _pair(z: float = 1.0, baseline: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A fronto-parallel plane at depth ``z``: camera A at the origin, B ``baseline`` to the right (x); the
    plane is at depth ``z`` in both (a translation along x keeps its depth)."""
    TA = np.eye(4)
    TB = np.eye(4)
    TB[0, 3] = -baseline
    return np.full((60, 80), z), np.full((60, 80), z), TA, TB


def test_floating_points_are_rejected_and_hidden_ones_only_when_confirmation_is_required():
    dA, dB, TA, TB = _pair()
    dA = dA.copy()
    dA[20:30, 50:60] = 0.95  # in front of the surface B sees: a contradiction
    dA[20:30, 10:20] = 1.05  # behind it: B's surface would hide it (occlusion, not a contradiction)
    ok = consistency(dA, TA, K, [(dB, TB, K)], tol=0.01)
    assert not ok[20:30, 50:60].any()
    assert ok[20:30, 10:20].all()
    assert ok[40:, 20:60].all()  # the rest agrees
    conf = consistency(dA, TA, K, [(dB, TB, K)], tol=0.01, require_seen=True)
    assert not conf[20:30, 10:20].any() and conf[40:, 20:60].all()
    # the columns B does not see (x = 0.1 m to the right leaves A's right border out of B) pass only unconfirmed
    # a pixel u of A lands at u - f * b / z = u - 10 in B: u < 10 falls outside B
    assert ok[:, :9].all() and not conf[:, :9].any()


def test_min_agree_counts_views_and_low_confidence_counts_as_no_depth():
    dA, dB, TA, TB = _pair()
    wrong = dB * 1.1  # a view that disagrees everywhere (its surface behind A's points: they float in front)
    cfg = PointsConfig(consistency_tol=0.01, consistency_min_agree=2)
    one = np.ones_like(dA)
    keep = consistent_pixels(dA, one, TA, K, [(dB, one, TB, K), (wrong, one, TB, K)], cfg, require_seen=True)
    assert not keep[30, 40]  # only one of two views agrees
    cfg1 = PointsConfig(consistency_tol=0.01, consistency_min_agree=1)
    assert consistent_pixels(dA, one, TA, K, [(dB, one, TB, K), (wrong, one, TB, K)], cfg1, require_seen=True)[30, 40]
    # the disagreeing view's depth has low confidence: it is ignored, the pixel is unconfirmed
    low = np.zeros_like(dA)
    assert consistent_pixels(dA, one, TA, K, [(wrong, low, TB, K)], cfg1, require_seen=False)[30, 40]
    assert not consistent_pixels(dA, one, TA, K, [(wrong, one, TB, K)], cfg1, require_seen=False)[30, 40]


def test_views_mode_on_an_rgbd_rig(tmp_path):
    cap = synthetic(scene="pour", cameras=3, frames=2, width=160, height=120, seed=5, depth=True)
    scan = Scan.read(run(cap, tmp_path / "scan", {"masks": "gt"}))
    pts = scan.stages["points"]
    assert pts.inputs["consistency"] == "views" and pts.inputs["consistency_why"]
    assert pts.info["inconsistent_removed"] > 0
    res = evaluate_scan(scan, Session.read(cap), min_confidence=0.5)
    assert set(res["chamfer_mean_m"]) == set(Session.read(cap).gt.label_names.values())
    for name, d in res["chamfer_max_frame_m"].items():
        assert d <= 0.005, (name, d)
