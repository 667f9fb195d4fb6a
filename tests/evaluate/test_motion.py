"""The motion measures of the generator bench (hoicap.evaluate.metrics.motion) on hand-built inputs."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.evaluate.metrics import motion


def test_hand_centroids_from_points_skip_objects_and_off_image_points() -> None:
    # frame 0: a hand point at pixel centre (2, 1) of 8x4 and an object point; frame 1: the hand off the image
    uv = np.array([[[2.5 / 8, 1.5 / 4], [0.9, 0.9]], [[1.2, 0.5], [0.1, 0.1]]])
    labels = np.array([[2, 3], [1, 3]])
    c = motion.hand_centroids_from_points(uv, labels, (8, 4))
    assert np.allclose(c[0], (2.0, 1.0)) and np.isnan(c[1]).all()


def test_mask_centroids_average_both_hands() -> None:
    m = np.zeros((2, 4, 6), np.uint8)
    m[0, 1, 1] = 1
    m[0, 3, 5] = 2
    m[0, 0, 0] = 3  # an object: not a hand
    c = motion.mask_centroids(m)
    assert np.allclose(c[0], (3.0, 2.0)) and np.isnan(c[1]).all()


def test_distances_and_the_fraction_of_frames_closer() -> None:
    tracked = np.array([[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan], [5.0, 0.0]])
    to = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0], [4.0, 0.0]])
    away = np.array([[2.0, 0.0], [0.0, 0.0], [0.0, 0.0], [np.nan, np.nan]])
    d_to, d_away, closer = motion.distances_to(tracked, to, away)
    assert np.allclose(d_to[[0, 1, 3]], (0, 2, 1)) and np.isnan(d_to[2])
    assert closer == 0.5  # frames 0 and 1 have both distances; frame 0 is closer to `to`
    assert np.isnan(motion.distances_to(tracked[2:3], to[2:3], away[2:3])[2])


def test_hand_motion_and_nanstat() -> None:
    c = np.array([[1.0, 1.0], [4.0, 5.0], [np.nan, np.nan], [1.0, 1.0]])
    assert motion.hand_motion(c, slice(1, None)) == pytest.approx(2.5)  # (5 + 0) / 2 over the finite frames
    assert np.isnan(motion.nanstat(np.nanmean, np.full(3, np.nan)))
    assert motion.nanstat(np.nanmedian, np.array([1.0, 3.0])) == 2


def test_change_proxy_and_energy() -> None:
    video = np.zeros((2, 6, 6, 3), np.uint8)
    video[1, 2:4, 3:5] = 200  # four pixels change in frame 1
    c = motion.change_centroids(video)
    assert np.isnan(c[0]).all() and np.allclose(c[1], (3.5, 2.5))
    inside = np.zeros((2, 6, 6), bool)
    inside[:, 2:4, 3:4] = True  # two changed pixels per frame 1
    outside = np.zeros_like(inside)
    assert motion.change_energy(video, inside, outside) == pytest.approx(np.sqrt(3) * 200 / 2)  # frame 0 unchanged
    assert np.isnan(motion.change_energy(video, inside, inside))


def test_frame_scores_masked_psnr_is_over_the_mask_alone() -> None:
    from skimage.metrics import peak_signal_noise_ratio

    rng = np.random.default_rng(0)
    gt = rng.integers(0, 256, (2, 16, 16, 3), dtype=np.uint8)
    pred = gt.copy()
    pred[:, :8] = np.clip(gt[:, :8].astype(int) + 10, 0, 255).astype(np.uint8)  # the top half is off
    mask = np.zeros((2, 16, 16), np.uint8)
    mask[:, 8:] = 1  # the bottom half: exact
    s = motion.frame_scores(pred, gt, mask)
    assert s["psnr"] == pytest.approx(np.mean([peak_signal_noise_ratio(g, p, data_range=255)
                                               for g, p in zip(gt, pred, strict=True)]), abs=1e-6)
    assert s["psnr_masked"] == 100.0  # identical inside the mask (capped)
    assert 0 < s["ssim"] < 1
    assert np.isnan(motion.frame_scores(pred, gt, np.zeros_like(mask))["psnr_masked"])
