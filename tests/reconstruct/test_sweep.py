"""Plane-sweep stereo (rig-mvs, video-mvs): hand-computed geometry, synthetic rigs and a moving camera vs GT."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.reconstruct.config import SweepConfig
from hoicap.reconstruct.depth.sweep import sweep_depth
from hoicap.reconstruct.gt_eval import evaluate_scan
from hoicap.reconstruct.pipeline import run

from .helpers import synthetic


def _plane_pair(z: float = 0.8, baseline: float = 0.06) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A textured fronto-parallel plane at depth ``z`` seen by two cameras ``baseline`` apart along x:
    the right view is the left shifted by the disparity f * b / z (hand-computed)."""
    import cv2

    rng = np.random.default_rng(0)
    W, H, f = 128, 96, 120.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    big = cv2.resize(rng.integers(0, 255, (H // 4, (W + 64) // 4, 3)).astype(np.uint8), (W + 64, H),
                     interpolation=cv2.INTER_CUBIC)
    disp = f * baseline / z  # pixels
    left = big[:, 32:32 + W]
    M = np.float32([[1, 0, -32 - disp], [0, 1, 0]])  # warpAffine: dst(u) = src(u - M13) = big(u + 32 + disp)
    right = cv2.warpAffine(big, M, (W, H), flags=cv2.INTER_CUBIC)  # right(u) = left(u + disp)
    T = np.eye(4)
    T[0, 3] = -baseline  # right camera at x = +baseline: right_from_left
    return left, right, K, T


def test_sweep_recovers_a_plane_at_known_depth():
    left, right, K, T = _plane_pair(z=0.8)
    d, c = sweep_depth(left, K, [(right, K, T)], SweepConfig(min_depth=0.4, max_depth=2.0, planes=48), )
    core = (slice(10, -10), slice(20, -20))
    good = c[core] >= 0.5
    assert good.mean() > 0.8
    assert np.abs(np.median(d[core][good]) - 0.8) < 0.004
    assert np.all((c >= 0) & (c <= 1))


def test_sweep_gives_low_confidence_where_views_disagree():
    left, right, K, T = _plane_pair(z=0.8)
    rng = np.random.default_rng(1)
    right = right.copy()
    right[:, 60:] = rng.integers(0, 255, right[:, 60:].shape)  # the right half changed between the views
    d, c = sweep_depth(left, K, [(right, K, T)], SweepConfig(min_depth=0.4, max_depth=2.0, planes=48))
    assert np.median(c[10:-10, 80:-10]) < 0.2 < np.median(c[10:-10, 15:40])


@pytest.mark.slow
def test_rig_mvs_on_a_synthetic_rig(tmp_path):
    rig = synthetic(scene="pour", cameras=4, frames=1, width=320, height=240, seed=5)
    scan = Scan.read(run(rig, tmp_path / "scan", {"masks": "gt"}))
    assert scan.stages["depth"].inputs["source"] == "rig-mvs" and scan.stages["poses"].inputs["source"] == "rig"
    res = evaluate_scan(scan, Session.read(rig), min_confidence=0.5)
    assert res["depth_abs_rel"] < 0.02
    assert res["chamfer_mean_m"], "no labelled instance got points"
    for name, d in res["chamfer_max_frame_m"].items():
        assert d <= 0.005, (name, d)
    assert len(scan.points(0)) > 1000


@pytest.mark.slow
def test_video_mvs_moving_parts_get_low_confidence_not_wrong_depth():
    """Two temporal neighbours with ground-truth poses: confident pixels are right, hands get low confidence."""
    cap = synthetic(scene="pour", camera_path="handheld", frames=16, width=320, height=240, seed=6)
    s = Session.read(cap)
    T = s.gt.cam_from_world("cam0")
    K = s.camera("cam0").intrinsics
    k = 8
    srcs = [(s.rgb("cam0", j), K, T[j] @ invert_pose(T[k])) for j in (6, 10)]
    d, c = sweep_depth(s.rgb("cam0", k), K, srcs, SweepConfig(), best_of=2)
    gt, lab = s.gt.depth("cam0", k), s.gt.masks("cam0", k)
    ok = (c >= 0.5) & np.isfinite(gt)
    rel = np.abs(d - gt) / gt
    assert ok.mean() > 0.3
    assert np.mean(rel[ok] > 0.05) < 0.03  # confident pixels are rarely wrong
    hand = lab == 2
    assert hand.sum() > 200
    assert np.mean(c[hand] >= 0.5) < 0.5 * np.mean(c[(lab == 0) & np.isfinite(gt)] >= 0.5)


@pytest.mark.slow
def test_video_mvs_pipeline_with_sfm_poses(tmp_path):
    cap = synthetic(scene="pour", camera_path="handheld", frames=16, width=320, height=240, seed=6)
    scan = Scan.read(run(cap, tmp_path / "scan", {"frames": {"fps": 10.0}, "masks": "gt",
                                                  "depth": {"sweep": {"planes": 48, "neighbours": 1,
                                                                      "pm_iterations": 2}}}))
    assert scan.stages["poses"].inputs["source"] == "sfm"
    assert scan.stages["depth"].inputs["source"] == "video-mvs"
    res = evaluate_scan(scan, Session.read(cap), min_confidence=0.5)
    assert res["ate"]["rmse_fraction_of_length"] < 0.01
    assert res["depth_abs_rel"] < 0.03
    assert min(len(scan.points(i)) for i in range(len(scan))) > 500
    assert scan.stages["points"].inputs["consistency"] == "frames"
    # the hand and the held bottle move: (almost) no confident points while they move; static parts are right
    assert sum(res["points_moving"].values()) < 0.02 * sum(res["points_static"].values())
    for name, d in res["chamfer_static_mean_m"].items():
        assert d <= 0.006, (name, d)


def _render_plane(K: np.ndarray, cam_from_world: np.ndarray, size: tuple[int, int], texture: np.ndarray,
                  n: np.ndarray, d: float, extent: float) -> np.ndarray:
    """The image of the plane n.X = d (world) textured with ``texture`` [h, w] over [-extent, extent]^2 of
    its (u, v) axes, by ray casting (hand-computed geometry, bilinear texture lookup)."""
    import cv2

    W, H = size
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    c = -R.T @ t
    rays_w = rays_c @ R  # R^T applied to each ray
    lam = (d - n @ c) / (rays_w @ n)
    X = c + lam[..., None] * rays_w
    a = np.cross(n, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    p0 = n * d
    tu = ((X - p0) @ a + extent) / (2 * extent) * (texture.shape[1] - 1)
    tv = ((X - p0) @ b + extent) / (2 * extent) * (texture.shape[0] - 1)
    img = cv2.remap(texture.astype(np.float32), tu.astype(np.float32), tv.astype(np.float32), cv2.INTER_LINEAR)
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2), (X @ R.T + t)[..., 2]


def _slanted_pair(texture: np.ndarray, angle_deg: float = 40.0, tilt_deg: float = 40.0):
    """A plane 0.8 m away tilted ``tilt_deg`` about the vertical axis (towards the second camera), seen by a
    reference camera and by a second camera ``angle_deg`` along an arc around the plane's centre (a
    workstation-rig baseline): the two views see it sheared against each other."""
    from hoicap.geometry import look_at

    W, H, f = 128, 96, 110.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    centre = np.array([0.0, 0.0, 0.8])
    tilt = np.radians(tilt_deg)
    n = np.array([-np.sin(tilt), 0.0, -np.cos(tilt)])
    d = float(n @ centre)
    T_ref = np.eye(4)
    a = np.radians(angle_deg)
    eye = centre + 0.8 * np.array([-np.sin(a), 0.0, -np.cos(a)])
    T_src = look_at(eye, centre, up=np.array([0.0, -1.0, 0.0]))
    ref, z_ref = _render_plane(K, T_ref, (W, H), texture, n, d, 1.2)
    src, _ = _render_plane(K, T_src, (W, H), texture, n, d, 1.2)
    return ref, src, K, T_src @ invert_pose(T_ref), z_ref


@pytest.mark.parametrize("method", ["sweep", "fast"])
def test_patchmatch_recovers_a_slanted_plane_across_a_wide_baseline(method):
    """Fronto-parallel windows fail on a 50-degree slant seen 50 degrees apart; PatchMatch's slanted windows
    find the plane (depth from ray casting, hand-computed), also coarse to fine (``method='fast'``)."""
    import cv2

    from hoicap.reconstruct.depth.sweep import mvs_depth

    rng = np.random.default_rng(3)
    tex = cv2.resize(rng.integers(0, 255, (96, 96)).astype(np.float32), (768, 768), interpolation=cv2.INTER_CUBIC)
    ref, src, K, T, z = _slanted_pair(tex, angle_deg=50.0, tilt_deg=50.0)
    cfg = SweepConfig(min_depth=0.4, max_depth=3.0, planes=48, method=method)
    d_sw, c_sw = sweep_depth(ref, K, [(src, K, T)], cfg)
    d_pm, c_pm = mvs_depth(ref, K, [(src, K, T)], cfg)
    core = (slice(12, -12), slice(20, -20))
    rel_pm = np.abs(d_pm - z) / z
    rel_sw = np.abs(d_sw - z) / z
    good_pm = (c_pm >= 0.5) & (rel_pm < 0.01)
    good_sw = (c_sw >= 0.5) & (rel_sw < 0.01)
    assert good_pm[core].mean() > 0.6
    assert good_pm[core].mean() > 3 * good_sw[core].mean()
    assert np.mean(rel_pm[core][c_pm[core] >= 0.5] > 0.02) < 0.03  # confident pixels are right
    assert np.all((c_pm >= 0) & (c_pm <= 1))


def test_patchmatch_gives_stripes_along_the_baseline_low_confidence():
    """Stripes parallel to the baseline (the epipolar lines): every depth matches, so none is confident."""
    left, right, K, T = _plane_pair(z=0.8)
    stripes = np.repeat((127 + 100 * np.sin(np.arange(left.shape[0]) / 1.5))[:, None], left.shape[1], 1)
    img = np.repeat(stripes[..., None], 3, axis=2).astype(np.uint8)
    from hoicap.reconstruct.depth.sweep import mvs_depth

    d, c = mvs_depth(img, K, [(img.copy(), K, T)], SweepConfig(min_depth=0.4, max_depth=2.0, planes=48))
    assert np.mean(c[10:-10, 20:-20] >= 0.5) < 0.05


def test_the_fast_sweep_ends_at_half_resolution_and_the_warp_is_the_plane_homography():
    """``full_res=False`` is the full sweep without its last level: the same where that level is not run; the
    homography warp of a fronto-parallel plane shifts the right view by the hand-computed disparity."""
    import torch

    from hoicap.reconstruct.depth.sweep import _gray, _rays, _View, _warp

    left, right, K, T = _plane_pair(z=0.8)
    cfg = SweepConfig(min_depth=0.4, max_depth=2.0, planes=48)
    region = np.zeros(left.shape[:2], bool)
    region[40:50, 60:70] = True
    d_full, c_full = sweep_depth(left, K, [(right, K, T)], cfg, region=region)
    d_half, c_half = sweep_depth(left, K, [(right, K, T)], cfg, region=region, full_res=False)
    far = np.ones_like(region)
    far[20:70, 40:90] = False  # outside the region's box (+ window margin): both keep the 1/2-resolution level
    assert np.allclose(d_full[far], d_half[far], equal_nan=True) and np.allclose(c_full[far], c_half[far])
    core = (slice(10, -10), slice(20, -20))
    assert np.abs(np.median(d_half[core][c_half[core] >= 0.5]) - 0.8) < 0.004
    view = _View(_gray(right, torch.device("cpu")), K, T, _rays(K, *left.shape[:2], torch.device("cpu")))
    warped = _warp(view, torch.full((1, *left.shape[:2]), 1 / 0.8))[0, 0].numpy()
    ok = np.isfinite(warped)
    grey = _gray(left, torch.device("cpu"))[0, 0].numpy()
    # left(u) = right(u - disp): at the true depth the warped right view is the left image, but for the first
    # disp = 9 columns (outside the right view)
    disp = round(K[0, 0] * 0.06 / 0.8)
    assert ok[:, disp + 1:].all() and not ok[:, :disp].any()
    assert np.abs(warped[ok] - grey[ok]).mean() < 0.01


def test_coarse_to_fine_patchmatch_options_are_checked():
    from hoicap.errors import InputError

    for bad in ({"pm_coarse_rounds": -1}, {"pm_fine_rounds": -1}, {"pm_fine_distances": ()},
                {"pm_fine_distances": (0, 1)}, {"method": "faster"}, {"consistency_dilate": -1}):
        with pytest.raises(InputError, match="sweep"):
            SweepConfig(**bad)
