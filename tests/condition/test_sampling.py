"""Point selection (filter, cap, exact-size FPS), clip windows and image fitting, against references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hoicap.condition.frames import Fit, windows
from hoicap.condition.sampling import cap, farthest_points, resolve_cutoff, select_frame
from hoicap.errors import InputError
from hoicap.geometry import project_points


def _naive_fps(p: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    idx, d = [start], ((p - p[start]) ** 2).sum(1)
    for _ in range(n - 1):
        j = int(np.argmax(d))
        idx.append(j)
        d = np.minimum(d, ((p - p[j]) ** 2).sum(1))
    return np.array(idx)


def _cover(p: np.ndarray, idx: np.ndarray) -> float:
    """Covering radius: the largest distance from a point to its nearest sample (what FPS minimises)."""
    return float(cKDTree(p[idx]).query(p)[0].max())


def test_fps_covers_like_exact_fps_and_far_better_than_random():
    rng = np.random.default_rng(3)
    p = rng.random((20_000, 3))
    idx = farthest_points(p, 1000, height=7, start=5)
    assert len(idx) == 1000 and len(np.unique(idx)) == 1000
    exact, rand = _cover(p, _naive_fps(p, 1000, 5)), _cover(p, rng.choice(len(p), 1000, replace=False))
    assert _cover(p, idx) <= 1.15 * exact
    assert _cover(p, idx) < 0.7 * rand
    assert np.array_equal(idx, farthest_points(p, 1000, height=7, start=5))  # deterministic


def _frame(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    xyz = rng.normal(size=(n, 3))
    colors = rng.integers(0, 255, (n, 3), dtype=np.uint8)
    labels = rng.integers(0, 4, n).astype(np.uint8)
    conf = rng.random(n).astype(np.float32)
    return xyz, colors, labels, conf


def test_select_frame_keeps_only_confident_labelled_points_exactly_n():
    rng = np.random.default_rng(0)
    xyz, colors, labels, conf = _frame(60_000, rng)
    s = select_frame(xyz, colors, labels, conf, cutoff=0.5, max_points=50_000, n=8192,
                     rng=np.random.default_rng(1))
    assert s is not None and s.xyz.shape == (8192, 3) and s.n_real == 8192
    # every selected point is one of the input's labelled, confident points, with its own colour and label
    tree = cKDTree(xyz)
    d, j = tree.query(s.xyz)
    assert d.max() == 0
    assert np.all(labels[j] > 0) and np.all(conf[j] >= 0.5)
    assert np.array_equal(colors[j], s.colors) and np.array_equal(labels[j], s.labels)
    assert len(np.unique(j)) == 8192


def test_select_frame_few_points_resamples_with_replacement_and_counts_real():
    rng = np.random.default_rng(0)
    xyz, colors, labels, conf = _frame(3000, rng)
    labels[:] = 1
    conf[:] = 1
    s = select_frame(xyz, colors, labels, conf, cutoff=0.5, max_points=50_000, n=8192,
                     rng=np.random.default_rng(1))
    assert s.xyz.shape == (8192, 3) and s.n_real == 3000
    assert len(np.unique(s.xyz, axis=0)) == 3000


def test_select_frame_none_when_nothing_survives_and_labels_filter():
    rng = np.random.default_rng(0)
    xyz, colors, labels, conf = _frame(1000, rng)
    assert select_frame(xyz, colors, labels, np.zeros_like(conf), cutoff=0.5, max_points=50_000, n=64,
                        rng=rng) is None
    hands = select_frame(xyz, colors, labels, conf, cutoff=0.0, max_points=50_000, n=64, rng=rng,
                         keep_labels={1, 2})
    assert set(np.unique(hands.labels)) <= {1, 2}


def test_cap_is_seeded_subsample_without_replacement():
    a = cap(100_000, 50_000, np.random.default_rng(7))
    b = cap(100_000, 50_000, np.random.default_rng(7))
    c = cap(100_000, 50_000, np.random.default_rng(8))
    assert len(a) == 50_000 and len(np.unique(a)) == 50_000
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert len(cap(10, 50_000, np.random.default_rng(0))) == 10


def test_percentile_cutoff():
    c = [np.linspace(1, 11, 101)]  # e.g. VGGT's 1 + exp(x) scale
    assert resolve_cutoff(c, "percentile", 0.5, 50) == pytest.approx(6.0)
    assert resolve_cutoff(c, "absolute", 0.5, 50) == 0.5
    with pytest.raises(InputError, match="absolute"):
        resolve_cutoff(c, "median", 0.5, 50)


def test_windows_resample_by_timestamps_not_every_nth_frame():
    # 30 fps with jitter and one dropped frame -> a 20 fps grid takes the nearest frame in time
    rng = np.random.default_rng(0)
    ts = (np.arange(120) * 1e9 / 30 + rng.uniform(-2e6, 2e6, 120)).astype(np.int64)
    ts = np.delete(ts, 40)
    ws = windows(ts, 20.0, 49, 20)
    assert [len(w.frames) for w in ws] == [49, 49]
    w = ws[1]
    assert np.all(np.diff(w.timestamps_ns) == pytest.approx(5e7, abs=1))
    for f, t in zip(w.frames, w.timestamps_ns, strict=True):
        assert abs(ts[f] - t) == np.abs(ts - t).min()  # the nearest source frame
    assert w.timestamps_ns[0] - ws[0].timestamps_ns[0] == pytest.approx(20 * 5e7, abs=1)


def test_windows_short_input_gives_one_short_window_and_slow_input_repeats():
    ts = np.arange(10, dtype=np.int64) * 100_000_000  # 10 fps, 0.9 s
    (w,) = windows(ts, 20.0, 49, 49)
    assert len(w.frames) == 19 and w.repeated == 9
    with pytest.raises(InputError):
        windows(ts, 0.0, 49, 49)


@pytest.mark.parametrize("policy", ["crop", "pad"])
@pytest.mark.parametrize("src", [(256, 192), (640, 360), (720, 480)])
def test_fit_keeps_image_and_intrinsics_consistent(policy, src):
    K = np.array([[300.0, 0, src[0] / 2 - 3], [0, 310.0, src[1] / 2 + 2], [0, 0, 1]])
    fit = Fit(src, (360, 240), policy)
    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(-0.15, 0.15, (50, 2)), rng.uniform(0.8, 1.2, 50)]
    uv_src, _ = project_points(K, np.eye(4), P)
    uv_dst, _ = project_points(fit.K(K), np.eye(4), P)
    img = np.zeros((src[1], src[0]), np.uint8)
    for (u, v), (u2, v2) in zip(uv_src, uv_dst, strict=True):
        if not (2 <= u < src[0] - 2 and 2 <= v < src[1] - 2 and 2 <= u2 < 358 and 2 <= v2 < 238):
            continue
        img[:] = 0
        img[int(round(v)) - 2:int(round(v)) + 3, int(round(u)) - 2:int(round(u)) + 3] = 255
        out = fit.image(img).astype(float)
        ys, xs = np.nonzero(out > 0)
        cx, cy = (out[ys, xs] * xs).sum() / out[ys, xs].sum(), (out[ys, xs] * ys).sum() / out[ys, xs].sum()
        scale = fit.resized[0] / src[0]
        assert abs(cx - (scale * (round(u) + 0.5) - 0.5 + fit.offset[0])) < 0.35
        assert abs(cx - u2) < scale * 0.5 + 0.35 and abs(cy - v2) < scale * 0.5 + 0.35
    out = fit.image(np.full((src[1], src[0], 3), 200, np.uint8))
    assert out.shape == (240, 360, 3)
    if policy == "crop":
        assert out.min() > 0  # filled, no borders
    elif src[0] / src[1] != 1.5:
        assert out.min() == 0  # borders
