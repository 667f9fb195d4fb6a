"""Contact sheets: RGB, masks over RGB, and points projected over RGB, for evenly spaced frames of the scan
(``sheet_scan.jpg``) and of each condition clip (``sheet_<clip>.jpg``, with its 2D condition maps)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.condition.report.colors import palette
from hoicap.condition.report.stats import even
from hoicap.formats.scan import Scan, ScanImages

#: the 2D condition map videos drawn as extra rows of a clip's sheet (``conditions/<clip>_<kind>.mp4``)
CLIP_MAPS = ("normals", "skeleton", "tracking")


def _resize(img: np.ndarray, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    import cv2

    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def _placeholder(size: tuple[int, int], text: str) -> np.ndarray:
    import cv2

    w, h = size
    tile = np.full((h, w, 3), 40, dtype=np.uint8)
    cv2.putText(tile, text, (6, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (200, 200, 200), 1, cv2.LINE_AA)
    return tile


def _mask_overlay(rgb: np.ndarray | None, mask: np.ndarray) -> np.ndarray:
    col = palette()[mask].astype(np.float32)
    base = (rgb if rgb is not None else np.zeros(mask.shape + (3,), np.uint8)).astype(np.float32)
    out = np.where((mask > 0)[..., None], 0.45 * base + 0.55 * col, 0.35 * base)
    return np.clip(out, 0, 255).astype(np.uint8)


def _points_overlay(rgb: np.ndarray | None, size: tuple[int, int], K: np.ndarray, cam_from_world: np.ndarray,
                    xyz: np.ndarray, labels: np.ndarray, colors: np.ndarray | None = None) -> np.ndarray:
    """Points [N, 3] projected into an image of ``size`` (W, H), one pixel each: labelled points in their label's
    colour, background points (label 0) in their own RGB (so the row shows where depth gave points)."""
    from hoicap.geometry import project_points

    W, H = size
    img = (rgb.astype(np.float32) * 0.4).astype(np.uint8) if rgb is not None else np.zeros((H, W, 3), np.uint8)
    if len(xyz):
        uv, z = project_points(K, cam_from_world, xyz)
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        col = palette()[labels]
        if colors is not None:
            col[labels == 0] = colors[labels == 0]
        order = np.flatnonzero(ok)[np.argsort(labels[ok] > 0, kind="stable")]  # labelled points drawn last
        img[v[order].astype(int), u[order].astype(int)] = col[order]
    return img


def _scale_K(K: np.ndarray, size: tuple[int, int], to: tuple[int, int]) -> np.ndarray:
    """Intrinsics of an image of ``size`` (W, H) resized to ``to`` (pixel centres at integers)."""
    sx, sy = to[0] / size[0], to[1] / size[1]
    return np.array([[K[0, 0] * sx, 0, (K[0, 2] + 0.5) * sx - 0.5], [0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5],
                     [0, 0, 1.0]])


def _compose_sheet(rows: list[tuple[str, list[np.ndarray]]], captions: list[str], path: Path) -> None:
    import cv2

    th, tw = rows[0][1][0].shape[:2]
    label_w, cap_h, pad = 86, 18, 2
    n = len(captions)
    H = cap_h + len(rows) * (th + pad)
    W = label_w + n * (tw + pad)
    sheet = np.full((H, W, 3), 255, dtype=np.uint8)
    for c, cap in enumerate(captions):
        cv2.putText(sheet, cap, (label_w + c * (tw + pad) + 3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    for r, (name, tiles) in enumerate(rows):
        y = cap_h + r * (th + pad)
        cv2.putText(sheet, name, (4, y + th // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        for c, tile in enumerate(tiles):
            x = label_w + c * (tw + pad)
            sheet[y:y + th, x:x + tw] = tile
    hio.atomic_write_bytes(path, cv2.imencode(".jpg", np.ascontiguousarray(sheet[..., ::-1]),
                                              [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())


def _tile_size(image_size: tuple[int, int], columns: int, width: int = 1180) -> tuple[int, int]:
    tw = max(64, min(4 * image_size[0], (width - 86) // columns - 2))  # small images are enlarged to be seen
    return tw, max(1, round(tw * image_size[1] / image_size[0]))


def scan_sheet(scan: Scan, images: ScanImages, columns: int, path: Path) -> dict[str, Any]:
    """Write the scan's sheet (``columns`` evenly spaced frames) to ``path``; returns its frame names and whether
    any of them has a mask."""
    frames = even(len(scan), columns)
    ts = _tile_size(scan.image_size, len(frames))
    rgb_row, mask_row, pts_row = [], [], []
    any_mask = False
    for i in frames:
        rgb = images.rgb(i)
        m = scan.masks(i)
        any_mask |= m is not None
        rgb_row.append(_resize(rgb, ts) if rgb is not None else _placeholder(ts, "no RGB"))
        mask_row.append(_resize(_mask_overlay(rgb, m), ts, nearest=True) if m is not None
                        else _placeholder(ts, "no mask"))
        pose = scan.cam_from_world[i]
        if not np.all(np.isfinite(pose)):
            pts_row.append(_placeholder(ts, "not posed"))
        elif not scan.has_points(i):
            pts_row.append(_placeholder(ts, "no points"))
        else:
            p = scan.points(i)  # drawn at the tile's resolution, so no point is lost to the downscale
            pts_row.append(_points_overlay(rgb_row[-1] if rgb is not None else None, ts,
                                           _scale_K(scan.K, scan.image_size, ts), pose, p.xyz, p.labels, p.colors))
    rows = [("RGB", rgb_row), ("masks", mask_row), ("points", pts_row)]
    _compose_sheet(rows, [scan.frame_names[i] for i in frames], path)
    return {"frames": [scan.frame_names[i] for i in frames], "masks": any_mask}


def _clip_mask_tile(seg: np.ndarray | None, mask: np.ndarray | None, rgb: np.ndarray | None, rgb_tile: np.ndarray,
                    scan_size: tuple[int, int], ts: tuple[int, int]) -> np.ndarray:
    """A clip frame's masks tile of size ``ts``: its segmentation map ``seg`` over its RGB, else the scan's label
    ``mask`` (the clip frame being a plain resize of the scan frame, ``scan_size``) over ``rgb``, else a
    placeholder. ``rgb_tile``: the frame's RGB tile (``rgb`` at ``ts``)."""
    if seg is not None:
        s_t = _resize(seg, ts)
        base = rgb_tile.astype(np.float32) if rgb is not None else np.zeros_like(s_t, np.float32)
        ink = (s_t.astype(int).sum(axis=2) > 60)[..., None]
        return np.where(ink, 0.45 * base + 0.55 * s_t, 0.35 * base).astype(np.uint8)
    if mask is not None:
        return _resize(_mask_overlay(_resize(rgb, scan_size) if rgb is not None else None, mask), ts, nearest=True)
    return _placeholder(ts, "no mask")


def clip_sheet(scan: Scan, images: ScanImages, entry: dict[str, Any], columns: int, path: Path) -> dict[str, Any]:
    """Write the sheet of the condition clip of index ``entry`` to ``path``; returns what the page says of the
    clip (frames, fps, size, prompt, real points min/median/max, flags, reference, the maps drawn).

    Raises ``FormatError`` / ``NotFoundError`` when the clip cannot be read."""
    from hoicap.formats.condition import ConditionClip
    from hoicap.video import read_video

    clip = ConditionClip.read(scan.root / "conditions" / entry["file"])
    W, H = clip.image_size

    def clip_video(path: Path | None) -> np.ndarray | None:
        if path is None or not path.is_file():
            return None
        v = read_video(path)
        return v if v.shape[1:3] == (H, W) else None

    video = clip_video(clip.video)
    # the clip's own segmentation map (same crop/resize as its RGB); else the scan's masks, when the scan frame
    # maps onto the clip frame by a plain resize (same aspect ratio; a cropped clip would not line up)
    seg = clip_video(scan.root / "conditions" / f"{entry['name']}_segmentation.mp4")
    same_aspect = abs(W / H - scan.image_size[0] / scan.image_size[1]) < 0.01
    scan_frames = entry.get("scan_frames") or []
    picks = even(clip.num_frames, columns)
    ts = _tile_size((W, H), len(picks))
    world = clip.world_points()
    rgb_row, mask_row, pts_row = [], [], []
    for t in picks:
        sf = int(scan_frames[t]) if t < len(scan_frames) and 0 <= int(scan_frames[t]) < len(scan) else None
        rgb = video[t] if video is not None and t < len(video) else None
        if rgb is None and sf is not None and same_aspect:
            r = images.rgb(sf)
            rgb = _resize(r, (W, H)) if r is not None else None
        rgb_row.append(_resize(rgb, ts) if rgb is not None else _placeholder(ts, "no RGB"))
        m = scan.masks(sf) if sf is not None and same_aspect else None
        mask_row.append(_clip_mask_tile(seg[t] if seg is not None and t < len(seg) else None, m, rgb, rgb_row[-1],
                                        scan.image_size, ts))
        keep = clip.labels[t] != 0
        pts_row.append(_points_overlay(rgb_row[-1] if rgb is not None else None, ts, _scale_K(clip.K, (W, H), ts),
                                       clip.cam_from_world[t], world[t][keep], clip.labels[t][keep],
                                       clip.colors[t][keep]))
    rows = [("RGB", rgb_row), ("masks", mask_row), ("points", pts_row)]
    maps = []
    for kind in CLIP_MAPS:  # the 2D condition maps the builder wrote beside the clip
        v = clip_video(scan.root / "conditions" / f"{entry['name']}_{kind}.mp4")
        if v is not None:
            rows.append((kind, [_resize(v[t], ts) if t < len(v) else _placeholder(ts, "missing") for t in picks]))
            maps.append(kind)
    _compose_sheet(rows,
                   [f"t={t}" + (f" ({scan.frame_names[int(scan_frames[t])]})" if t < len(scan_frames) else "")
                    for t in picks], path)
    return {"name": entry["name"], "frames": clip.num_frames, "fps": clip.fps, "size": list(clip.image_size),
            "prompt": clip.prompt, "n_real": [int(clip.n_real.min()), int(np.median(clip.n_real)),
                                               int(clip.n_real.max())],
            "flags": entry.get("flags") or clip.flags, "reference": clip.reference_name,
            "video_found": video is not None, "segmentation_found": seg is not None, "maps": maps}
