"""Sparse depth from the SfM model: each registered image's observed 3D points at their pixels (photo collections).

Finishes in seconds where dense MVS takes minutes per photo on a CPU; the dense path is ``--depth video-mvs``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hoicap.errors import InputError

#: confidence = (1 - 1 / track length) x exp(-reprojection error / this many pixels): 0.5 for a point seen by two
#: images with no error, towards 1 for long tracks
ERROR_SCALE_PX = 2.0


def sfm_point_depth(model: Path, frames: list[int], width: int, height: int
                    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per scan frame (session index in ``frames``; SfM image ``<index:06d>.png``): depth (m in SfM units, NaN =
    none) and confidence [0, 1] [height, width] at the pixels where the image observes a 3D point of ``model``."""
    import pycolmap

    if not (model / "points3D.bin").is_file():
        raise InputError(f"--depth sfm-points needs the SfM model {model}; use --poses sfm")
    rec = pycolmap.Reconstruction(str(model))
    images = {im.name: im for im in rec.images.values() if im.has_pose}
    for i in frames:
        depth = np.full((height, width), np.nan, np.float32)
        conf = np.zeros((height, width), np.float32)
        im = images.get(f"{i:06d}.png")
        if im is not None:
            cam = rec.cameras[im.camera_id]
            sx, sy = width / cam.width, height / cam.height
            M = im.cam_from_world().matrix()
            for p in im.points2D:
                if not p.has_point3D():
                    continue
                pt = rec.points3D[p.point3D_id]
                z = float(M[2, :3] @ pt.xyz + M[2, 3])
                u, v = int(round((p.xy[0] + 0.5) * sx - 0.5)), int(round((p.xy[1] + 0.5) * sy - 0.5))
                if z > 0 and 0 <= u < width and 0 <= v < height:
                    c = (1 - 1 / max(pt.track.length(), 1)) * np.exp(-pt.error / ERROR_SCALE_PX)
                    if c > conf[v, u]:
                        depth[v, u], conf[v, u] = z, c
        yield depth, conf
