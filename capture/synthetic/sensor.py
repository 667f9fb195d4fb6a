"""The depth sensor model: stereo-like noise, holes at depth discontinuities, and a confidence in [0, 1].

* noise: spatially correlated Gaussian (white noise blurred over ~1 px) with standard deviation
  ``sigma(z, theta) = SIGMA_REF * (z / Z_REF)**2 * (1 + 0.5 * (1 - cos theta))`` metres,
  ``theta`` the angle of incidence: 2 mm at 0.7 m facing the camera (OAK-D-like at close range);
* holes: a pixel whose 4-neighbour depth jump exceeds ``2 cm + 3 % z`` is an edge; edges dilated by
  ``HOLE_PX`` pixels get depth 0 (none) and confidence 0; beyond ``MAX_RANGE`` there is no depth either;
* confidence: ``c = exp(-sigma / SIGMA_CONF) * min(1, d_edge / EDGE_PX)`` with ``d_edge`` the distance in
  pixels to the nearest hole, so 0.5 is reached where ``sigma`` is about 4.2 mm (z ~ 1 m facing the camera).
"""

from __future__ import annotations

import numpy as np

SIGMA_REF = 0.002  # m at Z_REF
Z_REF = 0.7  # m
SIGMA_CONF = 0.006  # m
EDGE_PX = 4.0
HOLE_PX = 1
CORR_PX = 0.8  # correlation length of the noise (Gaussian sigma, pixels)
MAX_RANGE = 2.0  # m (a desk-range stereo setting: farther surfaces get no depth)
MEANING = ("synthetic sensor model: exp(-sigma/6 mm) * min(1, edge distance / 4 px), "
           "sigma = 2 mm * (z / 0.7 m)^2 * (1 + 0.5 (1 - cos incidence)); 0 = hole")


def noise_sigma(z: np.ndarray, cos_incidence: np.ndarray) -> np.ndarray:
    """Predicted depth noise (standard deviation, m) at z-depth ``z`` (m)."""
    return SIGMA_REF * (z / Z_REF) ** 2 * (1.0 + 0.5 * (1.0 - cos_incidence))


def sense(depth_true: np.ndarray, cos_incidence: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free z-depth [H, W] (m, NaN = miss) -> measured depth (m, NaN = hole) and confidence [0, 1]."""
    import cv2

    z = np.nan_to_num(depth_true.astype(np.float64), nan=0.0)
    valid = (z > 0) & (z < MAX_RANGE)
    jump = np.zeros_like(z)
    dx, dy = np.abs(np.diff(z, axis=1)), np.abs(np.diff(z, axis=0))
    jump[:, :-1] = np.maximum(jump[:, :-1], dx)
    jump[:, 1:] = np.maximum(jump[:, 1:], dx)
    jump[:-1] = np.maximum(jump[:-1], dy)
    jump[1:] = np.maximum(jump[1:], dy)
    edge = (jump > 0.02 + 0.03 * z) | ~valid
    kernel = np.ones((2 * HOLE_PX + 1, 2 * HOLE_PX + 1), np.uint8)
    holes = cv2.dilate(edge.astype(np.uint8), kernel) > 0
    d_edge = cv2.distanceTransform((~holes).astype(np.uint8), cv2.DIST_L2, 3)
    sigma = noise_sigma(z, cos_incidence)
    # block-matching stereo noise is spatially correlated over a few pixels: blurred white noise, unit variance
    white = rng.standard_normal(z.shape).astype(np.float32)
    corr = cv2.GaussianBlur(white, (0, 0), CORR_PX)
    corr *= np.float32(1.0 / max(float(corr.std()), 1e-6))
    noisy = z + corr.astype(np.float64) * sigma
    conf = np.exp(-sigma / SIGMA_CONF) * np.minimum(1.0, d_edge / EDGE_PX)
    bad = holes | ~valid
    noisy[bad] = np.nan
    conf[bad] = 0.0
    return noisy.astype(np.float32), np.clip(conf, 0.0, 1.0).astype(np.float32)
