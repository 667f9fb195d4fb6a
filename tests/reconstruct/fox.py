"""The fox SfM set (instant-ngp, 1080x1920 phone frames, COLMAP-derived reference poses) as a small session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hoicap import io as hio
from hoicap.formats.session import SessionWriter
from hoicap.geometry import invert_pose

from .helpers import REAL

FOX = REAL / "sfm" / "fox"


def fox_session(root: Path, step: int = 4, long_side: int = 480) -> tuple[Path, np.ndarray]:
    """Every ``step``-th fox image resized to ``long_side`` pixels as a session; and the reference
    ``cam_from_world`` [F, 4, 4] (OpenGL camera-to-world of transforms.json converted to OpenCV)."""
    import cv2

    d = json.loads((FOX / "transforms.json").read_text())
    frames = [f for f in sorted(d["frames"], key=lambda f: f["file_path"]) if (FOX / f["file_path"]).is_file()]
    frames = frames[::step]
    s = long_side / max(d["w"], d["h"])
    W, H = round(d["w"] * s), round(d["h"] * s)
    K = np.array([[d["fl_x"] * s, 0, (d["cx"] + 0.5) * s - 0.5], [0, d["fl_y"] * s, (d["cy"] + 0.5) * s - 0.5],
                  [0, 0, 1]])
    cam = SessionWriter.camera("cam0", W, H, K, dist=[d["k1"], d["k2"], d["p1"], d["p2"]])
    with SessionWriter(root, [cam], source={"kind": "test", "data": "fox"}) as w:
        for i, f in enumerate(frames):
            img = hio.read_rgb(FOX / f["file_path"])
            w.add_frame("cam0", i * 100_000_000, cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA))
    gt = []
    for f in frames:
        c2w = np.asarray(f["transform_matrix"], dtype=np.float64)
        c2w[:3, 1:3] *= -1  # OpenGL (y up, z back) -> OpenCV (y down, z forward)
        gt.append(invert_pose(c2w))
    return root, np.stack(gt)
