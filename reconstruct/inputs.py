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
        return session, _with_warnings(session, {"path": str(session.root.resolve()), "kind": "session",
                                                 "fingerprint": digest(path_identity(session.root))})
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
    return session, _with_warnings(session, {"path": str(path.resolve()), "kind": layout,
                                             "session": str(target.resolve()),
                                             "fingerprint": digest({"source": want, "session": path_identity(target)})})


def _with_warnings(session: Session, rec: dict[str, Any]) -> dict[str, Any]:
    """The input record ``rec`` with the recording's warnings (e.g. a truncated video: what decoded was recorded),
    when the session has any."""
    warnings = session.doc.source.get("warnings")
    return {**rec, "warnings": [str(w) for w in warnings]} if warnings else rec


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


#: the field of view (degrees) assumed across the long side of an image whose camera has no intrinsics and whose
#: file states no focal length: a phone's main camera (26 mm equivalent: 69 deg across a 4:3 sensor, a little less
#: in stabilised 16:9 video) and a webcam (a C920: 70 deg across 16:9) are 60-70 deg wide; 65 deg is within ~10 %
#: of their focal lengths (COLMAP's own start, 1.2 x the long side, is a 45 deg lens)
DEFAULT_FOV_DEG = 65.0
#: the diagonal of a 35 mm frame (mm): a 35 mm-equivalent focal length is defined over it
FRAME_35MM_DIAGONAL = float(np.hypot(36.0, 24.0))


def provisional_K(width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """A guess of K [3, 3] (pixels) for a camera without intrinsics: ``fov_deg`` across the long side, centred."""
    f = 0.5 * max(width, height) / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def _focal_35mm(path: Path) -> tuple[float, str] | None:
    """A 35 mm-equivalent focal length (mm) stated by the file at ``path`` and where it was found: a video's
    container metadata (QuickTime ``com.apple.quicktime.camera.focal_length.35mm_equivalent`` and any key naming a
    35 mm focal length) or the EXIF ``FocalLengthIn35mmFilm`` of an image (the first of an image folder)."""
    from hoicap.capture.sources.files import IMAGE_EXTS

    if path.is_dir():
        images = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_EXTS)
        path = images[0] if images else path
    if not path.is_file():
        return None
    if path.suffix.lower() in IMAGE_EXTS:
        try:
            from PIL import Image

            with Image.open(path) as im:
                v = im.getexif().get_ifd(0x8769).get(41989)  # Exif IFD, FocalLengthIn35mmFilm
        except Exception:  # noqa: BLE001 - no readable EXIF: no focal length
            return None
        return (float(v), f"EXIF FocalLengthIn35mmFilm of {path.name}") if v and float(v) > 0 else None
    try:
        import av

        with av.open(str(path)) as c:
            tags = {**dict(c.metadata), **(dict(c.streams.video[0].metadata) if c.streams.video else {})}
    except Exception:  # noqa: BLE001 - not a container PyAV reads: no focal length
        return None
    for key, value in tags.items():
        k = key.lower()
        if "focal" in k and "35" in k:
            try:
                f = float(str(value).split()[0].rstrip("m"))
            except ValueError:
                continue
            if f > 0:
                return f, f"container metadata {key}"
    return None


def guess_intrinsics(session: Session, camera: str) -> tuple[np.ndarray, dict[str, Any]]:
    """K [3, 3] (pixels) of a camera without intrinsics, and how it was guessed (for the manifest).

    A 35 mm-equivalent focal length F stated by the input file (:func:`_focal_35mm`) gives
    fx = fy = F / 43.27 mm x the image diagonal (pixels); else :data:`DEFAULT_FOV_DEG` across the long side. The
    principal point is the image centre. SfM refines the guess where the camera moves.
    """
    cam = session.camera(camera)
    w, h = cam.width, cam.height
    src = session.doc.source.get("path")
    found = _focal_35mm(Path(src)) if src else None
    if found is not None:
        f35, where = found
        f = f35 / FRAME_35MM_DIAGONAL * float(np.hypot(w, h))
        K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
        how = f"a {f35:g} mm (35 mm-equivalent) focal length from the {where}"
    else:
        K = provisional_K(w, h)
        how = (f"a {DEFAULT_FOV_DEG:g} deg field of view across the {max(w, h)} px long side (the input states no "
               "focal length)")
    fov = float(np.degrees(2 * np.arctan(0.5 * max(w, h) / K[0, 0])))
    return K, {"source": "guess", "how": how, "fx": round(float(K[0, 0]), 2), "fov_long_side_deg": round(fov, 2)}


def intrinsics_warning(camera: str, guess: dict[str, Any], refined_by_sfm: bool) -> str:
    """The one warning of a scan whose camera has no intrinsics: the guess, and how a user gets real ones."""
    return (f"camera '{camera}' has no intrinsics: guessed fx = fy = {guess['fx']:.0f} px from {guess['how']}"
            + ("; SfM refines it where the camera moves" if refined_by_sfm else "")
            + ". For metric hand and object points pass --intrinsics fx,fy,cx,cy (pixels): from `hoicap calibrate "
              "intrinsics` on a recording of a ChArUco board (`hoicap calibrate board` prints one), from a photo's "
              "EXIF 35 mm-equivalent focal length F (fx = F / 43.27 x the image diagonal in pixels; phones show it "
              "in the photo's details), or from the lens's field of view (fx = width / (2 tan(FOV / 2))).")


def check_session(session: Session, camera: str, sfm_can_calibrate: bool = False) -> None:
    """Refuse inputs reconstruction cannot use, with one clear line each.

    ``sfm_can_calibrate``: one RGB camera, whose missing K is guessed (:func:`guess_intrinsics`) and refined by
    SfM where the camera moves, so a missing K is fine.
    """
    cam = session.camera(camera)
    if cam.K is None and not sfm_can_calibrate:
        raise InputError(f"camera '{cam.name}' of {session.root} has no intrinsics; pass --intrinsics fx,fy,cx,cy "
                         "(pixels) or calibrate the camera (`hoicap calibrate`)")
    n = session.num_frames(cam.name)
    if n < 1:
        raise InputError(f"{session.root}: camera '{cam.name}' has no frames")
