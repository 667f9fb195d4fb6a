"""hand-lift: PnP on hand landmarks gives metric keypoints; the capsule surface lands on the GT hand."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.errors import MissingDependencyError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import transform_points
from hoicap.reconstruct.depth import handlift
from hoicap.reconstruct.pipeline import run

from .helpers import REAL, synthetic


def _gt_detector(session: Session, noise_px: float = 0.0):
    """Landmarks from the ground truth, as a detector would give them: pixels + hand-centred metric points."""
    gt, rng = session.gt, np.random.default_rng(0)
    state = {"i": 0}

    def detect(rgb):
        i = state["i"]
        state["i"] += 1
        out = []
        for h, name in enumerate(("left", "right")):
            uv, xyz = gt.joints_2d("cam0", i), gt.hand_joints(i)
            if np.isnan(uv[h]).any():
                continue
            out.append(handlift.Hand(name, uv[h] + rng.normal(0, noise_px, uv[h].shape), xyz[h] - xyz[h][0]))
        return out

    return detect


@pytest.fixture(scope="module")
def static_rgb():
    return synthetic(scene="pour", cameras=1, frames=4, width=320, height=240, seed=8)


def test_pnp_lift_recovers_metric_keypoints(static_rgb):
    s = Session.read(static_rgb)
    K = s.camera("cam0").intrinsics
    hands = _gt_detector(s, noise_px=0.5)(s.rgb("cam0", 0))
    assert hands
    T = s.gt.cam_from_world("cam0")[0]
    for hand in hands:
        X, rmse = handlift.lift(hand, K)
        true = transform_points(T, s.gt.hand_joints(0)[0 if hand.handedness == "left" else 1])
        assert rmse < 2.0
        assert np.linalg.norm(X - true, axis=1).mean() < 0.01  # metric: within 1 cm at ~0.7 m


def test_hand_lift_pipeline_puts_points_on_the_hand(tmp_path, static_rgb, monkeypatch):
    s = Session.read(static_rgb)
    monkeypatch.setattr(handlift, "mediapipe_detector", lambda: _gt_detector(s))
    scan = Scan.read(run(static_rgb, tmp_path / "scan", {"depth": {"source": "hand-lift", "objects": "none"},
                                                          "masks": "gt"}))
    from hoicap.reconstruct.gt_eval import evaluate_scan

    res = evaluate_scan(scan, s, min_confidence=0.5)
    hand = next(n for n in res["chamfer_mean_m"] if n.endswith("hand"))
    assert res["chamfer_mean_m"][hand] < 0.006, res
    assert set(res["chamfer_mean_m"]) == {hand}  # the capsule depth never lands on other labels (objects: none)
    d, c = scan.depth(0)
    gt_d = s.gt.depth("cam0", 0)
    on = np.isfinite(d) & (s.gt.masks("cam0", 0) == 2)
    assert on.sum() > 100 and np.median(np.abs(d[on] - gt_d[on])) < 0.006


def test_mediapipe_unavailable_is_one_clear_error():
    try:
        det = handlift.mediapipe_detector()
    except MissingDependencyError as e:
        assert handlift.MEDIAPIPE_ENABLE in str(e) and "\n" not in str(e)
    else:
        assert callable(det)


HANDS = REAL / "hands"


@pytest.mark.realdata
@pytest.mark.skipif(not (HANDS / "hamer_test1.jpg").is_file(), reason="../shared/data/real/hands is absent")
def test_mediapipe_hand_lift_on_a_real_photo():
    from hoicap import io as hio

    try:
        det = handlift.mediapipe_detector()
    except MissingDependencyError as e:
        pytest.skip(str(e))
    img = hio.read_rgb(HANDS / "hamer_test1.jpg")
    H, W = img.shape[:2]
    f = 1.2 * max(W, H)  # no calibration for this photo: a typical phone focal length
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    d, c, info = handlift.hand_depth(img, K, det(img))
    assert len(info["hands"]) >= 1
    assert all(h["reprojection_rmse_px"] < 10 for h in info["hands"])
    assert 0.2 < np.nanmedian(d) < 3.0 and np.isfinite(d).mean() > 0.01
    assert c[np.isfinite(d)].min() > 0 and c[~np.isfinite(d)].max() == 0


def test_lift_confidence_does_not_depend_on_the_resolution(static_rgb):
    s = Session.read(static_rgb)
    K = s.camera("cam0").intrinsics
    (hand, *_) = _gt_detector(s, noise_px=1.5)(s.rgb("cam0", 0))
    S = np.diag([2.0, 2.0, 1.0])  # the same view at twice the resolution: pixels and K scale by 2
    K2 = S @ K
    K2[:2, 2] += 0.5  # pixel centres: x' = 2 (x + 0.5) - 0.5
    big = handlift.Hand(hand.handedness, hand.uv * 2 + 0.5, hand.local_xyz)
    (_, r1), (_, r2) = handlift.lift(hand, K), handlift.lift(big, K2)
    assert r2 == pytest.approx(2 * r1, rel=1e-3)  # the RMSE in pixels doubles ...
    c1, c2 = handlift.lift_confidence(r1, hand), handlift.lift_confidence(r2, big)
    assert c1 == pytest.approx(c2, rel=1e-3) and 0.5 < c1 < 1  # ... the confidence does not
    # 7 % of the hand's size is the 0.5 point
    size = float(np.ptp(hand.uv, axis=0).max())
    assert handlift.lift_confidence(0.07 * size, hand) == pytest.approx(0.5, abs=0.01)
