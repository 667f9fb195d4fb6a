"""Synthetic cameras: intrinsics, distortion, the static rig and the handheld path, per-pixel rays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoicap.geometry import look_at, pixel_rays

#: named distortion models (OpenCV k1, k2, p1, p2, k3)
DISTORTION = {"none": [], "mild": [-0.08, 0.03, 0.0005, -0.0003, 0.0],
              "strong": [-0.22, 0.09, 0.001, -0.0008, -0.015]}
TARGET = np.array([0.0, 0.0, 0.08])  # where the cameras look: just above the table centre


@dataclass(frozen=True)
class CameraModel:
    """Pinhole K [3, 3] with OpenCV distortion ``dist`` and image size (pixels)."""

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray

    def rays_cam(self) -> np.ndarray:
        """Per-pixel ray directions [H, W, 3] in the camera frame with z = 1 (so t_hit is z-depth).

        Pixel centres are at integer coordinates; with distortion each distorted
        pixel is undistorted (``cv2.undistortPoints``) so rays, depth and masks follow one model.
        """
        xy = pixel_rays(self.K, (self.width, self.height), self.dist)
        x, y = xy[..., 0], xy[..., 1]
        return np.stack([x, y, np.ones_like(x)], -1)

    def project(self, cam_from_world: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [N, 3] -> pixels [N, 2] (distortion applied) and z-depth [N] (m)."""
        import cv2

        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        pc = xyz @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        uv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), self.K, self.dist if len(self.dist) else None)
        return uv[:, 0, :], pc[:, 2]


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """Square-pixel K with the principal point at the image centre ((W - 1) / 2, (H - 1) / 2)."""
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def rig_poses(n: int, distance: float = 0.72, elevation_deg: float = 38.0) -> list[np.ndarray]:
    """``cam_from_world`` of ``n`` static cameras on an arc facing the operator across the table."""
    if n == 1:
        az = np.array([62.0])
    else:
        az = np.linspace(25.0, 155.0, n) if n <= 4 else np.linspace(0.0, 360.0, n, endpoint=False) + 90.0
    el = np.radians(elevation_deg)
    out = []
    for i, a in enumerate(np.radians(az)):
        e = el + np.radians(4.0) * ((i % 2) * 2 - 1) * (n > 1)  # alternate heights a little
        eye = TARGET + distance * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        out.append(look_at(eye, TARGET))
    return out


def handheld_poses(u: np.ndarray, rng: np.random.Generator, distance: float = 0.7) -> np.ndarray:
    """``cam_from_world`` [F, 4, 4] of one camera carried along an arc (parallax for SfM) with a little shake."""
    a0 = rng.uniform(20, 40)
    sweep = rng.uniform(60, 80)
    phase = rng.uniform(0, 2 * np.pi, 4)
    out = []
    for ui in u:
        a = np.radians(a0 + sweep * ui)
        el = np.radians(36.0 + 8.0 * np.sin(2 * np.pi * ui + phase[0]))
        d = distance * (1.0 + 0.08 * np.sin(2 * np.pi * 1.3 * ui + phase[1]))
        eye = TARGET + d * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
        shake = 0.004 * np.array([np.sin(17 * ui + phase[2]), np.sin(23 * ui + phase[3]), np.sin(29 * ui)])
        out.append(look_at(eye + shake, TARGET + 0.02 * np.array([np.sin(5 * ui), np.cos(7 * ui), 0.0])))
    return np.stack(out)
