"""Small inputs for the capture tests, written with PyAV / OpenCV into tmp_path."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"


def pattern(i: int, w: int = 64, h: int = 48) -> np.ndarray:
    """A frame whose content encodes ``i`` (a moving bar), RGB uint8 [h, w, 3]."""
    img = np.full((h, w, 3), 40, np.uint8)
    x = (i * 3) % w
    img[:, x:x + 4] = (230, 200, 20)
    img[: h // 4, : w // 4] = (i * 7) % 256
    return img


def write_vfr_video(path: Path, times_ms: list[int], w: int = 64, h: int = 48) -> Path:
    """An H.264 MP4 whose frames carry exactly ``times_ms`` as presentation times (variable frame rate)."""
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=1000)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.time_base = Fraction(1, 1000)
        s.codec_context.time_base = Fraction(1, 1000)
        for i, t in enumerate(times_ms):
            f = av.VideoFrame.from_ndarray(pattern(i, w, h), format="rgb24")
            f.pts = t
            f.time_base = Fraction(1, 1000)
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def write_depth_video(path: Path, frames: list[np.ndarray], fps: int = 30) -> Path:
    """A lossless 16-bit grey video (FFV1), as TACO stores egocentric depth."""
    h, w = frames[0].shape
    with av.open(str(path), "w") as c:
        s = c.add_stream("ffv1", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "gray16le"
        for d in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(d.astype(np.uint16), format="gray16le")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def decoded_frame_count(path: Path) -> int:
    with av.open(str(path)) as c:
        return sum(1 for _ in c.decode(video=0))
