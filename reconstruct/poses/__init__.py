"""Camera poses of the scan's frames: from the session, a calibrated rig, SfM (pycolmap) or RGB-D odometry."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.session import Session


@dataclass
class PoseResult:
    """Per-frame ``cam_from_world`` [F, 4, 4] (NaN rows = not posed), intrinsics, what was measured."""

    cam_from_world: np.ndarray
    K: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


class PoseRefusal(InputError):
    """The input does not allow this pose source (no parallax, too few registered frames, ...)."""


def session_poses(session: Session, camera: str, frames: list[int]) -> PoseResult:
    """Poses given by the input (a dataset's tracked poses, e.g. 7-Scenes / TUM ground truth)."""
    poses = session.poses(camera)
    if poses is None:
        raise InputError(f"--poses session: camera '{camera}' of {session.root} has no poses stream; "
                         "use --poses sfm, rgbd-odometry or rig")
    T = poses[frames].copy()
    return PoseResult(T, session.camera(camera).intrinsics, {"posed": int(np.isfinite(T[:, 0, 0]).sum())})


def rig_poses(session: Session, camera: str, frames: list[int]) -> PoseResult:
    """A static calibrated rig (or one static calibrated camera): the world is the rig frame, so every frame's
    ``cam_from_world`` is the camera's ``cam_from_rig`` (identity for the reference camera)."""
    cam = session.camera(camera)
    T = cam.rig_pose if cam.rig_pose is not None else np.eye(4)
    return PoseResult(np.repeat(T[None], len(frames), axis=0), cam.intrinsics,
                      {"world": "the rig frame (the reference camera's); the rig is assumed static",
                       "calibrated": cam.rig_pose is not None})
