"""The 3D viewer's data: ``report/data.js`` (``window.HOICAP_REPORT``), read by ``templates/report.js``."""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.condition.report.colors import palette
from hoicap.condition.report.stats import even
from hoicap.formats.scan import Scan

#: the viewer canvas's width in CSS pixels (its height follows the image's aspect ratio, at most 720)
CANVAS_WIDTH = 960


def canvas_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) of the viewer canvas for images of ``image_size`` (W, H)."""
    return CANVAS_WIDTH, min(720, round(CANVAS_WIDTH * image_size[1] / image_size[0]))


def write_data_js(path: Path, scan: Scan, stats: list[dict[str, Any]], *, ready_title: str, frames: int,
                  max_points: int, seed: int) -> None:
    """Write ``data.js``: the camera (image size, focal, principal point), the point size, the palette and up to
    ``frames`` frames' points (each subsampled to ``max_points``, seeded), as ``window.HOICAP_REPORT = {...};``."""
    cw = canvas_size(scan.image_size)[0]
    data = {"readyTitle": ready_title, "imageSize": list(scan.image_size), "focal": float(scan.K[0, 0]),
            "principal": [float(scan.K[0, 2]), float(scan.K[1, 2])],
            "pointSize": int(np.clip(round(1.2 * cw / scan.image_size[0]), 2, 5)), "palette": palette().tolist(),
            "frames": viewer_frames(scan, stats, frames, max_points, seed)}
    hio.atomic_write_bytes(path, ("window.HOICAP_REPORT = " + json.dumps(data) + ";\n").encode())


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def viewer_frames(scan: Scan, stats: list[dict[str, Any]], frames: int, max_points: int, seed: int
                  ) -> list[dict[str, Any]]:
    """``frames`` evenly spaced frames with points, each: name, index, total and drawn (``n``) point counts,
    base64 ``xyz`` (float32 LE [n, 3], world m), ``rgb`` (uint8 [n, 3]), ``labels`` (uint8 [n]) and its
    ``cam_from_world`` (4x4 list, None when unposed)."""
    have = [r["index"] for r in stats if r["points"]]
    picks = [have[k] for k in even(len(have), frames)]
    rng = np.random.default_rng(seed)
    out = []
    for i in picks:
        p = scan.points(i)
        take = np.sort(rng.choice(len(p), max_points, replace=False)) if len(p) > max_points else np.arange(len(p))
        pose = scan.cam_from_world[i]
        out.append({"name": scan.frame_names[i], "index": i, "total": len(p), "n": len(take),
                    "xyz": _b64(p.xyz[take].astype("<f4")), "rgb": _b64(p.colors[take]),
                    "labels": _b64(p.labels[take]),
                    "cam_from_world": pose.tolist() if np.all(np.isfinite(pose)) else None})
    return out
