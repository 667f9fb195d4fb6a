import numpy as np
import pytest
from scipy import linalg

from hoicap.errors import InputError
from hoicap.evaluate.metrics.frechet import FeatureStats, frechet_distance, frechet_from_stats


def _scipy_fd(mu1, s1, mu2, s2):
    """pytorch-fid's formula with scipy.linalg.sqrtm."""
    covmean = np.real(linalg.sqrtm(s1.dot(s2)))
    d = mu1 - mu2
    return d.dot(d) + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean)


def _random_cov(rng, d, n):
    x = rng.normal(size=(n, d)) @ rng.normal(size=(d, d))
    return np.cov(x, rowvar=False)


@pytest.mark.parametrize("d", [2, 16, 64])
def test_matches_scipy_sqrtm(d):
    rng = np.random.default_rng(d)
    mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
    s1, s2 = _random_cov(rng, d, 4 * d), _random_cov(rng, d, 4 * d)
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(_scipy_fd(mu1, s1, mu2, s2), rel=1e-7)


def test_closed_form_gaussians():
    # diagonal covariances: d^2 = |mu1 - mu2|^2 + sum (sqrt(a) - sqrt(b))^2
    a, b = np.array([1.0, 4.0, 9.0]), np.array([4.0, 1.0, 0.25])
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([3.0, 1.0, -2.0])
    expected = 9 + 16 + (1 - 2) ** 2 + (2 - 1) ** 2 + (3 - 0.5) ** 2
    assert frechet_distance(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(expected, rel=1e-12)
    # commuting covariances (common rotation) give the same closed form
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    assert frechet_distance(q @ mu1, q @ np.diag(a) @ q.T, q @ mu2, q @ np.diag(b) @ q.T) == pytest.approx(expected)
    # 1-D: (m1 - m2)^2 + (s1 - s2)^2
    assert frechet_distance(np.array([1.0]), np.array([[4.0]]), np.array([0.0]), np.array([[1.0]])) == \
        pytest.approx(1 + 1)


def test_identical_sets_give_zero_even_when_singular():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(10, 50))  # fewer samples than dimensions: covariance is rank 9
    s = FeatureStats()
    s.update(f)
    t = FeatureStats()
    t.update(f[:4])
    t.update(f[4:])
    assert frechet_from_stats(s, t) == pytest.approx(0.0, abs=1e-8)


def test_streaming_stats_match_numpy():
    rng = np.random.default_rng(2)
    f = rng.normal(3.0, 2.0, size=(500, 8))
    s = FeatureStats()
    for k in range(0, 500, 37):
        s.update(f[k:k + 37])
    mu, sigma = s.compute()
    np.testing.assert_allclose(mu, f.mean(0), rtol=1e-12)
    np.testing.assert_allclose(sigma, np.cov(f, rowvar=False), rtol=1e-9, atol=1e-12)


def test_errors():
    s = FeatureStats()
    with pytest.raises(InputError, match="at least 2"):
        s.compute()
    s.update(np.zeros((2, 3)))
    with pytest.raises(InputError, match="dimension changed"):
        s.update(np.zeros((2, 4)))
    with pytest.raises(InputError, match="NaN"):
        s.update(np.full((2, 3), np.nan))
    with pytest.raises(InputError, match="needs mu"):
        frechet_distance(np.zeros(3), np.eye(2), np.zeros(3), np.eye(3))
