"""Physical plausibility of hand/object geometry (SIGHT, InterHandGen): interpenetration depth and volume, and
the contact ratio. Inputs are in metres (hoicap's convention); results in cm and cm^3.

* penetration depth of a frame: the largest distance from a hand point inside the object to the object's
  surface; the sequence value is the maximum over frames (cm).
* penetration volume of a frame: the volume inside both the closed hand mesh and the closed object mesh,
  counted on a grid of 1 mm voxels (voxel centres tested for occupancy in both); reported as the mean and the
  maximum over frames (cm^3).
* contact ratio of a frame: the fraction of hand points within 5 mm of the object (on or inside its surface
  counts as within); the sequence value is the mean over frames.

Every failure raises (:class:`~hoicap.errors.InputError`): empty or non-finite points, meshes that are not
closed (each edge must be shared by exactly two faces), a voxel grid too large. InterHandGen's released code
returns 0 on such failures, which would read as "no penetration".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hoicap.errors import InputError, MissingDependencyError

CONTACT_THRESHOLD_M = 0.005
VOXEL_M = 0.001
MAX_VOXELS = 50_000_000


@dataclass(frozen=True)
class TriMesh:
    """A closed triangle mesh: vertices ``[V, 3]`` float (metres), faces ``[F, 3]`` int (counter-clockwise)."""

    vertices: np.ndarray
    faces: np.ndarray

    def check(self, what: str) -> None:
        v, f = np.asarray(self.vertices), np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise InputError(f"{what}: vertices must be [V >= 4, 3], got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
            raise InputError(f"{what}: faces must be [F >= 4, 3], got {f.shape}")
        if not np.isfinite(v).all():
            raise InputError(f"{what}: vertices contain NaN or inf")
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(f"{what}: face indices out of range [0, {len(v)})")
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        if (counts != 2).any():
            raise InputError(f"{what}: mesh is not closed ({int((counts != 2).sum())} edges not shared by exactly "
                             "two faces); inside/outside is undefined; close it (e.g. Open3D / trimesh fill_holes)")


def _scene(mesh: TriMesh) -> Any:
    try:
        import open3d as o3d
    except ImportError:
        raise MissingDependencyError("open3d (physical metrics)", "pip install open3d") from None
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def _points(p: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(p, np.float32)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise InputError(f"{what}: points must be [N > 0, 3], got {p.shape}")
    if not np.isfinite(p).all():
        raise InputError(f"{what}: points contain NaN or inf")
    return p


def _signed_distance(scene: Any, pts: np.ndarray) -> np.ndarray:
    import open3d as o3d

    d = scene.compute_signed_distance(o3d.core.Tensor(pts)).numpy()  # negative inside
    if not np.isfinite(d).all():
        raise InputError("signed distance to the object failed (non-finite values); check the object mesh")
    return d


def penetration_depth_cm(hand_points: np.ndarray, obj: TriMesh) -> float:
    """Largest depth of a hand point inside ``obj`` in cm (0 when no point is inside)."""
    obj.check("object mesh")
    d = _signed_distance(_scene(obj), _points(hand_points, "hand points"))
    return float(max(0.0, -d.min()) * 100.0)


def contact_ratio(hand_points: np.ndarray, obj: TriMesh, threshold_m: float = CONTACT_THRESHOLD_M) -> float:
    """Fraction of hand points within ``threshold_m`` (default 5 mm) of ``obj`` (inside counts as contact)."""
    obj.check("object mesh")
    d = _signed_distance(_scene(obj), _points(hand_points, "hand points"))
    return float((d <= threshold_m).mean())


def penetration_volume_cm3(hand: TriMesh, obj: TriMesh, voxel_m: float = VOXEL_M) -> float:
    """Volume inside both closed meshes in cm^3, counted on ``voxel_m`` (1 mm) voxels."""
    import open3d as o3d

    hand.check("hand mesh")
    obj.check("object mesh")
    lo = np.maximum(hand.vertices.min(0), obj.vertices.min(0))
    hi = np.minimum(hand.vertices.max(0), obj.vertices.max(0))
    if (hi <= lo).any():
        return 0.0
    n = np.ceil((hi - lo) / voxel_m).astype(np.int64)
    if int(n.prod()) > MAX_VOXELS:
        raise InputError(f"penetration volume needs {int(n.prod())} voxels of {voxel_m * 1000:g} mm (> {MAX_VOXELS}); "
                         "are the meshes in metres?")
    axes = [lo[i] + (np.arange(n[i]) + 0.5) * voxel_m for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    q = o3d.core.Tensor(grid)
    inside = (_scene(hand).compute_occupancy(q).numpy() > 0) & (_scene(obj).compute_occupancy(q).numpy() > 0)
    return float(inside.sum() * (voxel_m * 100.0) ** 3)


def physical_metrics(hand_points: Sequence[np.ndarray], objects: Sequence[TriMesh] | TriMesh,
                     hand_meshes: Sequence[TriMesh] | None = None) -> dict[str, Any]:
    """Sequence metrics over ``T`` frames: depth (cm, max), volume (cm^3, mean and max; needs ``hand_meshes``),
    contact ratio (mean). ``objects`` is one mesh per frame or one mesh for all frames."""
    T = len(hand_points)
    if T == 0:
        raise InputError("physical metrics need at least one frame of hand points")
    objs = [objects] * T if isinstance(objects, TriMesh) else list(objects)
    if len(objs) != T or (hand_meshes is not None and len(hand_meshes) != T):
        raise InputError(f"{T} frames of hand points but {len(objs)} object meshes"
                         + ("" if hand_meshes is None else f" and {len(hand_meshes)} hand meshes"))
    depth = [penetration_depth_cm(p, o) for p, o in zip(hand_points, objs, strict=True)]
    contact = [contact_ratio(p, o) for p, o in zip(hand_points, objs, strict=True)]
    out: dict[str, Any] = {"frames": T, "penetration_depth_cm": max(depth), "contact_ratio": float(np.mean(contact)),
                           "per_frame": {"penetration_depth_cm": depth, "contact_ratio": contact}}
    if hand_meshes is not None:
        vol = [penetration_volume_cm3(h, o) for h, o in zip(hand_meshes, objs, strict=True)]
        out["penetration_volume_cm3"] = float(np.mean(vol))
        out["penetration_volume_cm3_max"] = max(vol)
        out["per_frame"]["penetration_volume_cm3"] = vol
    return out
