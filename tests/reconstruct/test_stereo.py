"""Rectified SGBM stereo (``depth.sweep.method='sgbm'``): hand-computed planes, a synthetic rig and a moving
synthetic camera against ground truth, the confidence's meaning, and ``hoicap reconstruct`` through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.reconstruct.config import SweepConfig
from hoicap.reconstruct.depth.stereo import sgbm_depth
from hoicap.reconstruct.depth.sweep import mvs_depth, mvs_region, select_views

from .helpers import synthetic
from .test_reconstruct_cli import hoicap_cli

SGBM = SweepConfig(method="sgbm", min_depth=0.4, max_depth=2.0)


def _plane_views(z: float = 0.8, baseline: float = 0.06, n: int = 2):
    """A textured fronto-parallel plane at depth ``z`` (m) seen by a reference camera and ``n`` cameras
    ``baseline``, 2 x ``baseline``, ... to its right: view i is the reference shifted by i f b / z pixels
    (hand-computed). Returns the reference, [(rgb, K, src_from_ref)] and K."""
    import cv2

    rng = np.random.default_rng(0)
    W, H, f = 160, 120, 150.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    pad = 96
    big = cv2.resize(rng.integers(0, 255, (H // 3, (W + pad) // 3, 3)).astype(np.uint8), (W + pad, H),
                     interpolation=cv2.INTER_CUBIC)
    ref = big[:, :W].copy()
    views = []
    for i in range(1, n + 1):
        disp = f * baseline * i / z
        M = np.float32([[1, 0, -disp], [0, 1, 0]])  # view(u) = big(u + disp)
        T = np.eye(4)
        T[0, 3] = -baseline * i
        views.append((cv2.warpAffine(big, M, (W, H), flags=cv2.INTER_CUBIC), K, T))
    return ref, views, K


def test_sgbm_recovers_a_plane_at_known_depth():
    ref, views, K = _plane_views(z=0.8)
    d, c = sgbm_depth(ref, K, views, SGBM)
    core = (slice(10, -10), slice(30, -10))
    good = c[core] >= 0.5
    assert good.mean() > 0.8
    assert abs(float(np.median(d[core][good])) - 0.8) < 0.004  # 0.5 %, the plane-sweep tests' bar
    assert np.all((c >= 0) & (c <= 1))
    # the same through mvs_depth, the rig/video entry point
    d2, c2 = mvs_depth(ref, K, views, SGBM)
    assert np.array_equal(d, d2, equal_nan=True) and np.array_equal(c, c2)


def test_sgbm_one_view_alone_is_not_confident_two_agreeing_are():
    """0.5 means two agreeing view pairs: one pair alone gets 0.25 (a wrong match is left-right consistent)."""
    ref, views, K = _plane_views(z=0.8)
    core = (slice(10, -10), slice(30, -10))
    _, c1 = sgbm_depth(ref, K, views[:1], SGBM)
    _, c2 = sgbm_depth(ref, K, views, SGBM)
    assert np.max(c1) <= 0.25 + 1e-6 and np.median(c1[core]) == pytest.approx(0.25)
    assert np.median(c2[core]) == pytest.approx(0.75)


def test_sgbm_wrong_depth_gets_low_confidence():
    """One view's pose is wrong (its baseline 40 % too long: the views' disparities 1.9 px apart): the two
    views' depths disagree, so nothing is confident; where one view changed (random pixels), its vote
    contradicts the other and confidence drops."""
    ref, views, K = _plane_views(z=0.8)
    core = (slice(10, -10), slice(30, -10))
    (v1, K1, T1), (v2, K2, T2) = views
    T_bad = T2.copy()
    T_bad[0, 3] *= 1.4
    _, c = sgbm_depth(ref, K, [(v1, K1, T1), (v2, K2, T_bad)], SGBM)
    assert np.mean(c[core] >= 0.5) < 0.05
    rng = np.random.default_rng(1)
    v2 = v2.copy()
    v2[:, 70:] = rng.integers(0, 255, v2[:, 70:].shape)
    d, c = sgbm_depth(ref, K, [(v1, K1, T1), (v2, K2, T2)], SGBM)
    assert np.mean(c[10:-10, 100:-10] >= 0.5) < 0.1 < 0.8 < np.mean(c[10:-10, 40:65] >= 0.5)


def test_sgbm_region_and_background():
    ref, views, K = _plane_views(z=0.8)
    region = np.zeros(ref.shape[:2], bool)
    region[40:80, 40:100] = True
    d, c = sgbm_depth(ref, K, views, SGBM, region=region)
    ok = region & (c >= 0.5)
    assert ok.sum() > 0.8 * region.sum()
    assert abs(float(np.median(d[ok])) - 0.8) < 0.004
    bg = ~region & np.isfinite(d)
    assert bg[10:-10, 30:-10].mean() > 0.5  # the coarse pass around the region
    assert abs(float(np.median(d[bg])) - 0.8) < 0.02
    d2, c2 = sgbm_depth(ref, K, views, SweepConfig(method="sgbm", min_depth=0.4, max_depth=2.0,
                                                    background="none"), region=region)
    assert np.all(np.isnan(d2[~region])) and np.all(c2[~region] == 0)
    assert np.array_equal(d2[region], d[region], equal_nan=True)


def test_sgbm_options_are_checked():
    with pytest.raises(InputError, match="sweep.method"):
        SweepConfig(method="sgm")
    with pytest.raises(InputError, match="sgbm_block"):
        SweepConfig(sgbm_block=4)
    with pytest.raises(InputError, match="sgbm_coarse"):
        SweepConfig(sgbm_coarse=0)
    ref, views, K = _plane_views()
    T = np.eye(4)
    with pytest.raises(InputError, match="no baseline"):
        sgbm_depth(ref, K, [(views[0][0], K, T)], SGBM)


def test_sgbm_on_a_synthetic_rig_against_gt_depth():
    """4-camera rig (43 degrees apart), 320x240, GT masks: confident depth in the masks is right and covers
    a useful part of the objects."""
    s = Session.read(synthetic(scene="pour", cameras=4, frames=1, width=320, height=240, seed=5))
    ref = s.cameras[1]
    srcs = [(s.rgb(c.name, 0), c.intrinsics, c.rig_pose @ invert_pose(ref.rig_pose))
            for c in select_views(ref, s.cameras, 70.0)]
    cfg = SweepConfig(method="sgbm")
    gt, lab = s.gt.depth(ref.name, 0), s.gt.masks(ref.name, 0)
    region = mvs_region(lab, cfg)
    d, c = mvs_depth(s.rgb(ref.name, 0), ref.intrinsics, srcs, cfg, region=region)
    rel = np.abs(d - gt) / gt
    ok = (lab > 0) & (c >= 0.5)
    # measured: 16 % of the labelled pixels confident (nearly all on the kettle), median error 0.1 %
    assert ok.sum() >= 0.12 * (lab > 0).sum(), ok.sum() / (lab > 0).sum()
    assert np.median(rel[ok]) < 0.002
    assert np.mean(rel[ok] < 0.02) > 0.97
    assert np.all((c >= 0) & (c <= 1))


def test_sgbm_moving_camera_static_parts_right_moving_hand_not_confident():
    """A handheld camera with GT poses, 2 neighbours on each side: the static table and mug are right; the
    moving hand matches its neighbours at different depths and is (mostly) not confident."""
    cap = synthetic(scene="pour", camera_path="handheld", frames=16, width=320, height=240, seed=6)
    s = Session.read(cap)
    T = s.gt.cam_from_world("cam0")
    K = s.camera("cam0").intrinsics
    k = 8
    srcs = [(s.rgb("cam0", j), K, T[j] @ invert_pose(T[k])) for j in (6, 7, 9, 10)]
    d, c = mvs_depth(s.rgb("cam0", k), K, srcs, SweepConfig(method="sgbm"))
    gt, lab = s.gt.depth("cam0", k), s.gt.masks("cam0", k)
    rel = np.abs(d - gt) / gt
    static = (lab == 0) & np.isfinite(gt)
    ok = static & (c >= 0.5)
    # measured: 48 % of the static pixels confident, median error 0.3 %, 96 % within 2 %; hand 0 %
    assert ok.sum() > 0.4 * static.sum()
    assert np.median(rel[ok]) < 0.005
    assert np.mean(rel[ok] < 0.02) > 0.93
    hand = lab == 2
    assert hand.sum() > 200
    assert np.mean(c[hand] >= 0.5) < 0.05 * np.mean(c[static] >= 0.5)


@pytest.mark.slow
def test_reconstruct_cli_with_sgbm_on_a_synthetic_rig(tmp_path):
    """``hoicap reconstruct`` on a 4-camera rig with GT masks and ``depth.sweep.method=sgbm`` in a config file:
    the scan's depth comes from SGBM, is right in the masks, and the points stage keeps labelled points."""
    rig = synthetic(scene="pour", cameras=4, frames=2, width=320, height=240, seed=5)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"depth": {"sweep": {"method": "sgbm"}}}))
    proc = hoicap_cli("reconstruct", str(rig), "-o", str(tmp_path / "scan"), "--masks", "gt", "--config", str(cfg))
    assert proc.returncode == 0, proc.stderr
    scan = Scan.read(tmp_path / "scan")
    assert scan.stages["depth"].inputs["source"] == "rig-mvs"
    assert scan.stages["depth"].config["sweep"]["method"] == "sgbm"
    s = Session.read(rig)
    gt, lab = s.gt.depth("cam0", 0), s.gt.masks("cam0", 0)
    d, c = scan.depth(0)
    ok = (lab > 0) & (c >= 0.5) & np.isfinite(gt)
    assert ok.sum() >= 100
    assert np.median(np.abs(d[ok] - gt[ok]) / gt[ok]) < 0.005
    assert sum(int((scan.points(k).labels > 0).sum()) for k in range(len(scan))) > 100


@pytest.mark.slow
def test_reconstruct_cli_video_defaults_to_sgbm(tmp_path):
    """``hoicap reconstruct`` of a handheld synthetic clip with GT masks and no depth flags: SfM poses, then
    video-mvs by SGBM (``depth.sweep.method='auto'``), right against GT, the moving hand without points."""
    from hoicap.reconstruct.gt_eval import evaluate_scan

    cap = synthetic(scene="pour", camera_path="handheld", frames=16, width=320, height=240, seed=6)
    proc = hoicap_cli("reconstruct", str(cap), "-o", str(tmp_path / "scan"), "--masks", "gt")
    assert proc.returncode == 0, proc.stderr
    scan = Scan.read(tmp_path / "scan")
    depth = scan.stages["depth"]
    assert depth.inputs["source"] == "video-mvs" and depth.info["mvs_method"] == "sgbm"
    assert depth.config["sweep"]["method"] == "auto"
    res = evaluate_scan(scan, Session.read(cap), min_confidence=0.5)
    assert res["depth_abs_rel"] < 0.03
    assert res["chamfer_static_mean_m"], "no static label got points"
    for name, d in res["chamfer_static_mean_m"].items():
        assert d <= 0.006, (name, d)
    assert sum(res["points_moving"].values()) < 0.02 * sum(res["points_static"].values())


def test_auto_method_is_sgbm_for_video_and_fast_for_a_rig():
    from hoicap.reconstruct.depth.sweep import resolve_method

    assert SweepConfig().method == "auto"
    assert resolve_method(SweepConfig(), "video-mvs").method == "sgbm"
    assert resolve_method(SweepConfig(), "rig-mvs").method == "fast"
    assert resolve_method(SweepConfig(method="sweep"), "rig-mvs").method == "sweep"
    assert resolve_method(SweepConfig(method="sgbm"), "rig-mvs").method == "sgbm"
    assert resolve_method(SweepConfig(method="sweep"), "video-mvs").method == "sweep"
