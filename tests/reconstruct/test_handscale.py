"""Hand-lift on a moving camera posed by SfM: one metric factor per clip (metres per SfM unit) from still hands,
hand-computed geometry for the estimators, a synthetic handheld capture through the CLI against the GT."""

from __future__ import annotations

import json
import logging
import subprocess
import sys

import numpy as np
import pytest

from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.reconstruct.config import MetricFitConfig, TableConfig
from hoicap.reconstruct.depth import handlift
from hoicap.reconstruct.depth import handscale as hs
from hoicap.reconstruct.depth import tabletop as tt
from hoicap.reconstruct.pipeline import run

from .helpers import gt_masks_folder, synthetic


def _pose(yaw: float, centre: np.ndarray) -> np.ndarray:
    """cam_from_world [4, 4] of a camera at ``centre`` (world) turned by ``yaw`` (rad) about the y axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    world_from_cam[:3, 3] = centre
    return invert_pose(world_from_cam)


def _palm_joints(p_cam: np.ndarray) -> np.ndarray:
    """Joints [21, 3] whose palm joints sit at ``p_cam`` (the rest far off: only the palm is read)."""
    J = np.full((21, 3), 9.0)
    J[list(handlift.PALM)] = p_cam
    return J


def test_still_hand_gives_the_factor_and_a_moving_hand_none():
    """A camera moving 4 cm per frame (SfM units = metres / m) around a still hand: every window gives m; the same
    hand moving 2 cm per frame sideways gives no clue (its misfit is far above a still hand's)."""
    m = 0.37  # metres per SfM unit
    F = 9
    X = np.array([0.05, -0.02, 0.7])  # metres
    poses_m = [_pose(0.05 * k, np.array([0.04 * k, 0.01 * k, 0.0])) for k in range(F)]  # metric
    sfm = np.stack([T.copy() for T in poses_m])
    sfm[:, :3, 3] /= m  # the same poses in SfM units
    joints = np.full((F, 2, 21, 3), np.nan)
    for k, T in enumerate(poses_m):
        joints[k, 1] = _palm_joints(T[:3, :3] @ X + T[:3, 3])
    conf = np.zeros((F, 2))
    conf[:, 1] = 0.8
    lr = hs.still_hand_clues(joints, conf, sfm, 0.3)
    assert len(lr) == len(range(0, F - hs.WINDOW + 1, hs.WINDOW_STEP))
    np.testing.assert_allclose(np.exp(lr), m, rtol=1e-6)
    moving = joints.copy()
    for k, T in enumerate(poses_m):
        moving[k, 1] = _palm_joints(T[:3, :3] @ (X + [0.0, 0.02 * k, 0.0]) + T[:3, 3])
    assert hs.still_hand_clues(moving, conf, sfm, 0.3) == []
    low = conf.copy()
    low[4, 1] = 0.1  # a frame below the confidence gate breaks every window holding it
    assert len(hs.still_hand_clues(joints, low, sfm, 0.3)) < len(lr)


def test_factor_is_the_median_of_agreeing_clues_and_rejects_outliers():
    rng = np.random.default_rng(0)
    good = list(np.log(0.2) + rng.normal(0, 0.03, 12))
    bad = [np.log(0.2) + 1.0, np.log(0.2) - 0.8]  # a moving hand's window, an MVS clue on the background
    sc = hs.estimate_scale({"mvs": good[:4] + bad[:1], "still": good[4:] + bad[1:]})
    assert sc.m is not None and abs(sc.m / 0.2 - 1) < 0.03
    assert (sc.clues, sc.kept) == (14, 12)
    assert 0.01 < sc.spread < 0.06 and sc.se == pytest.approx(max(sc.spread, hs.SPREAD_FLOOR) / np.sqrt(12))
    info = sc.as_info()
    assert info["applied"] and info["metres_per_unit"] == pytest.approx(sc.m, rel=1e-5)
    assert 0 < info["confidence_factor"] < 1 and "(5 mvs, 9 still)" in info["why"]
    # a wider spread (fewer agreeing clues) lowers the hands' confidence
    wide = hs.estimate_scale({"still": list(np.log(0.2) + rng.normal(0, 0.15, 6))})
    assert wide.confidence_factor < sc.confidence_factor
    none = hs.estimate_scale({"mvs": good[:1], "still": good[1:2]})
    assert none.m is None and none.confidence_factor == 0 and "2 clue(s)" in none.why
    assert not none.as_info()["applied"]


def test_mvs_clues_compare_lifted_and_confident_mvs_depth():
    H, W = 40, 50
    lab = np.zeros((H, W), np.uint8)
    lab[10:30, 10:30] = 2
    lift_d = np.where(lab == 2, 0.6, np.nan).astype(np.float32)
    lift_c = np.where(lab == 2, 0.8, 0.0).astype(np.float32)
    mvs_d = np.full((H, W), 3.0, np.float32)  # 0.6 m = 3 SfM units: m = 0.2
    mvs_c = np.full((H, W), 0.9, np.float32)
    weak = mvs_c.copy()
    weak[lab == 2] = 0.2  # the hand moved: MVS is not confident there
    frames = [(mvs_d, mvs_c), (mvs_d, weak)]
    lr = hs.mvs_clues(lambda k: (lift_d, lift_c), lambda k: frames[k], 2, lambda k: lab, MetricFitConfig())
    np.testing.assert_allclose(np.exp(lr), [0.2], rtol=1e-6)


def test_fused_frame_takes_the_hands_from_the_lift_and_the_rest_from_mvs():
    H, W = 20, 20
    lab = np.zeros((H, W), np.uint8)
    lab[5:15, 5:15] = 1
    lab[0:3, 0:3] = 3  # an object keeps MVS depth
    lift_d = np.where(lab == 1, 0.5, np.nan).astype(np.float32)
    lift_d[5, 5] = np.nan  # a hand pixel hand-lift misses gets no depth (MVS's is a moving hand's)
    lift_c = np.where(np.isfinite(lift_d), 0.8, 0.0).astype(np.float32)
    mvs = (np.full((H, W), 2.0, np.float32), np.full((H, W), 0.7, np.float32))
    sc = hs.estimate_scale({"still": list(np.log(0.25) + np.array([-0.01, 0.0, 0.01, 0.02]))})
    d, c = hs.fuse_frame(mvs, (lift_d, lift_c), lab, sc)
    hand = (lab == 1) & np.isfinite(lift_d)
    np.testing.assert_allclose(d[hand], 0.5 / sc.m, rtol=1e-6)
    np.testing.assert_allclose(c[hand], 0.8 * sc.confidence_factor, rtol=1e-6)
    assert np.isnan(d[5, 5]) and c[5, 5] == 0
    assert (d[lab != 1] == 2.0).all() and (c[lab != 1] == np.float32(0.7)).all()


def test_an_object_a_lifted_hand_holds_gets_its_depth_where_mvs_is_unsure():
    H, W = 30, 30
    lab = np.zeros((H, W), np.uint8)
    lab[10:20, 5:12] = 1  # the hand
    lab[10:20, 12:20] = 3  # held: touches the hand, MVS unsure (it moves)
    lab[0:4, 0:4] = 4  # touches no hand
    lab[20:30, 5:12] = 5  # touches the hand, MVS sure (it stands still)
    lift_d = np.where(lab == 1, 0.5, np.nan).astype(np.float32)
    lift_c = np.where(lab == 1, 0.8, 0.0).astype(np.float32)
    mvs_c = np.where(np.isin(lab, [4, 5]), 0.9, 0.1).astype(np.float32)
    sc = hs.estimate_scale({"still": list(np.log(0.25) + np.array([-0.01, 0.0, 0.01, 0.02]))})
    frame = hs.fuse_frame((np.full((H, W), 2.0, np.float32), mvs_c), (lift_d, lift_c), lab, sc)
    (d, c), placed = hs.held_objects(frame, (lift_d, lift_c), lab, sc, TableConfig())
    assert placed == [3]
    np.testing.assert_allclose(d[lab == 3], (0.5 + tt.FINGER_THICKNESS_M) / sc.m, rtol=1e-6)
    np.testing.assert_allclose(c[lab == 3], tt.HELD_WEIGHT * 0.8 * sc.confidence_factor, rtol=1e-6)
    for o in (0, 1, 4, 5):  # the rest as fused: MVS's, the hand's
        np.testing.assert_array_equal(d[lab == o], frame[0][lab == o])
        np.testing.assert_array_equal(c[lab == o], frame[1][lab == o])
    runs = hs.held_frames({"held": {"3": [[0, 1], [4, 4]], "5": [[1, 2]]}}, 5)
    assert runs == [{3}, {3, 5}, {5}, set(), {3}]
    assert hs.held_frames({"held": "off"}, 2) == [set(), set()]


def test_a_video_without_hands_keeps_its_depth_without_a_warning(tmp_path, caplog):
    """No hand in the frames (MediaPipe runs and finds none): the MVS maps stay as written, the record says why,
    and nothing is worth a warning."""
    from hoicap.formats.scan import ScanWriter
    from hoicap.reconstruct.labels import NoLabels

    from .helpers import write_session

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (60, 80, 3), dtype=np.uint8) for _ in range(3)]
    K = np.array([[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]])
    s = Session.read(write_session(tmp_path / "session", frames, K))
    w = ScanWriter.create(tmp_path / "scan", K=K, image_size=(80, 60), frame_names=["0", "1", "2"],
                          timestamps_ns=s.timestamps_ns("cam0"), input={}, camera="cam0")
    w.set_poses(np.stack([_pose(0.0, np.array([0.1 * k, 0, 0])) for k in range(3)]))
    for k in range(3):
        w.write_depth(k, np.full((60, 80), 2.0, np.float32), np.full((60, 80), 0.9, np.float32))
    with caplog.at_level(logging.WARNING, logger="hoicap"):
        info = hs.scale_hands(s, "cam0", [0, 1, 2], w, NoLabels(), MetricFitConfig())
    assert not info["applied"] and info["metres_per_unit"] is None
    if "no hand landmarks" in info["why"]:  # MediaPipe cannot run here: that one is said
        assert len(caplog.records) == 1
    else:
        assert info["why"] == "no hand lifted in any frame" and not caplog.records
    d, c = Scan.read(tmp_path / "scan").depth(1)
    assert (d == 2.0).all() and np.allclose(c, 0.9, atol=0.003)


def _hand_frames(s: Session) -> list[int]:
    return [k for k in range(s.num_frames("cam0")) if np.isin(s.gt.masks("cam0", k), [1, 2]).sum() >= 30]


@pytest.mark.slow
def test_reconstruct_cli_moving_camera_gives_hand_points_in_gt_metres(tmp_path):
    """`hoicap reconstruct SESSION --masks FOLDER` on a handheld RGB capture (poses: SfM, arbitrary scale; depth:
    video-MVS), landmarks with MediaPipe-sized noise: the factor is measured where the hand rests, the hand points
    lie on the GT hand (in GT metres after the scan's similarity alignment) in >= 95 % of the hand frames."""
    cap = synthetic(scene="lift", camera_path="handheld", frames=49, width=320, height=240, seed=6)
    s = Session.read(cap)
    masks = gt_masks_folder(s, tmp_path / "masks", handlift.LandmarkNoise(), seed=6)
    conf = tmp_path / "fast.json"
    conf.write_text(json.dumps({"depth": {"sweep": {"planes": 48, "neighbours": 1, "pm_iterations": 2}}}))
    out = tmp_path / "scan"
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(cap), "-o", str(out),
                           "--masks", str(masks), "--config", str(conf)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    scan = Scan.read(out)
    assert scan.stages["poses"].inputs["source"] == "sfm" and scan.stages["depth"].inputs["source"] == "video-mvs"
    info = scan.stages["depth"].info["hand_scale"]
    from hoicap.reconstruct.gt_eval import evaluate_scan

    res = evaluate_scan(scan, s, min_confidence=0.5)
    m_true = res["ate"]["scale"]  # GT metres per scan unit (the similarity alignment of the poses)
    assert info["applied"] and info["clues_kept"] >= hs.MIN_CLUES and 0 < info["confidence_factor"] <= 1
    m_err = abs(info["metres_per_unit"] / m_true - 1)
    assert m_err < 2 * info["relative_se"] and info["relative_se"] < 0.1, (info, m_true)  # an honest se
    # the factor's own error moves the hand along its rays by m_err x its depth; beyond that, as hand-lift on a
    # static camera (its points lie within ~6 mm of the GT surface, docs/reconstruct.md)
    z = info["hand_lift"]["hands"]["right"]["depth_median_m"]
    assert res["chamfer_mean_m"]["right_hand"] < 0.008 + m_err * z, (res["chamfer_mean_m"], m_err)
    visible = _hand_frames(s)
    with_hand = [k for k in visible if np.isin(scan.points(k).labels, [1, 2]).any()]
    assert len(with_hand) >= 0.95 * len(visible), (len(with_hand), len(visible))
    # the bowl the hand lifts moves, so video-MVS gives it points in 6 of 49 frames (measured, 2026-12-22); held,
    # at the hand's depth + a finger, it has points while the hand holds it, a flat surface near the GT bowl
    (label, runs), = info["held"].items()
    name = scan.label_names[int(label)]
    held = sum(b - a + 1 for a, b in runs)
    with_obj = [k for k in range(len(scan.frame_names)) if (scan.points(k).labels == int(label)).any()]
    assert held >= 15 and len(with_obj) >= held, (runs, len(with_obj))
    assert res["chamfer_mean_m"][name] < 0.03, res["chamfer_mean_m"]


@pytest.mark.slow
def test_no_still_hand_keeps_video_mvs_and_warns(tmp_path, caplog):
    """A hand that moves in every frame (the 16-frame pour capture): no factor is invented, one warning says
    why, the hands get (almost) no points, as before."""
    cap = synthetic(scene="pour", camera_path="handheld", frames=16, width=320, height=240, seed=6)
    s = Session.read(cap)
    masks = gt_masks_folder(s, tmp_path / "masks", handlift.LandmarkNoise(), seed=6)
    with caplog.at_level(logging.WARNING, logger="hoicap"):
        scan = Scan.read(run(cap, tmp_path / "scan", {"masks": str(masks), "depth": {
            "sweep": {"planes": 48, "neighbours": 1, "pm_iterations": 2}}}))
    info = scan.stages["depth"].info["hand_scale"]
    assert not info["applied"] and info["metres_per_unit"] is None and "no metric factor" in info["why"]
    warned = [r.getMessage() for r in caplog.records if "no metric factor" in r.getMessage()]
    assert len(warned) == 1, warned
    with_hand = [k for k in _hand_frames(s) if np.isin(scan.points(k).labels, [1, 2]).any()]
    assert len(with_hand) <= 0.2 * len(_hand_frames(s))
