"""``hoicap session check | repair | list``: find what an interrupted recording left, and make it valid.

A recording that died (``kill -9``, a device unplugged, a full disk) leaves:
``session.json`` with ``status: recording``; a ``frames.csv`` whose last row may
be cut off; possibly files written for the frame that was in flight but never
indexed; possibly a leftover temporary file. Every frame whose row is complete
and whose files all decode was fully written (images are written atomically
before their row is appended) and is kept by :func:`repair`.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hoicap import io as hio
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.formats._check import check_header
from hoicap.formats._model import parse_model
from hoicap.formats.session import (
    FORMAT,
    FRAMES_FILE,
    IMAGE_ENCODINGS,
    SCHEMA_VERSION,
    SESSION_FILE,
    Session,
    SessionDoc,
    check_depth_png,
)

ORPHANS_DIR = ".orphans"


@dataclass
class CameraCheck:
    """What :func:`check` found for one camera."""

    name: str
    indexed_rows: int = 0
    good_frames: int = 0
    truncated_last_row: bool = False
    bad_rows: list[str] = field(default_factory=list)
    orphan_files: list[str] = field(default_factory=list)
    temp_files: list[str] = field(default_factory=list)


@dataclass
class CheckReport:
    """Whether a session is valid, and every problem found, precisely."""

    path: str
    status: str
    valid: bool
    problems: list[str]
    cameras: list[CameraCheck]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _read_doc(root: Path) -> SessionDoc:
    file = root / SESSION_FILE
    if not file.is_file():
        raise NotFoundError(file, "session file", "is this a session folder?")
    raw = hio.read_json(file)
    check_header(file, raw, FORMAT, SCHEMA_VERSION)
    return parse_model(SessionDoc, file, raw)


def _decodes(path: Path, gray: bool, depth_hw: tuple[int, int] | None = None) -> bool:
    """Whether the frame file reads (a JPEG must be complete; depth must be uint16 at ``depth_hw``)."""
    try:
        image = (hio.read_gray if gray else hio.read_rgb)(path)
        if depth_hw is not None:
            check_depth_png(path, image, depth_hw)
        return True
    except (FormatError, NotFoundError):
        return False


def _confine_streams(root: Path, doc: SessionDoc) -> None:
    """Refuse (:class:`FormatError`) a session whose ``session.json`` names a stream path outside its folder."""
    for cam in doc.cameras:
        for key, stream in cam.streams.items():
            hio.inside(root, stream.path, f"{cam.name}.streams.{key}.path", root / SESSION_FILE)


def _scan_camera(root: Path, cam: Any) -> tuple[CameraCheck, list[list[str]]]:
    """Parse a camera's index leniently; returns the report and the rows that are complete and readable.

    A row naming a file outside its stream folder (absolute, ``..``, a symlink leading out) is a bad row:
    nothing outside the session is read."""
    rep = CameraCheck(cam.name)
    index = root / cam.name / FRAMES_FILE
    good: list[list[str]] = []
    if not index.is_file():
        rep.bad_rows.append(f"{FRAMES_FILE} is missing")
        return rep, good
    hio.check_file_size(index, hio.MAX_INDEX_BYTES, "frame index")
    text = index.read_text(errors="replace")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines = lines[:-1]
    elif lines:
        rep.truncated_last_row = True
        lines = lines[:-1]
    columns = cam.frame_columns
    if not lines or tuple(next(csv.reader([lines[0]]), [])) != columns:
        rep.bad_rows.append(f"{FRAMES_FILE} has no valid header")
        return rep, good
    referenced: set[str] = set()
    last_t: int | None = None
    for n, row in enumerate(csv.reader(io.StringIO("\n".join(lines[1:]))), start=2):
        rep.indexed_rows += 1
        if len(row) != len(columns):
            rep.bad_rows.append(f"line {n}: {len(row)} columns instead of {len(columns)}")
            continue
        try:
            t = int(row[1])
        except ValueError:
            rep.bad_rows.append(f"line {n}: timestamp {row[1]!r} is not an integer")
            continue
        if last_t is not None and t <= last_t:
            rep.bad_rows.append(f"line {n}: timestamp {t} does not increase")
            continue
        ok = True
        for key, value in zip(("rgb", "depth", "confidence"), row[2:5], strict=True):
            stream = cam.streams.get(key)
            if stream is None:
                continue
            if stream.encoding == "video":
                continue
            referenced.add(f"{stream.path}/{value}")
            try:
                file = hio.inside(root / stream.path, value, key, index) if value else None
            except FormatError as e:
                rep.bad_rows.append(f"line {n}: {e}")
                ok = False
                continue
            depth_hw = (cam.height, cam.width) if key == "depth" else None
            if file is None or not _decodes(file, gray=key != "rgb", depth_hw=depth_hw):
                what = ("is missing, cannot be decoded or is not 16-bit depth of the camera's size" if depth_hw
                        else "is missing or cannot be decoded")
                rep.bad_rows.append(f"line {n}: {key} file {value or '(none)'} {what}")
                ok = False
        if ok:
            good.append(row)
            last_t = t
    rep.good_frames = len(good)
    for stream in cam.streams.values():
        folder = root / stream.path
        if stream.encoding not in IMAGE_ENCODINGS or not folder.is_dir():
            continue
        for f in sorted(folder.iterdir()):
            rel = f"{stream.path}/{f.name}"
            if f.name.startswith(".") and f.name.endswith(".tmp"):
                rep.temp_files.append(rel)
            elif rel not in referenced:
                rep.orphan_files.append(rel)
    return rep, good


def check(path: str | Path) -> CheckReport:
    """Report precisely what is wrong with a session (nothing is changed)."""
    root = Path(path)
    doc = _read_doc(root)
    _confine_streams(root, doc)
    problems: list[str] = []
    cams = []
    for cam in doc.cameras:
        rep, _ = _scan_camera(root, cam)
        cams.append(rep)
        if rep.truncated_last_row:
            problems.append(f"{cam.name}: the last row of {FRAMES_FILE} is cut off (the frame being written)")
        problems += [f"{cam.name}: {b}" for b in rep.bad_rows]
        if rep.orphan_files:
            problems.append(f"{cam.name}: {len(rep.orphan_files)} files written but not indexed, e.g. "
                            f"{rep.orphan_files[0]}")
        if rep.temp_files:
            problems.append(f"{cam.name}: {len(rep.temp_files)} unfinished temporary files")
        if rep.good_frames == 0:
            problems.append(f"{cam.name}: no complete frame")
    if doc.status != "complete":
        problems.insert(0, f"status is '{doc.status}': the recording did not finish cleanly")
    valid = not problems
    if valid:
        try:
            Session.read(root)
        except (FormatError, NotFoundError) as e:
            problems.append(str(e))
            valid = False
    return CheckReport(str(root), doc.status, valid, problems, cams)


def repair(path: str | Path) -> CheckReport:
    """Make a session valid, keeping every frame that was fully written; returns the report of what was found.

    Unindexed and temporary files are moved into ``SESSION/.orphans/`` (nothing is deleted). Raises
    :class:`InputError` if a camera has no complete frame (then the session cannot be made valid).
    """
    root = Path(path)
    before = check(root)
    if before.valid:
        return before
    doc = _read_doc(root)
    rows_by_cam = {}
    for cam in doc.cameras:
        rep, good = _scan_camera(root, cam)
        if not good:
            raise InputError(f"camera '{cam.name}' has no complete frame; the session cannot be repaired "
                             "(record it again)")
        rows_by_cam[cam.name] = (rep, good)
    for cam in doc.cameras:
        rep, good = rows_by_cam[cam.name]
        for rel in rep.orphan_files + rep.temp_files:
            dest = root / ORPHANS_DIR / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(root / rel), dest)
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(cam.frame_columns)
        for i, row in enumerate(good):
            w.writerow([str(i), *row[1:]])
        hio.atomic_write_bytes(root / cam.name / FRAMES_FILE, out.getvalue().encode())
    doc.status = "complete"
    doc.history.append({
        "action": "repair", "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "kept_frames": {c: len(rows_by_cam[c][1]) for c in rows_by_cam},
        "dropped_rows": {c: rows_by_cam[c][0].indexed_rows - len(rows_by_cam[c][1]) for c in rows_by_cam},
        "moved_to_orphans": sum(len(r.orphan_files) + len(r.temp_files) for r, _ in rows_by_cam.values()),
        "problems": before.problems,
    })
    hio.atomic_write_json(root / SESSION_FILE, doc.model_dump(mode="json"))
    Session.read(root)  # must now be valid
    return before


def list_sessions(workspace: str | Path) -> list[dict[str, Any]]:
    """One entry per take under ``workspace`` (folders holding ``session.json``, searched two levels deep)."""
    ws = Path(workspace)
    if not ws.is_dir():
        raise NotFoundError(ws, "workspace folder")
    found = sorted({p.parent for pattern in ("*/session.json", "*/*/session.json") for p in ws.glob(pattern)}
                   | ({ws} if (ws / SESSION_FILE).is_file() else set()))
    out = []
    for root in found:
        entry: dict[str, Any] = {"path": str(root.relative_to(ws)) if root != ws else ".", "status": "invalid"}
        try:
            doc = _read_doc(root)
            entry.update(status=doc.status, created=doc.created, task=doc.take.task, take=doc.take.take,
                         cameras=len(doc.cameras), source=doc.source.get("kind", ""))
            if doc.status == "complete":
                s = Session.read(root)
                entry.update(frames=sum(s.num_frames(c) for c in s.camera_names),
                             duration_s=round(max(s.duration_s(c) for c in s.camera_names), 2))
            else:
                entry["status"] = "incomplete"
        except (FormatError, NotFoundError) as e:
            entry["error"] = str(e)
        out.append(entry)
    return out
