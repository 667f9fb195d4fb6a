"""Turn the reconstruct INPUT (a session, a video, an image folder, an RGB-D folder) into a Session."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import InputError, NotFoundError
from hoicap.formats.session import SESSION_FILE, Session
from hoicap.log import get_logger

log = get_logger("reconstruct")


def open_input(path: str | Path, scan_dir: str | Path, *, K: np.ndarray | None = None, fps: float | None = None,
               overwrite: bool = False) -> tuple[Session, dict[str, Any]]:
    """The Session of ``path`` and an ``input`` record for the manifest.

    A session folder is read as is. Anything else is recorded first into ``SCAN/session`` with
    :class:`hoicap.capture.sources.files.FileSource` (an existing one is reused unless ``overwrite``).
    ``fps`` is the frame rate of an image folder whose names carry no timestamps; without it such a folder is
    a photo collection (no time; name order; the photos may differ in size).
    """
    path = Path(path)
    if not path.exists():
        raise NotFoundError(path, "input", "give a session folder, a video, an image folder or an RGB-D folder")
    if (path / SESSION_FILE).is_file() or path.name == SESSION_FILE:
        session = Session.read(path)
        return session, {"path": str(session.root.resolve()), "kind": "session"}
    from hoicap.capture.record import record
    from hoicap.capture.sources.files import FileSource

    target = Path(scan_dir) / "session"
    source = FileSource(path, K=K, fps=fps, fps_option="--input-fps")
    layout = source.detect()
    if (target / SESSION_FILE).is_file() and not overwrite:
        log.info("reusing the session recorded earlier from %s in %s", path, target)
    else:
        log.info("recording %s (%s) into %s", path, layout, target)
        record(source, target, overwrite=True, handle_signals=False)
    session = Session.read(target)
    return session, {"path": str(path.resolve()), "kind": layout, "session": str(target.resolve())}


def provisional_K(width: int, height: int) -> np.ndarray:
    """A guess of K for a camera without intrinsics: focal 1.2 x the long side (COLMAP's default), centred."""
    f = 1.2 * max(width, height)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def check_session(session: Session, camera: str, sfm_can_calibrate: bool = False) -> None:
    """Refuse inputs reconstruction cannot use, with one clear line each.

    ``sfm_can_calibrate``: SfM will estimate the intrinsics (one moving RGB camera), so a missing K is fine.
    """
    cam = session.camera(camera)
    if cam.K is None and not sfm_can_calibrate:
        raise InputError(f"camera '{cam.name}' of {session.root} has no intrinsics; pass --intrinsics fx,fy,cx,cy "
                         "(pixels) or calibrate the camera (`hoicap calibrate`)")
    n = session.num_frames(cam.name)
    if n < 1:
        raise InputError(f"{session.root}: camera '{cam.name}' has no frames")
