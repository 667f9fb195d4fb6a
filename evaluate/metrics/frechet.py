"""The Fréchet distance between Gaussians (eqs. 14-16) and a streaming feature-statistics accumulator.

``d^2 = ||mu_1 - mu_2||^2 + Tr(S_1 + S_2 - 2 (S_1 S_2)^{1/2})``. The trace of the matrix square root is
computed as ``sum_i sqrt(lambda_i)`` of the symmetric PSD matrix ``S_1^{1/2} S_2 S_1^{1/2}`` (same eigenvalues
as ``S_1 S_2``), in float64; this agrees with ``scipy.linalg.sqrtm`` (pytorch-fid's route) and avoids its
complex-valued round-off.
"""

from __future__ import annotations

import numpy as np

from hoicap.errors import InputError


def _sym_sqrt(a: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh((a + a.T) / 2)
    return (v * np.sqrt(np.clip(w, 0, None))) @ v.T


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """Squared Fréchet distance of ``N(mu1, sigma1)`` and ``N(mu2, sigma2)``.

    Shape:
        mu: ``[D]``; sigma: ``[D, D]`` symmetric positive semi-definite.
    """
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    s1, s2 = np.asarray(sigma1, np.float64), np.asarray(sigma2, np.float64)
    D = mu1.shape[0]
    if mu1.shape != (D,) or mu2.shape != (D,) or s1.shape != (D, D) or s2.shape != (D, D):
        raise InputError(f"Fréchet distance needs mu [D] and sigma [D, D]; got {mu1.shape}, {s1.shape}, "
                         f"{mu2.shape}, {s2.shape}")
    r = _sym_sqrt(s1)
    m = r @ s2 @ r
    tr_covmean = float(np.sqrt(np.clip(np.linalg.eigvalsh((m + m.T) / 2), 0, None)).sum())
    diff = mu1 - mu2
    return float(max(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean, 0.0))


class FeatureStats:
    """Running mean and covariance of feature vectors (float64 sums), so feature sets never sit in memory.

    Example:
        >>> s = FeatureStats(); s.update(np.eye(3)); s.count
        3
    """

    def __init__(self) -> None:
        self.count = 0
        self._sum: np.ndarray | None = None
        self._outer: np.ndarray | None = None

    def update(self, feats: np.ndarray) -> None:
        """Add ``feats`` ``[N, D]``."""
        f = np.asarray(feats, np.float64)
        if f.ndim != 2:
            raise InputError(f"features must be [N, D], got {f.shape}")
        if not np.isfinite(f).all():
            raise InputError("features contain NaN or inf; the feature network's input is broken")
        if self._sum is None:
            self._sum = np.zeros(f.shape[1])
            self._outer = np.zeros((f.shape[1], f.shape[1]))
        elif f.shape[1] != self._sum.shape[0]:
            raise InputError(f"feature dimension changed from {self._sum.shape[0]} to {f.shape[1]}")
        self.count += f.shape[0]
        self._sum += f.sum(0)
        self._outer += f.T @ f

    @property
    def dim(self) -> int:
        return 0 if self._sum is None else int(self._sum.shape[0])

    def compute(self) -> tuple[np.ndarray, np.ndarray]:
        """``(mu [D], sigma [D, D])`` with the unbiased (N - 1) covariance, as ``np.cov`` gives."""
        if self._sum is None or self.count < 2:
            raise InputError(f"need at least 2 feature vectors for a covariance, got {self.count}")
        assert self._outer is not None
        mu = self._sum / self.count
        sigma = (self._outer - self.count * np.outer(mu, mu)) / (self.count - 1)
        return mu, sigma


def frechet_from_stats(a: FeatureStats, b: FeatureStats) -> float:
    """Fréchet distance between two accumulated feature sets."""
    return frechet_distance(*a.compute(), *b.compute())
