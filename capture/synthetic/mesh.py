"""Triangle meshes in numpy and the procedural primitives the scenes are made of.

Every primitive carries, per vertex, its normal and a ``local`` coordinate (metres,
in the frame of the part it belongs to) that procedural textures are evaluated
at, so a texture sticks to a moving surface.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """Vertices [V, 3] (m), triangles [T, 3] int32, vertex normals [V, 3], texture coordinates ``local`` [V, 3]."""

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    local: np.ndarray

    def transformed(self, T: np.ndarray) -> Mesh:
        """The mesh moved by a 4x4 rigid transform (``local`` unchanged)."""
        R, t = T[:3, :3], T[:3, 3]
        return Mesh(self.vertices @ R.T + t, self.triangles, self.normals @ R.T, self.local)

    def mirrored_y(self) -> Mesh:
        """Mirror across the xz-plane (left hand from right), keeping triangles outward-facing."""
        s = np.array([1.0, -1.0, 1.0])
        return Mesh(self.vertices * s, self.triangles[:, ::-1].copy(), self.normals * s, self.local * s)

    def face_areas(self) -> np.ndarray:
        v = self.vertices[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def concat(meshes: Sequence[Mesh]) -> Mesh:
    """One mesh from several (vertex indices offset)."""
    offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(np.concatenate([m.vertices for m in meshes]),
                np.concatenate([m.triangles + o for m, o in zip(meshes, offs, strict=True)]).astype(np.int32),
                np.concatenate([m.normals for m in meshes]), np.concatenate([m.local for m in meshes]))


def _grid_triangles(rows: int, cols: int, wrap: bool) -> np.ndarray:
    """Triangles of a rows x cols vertex grid (columns wrap around when ``wrap``)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    c1 = (c + 1) % cols
    a, b, d, e = r * cols + c, r * cols + c1, (r + 1) * cols + c, (r + 1) * cols + c1
    tri = np.concatenate([np.stack([a, d, b], -1).reshape(-1, 3), np.stack([b, d, e], -1).reshape(-1, 3)])
    return tri.astype(np.int32)


def lathe(profile: np.ndarray, segments: int = 32) -> Mesh:
    """Surface of revolution about +z of a profile [P, 2] of (radius, z) points, in order along the surface."""
    profile = np.asarray(profile, dtype=np.float64)
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    r, z = profile[:, 0], profile[:, 1]
    ca, sa = np.cos(ang), np.sin(ang)
    verts = np.stack([r[:, None] * ca, r[:, None] * sa, np.repeat(z[:, None], segments, 1)], -1).reshape(-1, 3)
    # profile normals: tangent rotated by -90 degrees in the (r, z) plane (outward for a ccw-traversed profile)
    tang = np.gradient(profile, axis=0)
    nr, nz = tang[:, 1], -tang[:, 0]
    ln = np.hypot(nr, nz) + 1e-12
    nr, nz = nr / ln, nz / ln
    normals = np.stack([nr[:, None] * ca, nr[:, None] * sa, np.repeat(nz[:, None], segments, 1)], -1).reshape(-1, 3)
    return Mesh(verts, _grid_triangles(len(profile), segments, wrap=True), normals, verts.copy())


def superellipsoid(axes: Sequence[float], exponent: float = 0.5, rings: int = 14, segments: int = 24) -> Mesh:
    """A (rounded-box-like for exponent < 1) superellipsoid centred at the origin with semi-axes ``axes`` (m)."""
    a = np.asarray(axes, dtype=np.float64)
    th = np.linspace(-np.pi / 2, np.pi / 2, rings)
    ph = np.linspace(-np.pi, np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")

    def f(w: np.ndarray, e: float) -> np.ndarray:
        return np.sign(w) * np.abs(w) ** e

    ct, st, cp, sp = np.cos(T), np.sin(T), np.cos(P), np.sin(P)
    v = np.stack([a[0] * f(ct, exponent) * f(cp, exponent), a[1] * f(ct, exponent) * f(sp, exponent),
                  a[2] * f(st, exponent)], -1).reshape(-1, 3)
    # normal of the implicit surface |x/a|^(2/e) + ... = 1
    q = 2.0 / exponent
    n = np.sign(v) * np.abs(v / a) ** (q - 1) / a
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    n[~np.isfinite(n).all(1)] = 0.0
    return Mesh(v, _grid_triangles(rings, segments, wrap=True), n, v.copy())


def capsule(p0: np.ndarray, p1: np.ndarray, r0: float, r1: float, segments: int = 12, cap_rings: int = 4) -> Mesh:
    """A tapered capsule from ``p0`` (radius ``r0``) to ``p1`` (radius ``r1``), metres."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    w = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    tmp = np.array([1.0, 0, 0]) if abs(w[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(w, tmp)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    # profile: (radius, position along the axis, axial normal component) from the p0 pole to the p1 pole
    a0 = np.linspace(-np.pi / 2, 0, cap_rings + 1)
    a1 = np.linspace(0, np.pi / 2, cap_rings + 1)
    rad = np.concatenate([r0 * np.cos(a0), r1 * np.cos(a1)])
    ax = np.concatenate([r0 * np.sin(a0), length + r1 * np.sin(a1)])
    nax = np.concatenate([np.sin(a0), np.sin(a1)])
    nrad = np.concatenate([np.cos(a0), np.cos(a1)])
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v  # [S, 3]
    verts = p0 + ax[:, None, None] * w + rad[:, None, None] * ring[None]
    normals = nax[:, None, None] * w + nrad[:, None, None] * ring[None]
    local = np.stack([np.broadcast_to(ax[:, None], (len(ax), segments)),
                      np.broadcast_to(np.cos(ang) * 0.01, (len(ax), segments)),
                      np.broadcast_to(np.sin(ang) * 0.01, (len(ax), segments))], -1)
    return Mesh(verts.reshape(-1, 3), _grid_triangles(len(ax), segments, wrap=True), normals.reshape(-1, 3),
                local.reshape(-1, 3) + p0)


def box(size: Sequence[float], subdiv: int = 4) -> Mesh:
    """An axis-aligned box with its base centred at the origin (z from 0 to size[2]), faces subdivided."""
    sx, sy, sz = (float(s) / 2 for s in size)
    faces = []
    g = np.linspace(-1.0, 1.0, subdiv + 1)
    A, B = np.meshgrid(g, g, indexing="ij")
    for axis in range(3):
        for sign in (-1.0, 1.0):
            pts = np.zeros(A.shape + (3,))
            o1, o2 = [k for k in range(3) if k != axis]
            pts[..., axis] = sign
            pts[..., o1], pts[..., o2] = (A, B) if sign > 0 else (B, A)
            v = (pts * [sx, sy, sz]).reshape(-1, 3) + [0, 0, sz]
            n = np.zeros_like(v)
            n[:, axis] = sign
            if axis == 1:  # keep outward winding for the y faces (cyclic axis order)
                tri = _grid_triangles(subdiv + 1, subdiv + 1, wrap=False)[:, ::-1]
            else:
                tri = _grid_triangles(subdiv + 1, subdiv + 1, wrap=False)
            faces.append(Mesh(v, tri.copy(), n, v.copy()))
    return concat(faces)


def tube_arc(center: np.ndarray, radius: float, tube: float, a0: float, a1: float, plane: str = "xz",
             steps: int = 16, segments: int = 10) -> Mesh:
    """A tube of radius ``tube`` along a circular arc (angles a0..a1, rad) in the ``xz`` plane (handles)."""
    meshes = []
    ang = np.linspace(a0, a1, steps + 1)
    pts = np.stack([radius * np.cos(ang), np.zeros_like(ang), radius * np.sin(ang)], -1) + np.asarray(center)
    for i in range(steps):
        meshes.append(capsule(pts[i], pts[i + 1], tube, tube, segments=segments, cap_rings=2))
    return concat(meshes)


def rect(width: float, height: float) -> Mesh:
    """A rectangle in the z = 0 plane, x in [0, width], y in [0, height], normal -z (a ChArUco board's face)."""
    v = np.array([[0, 0, 0], [width, 0, 0], [width, height, 0], [0, height, 0]], dtype=np.float64)
    tri = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    n = np.tile([0.0, 0.0, -1.0], (4, 1))
    return Mesh(v, tri, n, v.copy())


def surface_samples(mesh: Mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted samples: triangle indices [n] and barycentric weights [n, 3] (fixed per topology)."""
    area = mesh.face_areas()
    tri = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], -1)
    return tri, bary


def eval_samples(mesh: Mesh, tri: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points [n, 3] and unit face normals [n, 3] of samples from :func:`surface_samples` on ``mesh``."""
    v = mesh.vertices[mesh.triangles[tri]]  # [n, 3, 3]
    pts = np.einsum("nk,nkd->nd", bary, v)
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-12
    vn = np.einsum("nk,nkd->nd", bary, mesh.normals[mesh.triangles[tri]])
    fn *= np.sign(np.sum(fn * vn, axis=1, keepdims=True) + 1e-12)  # orient like the vertex normals (outward)
    return pts, fn
