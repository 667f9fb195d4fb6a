"""CPU ray casting (Open3D ``RaycastingScene``): RGB with Lambertian shading and cast shadows, z-depth, labels.

One ``cast_rays`` per camera per frame; one ``test_occlusions`` per camera per
frame for the shadows. Each mesh added to the scene is one instance: its
geometry id maps to the instance label, and hits are shaded from the mesh's
interpolated vertex normals and its procedural albedo at the interpolated
texture coordinates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hoicap.capture.synthetic.mesh import Mesh, box, lathe, rect
from hoicap.capture.synthetic.textures import Texture, feature_rich

Albedo = Callable[[np.ndarray, np.ndarray], np.ndarray]

TABLE_SIZE = (1.2, 0.9)  # m, x by y, top at z = 0
FLOOR_Z = -0.74
ROOM_RADIUS = 2.2
EXPOSURE = 1.3  # camera gain applied to the shaded colour before clipping


@dataclass
class Instance:
    """A mesh in world coordinates with its label (0 = background) and albedo function."""

    mesh: Mesh
    label: int
    albedo: Albedo
    #: static, world-fixed geometry: shaded with face normals, textured at the hit point (faster)
    flat: bool = False


@dataclass(frozen=True)
class Light:
    """A point light (world position, m) plus ambient light; ``shadows`` casts shadow rays."""

    position: np.ndarray
    ambient: float
    intensity: float
    shadows: bool = True


def environment(rng: np.random.Generator) -> list[Instance]:
    """Table, floor and the surrounding wall, with seeded feature-rich textures (label 0)."""
    wood = np.array([0.62, 0.45, 0.30]) * rng.uniform(0.8, 1.15, 3)
    table_tex = Texture(feature_rich(rng, 900, 1200, 900, np.clip(wood, 0, 1), scale=0.8), TABLE_SIZE)
    floor_tex = Texture(feature_rich(rng, 768, 768, 150, np.array([0.45, 0.45, 0.5]), scale=2.0), (6.0, 6.0))
    wall_base = np.clip(np.array([0.78, 0.76, 0.70]) * rng.uniform(0.85, 1.1, 3), 0, 1)
    circ = 2 * np.pi * ROOM_RADIUS
    wall_tex = Texture(feature_rich(rng, 512, 2048, 700, wall_base, scale=1.5), (circ, 2.0 - FLOOR_Z), wrap=True)

    table = box((TABLE_SIZE[0], TABLE_SIZE[1], 0.04), subdiv=1)
    table.vertices[:, 2] -= 0.04
    table.local = table.vertices.copy()
    floor = rect(6.0, 6.0)
    floor.vertices += [-3.0, -3.0, FLOOR_Z]
    floor.normals = -floor.normals
    floor.local = floor.vertices.copy()
    wall = lathe(np.array([[ROOM_RADIUS, 2.0], [ROOM_RADIUS, FLOOR_Z]]), segments=96)
    wall.normals = -wall.normals
    wall.local = wall.vertices.copy()

    def table_albedo(p: np.ndarray, fp: np.ndarray) -> np.ndarray:
        return table_tex.sample(p[:, 0] + TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2 - p[:, 1], fp)

    def floor_albedo(p: np.ndarray, fp: np.ndarray) -> np.ndarray:
        return floor_tex.sample(p[:, 0] + 3.0, 3.0 - p[:, 1], fp)

    def wall_albedo(p: np.ndarray, fp: np.ndarray) -> np.ndarray:
        ang = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        return wall_tex.sample(ang * ROOM_RADIUS, 2.0 - p[:, 2], fp)

    return [Instance(table, 0, table_albedo, flat=True), Instance(floor, 0, floor_albedo, flat=True),
            Instance(wall, 0, wall_albedo, flat=True)]


class FrameScene:
    """The ray-casting scene of one time step (all instances at their poses)."""

    def __init__(self, instances: Sequence[Instance]) -> None:
        import open3d as o3d

        self.o3d = o3d
        self.instances = list(instances)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.labels = np.zeros(len(self.instances), np.uint8)
        self._f32 = [(inst.mesh.normals.astype(np.float32), inst.mesh.local.astype(np.float32))
                     for inst in self.instances]
        for inst in self.instances:
            gid = self.scene.add_triangles(o3d.core.Tensor(inst.mesh.vertices.astype(np.float32)),
                                           o3d.core.Tensor(inst.mesh.triangles.astype(np.uint32)))
            self.labels[gid] = inst.label

    def render(self, rays_cam: np.ndarray, cam_from_world: np.ndarray, fx: float, light: Light,
               rng: np.random.Generator, background: np.ndarray) -> dict[str, np.ndarray]:
        """RGB uint8 [H, W, 3], noise-free z-depth float32 [H, W] (m, NaN = miss), labels uint8 [H, W],
        cosine of the incidence angle [H, W] (for the depth noise model).

        ``rays_cam`` [H, W, 3]: camera-frame ray directions with z = 1 (:meth:`CameraModel.rays_cam`).
        """
        o3d = self.o3d
        H, W = rays_cam.shape[:2]
        R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        centre = -R.T @ t
        rc = rays_cam.reshape(-1, 3).astype(np.float32)
        inv_len = 1.0 / np.sqrt(np.sum(rc * rc, axis=1))
        rays = np.empty((len(rc), 6), np.float32)
        rays[:, :3] = centre
        rays[:, 3:] = rc @ R.astype(np.float32)  # world directions (camera z = 1): t_hit is the z-depth
        ans = self.scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
        th = ans["t_hit"].numpy()
        idx = np.flatnonzero(np.isfinite(th))
        g_hit = ans["geometry_ids"].numpy()[idx].astype(np.int64)
        order = np.argsort(g_hit, kind="stable")
        idx, g_hit = idx[order], g_hit[order]
        prim = ans["primitive_ids"].numpy()[idx]
        uvs = ans["primitive_uvs"].numpy()[idx]
        t_hit = th[idx]
        dn = rays[idx, 3:] * inv_len[idx, None]
        p = centre.astype(np.float32) + rays[idx, 3:] * t_hit[:, None]
        w1, w2 = uvs[:, :1], uvs[:, 1:2]
        w0 = 1.0 - w1 - w2
        normal = np.empty((len(idx), 3), np.float32)
        albedo = np.empty((len(idx), 3), np.float32)
        bounds = np.searchsorted(g_hit, np.arange(len(self.instances) + 1))
        fnormals = ans["primitive_normals"].numpy()
        for g, inst in enumerate(self.instances):
            a, b = bounds[g], bounds[g + 1]
            if a == b:
                continue
            if inst.flat:
                normal[a:b] = fnormals[idx[a:b]]
                local = p[a:b]
            else:
                tri = inst.mesh.triangles[prim[a:b]]
                wa, wb, wc = w0[a:b], w1[a:b], w2[a:b]
                nv, lv = self._f32[g]
                n = wa * nv[tri[:, 0]] + wb * nv[tri[:, 1]] + wc * nv[tri[:, 2]]
                normal[a:b] = n / (np.sqrt(np.sum(n * n, axis=1, keepdims=True)) + 1e-12)
                local = wa * lv[tri[:, 0]] + wb * lv[tri[:, 1]] + wc * lv[tri[:, 2]]
            cos = np.abs(np.sum(normal[a:b] * dn[a:b], axis=1))
            albedo[a:b] = inst.albedo(local, t_hit[a:b] / np.float32(fx) / np.maximum(cos, np.float32(0.2)))
        ndot = np.sum(normal * dn, axis=1)
        normal *= np.where(ndot > 0, -1.0, 1.0).astype(np.float32)[:, None]
        cos_inc = np.abs(ndot)
        to_light = (light.position - p).astype(np.float32)
        lit = np.clip(np.sum(normal * to_light, axis=1) / np.sqrt(np.sum(to_light * to_light, axis=1)), 0.0, 1.0)
        if light.shadows and len(idx):
            srays = np.empty((len(idx), 6), np.float32)
            srays[:, :3] = p + normal * 2e-3
            srays[:, 3:] = to_light
            occ = self.scene.test_occlusions(o3d.core.Tensor(srays), tnear=1e-4, tfar=1.0, nthreads=1).numpy()
            lit = lit * np.where(occ, 0.12, 1.0).astype(np.float32)
        shade = (light.ambient + (1.0 - light.ambient) * light.intensity * lit) * np.float32(EXPOSURE)
        rgb = np.empty((H * W, 3), np.float32)
        rgb[:] = background
        rgb[idx] = albedo * shade[:, None]
        rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(1.0 / 255.0)  # sensor noise
        depth = np.full(H * W, np.nan, np.float32)
        depth[idx] = t_hit
        labels = np.zeros(H * W, np.uint8)
        labels[idx] = self.labels[g_hit]
        cinc = np.zeros(H * W, np.float32)
        cinc[idx] = cos_inc
        return {"rgb": np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8).reshape(H, W, 3),
                "depth": depth.reshape(H, W), "labels": labels.reshape(H, W), "cos_incidence": cinc.reshape(H, W)}
