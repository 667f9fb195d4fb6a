"""Ground truth of synthetic captures is self-consistent (checked against the GT files, not past output)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

import hoicap
from hoicap.geometry import invert_pose

SMALL = {"frames": 3, "size": "160x120", "depth": True, "seed": 3, "gt_points": 4000}


def _rays(K: np.ndarray, dist: np.ndarray, w: int, h: int) -> np.ndarray:
    """Camera-frame rays with z = 1 through every pixel [H, W, 3] (distortion undone)."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], -1)[:, None]
    if len(dist):
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        xy = cv2.undistortPoints(pts, K, dist, R=None, P=None, criteria=crit)[:, 0]
    else:
        xy = (pts[:, 0] - K[:2, 2]) / np.diag(K)[:2]
    return np.concatenate([xy, np.ones((len(xy), 1))], 1).reshape(h, w, 3)


def _backproject_errors(session) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Point-to-plane and point-to-point distances (m) of GT depth pixels inside masks to the GT points."""
    gt = session.gt
    plane, point = [], []
    for cam in gt.camera_names:
        c = gt.doc.cameras[cam]
        rays = _rays(gt.K(cam), gt.dist(cam), c.width, c.height)
        for f in range(gt.num_frames):
            xyz, labels = gt.points(f)
            normals = gt.normals(f)
            depth, mask = gt.depth(cam, f), gt.masks(cam, f)
            inner = cv2.erode((mask > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            sel = inner & np.isfinite(depth)
            pc = rays[sel] * depth[sel][:, None]
            pw = pc @ invert_pose(gt.cam_from_world(cam)[f])[:3, :3].T + invert_pose(gt.cam_from_world(cam)[f])[:3, 3]
            for lab in np.unique(mask[sel]):
                m = mask[sel] == lab
                tree = cKDTree(xyz[labels == lab])
                d, j = tree.query(pw[m])
                q, n = xyz[labels == lab][j], normals[labels == lab][j]
                plane.append(np.abs(np.sum((pw[m] - q) * n, axis=1)))
                point.append(d)
    return np.concatenate(plane), np.concatenate(point)


@pytest.mark.parametrize("distortion", ["none", "mild"])
def test_gt_depth_backprojects_onto_gt_surface_points(synthetic_session, distortion):
    s = hoicap.load(synthetic_session("lift", cameras=2, distortion=distortion, **SMALL))
    plane, point = _backproject_errors(s)
    assert len(plane) > 500
    assert np.median(plane) < 0.001  # the bound: median under 1 mm
    assert np.percentile(plane, 90) < 0.003
    assert np.median(point) < 0.004  # nearest sample within the sampling spacing


def test_masks_are_projections_of_the_labelled_instances(synthetic_session):
    s = hoicap.load(synthetic_session("handover", cameras=2, distortion="mild", **SMALL))
    gt = s.gt
    agree, total = 0, 0
    for cam in gt.camera_names:
        for f in range(gt.num_frames):
            xyz, labels = gt.points(f)
            pc = xyz @ gt.cam_from_world(cam)[f][:3, :3].T + gt.cam_from_world(cam)[f][:3, 3]
            uv, _ = cv2.projectPoints(pc.astype(np.float64), np.zeros(3), np.zeros(3), gt.K(cam), gt.dist(cam))
            px = np.rint(uv[:, 0]).astype(int)
            mask, depth = gt.masks(cam, f), gt.depth(cam, f)
            h, w = mask.shape
            inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h) & (pc[:, 2] > 0)
            px, lab, z = px[inside], labels[inside], pc[inside, 2]
            visible = np.abs(depth[px[:, 1], px[:, 0]] - z) < 0.002  # the point is the surface seen there
            agree += int(np.sum(mask[px[visible, 1], px[visible, 0]] == lab[visible]))
            total += int(visible.sum())
            assert set(np.unique(mask)) - {0} <= set(gt.label_names)
    assert total > 1000
    assert agree / total > 0.97


def test_joints_2d_are_projections_of_the_3d_joints_and_lie_on_the_hand(synthetic_session):
    s = hoicap.load(synthetic_session("bimanual", cameras=2, distortion="mild", **SMALL))
    gt = s.gt
    on_hand, seen = 0, 0
    for cam in gt.camera_names:
        for f in range(gt.num_frames):
            J, J2 = gt.hand_joints(f), gt.joints_2d(cam, f)
            assert np.isfinite(J).all()  # both hands in this preset
            T = gt.cam_from_world(cam)[f]
            for h in range(2):
                pc = J[h] @ T[:3, :3].T + T[:3, 3]
                uv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), gt.K(cam), gt.dist(cam))
                np.testing.assert_allclose(J2[h], uv[:, 0], atol=1e-6)
                px = np.rint(J2[h]).astype(int)
                mask, depth = gt.masks(cam, f), gt.depth(cam, f)
                ok = (px[:, 0] >= 0) & (px[:, 0] < mask.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < mask.shape[0])
                d = depth[px[ok, 1], px[ok, 0]]
                front = (d < pc[ok, 2]) & (d > pc[ok, 2] - 0.025)  # the surface seen is just in front of the joint
                on_hand += int(np.sum(mask[px[ok, 1], px[ok, 0]][front] == h + 1))
                seen += int(front.sum())
    assert seen > 20
    assert on_hand / seen > 0.9


def test_rig_extrinsics_intrinsics_and_timestamps_match_gt(synthetic_session):
    s = hoicap.load(synthetic_session("pour", cameras=3, distortion="mild", fps=15, **SMALL))
    gt = s.gt
    ref = gt.cam_from_world("cam0")
    for cam in s.cameras:
        T = gt.cam_from_world(cam.name)
        np.testing.assert_allclose(T, np.repeat(T[:1], len(T), 0), atol=0)  # static rig
        np.testing.assert_allclose(cam.rig_pose, T[0] @ invert_pose(ref[0]), atol=1e-9)
        np.testing.assert_allclose(cam.intrinsics, gt.K(cam.name))
        np.testing.assert_allclose(cam.dist, gt.dist(cam.name))
        np.testing.assert_array_equal(s.timestamps_ns(cam.name), gt.timestamps_ns)
    np.testing.assert_array_equal(gt.timestamps_ns, np.rint(np.arange(3) * 1e9 / 15).astype(np.int64))
    assert s.doc.source["kind"] == "synthetic" and s.doc.source["seed"] == 3
    assert s.take.task and s.take.objects == [gt.label_names[k] for k in sorted(gt.label_names) if k >= 3]


def test_object_points_move_rigidly_with_the_object_poses(synthetic_session):
    s = hoicap.load(synthetic_session("lift", frames=6, size="96x72", seed=1, gt_points=300))
    gt = s.gt
    for k, obj in enumerate(gt.doc.objects):
        pts = []
        for f in (0, 5):
            xyz, labels = gt.points(f)
            T = gt.object_poses(f)[k]
            pts.append((xyz[labels == obj["label"]] - T[:3, 3]) @ T[:3, :3])  # back into the object frame
        np.testing.assert_allclose(pts[0], pts[1], atol=2e-5)


def test_sensor_depth_noise_and_confidence_follow_the_model(synthetic_session):
    from hoicap.capture.synthetic.sensor import noise_sigma

    s = hoicap.load(synthetic_session("pour", frames=2, size="160x120", depth=True, seed=5, gt_points=100))
    gt = s.gt
    d, c, t = s.depth("cam0", 1), s.confidence("cam0", 1), gt.depth("cam0", 1)
    assert np.nanmin(c) >= 0 and np.nanmax(c) <= 1
    assert np.all(c[~np.isfinite(d)] == 0)  # holes have confidence 0
    near = np.isfinite(d) & (t > 0.65) & (t < 0.75)
    err = (d - t)[near]
    assert 0.001 < np.std(err) < 0.003  # about 2 mm at 0.7 m (plus 1 mm quantisation)
    assert abs(np.mean(err)) < 0.0005
    # holes at depth discontinuities: pixels whose GT depth jumps by > 5 cm to a neighbour have no depth
    tz = np.nan_to_num(t)
    jump = np.zeros_like(tz, bool)
    jump[:, 1:] |= np.abs(np.diff(tz, axis=1)) > 0.05
    jump[:, :-1] |= np.abs(np.diff(tz, axis=1)) > 0.05
    assert jump.sum() > 10 and np.all(~np.isfinite(d[jump]))
    # confidence is a decreasing function of the predicted noise: compare pixels far from edges
    far_from_edge = c > 0
    sig = noise_sigma(tz, np.ones_like(tz))
    lo, hi = far_from_edge & (sig < 0.0025), far_from_edge & (sig > 0.005)
    assert c[lo].mean() > c[hi].mean() + 0.1


def test_background_is_textured_enough_for_sift(synthetic_session):
    s = hoicap.load(synthetic_session("lift", frames=1, size="320x240", seed=0, gt_points=50))
    gray = cv2.cvtColor(s.rgb("cam0", 0), cv2.COLOR_RGB2GRAY)
    background = (s.gt.masks("cam0", 0) == 0).astype(np.uint8)
    kp = cv2.SIFT_create().detect(gray, background)
    assert len(kp) > 300


def test_charuco_board_is_detected_where_the_gt_pose_puts_it(synthetic_session):
    s = hoicap.load(synthetic_session("charuco", frames=3, size="480x360", seed=2, gt_points=50))
    gt = s.gt
    board_info = gt.doc.objects[0]
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board_info["dictionary"]))
    board = cv2.aruco.CharucoBoard(tuple(board_info["squares"]), board_info["square_length_m"],
                                   board_info["marker_length_m"], d)
    det = cv2.aruco.CharucoDetector(board)
    found = 0
    for f in range(3):
        corners, ids, _, _ = det.detectBoard(cv2.cvtColor(s.rgb("cam0", f), cv2.COLOR_RGB2GRAY))
        if ids is None or len(ids) < 6:
            continue
        found += 1
        T = gt.object_poses(f)[0]
        pw = board.getChessboardCorners()[ids.ravel()] @ T[:3, :3].T + T[:3, 3]
        cfw = gt.cam_from_world("cam0")[f]
        uv, _ = cv2.projectPoints(pw @ cfw[:3, :3].T + cfw[:3, 3], np.zeros(3), np.zeros(3), gt.K("cam0"), None)
        assert np.median(np.linalg.norm(uv[:, 0] - corners.reshape(-1, 2), axis=1)) < 0.5
    assert found >= 2
