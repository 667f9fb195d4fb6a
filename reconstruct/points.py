"""Per-frame world points: back-projection, colour, confidence, labels, consistency and outlier removal."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoicap.geometry import (
    invert_pose,
    pixel_rays,
    transform_points,
)
from hoicap.reconstruct.config import PointsConfig

#: the background is sampled down to its share of the cap plus this fraction before the outlier removal
#: (the removal drops 2-6 % of a typical cloud: the share stays full)
BACKGROUND_MARGIN = 0.25


@dataclass(frozen=True)
class Cloud:
    """Points of one frame (world metres)."""

    xyz: np.ndarray  # float32 [N, 3]
    colors: np.ndarray  # uint8 [N, 3]
    confidence: np.ndarray  # float32 [N] in [0, 1]
    labels: np.ndarray  # uint8 [N]


def consistency(depth: np.ndarray, cam_from_world: np.ndarray, K: np.ndarray,
                others: list[tuple[np.ndarray, np.ndarray, np.ndarray]], tol: float,
                require_seen: bool = False, min_agree: int = 1) -> np.ndarray:
    """Multi-view check of a depth map [H, W] (m) against other views' (depth, cam_from_world, K).

    A view *sees* a pixel's 3D point when the point projects into it where it has depth and is not hidden
    behind a nearer surface there; it *agrees* when its depth differs by at most ``tol`` x depth. A pixel
    passes when at least ``min_agree`` views agree (fewer when fewer see it); pixels seen by no other view
    pass (``require_seen=False``: e.g. occluded from the others) or fail (``require_seen=True``: only
    confirmed pixels pass).
    """
    H, W = depth.shape
    n_agree = np.zeros((H, W), np.int32)
    n_seen = np.zeros((H, W), np.int32)
    rays = pixel_rays(K, (W, H))
    pc = np.concatenate([rays * depth[..., None], depth[..., None]], axis=-1).reshape(-1, 3)
    valid = np.isfinite(pc).all(axis=1)
    world = transform_points(invert_pose(cam_from_world), pc[valid])
    for d_j, T_j, K_j in others:
        q = transform_points(T_j, world)
        z = q[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(q[:, 0] / z * K_j[0, 0] + K_j[0, 2]).astype(np.int64, copy=False)
            v = np.rint(q[:, 1] / z * K_j[1, 1] + K_j[1, 2]).astype(np.int64, copy=False)
        Hj, Wj = d_j.shape
        inside = (z > 0) & (u >= 0) & (u < Wj) & (v >= 0) & (v < Hj)
        dj = np.full(len(z), np.nan)
        dj[inside] = d_j[v[inside], u[inside]]
        seen = np.isfinite(dj)
        agree = seen & (np.abs(dj - z) <= tol * z)
        # a point hidden behind a nearer surface in view j is not a contradiction
        occluded = seen & (dj < z * (1 - tol))
        s = np.zeros(H * W, bool)
        a = np.zeros(H * W, bool)
        s[np.flatnonzero(valid)] = seen & ~occluded
        a[np.flatnonzero(valid)] = agree
        n_seen += s.reshape(H, W)
        n_agree += a.reshape(H, W)
    if require_seen:
        return n_agree >= max(1, min_agree)
    return (n_seen == 0) | (n_agree >= np.minimum(max(1, min_agree), n_seen))


def consistent_pixels(depth: np.ndarray, confidence: np.ndarray, cam_from_world: np.ndarray, K: np.ndarray,
                      others: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], cfg: PointsConfig,
                      require_seen: bool) -> np.ndarray:
    """The points stage's multi-view check: keep-mask [H, W] of ``depth`` against ``others``' (depth,
    confidence, cam_from_world, K), whose pixels below ``cfg.min_confidence`` count as no depth."""
    views = [(np.where(c >= cfg.min_confidence, d, np.nan), T, Kj) for d, c, T, Kj in others
             if np.isfinite(T).all()]
    if not views:
        return np.zeros(depth.shape, bool) if require_seen else np.ones(depth.shape, bool)
    d = np.where(confidence >= cfg.min_confidence, depth, np.nan)
    return consistency(d, cam_from_world, K, views, cfg.consistency_tol, require_seen, cfg.consistency_min_agree)


def remove_outliers(xyz: np.ndarray, neighbors: int, std_ratio: float) -> np.ndarray:
    """Boolean keep-mask [N] of Open3D's statistical outlier removal (legacy API)."""
    if neighbors <= 0 or len(xyz) <= neighbors:
        return np.ones(len(xyz), bool)
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=neighbors, std_ratio=std_ratio)
    keep = np.zeros(len(xyz), bool)
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def frame_points(rgb: np.ndarray, depth: np.ndarray, confidence: np.ndarray, labels: np.ndarray | None,
                 K: np.ndarray, cam_from_world: np.ndarray, cfg: PointsConfig, dist: list[float] | None = None,
                 keep: np.ndarray | None = None, rng: np.random.Generator | None = None) -> tuple[Cloud, dict]:
    """World points of one frame from its depth (m) [H, W], confidence [H, W], RGB [H, W, 3], labels [H, W].

    Keeps pixels with finite depth and confidence >= ``cfg.min_confidence`` (and ``keep`` when given),
    removes statistical outliers per label (so a hand is not cleaned against the table), caps the count at
    ``cfg.max_points`` keeping labelled points first. The background (label 0) is sampled down to its share of
    the cap (+25 %) before the outlier removal, which then costs ~0.1 s instead of ~0.5 s on a 640x480 RGB-D
    frame; labelled points are cleaned whole. Returns the cloud and counts of what was dropped.
    """
    H, W = depth.shape
    rng = rng or np.random.default_rng(cfg.seed)
    ok = np.isfinite(depth) & (depth > 0) & (confidence >= cfg.min_confidence)
    if keep is not None:
        ok &= keep
    rays = pixel_rays(K, (W, H), dist)
    z = depth[ok].astype(np.float64)
    pc = np.concatenate([rays[ok] * z[:, None], z[:, None]], axis=1)
    xyz = transform_points(invert_pose(cam_from_world), pc)
    lab = labels[ok].astype(np.uint8) if labels is not None else np.zeros(len(z), np.uint8)
    col, conf = rgb[ok], confidence[ok].astype(np.float32)
    info = {"valid_pixels": int(ok.sum())}
    capped = 0
    n_lab = int((lab > 0).sum())
    bg_budget = max(cfg.max_points - n_lab, 0) * (1 + BACKGROUND_MARGIN)
    if len(xyz) - n_lab > bg_budget:  # (BACKGROUND_MARGIN = inf turns this off: the benchmark's baseline)
        bg_budget = int(np.ceil(bg_budget))
        # the background beyond its share of the cap would be dropped after cleaning anyway: sample it down
        # first, so the outlier removal (k-NN, superlinear in the count) cleans ~50k points, not ~300k
        rest = np.flatnonzero(lab == 0)
        pick = np.sort(np.concatenate([np.flatnonzero(lab > 0), rng.choice(rest, bg_budget, replace=False)]))
        capped = len(xyz) - len(pick)
        xyz, col, conf, lab = xyz[pick], col[pick], conf[pick], lab[pick]
    keep_o = np.ones(len(xyz), bool)
    for value in np.unique(lab):
        sel = np.flatnonzero(lab == value)
        keep_o[sel] = remove_outliers(xyz[sel], cfg.outlier_neighbors, cfg.outlier_std)
    info["outliers_removed"] = int((~keep_o).sum())
    xyz, col, conf, lab = xyz[keep_o], col[keep_o], conf[keep_o], lab[keep_o]
    if len(xyz) > cfg.max_points:
        labelled = np.flatnonzero(lab > 0)
        rest = np.flatnonzero(lab == 0)
        if len(labelled) >= cfg.max_points:
            pick = rng.choice(labelled, cfg.max_points, replace=False)
        else:
            pick = np.concatenate([labelled, rng.choice(rest, cfg.max_points - len(labelled), replace=False)])
        pick.sort()
        capped += len(xyz) - len(pick)
        xyz, col, conf, lab = xyz[pick], col[pick], conf[pick], lab[pick]
    if capped:
        info["capped"] = int(capped)
    return Cloud(xyz.astype(np.float32), col.astype(np.uint8), np.clip(conf, 0, 1), lab), info
