"""The table plane from depth (seeded RANSAC) and the pixels standing on it."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from hoicap.reconstruct.masks.tracker.flow import Frames


@functools.lru_cache(maxsize=4)
def _ray_dot(h: int, w: int, K: tuple[float, ...], plane: tuple[float, ...]) -> np.ndarray:
    """n . (x/z, y/z, 1) per pixel [h, w] for the plane normal n and intrinsics K (row-major 9-tuple)."""
    v, u = _pixel_grid(h, w)
    return (plane[0] * (u - K[2]) / K[0] + plane[1] * (v - K[5]) / K[4] + plane[2]).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column index arrays [h, w] (float32)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return v, u


def ransac_plane(pts: np.ndarray, dist: float, iters: int = 200, seed: int = 0) -> np.ndarray:
    """The dominant plane [4] (unit normal n, offset d: n . x + d = 0) of points [N, 3] (m): RANSAC over
    ``iters`` triples drawn with a fixed ``seed`` (the same points give the same plane, run after run; Open3D's
    multi-threaded RANSAC does not, even seeded), the triple with the most points within ``dist``, refitted to
    those inliers by least squares."""
    pts = np.asarray(pts, np.float64)
    rng = np.random.default_rng(seed)
    tri = pts[rng.integers(0, len(pts), size=(iters, 3))]  # [iters, 3, 3]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    normals[ok] /= norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    counts = np.zeros(iters, np.int64)
    p32 = pts.astype(np.float32)
    for s in range(0, iters, 50):  # [N, 50] distances at a time
        e = slice(s, min(iters, s + 50))
        counts[e] = (np.abs(p32 @ normals[e].T.astype(np.float32) + offsets[e].astype(np.float32)) < dist).sum(0)
    counts[~ok] = -1
    b = int(np.argmax(counts))
    inliers = pts[np.abs(pts @ normals[b] + offsets[b]) < dist]
    if len(inliers) < 3:
        return np.array([*normals[b], offsets[b]])
    c = inliers.mean(axis=0)
    n = np.linalg.svd(inliers - c, full_matrices=False)[2][-1]
    return np.array([*n, -float(n @ c)])


def _above_table(depth_m: np.ndarray, K: np.ndarray, frames: Frames, dist: float, min_height: float,
                 plane: np.ndarray | None, max_height: float = 0.35
                 ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Pixels (work size, bool) between ``min_height`` and ``max_height`` above the dominant plane
    (:func:`ransac_plane`, fitted once), pixels with depth that are not (table, walls), and the plane [4]."""
    d = cv2.resize(depth_m, (frames.w, frames.h), interpolation=cv2.INTER_NEAREST)
    Ks = K.copy()
    Ks[:2] *= frames.scale
    v, u = _pixel_grid(frames.h, frames.w)
    ok = np.isfinite(d) & (d > 0)
    if ok.sum() < 100:
        return None, None, plane
    z = d[ok]
    if plane is not None:  # height = z * (n . ray) + d, with the per-pixel ray dot product cached
        ray = _ray_dot(frames.h, frames.w, tuple(Ks.ravel()), tuple(plane))
        h = z * ray[ok] + plane[3]
        above = np.zeros((frames.h, frames.w), bool)
        above[ok] = (h > min_height) & (h < max_height)
        background = np.zeros_like(above)
        background[ok] = (h <= min_height) | (h >= max_height)
        return above, background, plane
    pts = np.stack([(u[ok] - Ks[0, 2]) * z / Ks[0, 0], (v[ok] - Ks[1, 2]) * z / Ks[1, 1], z], 1)
    if plane is None:
        plane = ransac_plane(pts[:: max(1, len(pts) // 20000)], dist, 200)
        if plane[2] > 0:  # normal towards the camera (camera looks along +z)
            plane = -plane
    h = pts @ plane[:3] + plane[3]
    above = np.zeros((frames.h, frames.w), bool)
    # only what stands on the table, not the walls far behind it
    above[ok] = (h > min_height) & (h < max_height)
    background = np.zeros_like(above)
    background[ok] = (h <= min_height) | (h >= max_height)
    return above, background, plane
