"""Small camera-geometry helpers in the project's conventions (numpy, float64)."""

from __future__ import annotations

import numpy as np


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to each 3x3 matrix of ``R`` [..., 3, 3]: its polar factor ``U V^T`` by SVD,
    with the sign flip that keeps ``det = +1``."""
    R = np.asarray(R, dtype=np.float64)
    out = np.full_like(R, np.nan)
    ok = np.isfinite(R).all(axis=(-1, -2))  # an all-NaN "not posed" matrix stays NaN
    U, _, Vt = np.linalg.svd(R[ok])
    U[..., :, 2] *= np.sign(np.linalg.det(U @ Vt))[..., None]
    out[ok] = U @ Vt
    return out


def rigid(T: np.ndarray) -> np.ndarray:
    """Rigid transforms [..., 4, 4] nearest to ``T``: the rotation part projected onto SO(3), the last row
    ``[0, 0, 0, 1]``, the translation kept (a copy)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    out[..., :3, :3] = nearest_rotation(T[..., :3, :3])
    out[..., :3, 3] = T[..., :3, 3]
    out[..., 3, 3] = 1.0
    return out


def compose(*Ts: np.ndarray) -> np.ndarray:
    """The product ``Ts[0] @ Ts[1] @ ...`` of rigid transforms [..., 4, 4], projected back onto SE(3), so a long
    chain of compositions cannot drift out of it (round-off otherwise accumulates step by step)."""
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return rigid(out)


def rotation_error(T: np.ndarray) -> np.ndarray:
    """Largest ``|R R^T - I|`` entry of each rigid transform (or rotation) of ``T`` [..., 4, 4] / [..., 3, 3]
    -> [...] (NaN for a NaN pose)."""
    R = np.asarray(T, dtype=np.float64)[..., :3, :3]
    return np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(axis=(-1, -2))


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Invert rigid transforms [..., 4, 4] (``world_from_cam`` from ``cam_from_world``).

    The inverse is exact for the nearest rigid transform: a rotation part off SO(3) by more than round-off is
    projected onto it first (its transpose is then its inverse), so inverting and composing cannot amplify
    the error of a slightly non-orthonormal input.
    """
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    off = rotation_error(R) > 1e-12
    if np.any(off):
        R = np.where(off[..., None, None], nearest_rotation(R), R)
    t = T[..., :3, 3:]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points [N, 3] -> [N, 3]."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(xyz, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def project_points(K: np.ndarray, cam_from_world: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points [N, 3] to pixels [N, 2] (pinhole, no distortion) and depths z [N] (m)."""
    pc = transform_points(cam_from_world, xyz)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[:, :2] / z[:, None]) @ np.asarray(K)[:2, :2].T + np.asarray(K)[:2, 2]
    return uv, z


def pixel_rays(K: np.ndarray, size: tuple[int, int], dist: np.ndarray | list[float] | None = None) -> np.ndarray:
    """Normalised rays ``(x/z, y/z)`` [H, W, 2] of every pixel centre (integer coordinates) of a ``size = (W, H)``
    image; with OpenCV distortion ``dist`` each pixel is undistorted (iterated to 1e-10)."""
    W, H = size
    K = np.asarray(K, dtype=np.float64)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    if dist is None or not np.any(np.asarray(dist, dtype=np.float64)):
        return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=-1)
    import cv2

    pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    xy = cv2.undistortPoints(pts, K, np.asarray(dist, dtype=np.float64), R=None, P=None, criteria=crit)
    return xy[:, 0, :].reshape(H, W, 2)


def backproject_depth(depth: np.ndarray, K: np.ndarray, dist: np.ndarray | list[float] | None = None) -> np.ndarray:
    """Z-depth image [H, W] (m, NaN = none) -> camera-frame points [H, W, 3] (pixel centres at integers)."""
    H, W = depth.shape
    rays = pixel_rays(K, (W, H), dist)
    d = depth.astype(np.float64)[..., None]
    return np.concatenate([rays * d, d], axis=-1)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """``cam_from_world`` of an OpenCV camera at ``eye`` looking at ``target`` (y down on screen)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.stack([x, y, z], axis=1)
    world_from_cam[:3, 3] = eye
    return invert_pose(world_from_cam)
