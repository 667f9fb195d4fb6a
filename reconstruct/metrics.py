"""Measurements against ground truth: depth AbsRel, pose ATE after Sim(3) alignment, Chamfer to GT surfaces."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.geometry import invert_pose


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ~ s R src + t`` by least squares (Umeyama 1991). src, dst [N, 3] -> (s, R [3, 3], t [3])."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    var = (xs ** 2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def camera_centres(cam_from_world: np.ndarray) -> np.ndarray:
    """Camera centres in the world [F, 3] of ``cam_from_world`` [F, 4, 4]."""
    return invert_pose(cam_from_world)[:, :3, 3]


def ate(est_cam_from_world: np.ndarray, gt_cam_from_world: np.ndarray, with_scale: bool = True) -> dict[str, Any]:
    """Absolute trajectory error of camera centres after Sim(3) (or SE(3)) alignment of est onto gt.

    Frames with NaN poses are left out. Returns RMSE / mean / max (m of gt), the trajectory length (m),
    RMSE as a fraction of it, rotation errors (degrees) after alignment, the alignment (s, R, t) and the count.
    """
    est, gt = np.asarray(est_cam_from_world, np.float64), np.asarray(gt_cam_from_world, np.float64)
    ok = np.isfinite(est).all(axis=(1, 2)) & np.isfinite(gt).all(axis=(1, 2))
    if ok.sum() < 3:
        return {"frames": int(ok.sum()), "rmse_m": float("nan")}
    ce, cg = camera_centres(est[ok]), camera_centres(gt[ok])
    s, R, t = umeyama(ce, cg, with_scale)
    err = np.linalg.norm((s * ce @ R.T + t) - cg, axis=1)
    length = float(np.linalg.norm(np.diff(cg, axis=0), axis=1).sum())
    # rotation: world_from_cam_gt vs the aligned estimate (R applied to the estimate's world)
    rot_err = []
    for Te, Tg in zip(est[ok], gt[ok], strict=True):
        Rwc_e = R @ Te[:3, :3].T
        Rwc_g = Tg[:3, :3].T
        c = (np.trace(Rwc_e.T @ Rwc_g) - 1) / 2
        rot_err.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    rmse = float(np.sqrt(np.mean(err ** 2)))
    return {"frames": int(ok.sum()), "rmse_m": rmse, "mean_m": float(err.mean()), "max_m": float(err.max()),
            "trajectory_length_m": length, "rmse_fraction_of_length": rmse / length if length > 0 else float("nan"),
            "rotation_mean_deg": float(np.mean(rot_err)), "rotation_max_deg": float(np.max(rot_err)),
            "scale": s, "R": R.tolist(), "t": t.tolist(), "errors_m": err.tolist()}


def sim3_matrix(s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 similarity ``x -> s R x + t``."""
    T = np.eye(4)
    T[:3, :3] = s * np.asarray(R)
    T[:3, 3] = t
    return T


def abs_rel(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean |pred - gt| / gt over pixels where both are finite and > 0 (and ``mask``), [H, W] each."""
    ok = np.isfinite(pred) & np.isfinite(gt) & (gt > 0) & (pred > 0)
    if mask is not None:
        ok &= mask
    return float(np.mean(np.abs(pred[ok] - gt[ok]) / gt[ok])) if ok.any() else float("nan")


def surface_distance(pred: np.ndarray, gt: np.ndarray, gt_normals: np.ndarray | None = None) -> np.ndarray:
    """Distance (m) of each predicted point [N, 3] to the GT surface sampled by ``gt`` [M, 3].

    With normals [M, 3], the distance to the tangent plane of the nearest sample (capped by the point
    distance), which removes the bias of a sparse sampling; else the distance to the nearest sample.
    """
    from scipy.spatial import cKDTree

    if len(pred) == 0 or len(gt) == 0:
        return np.zeros(0)
    d, j = cKDTree(gt).query(pred, k=1)
    if gt_normals is None:
        return d
    plane = np.abs(np.einsum("ij,ij->i", pred - gt[j], gt_normals[j]))
    return np.minimum(plane, d)


def chamfer_by_label(xyz: np.ndarray, labels: np.ndarray, gt_xyz: np.ndarray, gt_labels: np.ndarray,
                     gt_normals: np.ndarray | None = None, names: dict[int, str] | None = None,
                     min_points: int = 20) -> dict[str, dict[str, float]]:
    """Per label (> 0): mean and median distance (m) from the labelled points to that label's GT surface.

    This is the one-sided Chamfer term "labelled points -> GT surface points": the GT samples cover the
    whole surface, hidden sides included, so the other direction would measure visibility, not accuracy.
    """
    out: dict[str, dict[str, float]] = {}
    for lab in sorted(set(np.unique(labels).tolist()) - {0}):
        sel, gsel = labels == lab, gt_labels == lab
        if sel.sum() < min_points or not gsel.any():
            continue
        d = surface_distance(xyz[sel], gt_xyz[gsel], None if gt_normals is None else gt_normals[gsel])
        name = (names or {}).get(int(lab), str(lab))
        out[name] = {"mean_m": float(d.mean()), "median_m": float(np.median(d)), "p90_m": float(np.quantile(d, 0.9)),
                     "points": int(sel.sum())}
    return out
