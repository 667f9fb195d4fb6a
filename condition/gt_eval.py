"""Measure condition clips against a synthetic session's ground truth: per-label Chamfer of ``world_points()``."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.condition import ConditionClip
from hoicap.geometry import transform_points


def gt_box_prompts(session: Any, frame: int = 0) -> list[str]:
    """Mask-stage prompts ``name:x0,y0,x1,y1@F`` (pixels) around every GT instance of a synthetic session's
    first camera on ``frame``: the boxes a user would draw."""
    gt = session.gt
    if gt is None:
        raise InputError(f"{session.root} has no ground truth (gt/); prompts from GT need a synthetic capture")
    m = gt.masks(gt.camera_names[0], frame)
    out = []
    for k in np.unique(m):
        if k == 0:
            continue
        ys, xs = np.nonzero(m == k)
        out.append(f"{gt.label_names[int(k)]}:{xs.min()},{ys.min()},{xs.max()},{ys.max()}@{frame}")
    return out


def evaluate_clip(clip: ConditionClip, session: Any, scan_to_gt: np.ndarray | None = None) -> dict[str, Any]:
    """Per label: mean over frames of the mean distance (m) from the clip's real points to the GT surface.

    ``clip.world_points()`` are mapped by ``scan_to_gt`` (4x4 similarity, e.g. from
    :func:`hoicap.reconstruct.gt_eval.gt_from_scan`; identity for rig / sensor poses) and compared with the GT
    surface samples of the same label *name* at each clip frame's source frame (the one-sided term "points ->
    GT surface", see :func:`hoicap.reconstruct.metrics.chamfer_by_label`). Padding (label 0) is ignored.
    """
    from hoicap.reconstruct.metrics import chamfer_by_label

    gt = session.gt
    if gt is None:
        raise InputError(f"{session.root} has no ground truth (gt/); only synthetic captures can be measured")
    src_frames = clip.provenance.get("source_frames")
    session_frames = clip.provenance.get("session_frames", src_frames)
    if session_frames is None or len(session_frames) != clip.num_frames:
        raise InputError("the clip's provenance lacks its source frames; it was not made by hoicap's builder")
    by_name = {v: k for k, v in gt.label_names.items()}
    remap = np.zeros(256, np.uint8)
    for k, v in clip.label_names.items():
        remap[k] = by_name.get(v, 0)
    T = np.eye(4) if scan_to_gt is None else np.asarray(scan_to_gt, dtype=np.float64)
    world = clip.world_points()
    per: dict[str, list[float]] = {}
    for t, f in enumerate(session_frames):
        lab = remap[clip.labels[t]]
        if clip.n_real[t] == 0:
            continue
        xyz = transform_points(T, world[t])
        g_xyz, g_lab = gt.points(int(f))
        for name, r in chamfer_by_label(xyz, lab, g_xyz, g_lab, gt.normals(int(f)), gt.label_names).items():
            per.setdefault(name, []).append(r["mean_m"])
    return {"chamfer_mean_m": {k: float(np.mean(v)) for k, v in per.items()},
            "chamfer_max_frame_m": {k: float(np.max(v)) for k, v in per.items()},
            "frames": {k: len(v) for k, v in per.items()}}


def evaluate_scan_clips(scan_root: Any, session: Any) -> dict[str, Any]:
    """:func:`evaluate_clip` for every clip of a scan, its world aligned to the GT by the scan's poses (Sim(3))."""
    from pathlib import Path

    from hoicap import io as hio
    from hoicap.formats.scan import Scan
    from hoicap.reconstruct.gt_eval import gt_from_scan

    scan = Scan.read(scan_root)
    sel = [int(n) for n in scan.frame_names]
    T, pose = gt_from_scan(scan, session.gt.cam_from_world(scan.doc.camera)[sel])
    index = hio.read_json(Path(scan_root) / "conditions" / "index.json")
    clips = {e["name"]: evaluate_clip(ConditionClip.read(Path(scan_root) / "conditions" / e["file"]), session, T)
             for e in index["clips"]}
    return {"clips": clips, "pose": {k: v for k, v in pose.items() if k not in ("R", "t", "errors_m")}}
