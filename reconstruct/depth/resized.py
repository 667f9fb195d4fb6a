"""Image-based depth at a lower resolution: a read-only view of a session whose images and intrinsics are resized.

rig-mvs and video-mvs cost grows with the pixel count (a 1080x1920 photo has 6.75x the pixels of 640x480), so they
run on the images with the long side at ``depth.max_size`` and the depth comes back to the frame size.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.formats.session import CameraInfo, Session


def resized_size(width: int, height: int, max_size: int) -> tuple[int, int]:
    """(width, height) with the long side at most ``max_size`` pixels (0 = unchanged), aspect kept."""
    s = 1.0 if max_size <= 0 else min(1.0, max_size / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s))


def scale_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K [3, 3] of an image resized by (sx, sy) (pixel centres at integers: c' = (c + 0.5) s - 0.5)."""
    Ks = np.asarray(K, dtype=np.float64).copy()
    if sx == 1 and sy == 1:
        return Ks
    Ks[0, 0], Ks[0, 1], Ks[1, 1] = Ks[0, 0] * sx, Ks[0, 1] * sx, Ks[1, 1] * sy
    Ks[0, 2], Ks[1, 2] = (Ks[0, 2] + 0.5) * sx - 0.5, (Ks[1, 2] + 0.5) * sy - 0.5
    return Ks


class ResizedSession:
    """The session with every camera's RGB (and K, width, height) resized to a long side of ``max_size`` pixels;
    everything else (timestamps, rig poses, ...) as the session's."""

    def __init__(self, session: Session, max_size: int) -> None:
        self._session = session
        self.max_size = max_size

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)

    def camera(self, name: str | None = None) -> CameraInfo:
        cam = self._session.camera(name)
        w, h = resized_size(cam.width, cam.height, self.max_size)
        if (w, h) == (cam.width, cam.height):
            return cam
        K = None if cam.K is None else scale_K(cam.intrinsics, w / cam.width, h / cam.height).tolist()
        return cam.model_copy(update={"width": w, "height": h, "K": K})

    @property
    def cameras(self) -> list[CameraInfo]:
        return [self.camera(c.name) for c in self._session.cameras]

    def rgb(self, camera: str | None, i: int) -> np.ndarray:
        """RGB uint8 [h, w, 3] of frame ``i``, resized (area averaging)."""
        import cv2

        rgb = self._session.rgb(camera, i)
        w, h = resized_size(rgb.shape[1], rgb.shape[0], self.max_size)
        return rgb if (w, h) == (rgb.shape[1], rgb.shape[0]) else cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)


def to_frame_size(depth: np.ndarray, confidence: np.ndarray, width: int, height: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Depth and confidence [h, w] back to [height, width] by the nearest pixel (no depth mixed across edges)."""
    import cv2

    if depth.shape == (height, width):
        return depth, confidence
    return (cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST),
            cv2.resize(confidence, (width, height), interpolation=cv2.INTER_NEAREST))
