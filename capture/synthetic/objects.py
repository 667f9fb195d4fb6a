"""The procedural object library: mug, kettle, bottle, box, cylinder, bowl, ChArUco board.

Object frame: z up, origin at the centre of the base (the object stands on the
table at z = 0 when its pose is a pure translation in x, y). The board's frame
is OpenCV's ChArUco board frame instead (origin at the top-left corner of the
printed face, x along the columns, y along the rows, the face at z = 0 looking
towards -z), so ``world_from_object`` maps ``board.getChessboardCorners()``
into the world.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hoicap.capture.synthetic.mesh import Mesh, box, capsule, concat, lathe, rect, tube_arc
from hoicap.capture.synthetic.textures import Noise3D, Texture, charuco_image, palette

KINDS = ("mug", "kettle", "bottle", "box", "cylinder", "bowl")

Albedo = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (local [N, 3], footprint m [N]) -> rgb [N, 3]


@dataclass
class SceneObject:
    """An object instance: mesh in its own frame, how it looks, and where a hand holds it."""

    name: str
    kind: str
    mesh: Mesh
    albedo: Albedo
    height: float
    #: side-grasp cylinder: axis (x, y) in the object frame, radius (m) from the axis to the surface
    grasp_axis: tuple[float, float] = (0.0, 0.0)
    grasp_radius: float = 0.04
    #: the angle (rad, about z in the object frame) the grasp axis may be approached from (handles)
    grasp_angle: float | None = None
    size: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "height_m": round(self.height, 5),
                **{k: round(v, 5) for k, v in self.size.items()}, **self.extra}


def _pattern_albedo(rng: np.random.Generator, noise: Noise3D) -> Albedo:
    """A colour, a second colour in a random pattern (stripes, checks, dots, band) and fine noise."""
    c1, c2 = palette(rng, 2)
    kind = int(rng.integers(0, 4))
    freq = float(rng.uniform(40, 110))
    offset = rng.uniform(0, 50, 3)

    def albedo(local: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        x, y, z = local[:, 0], local[:, 1], local[:, 2]
        ang = np.arctan2(y, x)
        if kind == 0:
            m = np.sin(z * freq) > 0.2
        elif kind == 1:
            m = (np.floor(z * freq / 3) + np.floor(ang * 6 / np.pi)) % 2 == 0
        elif kind == 2:
            m = noise(local * freq / 2 + offset) > 0.62
        else:
            m = (np.sin(z * freq * 0.5) > 0.6) | (noise(local * 30 + offset) > 0.7)
        base = np.where(m[:, None], c2[None], c1[None])
        n = noise(local * 80 + offset)
        return np.clip(base * (0.8 + 0.3 * n[:, None]), 0, 1)

    return albedo


def make_object(kind: str, name: str, rng: np.random.Generator, scale: float = 1.0) -> SceneObject:
    """A random instance of ``kind`` (sizes, colours and patterns drawn from ``rng``)."""
    noise = Noise3D(rng)
    albedo = _pattern_albedo(rng, noise)
    if kind == "mug":
        r, h, t = rng.uniform(0.038, 0.045) * scale, rng.uniform(0.09, 0.11) * scale, 0.004
        prof = np.array([[0, 0], [r - 0.004, 0], [r, 0.004], [r, h], [r - t, h], [r - t, t + 0.003], [0, t + 0.003]])
        handle = tube_arc([r + 0.002, 0, h * 0.5], h * 0.3, 0.0065, -np.pi / 2, np.pi / 2)
        mesh = concat([lathe(prof, 40), handle])
        return SceneObject(name, kind, mesh, albedo, h, (0.0, 0.0), r, None, {"radius_m": r})
    if kind == "bottle":
        r, h = rng.uniform(0.03, 0.037) * scale, rng.uniform(0.21, 0.25) * scale
        rn = 0.35 * r
        prof = np.array([[0, 0], [r - 0.004, 0], [r, 0.005], [r, 0.62 * h], [0.8 * r, 0.72 * h], [rn, 0.84 * h],
                         [rn, h - 0.003], [rn - 0.003, h], [0, h]])
        return SceneObject(name, kind, lathe(prof, 32), albedo, h, (0.0, 0.0), r, None, {"radius_m": r})
    if kind == "cylinder":
        r, h = rng.uniform(0.03, 0.04) * scale, rng.uniform(0.10, 0.15) * scale
        prof = np.array([[0, 0], [r, 0], [r, h], [0, h]])
        return SceneObject(name, kind, lathe(prof, 32), albedo, h, (0.0, 0.0), r, None, {"radius_m": r})
    if kind == "bowl":
        R = rng.uniform(0.065, 0.085) * scale
        a = np.linspace(np.radians(-80), 0, 8)
        outer = np.stack([R * np.cos(a), R * 0.55 * (1 + np.sin(a))], -1)
        inner = outer[::-1] * [(R - 0.005) / R, 1.0] + [0, 0.005]
        prof = np.concatenate([[[0, 0]], outer, inner, [[0, 0.005]]])
        return SceneObject(name, kind, lathe(prof, 40), albedo, R * 0.55, (0.0, 0.0), R, None, {"radius_m": R})
    if kind == "kettle":
        R, h = rng.uniform(0.065, 0.075) * scale, rng.uniform(0.13, 0.15) * scale
        z = np.linspace(0, h, 10)
        rr = R * (0.85 + 0.25 * np.sin(np.pi * z / h * 0.9))
        rr[-1] = 0.35 * R
        prof = np.concatenate([[[0, 0]], np.stack([rr, z], -1), [[0, h + 0.004]]])
        body = lathe(prof, 36)
        spout = capsule([-R * 0.85, 0, h * 0.35], [-R * 1.55, 0, h * 0.85], 0.013, 0.008)
        handle = tube_arc([R * 1.0, 0, h * 0.55], h * 0.3, 0.008, -np.pi / 2, np.pi / 2)
        mesh = concat([body, spout, handle])
        # the hand holds the handle's outer bar, approached from +x
        return SceneObject(name, kind, mesh, albedo, h, (R * 1.0 + h * 0.3, 0.0), 0.008, 0.0,
                           {"radius_m": R})
    if kind == "box":
        sx, sy, sz = (rng.uniform(0.06, 0.09) * scale, rng.uniform(0.05, 0.08) * scale,
                      rng.uniform(0.08, 0.13) * scale)
        return _box(name, rng, noise, (sx, sy, sz))
    raise ValueError(f"unknown object kind {kind!r}")


def _box(name: str, rng: np.random.Generator, noise: Noise3D, size: tuple[float, float, float]) -> SceneObject:
    sx, sy, sz = size
    card = np.array([0.72, 0.55, 0.36]) * rng.uniform(0.85, 1.1)
    ink = palette(rng, 1)[0]
    freq = rng.uniform(60, 120)

    def albedo(local: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        u = local[:, 0] + local[:, 1] * 1.3
        m = (np.sin(u * freq) * np.sin(local[:, 2] * freq) > 0.35) | (noise(local * 25) > 0.68)
        base = np.where(m[:, None], ink[None], card[None])
        return np.clip(base * (0.82 + 0.3 * noise(local * 90)[:, None]), 0, 1)

    return SceneObject(name, "box", box((sx, sy, sz)), albedo, sz, (0.0, 0.0), sx / 2, None,
                       {"size_x_m": sx, "size_y_m": sy, "size_z_m": sz})


def make_large_box(name: str, rng: np.random.Generator) -> SceneObject:
    """A box for two hands (bimanual carry): 24-30 cm wide."""
    return _box(name, rng, Noise3D(rng), (rng.uniform(0.24, 0.30), rng.uniform(0.14, 0.18), rng.uniform(0.11, 0.15)))


def make_board(squares: tuple[int, int] = (7, 5), square_m: float = 0.05, marker_m: float = 0.037,
               dictionary: str = "DICT_5X5_100") -> SceneObject:
    """The ChArUco board (OpenCV's board image as its texture), in OpenCV's board frame."""
    w, h = squares[0] * square_m, squares[1] * square_m
    tex = Texture(charuco_image(squares, square_m, marker_m, dictionary), (w, h))

    def albedo(local: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        return tex.sample(local[:, 0], local[:, 1], footprint)

    back = box((w, h, 0.006)).transformed(np.array([[1, 0, 0, w / 2], [0, 1, 0, h / 2], [0, 0, 1, 0.0005],
                                                    [0, 0, 0, 1.0]]))
    back.local[:] = -1.0  # texture coordinates off the image: sampled as the clamped white margin
    mesh = concat([rect(w, h), back])
    return SceneObject("charuco_board", "charuco", mesh, albedo, 0.0, size={"width_m": w, "height_m": h},
                       extra={"squares": list(squares), "square_length_m": square_m, "marker_length_m": marker_m,
                              "dictionary": dictionary,
                              "frame": "OpenCV CharucoBoard frame: origin top-left corner, face at z=0, normal -z"})
