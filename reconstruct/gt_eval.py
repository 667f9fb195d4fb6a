"""Measure a scan against a synthetic session's ground truth: pose ATE, depth AbsRel, per-label Chamfer."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose, transform_points
from hoicap.reconstruct.metrics import abs_rel, ate, camera_centres, chamfer_by_label, sim3_matrix


def gt_from_scan(scan: Scan, gt_cam_from_world: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """The 4x4 similarity taking scan-world points into the GT world, and the pose ATE.

    Sim(3) on camera centres when they span more than 1 cm; else (a static camera / rig) the rigid
    transform of the first posed frame (calibrated poses are metric: no scale).
    """
    est = scan.cam_from_world
    ok = np.flatnonzero(np.isfinite(est[:, 0, 0]))
    if len(ok) == 0:
        raise InputError(f"{scan.root}: no frame is posed")
    c = camera_centres(est[ok])
    if len(ok) >= 3 and np.ptp(c, axis=0).max() > 0.01:
        res = ate(est, gt_cam_from_world)
        return sim3_matrix(res["scale"], np.asarray(res["R"]), np.asarray(res["t"])), res
    k = ok[0]
    return invert_pose(gt_cam_from_world[k]) @ est[k], {"static": True}


def _moving(gt: Any, sel: list[int], tol: float = 0.001) -> dict[tuple[int, str], bool]:
    """(scan frame, label name) -> whether the label's GT surface samples (the same samples in every frame)
    moved more than ``tol`` (m, mean) to the previous or next scan frame."""
    pts = [gt.points(i) for i in sel]
    out: dict[tuple[int, str], bool] = {}
    for k in range(len(sel)):
        for lab, name in gt.label_names.items():
            m = False
            for j in (k - 1, k + 1):
                if 0 <= j < len(sel):
                    a, b = pts[k][0][pts[k][1] == lab], pts[j][0][pts[j][1] == lab]
                    if len(a) and len(a) == len(b):
                        m |= float(np.linalg.norm(a - b, axis=1).mean()) > tol
            out[(k, name)] = m
    return out


def evaluate_scan(scan: Scan, session: Session, min_confidence: float = 0.0) -> dict[str, Any]:
    """Per-frame and mean Chamfer (labelled points -> GT surface, m) per label, depth AbsRel, pose ATE."""
    gt = session.gt
    if gt is None:
        raise InputError(f"{session.root} has no ground truth (gt/); only synthetic captures can be measured")
    cam = scan.doc.camera
    sel = [int(n) for n in scan.frame_names]
    gt_T = gt.cam_from_world(cam)[sel]
    T, pose_res = gt_from_scan(scan, gt_T)
    scale = float(np.cbrt(np.linalg.det(T[:3, :3])))
    per_label: dict[str, list[float]] = {}
    split: dict[str, dict[str, list[float]]] = {"static": {}, "moving": {}}
    counts: dict[str, dict[str, int]] = {"static": {}, "moving": {}}
    moving = _moving(gt, sel)
    rels = []
    for k, i in enumerate(sel):
        d = scan.depth(k)
        if d is not None:
            # depth in GT units: the scan's depth times the alignment scale
            rels.append(abs_rel(d[0] * scale, gt.depth(cam, i), d[1] >= max(min_confidence, 1e-6)))
        try:
            p = scan.points(k)
        except FileNotFoundError:
            continue
        sel_c = p.confidence >= min_confidence
        xyz = transform_points(T, p.xyz[sel_c])
        g_xyz, g_lab = gt.points(i)
        res = chamfer_by_label(xyz, p.labels[sel_c], g_xyz, g_lab, gt.normals(i), gt.label_names)
        for name, r in res.items():
            per_label.setdefault(name, []).append(r["mean_m"])
            kind = "moving" if moving.get((k, name)) else "static"
            split[kind].setdefault(name, []).append(r["mean_m"])
        for lab in np.unique(p.labels[sel_c]):
            name = gt.label_names.get(int(lab))
            if name is not None:
                kind = "moving" if moving.get((k, name)) else "static"
                counts[kind][name] = counts[kind].get(name, 0) + int((p.labels[sel_c] == lab).sum())
    out: dict[str, Any] = {
        "chamfer_mean_m": {k: float(np.mean(v)) for k, v in per_label.items()},
        "chamfer_max_frame_m": {k: float(np.max(v)) for k, v in per_label.items()},
        "depth_abs_rel": float(np.nanmean(rels)) if rels else float("nan"),
        # frames where the label moved (> 1 mm mean GT displacement to a neighbouring frame) vs not
        "chamfer_static_mean_m": {k: float(np.mean(v)) for k, v in split["static"].items()},
        "chamfer_moving_mean_m": {k: float(np.mean(v)) for k, v in split["moving"].items()},
        "points_static": counts["static"], "points_moving": counts["moving"],
    }
    if "rmse_m" in pose_res:
        out["ate"] = {k: v for k, v in pose_res.items() if k not in ("R", "t", "errors_m")}
    return out
