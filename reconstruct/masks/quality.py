"""Per-frame mask checks (area jumps, IoU with the previous frame, empty masks) and the contact sheet."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.reconstruct.masks.config import QualityConfig

#: overlay colours per label (RGB): background unused, left hand, right hand, then objects
PALETTE = np.array([[0, 0, 0], [255, 60, 60], [60, 220, 60], [60, 120, 255], [255, 220, 0], [255, 0, 255],
                    [0, 230, 230], [255, 140, 0], [150, 80, 255], [160, 255, 120]], np.uint8)


def colour(label: int) -> np.ndarray:
    return PALETTE[label] if label < len(PALETTE) else PALETTE[3 + (label - 3) % (len(PALETTE) - 3)]


def compute_quality(label_maps: np.ndarray, label_names: dict[int, str],
                    cfg: QualityConfig = QualityConfig()) -> list[dict[int, dict[str, Any]]]:
    """Per frame and label: ``area`` (pixels), ``iou_prev`` (None on the first frame or when both are empty),
    ``flags`` (``empty`` when the label was there on the previous frame, ``area jump xR``,
    ``iou X with previous``). ``label_maps`` uint8 [F, H, W]."""
    out: list[dict[int, dict[str, Any]]] = []
    prev: dict[int, np.ndarray] = {}
    for m in label_maps:
        q: dict[int, dict[str, Any]] = {}
        for k in sorted(label_names):
            cur = m == k
            area = int(np.count_nonzero(cur))
            flags: list[str] = []
            iou = None
            if area == 0 and k in prev and prev[k].any():
                flags.append("empty")
            if k in prev:
                p = prev[k]
                pa = int(np.count_nonzero(p))
                union = np.count_nonzero(p | cur)
                if union:
                    iou = float(np.count_nonzero(p & cur) / union)
                if area and pa and max(area, pa) >= cfg.min_pixels:
                    ratio = max(area, pa) / min(area, pa)
                    if ratio > cfg.area_jump:
                        flags.append(f"area jump x{ratio:.2f}")
                    if iou is not None and iou < cfg.min_iou:
                        flags.append(f"iou {iou:.2f} with previous")
            q[k] = {"area": area, "iou_prev": None if iou is None else round(iou, 4), "flags": flags}
            prev[k] = cur
        out.append(q)
    return out


def overlay(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.5, landmarks: np.ndarray | None = None) -> np.ndarray:
    """RGB uint8 [H, W, 3] with labels tinted and outlined (and hand skeletons [2, 21, 2] px drawn when given)."""
    import cv2

    from hoicap.conventions import HAND_JOINT_PARENTS

    out = rgb.astype(np.float32).copy()
    for k in np.unique(labels):
        if k == 0:
            continue
        m = labels == k
        out[m] = (1 - alpha) * out[m] + alpha * colour(int(k))
    out = out.astype(np.uint8)
    for k in np.unique(labels):
        if k == 0:
            continue
        cs, _ = cv2.findContours((labels == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, cs, -1, tuple(int(c) for c in colour(int(k))), 1)
    if landmarks is not None:
        for h in range(2):
            pts = landmarks[h]
            if np.isnan(pts).any():
                continue
            for j, p in enumerate(HAND_JOINT_PARENTS):
                if p >= 0:
                    cv2.line(out, tuple(int(v) for v in pts[j]), tuple(int(v) for v in pts[p]), (255, 255, 255), 1)
    return out


def contact_sheet(frames: list[np.ndarray], label_maps: list[np.ndarray], label_names: dict[int, str],
                  titles: list[str], path: str | Path, columns: int = 4, tile_width: int = 320,
                  landmarks: list[np.ndarray] | None = None) -> Path:
    """Write a PNG grid of frames with their masks overlaid, a title per tile and a legend row."""
    import cv2

    tiles = []
    for n, (rgb, lab, title) in enumerate(zip(frames, label_maps, titles, strict=True)):
        ov = overlay(rgb, lab, landmarks=None if landmarks is None else landmarks[n])
        s = tile_width / ov.shape[1]
        ov = cv2.resize(ov, (tile_width, max(1, round(ov.shape[0] * s))), interpolation=cv2.INTER_AREA)
        cv2.putText(ov, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(ov)
    th = tiles[0].shape[0]
    rows = []
    for r in range(0, len(tiles), columns):
        row = tiles[r:r + columns]
        row += [np.zeros_like(tiles[0])] * (columns - len(row))
        rows.append(np.concatenate(row, axis=1))
    legend = np.zeros((22, columns * tile_width, 3), np.uint8)
    x = 4
    for k, name in sorted(label_names.items()):
        cv2.rectangle(legend, (x, 5), (x + 12, 17), tuple(int(c) for c in colour(k)), -1)
        cv2.putText(legend, f"{k} {name}", (x + 16, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1,
                    cv2.LINE_AA)
        x += 24 + 9 * len(f"{k} {name}")
    sheet = np.concatenate([legend, *rows], axis=0) if th else legend
    path = Path(path)
    hio.write_rgb(path, np.ascontiguousarray(sheet))
    return path
