"""Keyframed rigid motion: poses interpolated with smoothstep easing and slerp, plus grasp frames."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hoicap.capture.synthetic.hand import PALM_CENTRE, PALM_HALF_THICKNESS


def pose(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 transform from a rotation [3, 3] and a translation [3] (m)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def rot(axis: str, deg: float) -> np.ndarray:
    return Rotation.from_euler(axis, deg, degrees=True).as_matrix()


def smoothstep(s: np.ndarray | float) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


@dataclass
class Track:
    """Keyframes ``(u, world_from_x, value)`` at normalised times u in [0, 1]; held before and after."""

    keys: list[tuple[float, np.ndarray, float]] = field(default_factory=list)

    def add(self, u: float, T: np.ndarray, value: float = 0.0) -> Track:
        if self.keys and u < self.keys[-1][0]:
            raise ValueError("keyframes must be added in time order")
        self.keys.append((float(u), np.asarray(T, dtype=np.float64), float(value)))
        return self

    def at(self, u: float) -> tuple[np.ndarray, float]:
        """Pose [4, 4] and value at time ``u``."""
        ks = self.keys
        if u <= ks[0][0]:
            return ks[0][1].copy(), ks[0][2]
        if u >= ks[-1][0]:
            return ks[-1][1].copy(), ks[-1][2]
        i = max(k for k in range(len(ks)) if ks[k][0] <= u)
        (u0, T0, g0), (u1, T1, g1) = ks[i], ks[i + 1]
        s = float(smoothstep((u - u0) / max(u1 - u0, 1e-9)))
        rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
        T = pose(Slerp([0.0, 1.0], rots)([s]).as_matrix()[0], (1 - s) * T0[:3, 3] + s * T1[:3, 3])
        return T, (1 - s) * g0 + s * g1


def side_grasp(world_from_object: np.ndarray, axis_xy: tuple[float, float], radius: float, z: float,
               angle: float, side: str, hand_length: float) -> np.ndarray:
    """``world_from_hand`` of a hand wrapping a vertical cylinder of the object from direction ``angle``.

    The cylinder's axis is at ``axis_xy`` in the object frame, ``radius`` its surface
    distance (m), ``z`` the grasp height; ``angle`` (rad, object frame) points from
    the axis to the palm. The thumb points up, the fingers wrap tangentially.
    """
    L = hand_length
    e_r = np.array([np.cos(angle), np.sin(angle), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    y = up if side == "right" else -up
    zh = e_r  # back of the hand faces away from the object
    x = np.cross(y, zh)
    R = np.stack([x, y, zh], axis=1)
    palm = np.array([axis_xy[0], axis_xy[1], z]) + e_r * (radius + PALM_HALF_THICKNESS * L + 0.004)
    origin = palm - R @ (np.array(PALM_CENTRE) * L - [0, 0, 0])
    return world_from_object @ pose(R, origin)


def top_grasp(world_from_object: np.ndarray, top_z: float, yaw: float, hand_length: float,
              side: str = "right") -> np.ndarray:
    """``world_from_hand`` of a palm resting on top of the object (pushing, sliding); fingers along ``yaw``."""
    L = hand_length
    x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    zh = np.array([0.0, 0.0, 1.0])
    y = np.cross(zh, x)
    R = np.stack([x, y, zh], axis=1)
    palm = np.array([0.0, 0.0, top_z + PALM_HALF_THICKNESS * L + 0.002])
    origin = palm - R @ (np.array(PALM_CENTRE) * L)
    return world_from_object @ pose(R, origin)


def offset(T: np.ndarray, dxyz: np.ndarray) -> np.ndarray:
    """``T`` translated by ``dxyz`` in the world (m)."""
    out = T.copy()
    out[:3, 3] += dxyz
    return out
