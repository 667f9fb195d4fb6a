"""The 2D condition maps: normals against a plane's known normal and a whole-frame reference, their colours,
segmentation fitted before or after colouring."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.condition.frames import Fit
from hoicap.condition.maps import normals_from_depth, segmentation_map
from hoicap.geometry import backproject_depth

K = np.array([[120.0, 0, 80], [0, 120.0, 60], [0, 0, 1]])


def _plane_depth(n: np.ndarray, d0: float, size: tuple[int, int] = (160, 120)) -> np.ndarray:
    """Z-depth of the plane n . X = d0 seen by K: z = d0 / (n . ray)."""
    W, H = size
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return d0 / (rays @ n)


def _reference(depth: np.ndarray) -> np.ndarray:
    """The whole-frame computation (central differences, np.cross), as hoicap did before the crop."""
    ok = np.isfinite(depth) & (depth > 0)
    P = backproject_depth(np.where(ok, depth, np.nan), K)
    dx, dy = np.full_like(P, np.nan), np.full_like(P, np.nan)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    n[np.sum(n * P, axis=-1) > 0] *= -1
    return n.astype(np.float32)


@pytest.mark.parametrize("sparse", [False, True])
def test_normals_of_a_tilted_plane_are_its_normal(sparse):
    n_true = np.array([0.2, -0.3, -1.0])
    n_true /= np.linalg.norm(n_true)  # facing the camera
    depth = _plane_depth(n_true, -0.8)
    if sparse:  # a hand-sized patch, as hand-lift gives: the rest has no depth
        keep = np.zeros_like(depth, bool)
        keep[40:70, 100:130] = True
        depth = np.where(keep, depth, np.nan)
    n = normals_from_depth(depth, K)
    inner = np.all(np.isfinite(n), axis=-1)
    assert inner.sum() == ((28 * 28) if sparse else (118 * 158))  # the border pixels have no central difference
    np.testing.assert_allclose(n[inner], np.broadcast_to(n_true, (int(inner.sum()), 3)), atol=1e-6)


def test_normals_on_sparse_depth_match_the_whole_frame_computation():
    rng = np.random.default_rng(0)
    depth = 0.6 + 0.05 * rng.random((120, 160))
    depth[rng.random((120, 160)) < 0.3] = np.nan
    depth[:, :50] = np.nan  # a bounding box away from the image border on the left
    depth[100:] = 0
    got = normals_from_depth(depth, K)
    want = _reference(depth)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-6)
    assert np.isnan(normals_from_depth(np.full((120, 160), np.nan), K)).all()


@pytest.mark.parametrize("policy", ["crop", "pad"])
def test_segmentation_fitted_first_equals_coloured_first(policy):
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 6, (120, 160)).astype(np.uint8)
    fit = Fit((160, 120), (96, 96), policy)
    np.testing.assert_array_equal(segmentation_map(fit.image(labels, nearest=True)),
                                  fit.image(segmentation_map(labels), nearest=True))


def test_normal_map_colours_and_black_where_unknown():
    from hoicap.condition.maps import normal_map

    n = np.full((2, 3, 3), np.nan, np.float32)
    n[0, 0] = (0, 0, -1)  # facing the camera
    n[1, 2] = (1, 0, 0)
    n[0, 1] = (0.5, np.nan, 0.5)  # partly unknown: none
    out = normal_map(n)
    assert out[0, 0].tolist() == [128, 128, 0] and out[1, 2].tolist() == [255, 128, 128]
    assert out[0, 1].tolist() == [0, 0, 0] and out[1, 0].tolist() == [0, 0, 0]
