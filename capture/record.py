"""Record sources into a Session: crash-safe, interruptible, with a synchronisation report.

Ctrl-C (SIGINT) or SIGTERM stop the recording cleanly: the frames so far are
kept and the session is finalised. A crash (``kill -9``, a device unplugged, a
full disk) leaves the session marked ``recording`` with every fully written
frame indexed; ``hoicap session check`` reports it and ``hoicap session
repair`` makes it valid (:mod:`hoicap.capture.session_ops`).
"""

from __future__ import annotations

import errno
import queue
import signal
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.capture.sources.base import Frame, Source
from hoicap.capture.sync import sync_report
from hoicap.errors import HoicapError, InputError
from hoicap.formats.session import CameraInfo, SessionWriter, Take
from hoicap.log import get_logger

log = get_logger("capture")


@dataclass
class RecordResult:
    """What a recording produced."""

    path: Path
    frames: dict[str, int]
    duration_s: float
    stopped_by: str  # "end" | "duration" | "max_frames" | "signal"
    sync: dict[str, Any] = field(default_factory=dict)


class _Stop:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.reason = "end"

    def set(self, reason: str) -> None:
        if not self.event.is_set():
            self.reason = reason
            self.event.set()


def _unique_names(sources: Sequence[Source]) -> list[list[CameraInfo]]:
    """Cameras of every source, renamed ``cam0, cam1, ...`` when two sources use the same name."""
    cams = [list(s.cameras()) for s in sources]
    names = [c.name for group in cams for c in group]
    if len(set(names)) == len(names):
        return cams
    k = 0
    out = []
    for group in cams:
        renamed = []
        for c in group:
            new = f"cam{k}"
            k += 1
            streams = {key: st.model_copy(update={"path": st.path.replace(c.name, new, 1)})
                       for key, st in c.streams.items()}
            renamed.append(c.model_copy(update={"name": new, "streams": streams}))
        out.append(renamed)
    return out


def record(sources: Source | Sequence[Source], out: str | Path, *, duration_s: float | None = None,
           max_frames: int | None = None, fps: float | None = None, take: Take | None = None,
           overwrite: bool = False, rgb_format: str = "png", sync_tolerance_ms: float | None = None,
           handle_signals: bool = True) -> RecordResult:
    """Record ``sources`` into the session folder ``out``; returns what was recorded.

    ``duration_s`` stops after that many seconds (of the clock for live sources, of timestamps for files);
    ``max_frames`` after that many frames per camera; ``fps`` keeps at most that rate per camera, choosing
    frames by timestamp (never "every n-th frame").
    """
    if isinstance(sources, Source):
        sources = [sources]
    if duration_s is not None and duration_s <= 0:
        raise InputError(f"--duration must be > 0 seconds, got {duration_s}")
    if max_frames is not None and max_frames <= 0:
        raise InputError(f"--frames must be > 0, got {max_frames}")
    if fps is not None and fps <= 0:
        raise InputError(f"--fps must be > 0, got {fps}")
    from hoicap.outdir import writing

    with writing(out, "session", overwrite=overwrite) as out:  # absent, empty or a session; one writer
        return _record(sources, out, duration_s, max_frames, fps, take, overwrite, rgb_format, sync_tolerance_ms,
                       handle_signals)


def _record(sources: Sequence[Source], out: Path, duration_s: float | None, max_frames: int | None,
            fps: float | None, take: Take | None, overwrite: bool, rgb_format: str,
            sync_tolerance_ms: float | None, handle_signals: bool) -> RecordResult:
    opened: list[Source] = []
    try:
        for s in sources:
            s.open()
            opened.append(s)
        groups = _unique_names(opened)
        cameras = [c for g in groups for c in g]
        info = [s.info().as_dict() for s in opened]
        writer = SessionWriter(out, cameras, source=info[0] if len(info) == 1 else {"kind": "rig", "sources": info},
                               take=take, overwrite=overwrite, rgb_format=rgb_format)
        return _run(opened, groups, writer, duration_s, max_frames, fps, sync_tolerance_ms, handle_signals)
    finally:
        for s in opened:
            try:
                s.close()
            except Exception as e:  # noqa: BLE001 - closing must not hide the recording's outcome
                log.warning("closing source failed: %s", e)


def _run(sources: list[Source], groups: list[list[CameraInfo]], writer: SessionWriter, duration_s: float | None,
         max_frames: int | None, fps: float | None, sync_tolerance_ms: float | None,
         handle_signals: bool) -> RecordResult:
    stop = _Stop()
    old_handlers: dict[int, Any] = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, lambda signum, _f: stop.set("signal"))
    frames_q: queue.Queue[tuple[int, Frame | BaseException | None]] = queue.Queue(maxsize=64)
    rename = [{orig.name: new.name for orig, new in zip(s.cameras(), g, strict=True)}
              for s, g in zip(sources, groups, strict=True)]

    def pump(k: int, src: Source) -> None:
        try:
            for frame in src.frames():
                while not stop.event.is_set():
                    try:
                        frames_q.put((k, frame), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.event.is_set():
                    return
        except BaseException as e:  # noqa: BLE001 - handed to the main thread
            frames_q.put((k, e))
            return
        frames_q.put((k, None))

    threads = [threading.Thread(target=pump, args=(k, s), daemon=True) for k, s in enumerate(sources)]
    for t in threads:
        t.start()
    counts = {c.name: 0 for g in groups for c in g}
    first_ts: dict[str, int] = {}
    next_due: dict[str, float] = {}
    period = 1e9 / fps if fps else None
    live = any(s.live for s in sources)
    t_start = time.monotonic()
    last_log = t_start
    finished = 0
    error: BaseException | None = None
    try:
        while finished < len(sources) and not stop.event.is_set():
            try:
                k, item = frames_q.get(timeout=0.2)
            except queue.Empty:
                if live and duration_s is not None and time.monotonic() - t_start >= duration_s:
                    stop.set("duration")
                continue
            if item is None:
                finished += 1
                continue
            if isinstance(item, BaseException):
                error = item
                break
            frame = item
            name = rename[k].get(frame.camera, frame.camera)
            t = int(frame.timestamp_ns)
            t0 = first_ts.setdefault(name, t)
            if duration_s is not None and (time.monotonic() - t_start if live else (t - t0) / 1e9) >= duration_s:
                stop.set("duration")
                break
            if period is not None:  # keep the first frame at or after each point of the t0 + k * period grid
                tol = 0.1 * period
                if t < next_due.get(name, t0) - tol:
                    continue
                next_due[name] = t0 + period * (np.floor((t + tol - t0) / period) + 1)
            try:
                writer.add_frame(name, t, frame.rgb, depth=frame.depth, confidence=frame.confidence)
                if frame.imu is not None and len(frame.imu):
                    writer.add_imu(name, frame.imu)
            except OSError as e:
                if e.errno == errno.ENOSPC:
                    raise HoicapError(
                        f"disk full after {sum(counts.values())} frames: {writer.root} keeps every fully written "
                        "frame; free space, then run `hoicap session repair` on it") from None
                raise
            if frame.pose is not None:
                writer.add_pose(name, frame.pose)
            counts[name] += 1
            if max_frames is not None and all(c >= max_frames for c in counts.values()):
                stop.set("max_frames")
            if time.monotonic() - last_log > 2.0:
                last_log = time.monotonic()
                log.info("recorded %s", ", ".join(f"{n}: {c}" for n, c in counts.items()))
    finally:
        stop.set(stop.reason)
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        for t in threads:
            t.join(timeout=5)
    if error is not None:
        writer.close_files()
        raise error
    ts = {c.name: writer.timestamps_ns(c.name) for g in groups for c in g}
    report = sync_report(ts, None if sync_tolerance_ms is None else sync_tolerance_ms * 1e6) if len(ts) > 1 else {}
    writer.doc.sync = report
    warnings = [w for s in sources for w in getattr(s, "warnings", [])]
    if warnings:  # e.g. a truncated video: recorded, but the session says so
        writer.doc.source["warnings"] = warnings
    path = writer.close()
    dur = float(max(((v[-1] - v[0]) / 1e9 for v in ts.values() if len(v)), default=0.0))
    log.info("session %s: %s frames, %.2f s (%s)", path, counts, dur,
             "interrupted" if stop.reason == "signal" else stop.reason)
    return RecordResult(path, counts, dur, stop.reason, report)
