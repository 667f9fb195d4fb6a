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
    lie on the GT hand (in GT metres after the scan's similarity alignment) in >= 95 % of the hand frames; the
    lifted bowl has points while held and, by the held memory, in frames before the grab and after the
    release."""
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
    # held memory, carried by the camera's motion: the bowl standing before the grab and set down after the
    # release keeps the hand's depth (measured 2026-12-22: frames 12, 39, 40 with points, none without the
    # memory); the Chamfer bound above holds with them
    remembered = {k for a, b in info["remembered"].get(label, []) for k in range(a, b + 1)}
    assert len(remembered & set(with_obj)) >= 2 and not remembered & {k for a, b in runs for k in range(a, b + 1)}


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


#: a moving camera's pinhole for the held memory's tests (100 x 80 px) and the clip's factor there
MK = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
M_PER_UNIT = 0.25


def _box_mask(T: np.ndarray, X: np.ndarray, half: float = 0.2) -> np.ndarray:
    """The image [80, 100] of a square of side 2 x ``half`` (scan units) facing the camera at world point X [3]
    seen from cam_from_world T [4, 4]."""
    x = T[:3, :3] @ X + T[:3, 3]
    u, v = MK[0, 0] * x[0] / x[2] + MK[0, 2], MK[1, 1] * x[1] / x[2] + MK[1, 2]
    r = MK[0, 0] * half / x[2]
    m = np.zeros((80, 100), bool)
    m[int(round(v - r)):int(round(v + r)), int(round(u - r)):int(round(u + r))] = True
    return m


def _memory(poses: np.ndarray, masks: list[np.ndarray], carry: bool) -> list[dict[int, tt.Memory]]:
    """held_memory of object 3 (``masks`` per frame) touched at 0.75 confidence in frame 0 by a hand whose
    depth + a finger is 2 scan units (0.5 m), with the camera's motion (``carry``) or as a still camera."""
    places = [{3: tt.mask_place(m)} for m in masks]
    contacts = [{3: tt.Touch(3, 2.0 * M_PER_UNIT - tt.FINGER_THICKNESS_M, 0.75)}] + [{} for _ in masks[1:]]
    return tt.held_memory(places, contacts, TableConfig(),
                          tt.Carry(MK, poses, 1.0 / M_PER_UNIT) if carry else None)


def test_a_moving_cameras_memory_follows_an_object_still_in_the_world_not_its_image():
    """A camera sliding 0.12 scan units a frame past an object 2 units away (its mask moves 6 px, 0.3 of its
    size, a frame): the memory carried by the camera's motion keeps the contact's depth on every later frame, the
    still camera's rule (the mask must stay put in the image) keeps none; an object carried along with the
    camera (its mask stays put) is remembered by the still rule and by no carried one."""
    F = 6
    X = np.array([0.0, 0.0, 2.0])
    poses = np.stack([_pose(0.0, np.array([0.12 * k, 0.0, 0.0])) for k in range(F)])
    still_in_world = [_box_mask(poses[k], X) for k in range(F)]
    mem = _memory(poses, still_in_world, carry=True)
    for k in range(1, F):
        assert mem[k][3].contact == 0 and abs(mem[k][3].depth - 2.0) < 1e-9, (k, mem[k])
        assert mem[k][3].confidence > 0.9 * tt.HELD_WEIGHT * 0.75 * np.exp(-k / TableConfig().memory_tau_frames)
    assert not any(_memory(poses, still_in_world, carry=False)[1:])
    with_camera = [still_in_world[0]] * F  # moves with the camera: the same image everywhere
    assert not any(_memory(poses, with_camera, carry=True)[1:])
    assert all(3 in m for m in _memory(poses, with_camera, carry=False)[1:])


def test_a_moving_cameras_memory_checks_the_size_the_carried_depth_predicts():
    """A camera moving towards the object 0.2 units a frame: the carried depth shrinks with it (2 -> 1.2 units)
    while the mask grows as 1 / depth; a mask that keeps its size (the object moved off with the camera) is not
    remembered past the first frame whose size the depth does not predict."""
    F = 5
    X = np.array([0.0, 0.0, 2.0])
    poses = np.stack([_pose(0.0, np.array([0.0, 0.0, 0.2 * k])) for k in range(F)])
    growing = [_box_mask(poses[k], X) for k in range(F)]
    mem = _memory(poses, growing, carry=True)
    for k in range(1, F):
        np.testing.assert_allclose(mem[k][3].depth, 2.0 - 0.2 * k, rtol=1e-9)
    same_size = [growing[0]] * F
    mem = _memory(poses, same_size, carry=True)
    assert 3 in mem[1] and not any(mem[2:])  # 10 % smaller than predicted passes, 25 % does not


def test_a_still_cameras_carried_memory_is_the_still_memory():
    """Identity poses (a camera that does not move) and masks that jitter by a pixel but keep their size:
    the carried memory's depths, confidences and contacts are the still camera's (the size term is then 0)."""
    F = 8
    rng = np.random.default_rng(1)
    masks = []
    for _ in range(F):
        m = np.zeros((80, 100), bool)
        du, dv = rng.integers(-1, 2, 2)
        m[30 + dv:50 + dv, 40 + du:60 + du] = True
        masks.append(m)
    poses = np.repeat(np.eye(4)[None], F, axis=0)
    places = [{3: tt.mask_place(m)} for m in masks]
    contacts = [{} for _ in range(F)]
    contacts[2] = {3: tt.Touch(3, 0.6, 0.8)}
    contacts[6] = {3: tt.Touch(3, 0.7, 0.6)}
    still = tt.held_memory(places, contacts, TableConfig())
    carried = tt.held_memory(places, contacts, TableConfig(), tt.Carry(MK, poses, 1.0))
    assert sum(len(m) for m in still) == F - 2
    for a, b in zip(still, carried, strict=True):
        assert a.keys() == b.keys()
        for o in a:
            assert a[o].contact == b[o].contact
            np.testing.assert_allclose([a[o].depth, a[o].confidence], [b[o].depth, b[o].confidence], rtol=1e-9)


def test_remembered_objects_take_the_carried_depth_where_mvs_is_unsure_and_the_memory_sure():
    """Remembered (scan units): an object MVS is unsure of takes the remembered depth on all its pixels where the
    memory is sure (>= 0.5); one MVS is sure of, or remembered less surely, keeps its own."""
    H, W = 30, 30
    lab = np.zeros((H, W), np.uint8)
    lab[10:20, 12:20] = 3  # remembered, MVS unsure
    lab[0:4, 0:4] = 4  # remembered, but MVS sure of it: its own depth
    lab[25:30, 20:30] = 8  # remembered less surely than MVS's sure pixels: as it was
    mvs_c = np.where(lab == 4, 0.9, 0.1).astype(np.float32)
    mvs_c[10, 12] = 0.95  # one pixel of 3 that MVS is sure of: the memory's like the rest (one depth per object)
    frame = (np.full((H, W), 2.0, np.float32), mvs_c)
    sc = hs.estimate_scale({"still": list(np.log(0.25) + np.array([-0.01, 0.0, 0.01, 0.02]))})
    memory = {o: tt.Memory(1.5, 0.7, 0) for o in (3, 4, 6)}  # 6 is not in this frame
    memory[8] = tt.Memory(1.5, 0.5, 0)
    (d, c), took = hs.remembered_objects(frame, lab, memory, sc)
    assert took == [3]
    np.testing.assert_allclose(d[lab == 3], 1.5)
    np.testing.assert_allclose(c[lab == 3], 0.7 * sc.confidence_factor, rtol=1e-6)
    for o in (0, 4, 8):
        np.testing.assert_array_equal(d[lab == o], frame[0][lab == o])
        np.testing.assert_array_equal(c[lab == o], frame[1][lab == o])
    runs = hs.held_frames({"held": {"3": [[0, 1]]}, "remembered": {"3": [[3, 3]], "4": [[1, 1]]}}, 4)
    assert runs == [{3}, {3, 4}, set(), {3}]
