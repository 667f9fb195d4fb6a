"""hand-lift: robust PnP on hand landmarks gives metric keypoints, smoothed over the clip, with an honest
confidence; the capsule surface (fast analytic rasteriser) lands on the GT hand, inside the hand masks only."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hoicap.errors import MissingDependencyError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import transform_points
from hoicap.reconstruct.depth import handlift
from hoicap.reconstruct.pipeline import run

from .helpers import REAL, gt_masks_folder, synthetic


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


@pytest.fixture(scope="module")
def clip():
    """A 49-frame (2.45 s at 20 fps) static RGB capture: a real-time hand track to smooth."""
    return synthetic(scene="lift", cameras=1, frames=49, width=320, height=240, seed=12)


def _times(s: Session) -> np.ndarray:
    ts = s.timestamps_ns("cam0")
    return (ts - ts[0]) / 1e9


def _true_joints(s: Session) -> np.ndarray:
    """GT joints in the camera frame [F, 2, 21, 3]."""
    gt = s.gt
    T = gt.cam_from_world("cam0")
    return np.stack([np.stack([transform_points(T[k], gt.hand_joints(k)[h]) for h in range(2)])
                     for k in range(s.num_frames("cam0"))])


def test_pnp_lift_recovers_metric_keypoints(static_rgb):
    s = Session.read(static_rgb)
    K = s.camera("cam0").intrinsics
    hands = _gt_detector(s, noise_px=0.5)(s.rgb("cam0", 0))
    assert hands
    T = s.gt.cam_from_world("cam0")[0]
    for hand in hands:
        true = transform_points(T, s.gt.hand_joints(0)[0 if hand.handedness == "left" else 1])
        X, rmse = handlift.lift(hand, K)
        assert rmse < 2.0
        assert np.linalg.norm(X - true, axis=1).mean() < 0.01  # metric: within 1 cm at ~0.7 m
        lf = handlift.lift_hand(hand, K)
        assert lf is not None and lf.rmse_px < 2.0 and lf.inliers >= 15
        assert np.linalg.norm(lf.joints - true, axis=1).mean() < 0.01
        # every joint on its own landmark's ray: the lifted hand reprojects onto the 2D landmarks exactly
        proj = lf.joints[:, :2] / lf.joints[:, 2:3] @ K[:2, :2].T + K[:2, 2]
        np.testing.assert_allclose(proj, hand.uv, atol=1e-6)


def test_robust_lift_ignores_a_wrong_finger(static_rgb):
    """One finger's 3D landmarks bent the wrong way: the fit leaves them out, the palm's depth stays right."""
    s = Session.read(static_rgb)
    K = s.camera("cam0").intrinsics
    hand = _gt_detector(s)(s.rgb("cam0", 0))[0]
    bad = hand.local_xyz.copy()
    bad[6:9] += np.array([0.0, 0.0, 0.04]) * np.arange(1, 4)[:, None]  # the index finger, 4-12 cm off
    true = transform_points(s.gt.cam_from_world("cam0")[0], s.gt.hand_joints(0)[0 if hand.handedness == "left"
                                                                                  else 1])
    broken = handlift.Hand(hand.handedness, hand.uv, bad)
    plain, _ = handlift.lift(broken, K)
    robust = handlift.lift_hand(broken, K)
    assert robust is not None and robust.inliers < 21
    palm = list(handlift.PALM)
    err_plain = np.abs(plain[palm, 2] - true[palm, 2]).mean()
    err_robust = np.abs(robust.joints[palm, 2] - true[palm, 2]).mean()
    assert err_robust < 0.002 < err_plain, (err_robust, err_plain)


def test_fast_rasteriser_agrees_with_the_ray_caster(static_rgb):
    s = Session.read(static_rgb)
    K = s.camera("cam0").intrinsics
    J = transform_points(s.gt.cam_from_world("cam0")[0], s.gt.hand_joints(0)[1])
    for scale in (1, 4):  # 320x240 and the same view at 1280x960
        S = np.diag([scale, scale, 1.0])
        K2 = S @ K
        K2[:2, 2] += (scale - 1) / 2
        size = (320 * scale, 240 * scale)
        ref = handlift.capsule_depth(J, K2, size)
        new = handlift.render_capsules(J, K2, size, max_side=4096)
        assert np.isfinite(ref).sum() > 500 * scale ** 2
        assert (np.isfinite(ref) != np.isfinite(new)).sum() <= 0.002 * np.isfinite(ref).sum()
        both = np.isfinite(ref) & np.isfinite(new)
        dz = np.abs(ref[both] - new[both])
        # sampled spheres (every 2 mm) vs exact capsules: the same surface; only a few grazing silhouette
        # pixels, where the ray slips between two sampled spheres onto a finger behind, differ by more
        assert np.median(dz) < 1e-4 and np.quantile(dz, 0.99) < 5e-4 and (dz > 2e-3).mean() < 1e-3
    # a box longer than max_side: rendered on a subgrid, the same surface within a pixel of the edges
    sub = handlift.render_capsules(J, K2, size, max_side=64)
    both = np.isfinite(ref) & np.isfinite(sub)
    assert both.sum() > 0.95 * np.isfinite(ref).sum() and np.median(np.abs(ref[both] - sub[both])) < 1e-3


def test_noisy_landmarks_give_hand_depth_in_every_frame(clip):
    """MediaPipe-sized landmark noise: hand points within 1.5 cm of the GT hand surface in nearly every frame the
    hand shows (the issue's bar: <= 20 mm median, >= 95 % of the frames). Without the per-track size bias: that
    one is not observable from RGB (3 % of size = 2 cm at 0.7 m; bench/bench_rgb_video.py measures it)."""
    from hoicap.geometry import invert_pose
    from hoicap.reconstruct.metrics import surface_distance

    s = Session.read(clip)
    gt, cam = s.gt, s.camera("cam0")
    F = s.num_frames("cam0")
    l2, l3, sc = handlift.gt_landmarks(gt, "cam0", list(range(F)), handlift.LandmarkNoise(scale_bias=0.0), seed=3)
    track = handlift.track_hands(l2, l3, sc, cam.intrinsics, _times(s))
    visible = kept = 0
    errs = []
    for k in range(F):
        lab = gt.masks("cam0", k)
        d, c = handlift.frame_depth(track.joints[k], track.confidence[k], cam.intrinsics, (cam.width, cam.height),
                                    lab)
        assert not (np.isfinite(d) & ~np.isin(lab, [1, 2])).any()  # never on anything but a hand's mask
        g_xyz, g_lab = gt.points(k)
        g_n = gt.normals(k)
        K = cam.intrinsics
        for h in (1, 2):
            if (lab == h).sum() < 30 or not np.isfinite(l2[k, h - 1]).all():
                continue
            visible += 1
            on = (lab == h) & (c >= 0.5) & np.isfinite(d)
            if on.any():
                kept += 1
                v, u = np.nonzero(on)
                z = d[v, u]
                xyz = np.c_[(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z]
                world = transform_points(invert_pose(gt.cam_from_world("cam0")[k]), xyz)
                errs.append(np.median(surface_distance(world, g_xyz[g_lab == h], None if g_n is None
                                                       else g_n[g_lab == h])))
    assert visible >= 40
    assert kept >= 0.95 * visible, (kept, visible)
    assert np.median(errs) < 0.015, np.median(errs)


def test_smoothing_reduces_depth_jitter_and_error(clip):
    s = Session.read(clip)
    F = s.num_frames("cam0")
    K = s.camera("cam0").intrinsics
    l2, l3, sc = handlift.gt_landmarks(s.gt, "cam0", list(range(F)), handlift.LandmarkNoise(scale_bias=0.0), seed=4)
    true = _true_joints(s)
    palm = list(handlift.PALM)
    out = {}
    for smooth in (False, True):
        J = handlift.track_hands(l2, l3, sc, K, _times(s), smooth=smooth).joints
        have = np.isfinite(J[:, :, 0, 0]) & np.isfinite(true[:, :, 0, 0])
        err = np.where(have, J[:, :, palm, 2].mean(2) - true[:, :, palm, 2].mean(2), np.nan)  # palm depth error
        jitter = np.nanmedian(np.abs(np.diff(err, axis=0)))  # frame to frame change of the error
        out[smooth] = (np.nanmedian(np.abs(err)), jitter)
    assert out[True][0] < 0.7 * out[False][0], out
    assert out[True][1] < 0.5 * out[False][1], out
    # exact landmarks of a fast move are followed, not smoothed away (the noise level comes from the fits)
    l2, l3, sc = handlift.gt_landmarks(s.gt, "cam0", list(range(F)), None)
    J = handlift.track_hands(l2, l3, sc, K, _times(s)).joints
    have = np.isfinite(J[:, :, 0, 0]) & np.isfinite(true[:, :, 0, 0])
    assert np.ptp(true[have][:, palm, 2]) > 0.05  # the hand moves 5+ cm in depth ...
    assert np.nanmax(np.abs(J[have][:, palm, 2] - true[have][:, palm, 2])) < 0.005  # ... and is followed


def test_smoother_bridges_gaps_and_rejects_an_outlier():
    t = np.arange(30) / 20.0
    z_true = 0.6 + 0.1 * t  # approaching at 10 cm/s
    rng = np.random.default_rng(0)
    z = z_true * np.exp(rng.normal(0, 0.03, 30))
    z[10:14] = np.nan  # 0.2 s without the hand
    z[20] = 0.9  # one wild frame: 40 % off
    zs, se = handlift.smooth_depths(t, z, 0.03)
    assert np.isnan(zs[10:14]).all()
    assert abs(zs[20] / z_true[20] - 1) < 0.05  # the wild frame takes its neighbours' depth
    ok = np.isfinite(z) & (np.arange(30) != 20)
    assert np.median(np.abs(zs[ok] / z_true[ok] - 1)) < np.median(np.abs(z[ok] / z_true[ok] - 1))
    assert (se[ok] < 0.03).all()  # neighbours confirm each other
    zs1, se1 = handlift.smooth_depths(np.zeros(1), np.array([0.7]), 0.04)
    assert zs1[0] == pytest.approx(0.7) and se1[0] == pytest.approx(0.04, rel=0.01)  # alone: its own error


def test_confidence_is_high_for_good_lifts_and_low_for_garbage(clip):
    s = Session.read(clip)
    F = s.num_frames("cam0")
    K = s.camera("cam0").intrinsics
    l2, l3, sc = handlift.gt_landmarks(s.gt, "cam0", list(range(F)), handlift.LandmarkNoise(), seed=5)
    good = handlift.track_hands(l2, l3, sc, K, _times(s))
    present = np.isfinite(l2[..., 0, 0])
    assert (good.confidence[present] >= 0.5).mean() >= 0.95
    assert (good.confidence[~present] == 0).all()
    # garbage: the 3D landmarks of another frame's hand, shuffled joint order (2D and 3D do not agree)
    rng = np.random.default_rng(1)
    bad3 = l3.copy()
    for k in range(F):
        for h in range(2):
            bad3[k, h] = l3[k, h][rng.permutation(21)]
    bad = handlift.track_hands(l2, bad3, sc, K, _times(s))
    assert np.median(bad.confidence[present]) < 0.3, np.median(bad.confidence[present])
    # the same hand seen once (no neighbour confirms its depth) scores lower than inside its track; the
    # detector's score scales the confidence
    h = 0 if present[20, 0] else 1
    lf = handlift.lift_hand(handlift.Hand("x", l2[20, h], l3[20, h], 1.0), K)
    z = float(lf.joints[list(handlift.PALM), 2].mean())
    lone = handlift.confidence(1.0, lf.fit, max(lf.fit, 0.01), z)
    assert 0 < lone < good.confidence[20, h]
    assert handlift.confidence(0.3, lf.fit, max(lf.fit, 0.01), z) == pytest.approx(0.3 * lone)


def test_hand_depth_stays_on_its_own_mask(static_rgb):
    s = Session.read(static_rgb)
    cam = s.camera("cam0")
    K, size = cam.intrinsics, (cam.width, cam.height)
    J = np.stack([transform_points(s.gt.cam_from_world("cam0")[0], s.gt.hand_joints(0)[h]) for h in range(2)])
    conf = np.where(np.isfinite(J[:, 0, 0]), 0.9, 0.0)
    lab = s.gt.masks("cam0", 0)
    d, c = handlift.frame_depth(J, conf, K, size, lab)
    assert np.isfinite(d).sum() > 100 and np.isin(lab[np.isfinite(d)], [1, 2]).all()
    assert (c[np.isfinite(d)] == pytest.approx(0.9)) and (c[~np.isfinite(d)] == 0).all()
    # the mask stage named the hands the other way round: the depth follows the mask that the hand covers
    swapped = np.where(lab == 1, 2, np.where(lab == 2, 1, lab)).astype(np.uint8)
    d2, _ = handlift.frame_depth(J, conf, K, size, swapped)
    np.testing.assert_array_equal(np.isfinite(d2), np.isfinite(d))
    # no hand in the masks (background, objects): no depth at all, never background labelled as a hand
    objects_only = np.where(np.isin(lab, [1, 2]), 0, lab).astype(np.uint8)
    d3, c3 = handlift.frame_depth(J, conf, K, size, objects_only)
    assert not np.isfinite(d3).any() and not c3.any()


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
    info = scan.stages["depth"].info["hand_lift"]
    assert info["landmarks"] == "MediaPipe" and info["hands"]["right"]["frames"] == 4


def _mask_folder(session: Session, folder, noise: handlift.LandmarkNoise | None, seed: int = 0, info=None):
    """A `hoicap masks` folder made from the ground truth: GT label maps + landmarks with MediaPipe-sized noise."""
    return gt_masks_folder(session, folder, noise, seed, info)


def test_landmarks_that_fit_badly_are_detected_again_with_the_mask_sides(tmp_path, clip, monkeypatch):
    """A mask folder whose 3D landmarks fit badly (as MediaPipe per image on downsized frames): the detector runs
    again; its hands are put in the mask folder's left/right slots even when it calls them the other way."""
    s = Session.read(clip)
    F = s.num_frames("cam0")
    masks = _mask_folder(s, tmp_path / "masks", handlift.LandmarkNoise(xyz_m=0.012), seed=7)
    l2, l3, sc = handlift.gt_landmarks(s.gt, "cam0", list(range(F)), None)
    calls = []

    def swapped_detector():  # exact landmarks, every hand called by the other side's name
        calls.append(1)
        return handlift.replay_detector(l2[:, ::-1], l3[:, ::-1], sc[:, ::-1])
    monkeypatch.setattr(handlift, "mediapipe_detector", swapped_detector)
    info: dict = {}
    labels = lambda k: s.gt.masks("cam0", k)  # noqa: E731
    out = list(handlift.hand_lift_depth(s, "cam0", list(range(F)), s.camera("cam0").intrinsics, labels=labels,
                                        landmarks=masks, info=info))
    assert calls and info["landmarks"] == "mask stage (landmarks.npz) + MediaPipe"
    assert "detected again" in info["landmarks_why"] and "fused" in info["landmarks_why"]
    assert all(v["lifted_twice"] > 0 for v in info["hands"].values())
    np.testing.assert_allclose(np.nan_to_num(info["track"].raw_joints[..., :2]), np.nan_to_num(
        handlift.track_hands(l2, l3, sc, s.camera("cam0").intrinsics, _times(s), smooth=False).raw_joints[..., :2]),
        atol=1e-6)  # back in the mask folder's (= the GT's) slots; the exact lifts fit better and are shown
    frames_with = sum(bool(np.isfinite(d).any()) for d, _ in out)
    assert frames_with >= 0.95 * sum(np.isin(s.gt.masks("cam0", k), [1, 2]).sum() >= 30 for k in range(F))
    # landmarks that fit, but detected image by image (the mask stage's hands.video_mode = false): again
    per_image = {"config": {"hands": {"detector": "mediapipe", "video_mode": False}}}
    exact = _mask_folder(s, tmp_path / "exact", None, info=per_image)
    info = {}
    list(handlift.hand_lift_depth(s, "cam0", list(range(F)), s.camera("cam0").intrinsics, labels=labels,
                                  landmarks=exact, info=info))
    assert len(calls) == 2 and "image by image" in info["landmarks_why"]


def test_hand_lift_reuses_the_mask_stage_landmarks(tmp_path, static_rgb, monkeypatch):
    s = Session.read(static_rgb)
    masks = _mask_folder(s, tmp_path / "masks", None)

    def no_detector():
        raise AssertionError("the landmarks are in the mask folder: no detector may run")
    monkeypatch.setattr(handlift, "mediapipe_detector", no_detector)
    scan = Scan.read(run(static_rgb, tmp_path / "scan", {"depth": {"source": "hand-lift", "objects": "none"},
                                                          "masks": str(masks), "poses": {"source": "rig"}}))
    assert scan.stages["depth"].info["hand_lift"]["landmarks"] == "mask stage (landmarks.npz)"
    d, _ = scan.depth(1)
    lab = s.gt.masks("cam0", 1)
    on = np.isfinite(d)
    assert on.sum() > 100 and np.isin(lab[on], [1, 2]).all()
    assert np.median(np.abs(d[on] - s.gt.depth("cam0", 1)[on])) < 0.006


@pytest.mark.slow
def test_reconstruct_cli_hand_lift_from_a_masks_folder(tmp_path, clip):
    """`hoicap reconstruct SESSION --masks FOLDER --poses rig --depth hand-lift`, as after `hoicap masks`: an RGB
    camera without depth, landmarks with MediaPipe-sized noise; hand points near the GT in nearly every frame,
    and the objects placed on the table plane (``depth.objects=table``, the default) near theirs."""
    s = Session.read(clip)
    masks = _mask_folder(s, tmp_path / "masks", handlift.LandmarkNoise(), seed=6)
    out = tmp_path / "scan"
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(clip), "-o", str(out),
                           "--masks", str(masks), "--poses", "rig", "--depth", "hand-lift"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    scan = Scan.read(out)
    from hoicap.reconstruct.gt_eval import evaluate_scan

    res = evaluate_scan(scan, s, min_confidence=0.5)
    hands = {k: v for k, v in res["chamfer_mean_m"].items() if k in ("left_hand", "right_hand")}
    objects = {k: v for k, v in res["chamfer_mean_m"].items() if k not in hands}
    assert hands and max(hands.values()) < 0.02, res
    assert not objects or max(objects.values()) < 0.04, res
    F = s.num_frames("cam0")
    visible = [k for k in range(F) if np.isin(s.gt.masks("cam0", k), [1, 2]).sum() >= 30]
    with_hand = [k for k in visible if (scan.points(k).labels > 0).any()]
    assert len(with_hand) >= 0.95 * len(visible), (len(with_hand), len(visible))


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
    a, b = handlift.lift_hand(hand, K), handlift.lift_hand(big, K2)
    assert b.rmse_px == pytest.approx(2 * a.rmse_px, rel=1e-3)  # the RMSE in pixels doubles ...
    assert a.fit == pytest.approx(b.fit, rel=1e-3)  # ... the fit (of the hand's size) does not
    c1, c2 = handlift.confidence(1.0, a.fit, 0.02, 0.7), handlift.confidence(1.0, b.fit, 0.02, 0.7)
    assert c1 == pytest.approx(c2, rel=1e-3) and 0 < c1 < 1
    # the documented scales: a 25 % fit alone, or a 5 cm depth error alone, costs a factor 1/e
    assert handlift.confidence(1.0, 0.25, 0.0, 0.5) == pytest.approx(np.exp(-1))
    assert handlift.confidence(1.0, 0.0, 0.05, 1.0) == pytest.approx(np.exp(-1))


def test_two_detections_of_the_same_frames_are_fused_into_a_surer_depth(clip):
    """Two independent noisy detections of one clip (as the mask stage's and MediaPipe's again at full resolution):
    the fused track's depth is nearer the truth than one detection's alone (over three pairs of noise draws; the
    landmarks' common errors, which no second detection removes, keep it from sqrt 2), its standard error is
    smaller, and each frame shows the better-fitting lift."""
    s = Session.read(clip)
    F, K, t = s.num_frames("cam0"), s.camera("cam0").intrinsics, _times(s)
    noise = handlift.LandmarkNoise(uv_rel=0.04, scale_bias=0.0)  # far, small hands; no per-track size bias
    z_true = _true_joints(s)[:, :, list(handlift.PALM), 2].mean(2)

    def err(tr):
        z = tr.joints[:, :, list(handlift.PALM), 2].mean(2)
        ok = np.isfinite(z) & np.isfinite(z_true)
        return float(np.sqrt(np.mean(np.log(z[ok] / z_true[ok]) ** 2)))

    def se(tr):
        return float(np.median([v["depth_se_median"] for v in tr.info.values()]))

    singles, fused = [], []
    for pair in range(3):
        a, b = (handlift.gt_landmarks(s.gt, "cam0", list(range(F)), noise, seed=100 + 2 * pair + i) for i in (0, 1))
        one, two = handlift.track_hands(*a, K, t), handlift.track_hands(*b, K, t)
        both = handlift.track_hands(*a, K, t, also=b)
        singles += [err(one), err(two)]
        fused.append(err(both))
        assert se(both) < min(se(one), se(two))
        assert np.nanmax(np.abs(both.fits - np.fmin(one.fits, two.fits))) < 1e-9  # the better fit, frame by frame
        assert (np.isfinite(both.fits) == (np.isfinite(one.fits) | np.isfinite(two.fits))).all()
    assert np.mean(fused) < 0.9 * np.mean(singles), (singles, fused)


def test_reconstruct_cli_fuses_the_mask_folder_landmarks_with_a_second_detection(tmp_path, clip, monkeypatch):
    """`hoicap reconstruct SESSION --masks FOLDER --poses rig --depth hand-lift` on a mask folder whose landmarks
    were detected image by image (the mask stage's default): MediaPipe runs again (here: a second noise draw of
    the GT landmarks, with left/right called the other way), both sets are fused, the manifest says so, and the
    hand points cover nearly every hand-frame with a surer summed confidence than the mask folder's alone."""
    from typer.testing import CliRunner

    from hoicap.cli.main import app

    s = Session.read(clip)
    F = s.num_frames("cam0")
    noise = handlift.LandmarkNoise(uv_rel=0.04)
    per_image = {"config": {"hands": {"detector": "mediapipe", "video_mode": False}}}
    masks = _mask_folder(s, tmp_path / "masks", noise, seed=31, info=per_image)
    l2, l3, sc = handlift.gt_landmarks(s.gt, "cam0", list(range(F)), noise, seed=32)
    monkeypatch.setattr(handlift, "mediapipe_detector",
                        lambda: handlift.replay_detector(l2[:, ::-1], l3[:, ::-1], sc[:, ::-1]))
    out = tmp_path / "scan"
    r = CliRunner().invoke(app, ["reconstruct", str(clip), "-o", str(out), "--masks", str(masks), "--poses", "rig",
                                 "--depth", "hand-lift"])
    assert r.exit_code == 0, r.output
    scan = Scan.read(out)
    info = scan.stages["depth"].info["hand_lift"]
    assert info["landmarks"] == "mask stage (landmarks.npz) + MediaPipe", info
    before, after = (float(x) for x in info["landmarks_why"].split("summed confidence ")[1].replace(
        " (mask folder alone) -> ", " ").split(" (fused)")[0].split())
    assert after > before
    hand_frames = [k for k in range(F) if np.isin(s.gt.masks("cam0", k), [1, 2]).sum() >= 30]
    with_points = [k for k in hand_frames if np.isin(scan.points(k).labels, [1, 2]).any()]
    assert len(with_points) >= 0.95 * len(hand_frames), (len(with_points), len(hand_frames))


def _hand_at(clip_path, z_of_t, fps: float = 30.0, frames: int = 90, seed: int = 0):
    """A GT hand shape at depth ``z_of_t(t)`` (m, palm centre) without turning: 2D landmarks with 0.15 px of
    white noise, world landmarks with a slow per-joint shape error (4 mm, 1 s period: a PnP depth that wanders
    while the 2D palm keeps its size) and 1 mm of white noise. Returns t [F], uv, local xyz, scores, K."""
    s = Session.read(clip_path)
    K = s.camera("cam0").intrinsics
    J = _true_joints(s)
    hand = J[np.flatnonzero(np.isfinite(J[:, 1, 0, 0]))[0], 1]
    base = hand - hand[list(handlift.PALM)].mean(0)
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    phase = rng.uniform(0, 2 * np.pi, (21, 3))
    uv, loc = np.full((frames, 2, 21, 2), np.nan), np.full((frames, 2, 21, 3), np.nan)
    sc = np.full((frames, 2), np.nan)
    for k in range(frames):
        p = (base + [0.0, 0.0, z_of_t(t[k])]) @ K.T
        uv[k, 1] = p[:, :2] / p[:, 2:] + rng.normal(0, 0.15, (21, 2))
        loc[k, 1] = base + 0.004 * np.sin(2 * np.pi * t[k] + phase) + rng.normal(0, 0.001, (21, 3))
        sc[k, 1] = 0.9
    return t, uv, loc, sc, K


def test_a_still_hand_keeps_a_still_depth(clip):
    """The palm's 2D size pins the depth change between frames: a hand that keeps its image keeps its depth,
    where the PnP depths alone wander with the world landmarks' shape errors."""
    spans = {True: [], False: []}
    for seed in range(3):
        t, uv, loc, sc, K = _hand_at(clip, lambda t: 0.4, seed=seed)
        for use in (True, False):
            z = handlift.track_hands(uv, loc, sc, K, t, use_2d=use).joints[:, 1][:, list(handlift.PALM), 2].mean(1)
            spans[use].append(np.ptp(z) / 0.4)
    new, old = np.median(spans[True]), np.median(spans[False])
    assert old > 0.05, spans  # the PnP-only smoother's depth spans 5+ % of a still hand's distance ...
    assert new < 0.05 and new < 0.85 * old, spans  # ... the 2D size keeps it stiller
    # the default path uses the 2D size
    t, uv, loc, sc, K = _hand_at(clip, lambda t: 0.4, seed=0)
    z = handlift.track_hands(uv, loc, sc, K, t).joints[:, 1][:, list(handlift.PALM), 2].mean(1)
    assert np.ptp(z) / 0.4 == pytest.approx(spans[True][0])


def test_a_hand_moving_in_depth_is_followed_without_lag(clip):
    for seed in range(2):
        t, uv, loc, sc, K = _hand_at(clip, lambda t: 0.35 + 0.1 * t, seed=seed)  # 10 cm/s away from the camera
        true = 0.35 + 0.1 * t
        tr = handlift.track_hands(uv, loc, sc, K, t)
        z = tr.joints[:, 1][:, list(handlift.PALM), 2].mean(1)
        assert np.max(np.abs(z / true - 1)) < 0.05, seed
        assert np.polyfit(t, z, 1)[0] == pytest.approx(0.1, rel=0.15)  # the pace, not a lagging average
        assert (tr.confidence[:, 1] > 0.5).all()


def test_palm_scale_measures_size_and_shape_change():
    rng = np.random.default_rng(3)
    uv = rng.uniform(100, 200, (1, 21, 2))
    c = uv[0].mean(0)
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    frames = np.stack([uv[0], (uv[0] - c) @ rot.T * 1.25 + c + 7, (uv[0] - c) * [1.0, 0.7] + c,
                       np.full((21, 2), np.nan), uv[0]])
    ls, ch = handlift.palm_scale(frames)
    assert ls[1] - ls[0] == pytest.approx(np.log(1.25))  # a similarity: the size, no shape change
    assert np.isnan(ch[0]) and ch[1] == pytest.approx(0.0, abs=1e-9)
    assert ch[2] > 0.05  # squashed: the palm turned out of the image plane
    assert np.isnan(ls[3]) and np.isnan(ch[3]) and np.isfinite(ch[4])  # absent frame skipped


def test_smoother_with_2d_sizes_never_raises_the_error_without_its_pnp_bias(monkeypatch):
    """With the PnP bias off, the 2D sizes only add measurements: the standard error cannot grow."""
    t = np.arange(40) / 30.0
    rng = np.random.default_rng(1)
    z = 0.5 * np.exp(rng.normal(0, 0.03, 40))
    ls = np.log(40.0) + rng.normal(0, 0.01, 40)
    monkeypatch.setattr(handlift, "PNP_BIAS", 0.0)
    _, se0 = handlift.smooth_depths(t, z, 0.03)
    _, se1 = handlift.smooth_depths(t, z, 0.03, log_size=ls, change=np.full(40, 0.01))
    assert (se1 <= se0 + 1e-12).all() and np.median(se1) < 0.8 * np.median(se0)


def test_second_detection_keeps_only_hands_on_the_mask_folders_own(clip):
    """The second detection's hands go to the slot of the mask-folder hand they lie on: a swapped pair is put
    back, the detector's duplicate of a hand (both its hands on one) and a hand on no mask-folder hand are
    dropped, a hand the folder missed takes the free slot, a frame without folder hands keeps its own slots."""
    s = Session.read(clip)
    F = s.num_frames("cam0")
    ref = [np.array(x, copy=True) for x in handlift.gt_landmarks(s.gt, "cam0", list(range(F)), None)]
    one = int(np.isfinite(ref[0][:, 0, 0, 0]).sum() < np.isfinite(ref[0][:, 1, 0, 0]).sum())  # the clip's hand
    for x, shift in zip(ref, ([-100.0, 0.0], 0.0, 0.0), strict=True):  # a second hand 100 px beside it
        x[:, 1 - one] = x[:, one] + shift
    ref = [x[:, ::-1] if one == 0 else x for x in ref]  # the clip's hand on the right
    both = np.flatnonzero(np.isfinite(ref[0]).all(axis=(1, 2, 3)))
    assert len(both) >= 5
    a, b, c, d, e = both[:5]
    new = [np.array(x[:, ::-1], copy=True) for x in ref]  # every hand called by the other side's name
    new[0][b, 1] = ref[0][b, 1] + 2.0  # frame b: both detections on the right hand (the exact one is nearer)
    new[0][c, 1] = ref[0][c, 1] + [0.0, 200.0]  # frame c: its left hand on no hand (200 px below the right one)
    ref_d = [np.array(x, copy=True) for x in ref]
    for x in ref_d:  # frame d: the folder missed the left hand; frame e: it saw no hand at all
        x[d, 0], x[e] = np.nan, np.nan
    l2, _, sc = handlift.same_sides(tuple(new), tuple(ref_d))
    np.testing.assert_allclose(l2[a], ref[0][a])
    assert np.isnan(l2[b, 0]).all() and np.allclose(l2[b, 1], ref[0][b, 1])
    assert np.isnan(l2[c, 0]).all() and np.allclose(l2[c, 1], ref[0][c, 1])  # no free slot for the far hand
    np.testing.assert_allclose(l2[d], ref[0][d])  # the right one matched, the left one takes the free slot
    np.testing.assert_allclose(l2[e], new[0][e])
    assert np.isnan(sc[b, 0]) and np.isfinite(sc[b, 1])
