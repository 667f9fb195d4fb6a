"""Contact sheets: a PNG showing a few frames of a session (RGB, depth, confidence, masks) at a glance."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import HAND_JOINT_PARENTS
from hoicap.errors import InputError

#: label colours (RGB uint8): background black, left hand cyan, right hand orange, then objects
LABEL_COLOURS = np.array([[0, 0, 0], [40, 200, 230], [250, 140, 30], [230, 60, 80], [90, 200, 90], [150, 100, 230],
                          [240, 220, 60], [60, 110, 240], [200, 120, 180], [120, 200, 200], [180, 180, 180]],
                         dtype=np.uint8)


def colour_labels(labels: np.ndarray) -> np.ndarray:
    """Label map uint8 [H, W] -> RGB uint8 [H, W, 3] (:data:`LABEL_COLOURS`, cycling after 10)."""
    idx = labels.astype(np.int64)
    idx = np.where(idx == 0, 0, (idx - 1) % (len(LABEL_COLOURS) - 1) + 1)
    return LABEL_COLOURS[idx]


def colour_depth(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Depth [H, W] (m, NaN = none) -> turbo-coloured RGB uint8 [H, W, 3]; no depth is black."""
    import cv2

    d = np.clip((np.nan_to_num(depth, nan=hi) - lo) / max(hi - lo, 1e-6), 0, 1)
    rgb = cv2.applyColorMap(np.rint(255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    rgb = rgb.copy()
    rgb[~np.isfinite(depth)] = 0
    return rgb


def _gray(x: np.ndarray) -> np.ndarray:
    g = np.rint(np.clip(np.nan_to_num(x), 0, 1) * 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    img = np.ascontiguousarray(img)
    scale = max(0.35, img.shape[1] / 700)
    cv2.putText(img, text, (4, int(14 * scale / 0.35 * 0.9)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3,
                cv2.LINE_AA)
    cv2.putText(img, text, (4, int(14 * scale / 0.35 * 0.9)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1,
                cv2.LINE_AA)
    return img


def _skeleton(img: np.ndarray, joints_2d: np.ndarray) -> np.ndarray:
    import cv2

    img = np.ascontiguousarray(img)
    for h in range(joints_2d.shape[0]):
        J = joints_2d[h]
        if not np.isfinite(J).all():
            continue
        col = tuple(int(c) for c in LABEL_COLOURS[h + 1] // 2 + 127)
        for j, p in enumerate(HAND_JOINT_PARENTS):
            if p >= 0:
                cv2.line(img, tuple(int(round(v)) for v in J[p]), tuple(int(round(v)) for v in J[j]), col, 1,
                         cv2.LINE_AA)
        for q in J:
            cv2.circle(img, (int(round(q[0])), int(round(q[1]))), 2, (255, 255, 255), -1, cv2.LINE_AA)
    return img


def session_contact_sheet(session: Any, out_png: str | Path, frames: int = 4, camera: str | None = None) -> Path:
    """Write a contact sheet of ``session`` (a :class:`hoicap.formats.session.Session` or its path) to ``out_png``.

    Columns: ``frames`` frames evenly spaced over the clip. Rows, per camera (all, or
    the one named ``camera``): RGB, depth (turbo, near = red), confidence (white = 1),
    instance masks (colour-coded, with the ground-truth hand skeleton when the
    session has ground truth). Rows a session lacks (no depth stream, no masks) are left out.
    """
    from hoicap.formats.session import Session

    if not isinstance(session, Session):
        session = Session.read(session)
    if frames < 1:
        raise InputError(f"frames must be at least 1, got {frames}")
    gt = session.gt
    cams = [session.camera(camera)] if camera else session.cameras
    rows: list[np.ndarray] = []
    for cam in cams:
        n = session.num_frames(cam.name)
        idx = np.unique(np.rint(np.linspace(0, n - 1, min(frames, n))).astype(int))
        cells: dict[str, list[np.ndarray]] = {"rgb": [], "depth": [], "confidence": [], "masks": []}
        depths = [session.depth(cam.name, int(i)) for i in idx] if cam.has_depth else []
        if not depths and gt is not None:
            depths = [gt.depth(cam.name, int(i)) for i in idx]
        finite = np.concatenate([d[np.isfinite(d)] for d in depths]) if depths else np.zeros(0)
        lo, hi = (np.percentile(finite, [1, 95]) if len(finite) else (0.0, 1.0))
        for k, i in enumerate(idx):
            i = int(i)
            rgb = session.rgb(cam.name, i)
            cells["rgb"].append(_caption(rgb, f"{cam.name} #{i} rgb"))
            if depths:
                cells["depth"].append(_caption(colour_depth(depths[k], float(lo), float(hi)),
                                               f"depth {lo:.2f}-{hi:.2f} m"))
            conf = session.confidence(cam.name, i)
            if conf is not None:
                cells["confidence"].append(_caption(_gray(conf), "confidence"))
            if gt is not None:
                m = colour_labels(gt.masks(cam.name, i))
                blend = (0.35 * rgb + 0.65 * m).astype(np.uint8)
                blend[gt.masks(cam.name, i) == 0] = (rgb[gt.masks(cam.name, i) == 0] * 0.35).astype(np.uint8)
                cells["masks"].append(_caption(_skeleton(blend, gt.joints_2d(cam.name, i)), "masks + joints"))
        for key in ("rgb", "depth", "confidence", "masks"):
            if cells[key]:
                rows.append(np.concatenate(cells[key], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    sheet = np.concatenate(rows, axis=0)
    out_png = Path(out_png)
    hio.write_rgb(out_png, np.ascontiguousarray(sheet))
    return out_png
