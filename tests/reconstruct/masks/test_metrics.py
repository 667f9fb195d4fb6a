"""DAVIS J and F against hand-computed cases and a brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.reconstruct.masks.metrics import boundary, boundary_f, label_scores, region_similarity, summarize


def _square(shape: tuple[int, int], y0: int, x0: int, size: int) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[y0:y0 + size, x0:x0 + size] = True
    return m


def test_j_hand_computed() -> None:
    a = _square((20, 20), 0, 0, 4)  # 16 px
    b = _square((20, 20), 0, 2, 4)  # overlap 4x2 = 8, union 24
    assert region_similarity(a, b) == pytest.approx(8 / 24)
    assert region_similarity(a, a) == 1.0
    assert region_similarity(a, _square((20, 20), 10, 10, 4)) == 0.0
    assert region_similarity(np.zeros((5, 5)), np.zeros((5, 5))) == 1.0


def test_boundary_of_a_square() -> None:
    b = boundary(_square((10, 10), 2, 2, 4))
    assert b.sum() == 12  # 4x4 square: 16 pixels minus the 2x2 interior
    assert not b[3:5, 3:5].any()


def test_f_tolerance() -> None:
    # 100x100 image: diagonal 141.4, tolerance ceil(0.008 * 141.4) = 2 px
    a = _square((100, 100), 20, 20, 30)
    assert boundary_f(a, a) == 1.0
    assert boundary_f(a, np.roll(a, 2, axis=1)) == 1.0  # within 2 px
    shifted = np.roll(a, 10, axis=1)
    # brute force: boundary pixels of one within distance 2 (disc) of the other's boundary
    bp, bg = boundary(a), boundary(shifted)
    pa, pg = np.argwhere(bp), np.argwhere(bg)
    d = np.sqrt(((pa[:, None, :] - pg[None, :, :]) ** 2).sum(-1))
    precision = (d.min(1) <= 2).mean()
    recall = (d.min(0) <= 2).mean()
    expected = 2 * precision * recall / (precision + recall)
    assert boundary_f(a, shifted) == pytest.approx(expected, abs=1e-9)
    assert 0.0 < expected < 1.0


def test_f_empty_cases_and_shapes() -> None:
    a = _square((10, 10), 2, 2, 4)
    z = np.zeros((10, 10), bool)
    assert boundary_f(z, z) == 1.0
    assert boundary_f(a, z) == 0.0 and boundary_f(z, a) == 0.0
    with pytest.raises(ValueError, match="same shape"):
        region_similarity(a, np.zeros((10, 11)))


def test_label_scores_and_summary() -> None:
    gt = np.zeros((20, 20), np.uint8)
    gt[0:4, 0:4] = 1
    gt[10:14, 10:14] = 3
    pred = gt.copy()
    pred[10:14, 10:12] = 0  # half of object 3 missing
    s = label_scores(pred, gt, [1, 3])
    assert s[1] == (1.0, 1.0)
    assert s[3][0] == pytest.approx(0.5)
    summary = summarize([s, {1: (0.0, 0.0)}])
    assert summary[1] == {"J": 0.5, "F": 0.5, "frames": 2}
    assert summary[3]["frames"] == 1
