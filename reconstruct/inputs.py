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
    """The Session of ``path`` and an ``input`` record for the manifest (with the input's ``fingerprint``).

    A session folder is read as is. Anything else is recorded first into ``SCAN/session`` with
    :class:`hoicap.capture.sources.files.FileSource`, aside and swapped in whole when complete. The session
    there is reused only when it is a complete, unrepaired recording of this very input (same path, size,
    mtime, content of the small files) with the same ``K`` and ``fps``; otherwise (or ``overwrite``) it is
    re-recorded. ``fps`` is the frame rate of an image folder whose names carry no timestamps; without it such
    a folder is a photo collection (no time; name order; the photos may differ in size).
    """
    from hoicap.outdir import digest, path_identity

    path = Path(path)
    if not path.exists():
        raise NotFoundError(path, "input", "give a session folder, a video, an image folder or an RGB-D folder")
    if (path / SESSION_FILE).is_file() or path.name == SESSION_FILE:
        session = Session.read(path)
        return session, {"path": str(session.root.resolve()), "kind": "session",
                         "fingerprint": digest(path_identity(session.root))}
    from hoicap.capture.sources.files import FileSource

    target = Path(scan_dir) / "session"
    source = FileSource(path, K=K, fps=fps, fps_option="--input-fps")
    layout = source.detect()
    want = source.recording_key()
    why = "--overwrite" if overwrite else _why_not_reuse(target, want)
    if why is None:
        log.info("reusing the session recorded earlier from %s in %s", path, target)
    else:
        log.info("recording %s (%s) into %s (%s)", path, layout, target, why)
        _record_aside(source, target)
    session = Session.read(target)
    return session, {"path": str(path.resolve()), "kind": layout, "session": str(target.resolve()),
                     "fingerprint": digest({"source": want, "session": path_identity(target)})}


def _why_not_reuse(target: Path, want: dict[str, Any]) -> str | None:
    """Why the session in ``target`` is not a reusable recording of the input ``want`` describes (None: it is)."""
    if not (target / SESSION_FILE).is_file():
        return "none recorded there yet"
    try:
        doc = Session.read(target, allow_incomplete=True).doc
    except Exception as e:  # noqa: BLE001 - an unreadable leftover is simply re-recorded
        return f"the one there is unreadable: {str(e).splitlines()[0]}"
    if doc.status != "complete":
        return "the one there was not finished (the recording was killed)"
    if any(h.get("action") == "repair" for h in doc.history):
        return "the one there was repaired after an interrupted recording: it may hold only part of the input"
    had = doc.source.get("recording_key")
    if had != want:
        was = (had or {}).get("identity", {}).get("path", doc.source.get("path", "?"))
        return (f"the one there was recorded from {was}" if was != want["identity"]["path"]
                else "the input (or --intrinsics / --input-fps) changed since it was recorded")
    return None


def _record_aside(source: Any, target: Path) -> None:
    """Record ``source`` into a sibling folder, then put it in place of ``target`` (a kill leaves the old one)."""
    import shutil

    from hoicap import io as hio
    from hoicap.capture.record import record

    partial = target.parent / f".{target.name}.partial"
    if partial.exists():
        shutil.rmtree(partial)  # a killed recording's (the caller holds the output folder's lock)
    try:
        # a video's frames are lossy already: JPEG (quality 95, ~1.5 grey levels mean error) writes ~20x and
        # reads ~4x faster than PNG at 1280x720, and every stage of a scan reads each frame again
        fmt = "jpg" if source.detect() == "video" else "png"
        record(source, partial, overwrite=True, handle_signals=False, rgb_format=fmt)
        Session.read(partial)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    hio.replace_directory(partial, target)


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
