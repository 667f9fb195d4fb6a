"""``auto``: which pose and depth source an input allows, and why (the reason goes into the manifest)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.reconstruct.config import ReconstructConfig

if TYPE_CHECKING:
    from hoicap.reconstruct.poses.motion import CameraMotion


def _is_rig(session: Session) -> bool:
    return len(session.cameras) >= 2 and all(c.cam_from_rig is not None and c.K is not None
                                             for c in session.cameras)


def _static_calibrated(session: Session) -> bool:
    src = session.doc.source
    return src.get("kind") == "synthetic" and src.get("camera_path") == "static"


def needs_camera_motion(cfg: ReconstructConfig, session: Session, camera: str) -> bool:
    """Poses 'auto' on one RGB camera without depth, poses, calibrated rig or a "static" note in the session (a
    video, not a photo collection): whether the camera moves (:func:`hoicap.reconstruct.poses.motion.camera_motion`)
    decides the pose path."""
    cam = session.camera(camera)
    return (cfg.poses.source == "auto" and "poses" not in cam.streams and not _is_rig(session)
            and not _static_calibrated(session) and not cam.has_depth and not cam.collection)


def choose_poses(cfg: ReconstructConfig, session: Session, camera: str, motion: CameraMotion | None = None
                 ) -> tuple[str, str]:
    """(pose source, why). ``motion``: the camera's motion where :func:`needs_camera_motion` (static -> 'static',
    the camera frame as the world; moving or partly moving -> 'sfm')."""
    req = cfg.poses.source
    cam = session.camera(camera)
    if req != "auto":
        return req, "requested"
    if "poses" in cam.streams:
        return "session", "the input gives per-frame poses (e.g. a dataset's tracked poses)"
    if _is_rig(session):
        return "rig", f"a calibrated rig of {len(session.cameras)} cameras: poses from the calibration (static rig)"
    if _static_calibrated(session):
        return "rig", "a static calibrated camera (the session says so): world = the camera's rig frame"
    if cam.has_depth:
        return "rgbd-odometry", "one RGB-D camera without poses: Open3D RGB-D odometry with a pose graph"
    if motion is not None and motion.decision == "static":
        return "static", f"one RGB camera, static ({motion.why()}): world = the camera frame"
    if motion is not None:
        return "sfm", (f"one RGB camera, {motion.decision} ({motion.why()}): SfM (pycolmap); the static path where "
                       "SfM cannot pose it")
    return "sfm", "one RGB camera without poses: SfM (pycolmap)"


def mixed_sizes_depth(cfg: ReconstructConfig, session: Session, camera: str) -> str | None:
    """Photos of several sizes: why they get no depth (None when they have one size); raises when a depth
    source is requested for them. A scan holds one K and one image size, so depth maps cannot follow the photos."""
    if not session.mixed_sizes(camera):
        return None
    n = len({(int(w), int(h)) for w, h in session.frames(camera).sizes})
    if cfg.depth.source not in ("auto", "none"):
        raise InputError(f"--depth {cfg.depth.source}: the photos of {session.root} have {n} sizes and depth needs "
                         "one; resize them to one size, or use --depth none (poses only)")
    return f"photos of {n} sizes: poses only (a camera per photo in sfm/model); resize them to one size for depth"


def choose_depth(cfg: ReconstructConfig, session: Session, camera: str, pose_source: str) -> tuple[str, str]:
    """(depth source, why)."""
    req = cfg.depth.source
    cam = session.camera(camera)
    mixed = mixed_sizes_depth(cfg, session, camera)
    if mixed:
        return "none", mixed
    if req != "auto":
        return req, "requested"
    if cfg.depth.imported.folder:
        return "import", f"--depth-from {cfg.depth.imported.folder}: the given maps ({cfg.depth.imported.kind})"
    if cam.has_depth:
        return "sensor", "the session has a depth stream"
    if _is_rig(session):
        return "rig-mvs", f"{len(session.cameras)} synchronised calibrated cameras: plane-sweep stereo per timestep"
    from hoicap.reconstruct.depth.learned import present

    learned = present(cfg.depth.learned) if not cam.collection else None
    if learned is not None:
        return "learned", (f"{cfg.depth.learned.model} weights are here ({learned}): learned depth, one map per "
                           "clip fitted to the metric clues (hand-lift hands, SfM points)")
    if pose_source == "sfm" and cam.collection:
        return "sfm-points", ("photos posed by SfM: the SfM points each photo sees (seconds); dense: --depth "
                              "video-mvs (minutes per photo on a CPU)")
    if pose_source == "sfm":
        return "video-mvs", ("one moving camera posed by SfM: stereo against temporal neighbours (static parts); "
                             "hands from hand-lift in SfM units (one metric factor per clip)")
    from hoicap.reconstruct.backends import backends_status

    status = {b["name"]: b for b in backends_status()}
    if status["hand-lift"]["available"]:
        return "hand-lift", "one static RGB camera: hand keypoints lifted with MediaPipe + PnP (hands only)"
    raise InputError("one static RGB camera without depth: no depth source applies here (hand-lift needs a working "
                     f"MediaPipe: {status['hand-lift']['enable']}; learned depth needs a model: `hoicap env` says how "
                     "to get one); record with a depth camera or a second calibrated camera, or move the camera")
