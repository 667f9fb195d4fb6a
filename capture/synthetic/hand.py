"""An articulated 21-joint hand (wrist + 5 fingers x 4 joints) with a capsule/ellipsoid surface.

Hand frame (right hand; the left hand is its mirror image across the xz-plane):
origin at the wrist, +x from the wrist towards the middle finger, +y towards
the thumb, +z out of the back of the hand (the palm faces -z). Fingers flex
towards the palm by angles driven by one grasp parameter ``g`` in [0, 1].
Lengths are fractions of the hand length ``L`` (wrist to middle fingertip, m).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hoicap.capture.synthetic.mesh import Mesh, capsule, concat, superellipsoid

# per finger (index, middle, ring, pinky): MCP position (x, y) and phalanx lengths, fractions of L
_MCP = {"index": (0.50, 0.165), "middle": (0.52, 0.055), "ring": (0.50, -0.055), "pinky": (0.45, -0.160)}
_PHALANX = {"index": (0.21, 0.12, 0.10), "middle": (0.23, 0.14, 0.11), "ring": (0.21, 0.13, 0.10),
            "pinky": (0.16, 0.10, 0.09)}
_SPLAY = {"index": 0.10, "middle": 0.0, "ring": -0.08, "pinky": -0.18}  # rad, about z, when open
_RADIUS = {"index": 0.048, "middle": 0.050, "ring": 0.047, "pinky": 0.041}  # at the MCP, fractions of L
_FLEX_REST = np.radians([8.0, 12.0, 6.0])
_FLEX_GRASP = np.radians([62.0, 85.0, 55.0])
_FLEX_GAIN = {"index": 0.95, "middle": 1.0, "ring": 1.05, "pinky": 1.12}
THUMB_CMC = (0.10, 0.11, -0.035)
THUMB_LENGTHS = (0.22, 0.16, 0.13)
#: palm centre and palm half-thickness in the hand frame, fractions of L (grasp frames use them)
PALM_CENTRE = (0.27, 0.0, -0.01)
PALM_HALF_THICKNESS = 0.065


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


@dataclass(frozen=True)
class HandShape:
    """Per-subject parameters: hand length (m, 0.17-0.20 typical), relative width, skin tone (RGB in [0, 1])."""

    length: float = 0.185
    width: float = 1.0
    skin: tuple[float, float, float] = (0.85, 0.64, 0.52)


def _clear(p: np.ndarray, wrap: tuple[float, float, float] | None, r: float) -> bool:
    """Whether a joint at ``p`` of radius ``r`` stays outside the held cylinder (axis along y, hand frame)."""
    if wrap is None:
        return True
    return float(np.hypot(p[0] - wrap[0], p[2] - wrap[1])) >= wrap[2] + r


def _segment(p: np.ndarray, length: float, direction: Callable[[float], np.ndarray], lo: float, hi: float,
             wrap: tuple[float, float, float] | None, r: float) -> tuple[float, np.ndarray]:
    """The largest angle in [lo, hi] whose segment end stays clear of ``wrap`` (or ``lo``), and that end."""
    if wrap is not None:
        for a in np.linspace(hi, lo, 13):
            q = p + length * direction(a)
            if _clear(q, wrap, r) and _clear(p + 0.5 * length * direction(a), wrap, r):
                return float(a), q
    return hi if wrap is None else lo, p + length * direction(hi if wrap is None else lo)


def joints_local(shape: HandShape, g: float, wrap: tuple[float, float, float] | None = None) -> np.ndarray:
    """The 21 joints [21, 3] (m) of a right hand in its hand frame at grasp ``g`` in [0, 1].

    ``wrap`` = (x, z, radius) (m, hand frame) of a held cylinder whose axis runs along the hand's y:
    each phalanx flexes as far as ``g`` asks but stops where it would enter the cylinder, so the
    fingers and thumb close around the object instead of through it. Order:
    :data:`hoicap.conventions.HAND_JOINT_NAMES`.
    """
    L, g = shape.length, float(np.clip(g, 0.0, 1.2))
    J = np.zeros((21, 3))
    # thumb: CMC, then three segments; as g grows it swings under the palm (opposition) and its
    # distal segments curl back towards the fingers, wrapping the other side of a held object
    yaw = np.radians(48.0 - 38.0 * g)
    p = np.array(THUMB_CMC) * [L, L * shape.width, L]
    J[1] = p
    for k in range(3):
        rest, want = np.radians(18.0), np.radians(18.0 + g * (52.0 - 15.0 * k))
        _, p = _segment(p, THUMB_LENGTHS[k] * L, lambda a: _rz(yaw) @ _ry(a) @ np.array([1.0, 0, 0]),
                        min(rest, want), want, wrap if k else None, 0.05 * L)
        J[2 + k] = p
    for f, name in enumerate(("index", "middle", "ring", "pinky")):
        x, y = _MCP[name]
        p = np.array([x * L, y * L * shape.width, 0.0])
        base = 5 + 4 * f
        J[base] = p
        flex = _FLEX_REST + g * _FLEX_GAIN[name] * (_FLEX_GRASP - _FLEX_REST)
        splay = _SPLAY[name] * (1.0 - 0.6 * min(g, 1.0))
        total = 0.0
        for k in range(3):
            def direction(a: float, total: float = total, splay: float = splay) -> np.ndarray:
                return _rz(splay) @ _ry(total + a) @ np.array([1.0, 0, 0])

            a, p = _segment(p, _PHALANX[name][k] * L, direction, _FLEX_REST[k], float(flex[k]), wrap,
                            _RADIUS[name] * L * 0.9)
            total += a
            J[base + 1 + k] = p
    return J


def hand_mesh_local(shape: HandShape, g: float, wrap: tuple[float, float, float] | None = None
                    ) -> tuple[Mesh, np.ndarray]:
    """Surface of a right hand (hand frame) and its joints [21, 3], at grasp ``g``.

    The topology (vertex and triangle count and order) does not depend on ``g``,
    so surface samples chosen once stay on the same skin as the fingers move.
    """
    L = shape.length
    J = joints_local(shape, g, wrap)
    parts = [
        superellipsoid(np.array([0.27, 0.205 * shape.width, PALM_HALF_THICKNESS]) * L, exponent=0.45),
        capsule([-0.34 * L, 0, -0.01 * L], [0.02 * L, 0, -0.01 * L], 0.11 * L, 0.115 * L, segments=16),
    ]
    parts[0] = parts[0].transformed(_translate(np.array(PALM_CENTRE) * L))
    # thenar eminence (thumb base) and the four knuckle-to-palm links keep the palm solid
    parts.append(capsule([0.12 * L, 0.05 * L, -0.02 * L], J[2], 0.085 * L, 0.060 * L))
    for name, f in (("thumb", 0), ("index", 1), ("middle", 2), ("ring", 3), ("pinky", 4)):
        base = 1 + 4 * f
        r = 0.058 if name == "thumb" else _RADIUS[name]
        chain = J[[base, base + 1, base + 2, base + 3]] if name != "thumb" else J[[1, 2, 3, 4]]
        for k in range(3):
            r0, r1 = r * L * (1.0 - 0.09 * k), r * L * (1.0 - 0.09 * (k + 1))
            parts.append(capsule(chain[k], chain[k + 1], r0, r1, segments=12, cap_rings=3))
    mesh = concat(parts)
    return mesh, J


def _translate(t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def hand_world(shape: HandShape, side: str, world_from_hand: np.ndarray, g: float,
               wrap: tuple[float, float, float] | None = None) -> tuple[Mesh, np.ndarray]:
    """World-frame mesh and joints [21, 3] of the ``side`` ("left" or "right") hand (``wrap``: see
    :func:`joints_local`, given in the frame of the right hand it is mirrored from)."""
    mesh, J = hand_mesh_local(shape, g, wrap)
    if side == "left":
        mesh = mesh.mirrored_y()
        J = J * [1.0, -1.0, 1.0]
    R, t = world_from_hand[:3, :3], world_from_hand[:3, 3]
    return mesh.transformed(world_from_hand), J @ R.T + t


def skin_albedo(skin: np.ndarray, local: np.ndarray, noise3d: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Skin colour [N, 3] at texture coordinates ``local`` [N, 3]: the tone with fine mottling."""
    n = noise3d(local * 60.0)
    m = noise3d(local * 15.0 + 3.1)
    return np.clip(np.asarray(skin) * (0.86 + 0.12 * n[:, None] + 0.06 * m[:, None]), 0, 1)
