"""DaS-style tracking video renderer against hand-computed ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.condition.tracking import tracking_frames
from hoicap.errors import InputError
from hoicap.geometry import look_at, project_points

W, H = 80, 60
K = np.array([[70.0, 0, 39.5], [0, 70.0, 29.5], [0, 0, 1]])
EYE = np.eye(4)


def _pixel(xyz: np.ndarray, pose: np.ndarray = EYE) -> tuple[int, int, float]:
    uv, z = project_points(K, pose, np.asarray(xyz, float)[None])
    return int(np.rint(uv[0, 0])), int(np.rint(uv[0, 1])), float(z[0])


def test_single_point_lands_at_its_pixel_with_its_first_frame_colour() -> None:
    p = np.array([0.2, -0.1, 2.0])
    out = tracking_frames(p[None, None], np.ones((1, 1), np.uint8), K, EYE[None], (W, H), point_radius_px=0)
    assert out.shape == (1, H, W, 3) and out.dtype == np.uint8
    u, v, _ = _pixel(p)
    uv, _ = project_points(K, EYE, p[None])
    # one point: its inverse depth is both the clip's nearest and farthest -> blue 1
    expected = np.rint(np.array([uv[0, 0] / W, uv[0, 1] / H, 1.0]) * 255).astype(np.uint8)
    np.testing.assert_array_equal(out[0, v, u], expected)
    lit = np.argwhere(out[0].any(axis=2))
    np.testing.assert_array_equal(lit, [[v, u]])


def test_splat_is_a_disc_of_the_radius() -> None:
    p = np.array([0.0, 0.0, 1.0])  # projects to (39.5, 29.5) -> rounds to (40, 30) (numpy rounds half to even)
    out = tracking_frames(p[None, None], np.ones((1, 1), np.uint8), K, EYE[None], (W, H), point_radius_px=2)
    u, v, _ = _pixel(p)
    yy, xx = np.mgrid[:H, :W]
    disc = (xx - u) ** 2 + (yy - v) ** 2 <= 4
    np.testing.assert_array_equal(out[0].any(axis=2), disc)
    assert disc.sum() == 13


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_nearer_point_wins_whatever_the_order(order: tuple[int, int]) -> None:
    near, far = np.array([0.1, 0.05, 1.0]), np.array([0.2, 0.1, 2.0])  # same ray: same pixel
    pts = np.stack([near, far])[list(order)][None]
    out = tracking_frames(pts, np.ones((1, 2), np.uint8), K, EYE[None], (W, H), point_radius_px=1)
    u, v, _ = _pixel(near)
    assert _pixel(far)[:2] == (u, v)
    # near: blue 255 (the clip's largest 1/z); far: blue 0 (its smallest)
    assert out[0, v, u, 2] == 255
    np.testing.assert_array_equal(out[0][out[0].any(axis=2)][:, 2], 255)


def test_colour_comes_from_the_first_frame_camera_position_from_its_own() -> None:
    p = np.array([0.05, 0.02, 0.0])
    poses = np.stack([look_at([0, 0, -2.0], [0, 0, 0]), look_at([0.6, 0.1, -1.9], [0, 0, 0])])
    pts = np.stack([p, p])[:, None]  # the same world point in both frames
    out = tracking_frames(pts, np.ones((2, 1), np.uint8), K, poses, (W, H), point_radius_px=0)
    uv0, _ = project_points(K, poses[0], p[None])
    colour = np.rint(np.array([uv0[0, 0] / W, uv0[0, 1] / H, 1.0]) * 255).astype(np.uint8)
    for t in range(2):
        u, v, _ = _pixel(p, poses[t])
        np.testing.assert_array_equal(out[t, v, u], colour)
        assert out[t].any(axis=2).sum() == 1
    assert _pixel(p, poses[0])[:2] != _pixel(p, poses[1])[:2]


def test_label_zero_is_skipped_and_sets_no_depth_range() -> None:
    pts = np.array([[[0.0, 0.0, 1.0], [0.1, 0.1, 3.0], [0.05, 0.05, 0.5]]])
    labels = np.array([[2, 3, 0]], np.uint8)  # the nearest point is padding
    out = tracking_frames(pts, labels, K, EYE[None], (W, H), point_radius_px=0)
    assert out[0].any(axis=2).sum() == 2
    u, v, _ = _pixel(pts[0, 2])
    assert not out[0, v, u].any()
    u, v, _ = _pixel(pts[0, 0])
    assert out[0, v, u, 2] == 255  # the nearest REAL point has blue 1


def test_random_cloud_lights_exactly_the_projected_pixels() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1, -1, 1], [1, 1, 4], (3, 500, 3))
    poses = np.stack([look_at([0.2 * t, 0, -0.5], [0, 0, 2.5]) for t in range(3)])
    labels = rng.integers(1, 4, (3, 500)).astype(np.uint8)
    out = tracking_frames(pts, labels, K, poses, (W, H), point_radius_px=0)
    for t in range(3):
        uv, z = project_points(K, poses[t], pts[t])
        u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        expected = np.zeros((H, W), bool)
        expected[v[ok], u[ok]] = True
        lit = out[t].any(axis=2)
        # a lit pixel whose colour happens to be (0, 0, 0) is impossible: red = u/W > 0 inside the image
        np.testing.assert_array_equal(lit, expected)


def test_bad_input_is_one_clear_error() -> None:
    with pytest.raises(InputError, match="points_world"):
        tracking_frames(np.zeros((2, 3)), np.ones((2, 3)), K, EYE[None], (W, H))
    with pytest.raises(InputError, match="labels"):
        tracking_frames(np.zeros((1, 3, 3)), np.ones((1, 2)), K, EYE[None], (W, H))
    with pytest.raises(InputError, match="cam_from_world"):
        tracking_frames(np.zeros((2, 3, 3)), np.ones((2, 3)), K, EYE[None], (W, H))
