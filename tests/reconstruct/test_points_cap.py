"""The points stage's cap: the background sampled to its share before cleaning, labelled points untouched."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.reconstruct import points as P
from hoicap.reconstruct.config import PointsConfig


def _frame(rng: np.random.Generator, W: int = 320, H: int = 240, flying: int = 200):
    """A table at 1 m (background) with a box-shaped 'hand' at 0.6 m (label 1) and flying pixels at 3-5 m."""
    depth = np.full((H, W), 1.0) + 0.002 * rng.standard_normal((H, W))
    labels = np.zeros((H, W), np.uint8)
    labels[80:160, 100:200] = 1
    depth[labels == 1] = 0.6 + 0.002 * rng.standard_normal(int((labels == 1).sum()))
    fy, fx = rng.integers(0, H, flying), rng.integers(0, W, flying)
    keep_bg = labels[fy, fx] == 0
    depth[fy[keep_bg], fx[keep_bg]] = rng.uniform(3, 5, int(keep_bg.sum()))
    K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    return rgb, depth.astype(np.float32), np.ones((H, W), np.float32), labels, K, (fy[keep_bg], fx[keep_bg])


@pytest.mark.parametrize("cap", [20_000, 12_000])
def test_background_is_sampled_to_its_share_and_cleaned(cap, monkeypatch):
    rng = np.random.default_rng(0)
    rgb, depth, conf, labels, K, flying = _frame(rng)
    cfg = PointsConfig(max_points=cap)
    n_hand = int((labels == 1).sum())
    cloud, info = P.frame_points(rgb, depth, conf, labels, K, np.eye(4), cfg, rng=np.random.default_rng(1))
    assert len(cloud.xyz) <= cap
    # the labelled pixels survive but for the outlier removal's few per cent (the cap keeps them first)
    hand = cloud.labels == 1
    assert hand.sum() >= 0.9 * n_hand
    assert len(cloud.xyz) == cap  # the background fills the rest of the cap
    # no flying pixel (depth > 2 m) is left: sampled away or removed as an outlier
    assert (cloud.xyz[:, 2] < 2.0).all()
    # the old path (the whole background cleaned, then capped) keeps the same labelled points
    monkeypatch.setattr(P, "BACKGROUND_MARGIN", float("inf"))
    old, _ = P.frame_points(rgb, depth, conf, labels, K, np.eye(4), cfg, rng=np.random.default_rng(1))
    assert np.array_equal(np.sort(old.xyz[old.labels == 1], axis=0), np.sort(cloud.xyz[hand], axis=0))
    assert info["capped"] > 0 and abs(len(old.xyz) - len(cloud.xyz)) <= 0.05 * cap


def test_under_the_cap_nothing_is_sampled():
    rng = np.random.default_rng(2)
    rgb, depth, conf, labels, K, flying = _frame(rng, 160, 120, flying=40)
    cloud, info = P.frame_points(rgb, depth, conf, labels, K, np.eye(4), PointsConfig(), rng=rng)
    assert "capped" not in info
    assert len(cloud.xyz) + info["outliers_removed"] == info["valid_pixels"]
    assert (cloud.xyz[:, 2] < 2.0).all()  # the flying pixels are removed by the outlier removal itself
