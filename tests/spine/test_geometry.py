"""Camera geometry against OpenCV: back-projection inverts cv2.projectPoints, with and without distortion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hoicap.geometry import backproject_depth, invert_pose, look_at, project_points


@pytest.mark.parametrize("dist", [None, [-0.12, 0.03, 0.001, -0.0008, 0.0]])
def test_backprojection_inverts_opencv_projection(dist):
    K = np.array([[200.0, 0, 79.5], [0, 205.0, 61.0], [0, 0, 1]])
    depth = np.random.default_rng(0).uniform(0.4, 1.2, (120, 160))
    pts = backproject_depth(depth, K, dist).reshape(-1, 3)
    np.testing.assert_allclose(pts[:, 2], depth.ravel())
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, None if dist is None else np.array(dist))
    v, u = np.mgrid[0:120, 0:160]
    np.testing.assert_allclose(uv.reshape(-1, 2), np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)


def test_pose_helpers():
    T = look_at([0.5, -0.4, 0.6], [0, 0, 0])
    np.testing.assert_allclose(invert_pose(T) @ T, np.eye(4), atol=1e-12)
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    uv, z = project_points(K, T, np.zeros((1, 3)))
    np.testing.assert_allclose(uv, [[50, 40]], atol=1e-9)  # the target lands on the principal point
    assert z[0] == pytest.approx(np.linalg.norm([0.5, -0.4, 0.6]))
