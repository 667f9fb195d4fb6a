"""The points stage's statistical outlier removal on the pixel grid: the same points as Open3D's
``remove_statistical_outlier`` per label (the path before), on sensor depth with spikes and holes."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.formats.session import Session
from hoicap.geometry import pixel_rays
from hoicap.reconstruct.config import PointsConfig
from hoicap.reconstruct.points import frame_points, remove_outliers, remove_outliers_grid

from .helpers import synthetic


def _frame(spikes: int = 0):
    s = Session.read(synthetic(scene="pour", cameras=1, frames=8, width=160, height=120, depth=True, seed=1))
    cam = s.camera("cam0")
    d, c, lab = s.depth("cam0", 0).copy(), s.confidence("cam0", 0), s.gt.masks("cam0", 0)
    rng = np.random.default_rng(0)
    idx = rng.choice(np.flatnonzero(np.isfinite(d)), spikes, replace=False)
    d.flat[idx] *= rng.uniform(0.7, 1.3, spikes)  # flying pixels: far from their neighbours
    return s.rgb("cam0", 0), d.astype(np.float32), c, lab, cam.intrinsics


def _points(d, c, lab, K):
    ok = np.isfinite(d) & (d > 0) & (c >= 0.5)
    H, W = d.shape
    z = d[ok].astype(np.float64)
    pc = np.concatenate([pixel_rays(K, (W, H))[ok] * z[:, None], z[:, None]], 1)
    return pc, np.argwhere(ok), lab[ok].astype(np.uint8), (W, H)


def _open3d(pc, labels, k, std):
    keep = np.ones(len(pc), bool)
    for v in np.unique(labels):
        sel = np.flatnonzero(labels == v)
        keep[sel] = remove_outliers(pc[sel], k, std)
    return keep


@pytest.mark.parametrize("radius", [2, 1])  # radius 1: 8 candidates < 15 neighbours, every point by KD-tree
def test_grid_outlier_removal_keeps_the_same_points_as_open3d(radius):
    _, d, c, lab, K = _frame(spikes=100)
    pc, pix, labels, size = _points(d, c, lab, K)
    ref = _open3d(pc, labels, 16, 2.0)
    got = remove_outliers_grid(pc, pix, labels, K, size, 16, 2.0, radius=radius)
    assert (~ref).sum() > 50  # the spikes (and depth edges) are removed
    assert np.array_equal(got, ref)


def test_grid_outlier_removal_other_settings_and_tiny_labels():
    _, d, c, lab, K = _frame(spikes=50)
    pc, pix, labels, size = _points(d, c, lab, K)
    labels = labels.copy()
    labels[:5] = 9  # a label with fewer points than neighbours: kept, as Open3D's path keeps it
    for k, std in ((8, 1.0), (30, 3.0)):
        assert np.array_equal(remove_outliers_grid(pc, pix, labels, K, size, k, std), _open3d(pc, labels, k, std))
    assert remove_outliers_grid(pc, pix, labels, K, size, 0, 2.0).all()


def test_frame_points_keeps_the_open3d_paths_points():
    rgb, d, c, lab, K = _frame(spikes=60)
    cfg = PointsConfig(max_points=10**6)
    cloud, info = frame_points(rgb, d, c, lab, K, np.eye(4), cfg)
    pc, _, labels, _ = _points(d, c, lab, K)
    keep = _open3d(pc, labels, cfg.outlier_neighbors, cfg.outlier_std)
    assert info["outliers_removed"] == int((~keep).sum())
    assert np.allclose(cloud.xyz, pc[keep].astype(np.float32))
    assert np.array_equal(cloud.labels, labels[keep])
