"""Shared helpers for the evaluate tests: small synthetic videos with structure and motion."""

from __future__ import annotations

import numpy as np
import pytest


def moving_pattern(T: int = 16, H: int = 64, W: int = 64, seed: int = 0) -> np.ndarray:
    """uint8 [T, H, W, 3]: a smooth textured scene with a square moving right by 2 px per frame."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    base = np.stack([128 + 60 * np.sin(xx / 5 + k) * np.cos(yy / 7 - k) for k in range(3)], -1)
    base += rng.normal(0, 4, base.shape)
    frames = []
    for t in range(T):
        f = base.copy()
        x0 = 8 + 2 * t
        f[20:40, x0:x0 + 16] = (230, 40, 40)
        frames.append(f)
    return np.clip(np.stack(frames), 0, 255).astype(np.uint8)


def add_noise(v: np.ndarray, sigma: float, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(v + rng.normal(0, sigma, v.shape), 0, 255).astype(np.uint8)


@pytest.fixture
def video() -> np.ndarray:
    return moving_pattern()
