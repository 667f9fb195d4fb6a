"""Camera geometry against OpenCV: back-projection inverts cv2.projectPoints, with and without distortion; pose
composition and inversion that stay on SE(3) (against scipy's rotations)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoicap.geometry import (
    backproject_depth,
    compose,
    invert_pose,
    look_at,
    nearest_rotation,
    project_points,
    rigid,
    rotation_error,
)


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


def _pose(rot: Rotation, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot.as_matrix(), t
    return T


def test_nearest_rotation_is_the_orthogonal_procrustes_solution():
    rng = np.random.default_rng(1)
    R = Rotation.random(20, random_state=2).as_matrix()
    M = R + rng.normal(0, 0.02, R.shape)  # off SO(3) by ~2e-2
    P = nearest_rotation(M)
    np.testing.assert_allclose(P @ P.transpose(0, 2, 1), np.broadcast_to(np.eye(3), P.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(P), 1.0, atol=1e-12)
    # reference: scipy's orthogonal Procrustes (the rotation maximising trace(P^T M), i.e. nearest in Frobenius)
    from scipy.linalg import orthogonal_procrustes

    for m, p in zip(M, P, strict=True):
        q, _ = orthogonal_procrustes(np.eye(3), m)
        np.testing.assert_allclose(p, q, atol=1e-12)
    np.testing.assert_allclose(nearest_rotation(R), R, atol=1e-12)  # a rotation is its own projection
    assert np.isnan(nearest_rotation(np.full((3, 3), np.nan))).all()  # an unposed frame stays unposed


def test_inverse_of_a_slightly_non_orthonormal_pose_is_exact_for_its_rigid_projection():
    T = _pose(Rotation.from_rotvec([0.3, -0.2, 0.5]), [0.4, -0.1, 1.2])
    T[:3, :3] *= 1 + 1e-4  # what float32 round-off and chained products leave
    Ti = invert_pose(T)
    assert rotation_error(Ti) < 1e-12
    np.testing.assert_allclose(Ti @ rigid(T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(rigid(T)[:3, 3], T[:3, 3])


def _keyframe_chain(steps: int, step: np.ndarray, mul, inv) -> np.ndarray:
    """The odometry's frame-to-keyframe pattern: each new pose is ``keyframe @ (keyframe^-1 @ previous @ step)``,
    a new keyframe every 10 frames."""
    pose = keyframe = np.eye(4)
    for i in range(steps):
        pose = mul(keyframe, inv(keyframe), pose, step)
        if i % 10 == 0:
            keyframe = pose
    return pose


def test_a_long_chain_of_compositions_stays_orthonormal():
    """With transposes for inverses and plain products, a step off SO(3) by float32 round-off (5e-8) grows
    past the scan's 1e-3 check within 50 steps (the 7-Scenes scan failed at 3e-2); composed and inverted by
    hoicap.geometry a 2,000-step chain stays on SO(3) to 1e-9 and equals the exact product."""
    step = _pose(Rotation.from_rotvec([0.01, 0.02, -0.015]), [0.01, 0.0, 0.005]).astype(np.float32).astype(float)
    assert rotation_error(step) > 1e-9  # the input is off SO(3) beyond the tolerance asked of the output

    def transpose_inverse(T):
        out = np.eye(4)
        out[:3, :3] = T[:3, :3].T
        out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        return out

    naive = _keyframe_chain(50, step, lambda *Ts: Ts[0] @ Ts[1] @ Ts[2] @ Ts[3], transpose_inverse)
    assert rotation_error(naive) > 1e-3  # the failure mode, reproduced
    pose = _keyframe_chain(2000, step, compose, invert_pose)
    assert rotation_error(pose) < 1e-9
    # still the product: 2000 steps of one rotation about one axis
    np.testing.assert_allclose(pose, np.linalg.matrix_power(rigid(step), 2000), atol=1e-8)
