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
    old_handlers = _catch_signals(stop) if handle_signals else {}
    frames_q: queue.Queue[tuple[int, Frame | BaseException | None]] = queue.Queue(maxsize=64)
    rename = [{orig.name: new.name for orig, new in zip(s.cameras(), g, strict=True)}
              for s, g in zip(sources, groups, strict=True)]
    threads = [threading.Thread(target=_pump, args=(k, s, frames_q, stop), daemon=True) for k, s in enumerate(sources)]
    for t in threads:
        t.start()
    intake = _Intake(writer, groups, duration_s, max_frames, fps, any(s.live for s in sources), stop)
    try:
        error = _drain(frames_q, rename, len(sources), intake, stop)
    finally:
        stop.set(stop.reason)
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        for t in threads:
            t.join(timeout=5)
    if error is not None:
        writer.close_files()
        raise error
    return _finish(sources, groups, writer, intake.counts, stop, sync_tolerance_ms)


def _catch_signals(stop: _Stop) -> dict[int, Any]:
    """SIGINT and SIGTERM stop the recording (in the main thread only); the handlers they had."""
    old_handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, lambda signum, _f: stop.set("signal"))
    return old_handlers


def _pump(k: int, src: Source, frames_q: queue.Queue, stop: _Stop) -> None:
    """Source ``k``'s frames into ``frames_q`` as (k, frame) until it ends (then (k, None)), fails (then
    (k, the exception)) or the recording stops."""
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


def _drain(frames_q: queue.Queue, rename: list[dict[str, str]], n_sources: int, intake: _Intake,
           stop: _Stop) -> BaseException | None:
    """Take the pumps' frames until every source ended or the recording stopped; a source's exception, or None."""
    finished = 0
    while finished < n_sources and not stop.event.is_set():
        try:
            k, item = frames_q.get(timeout=0.2)
        except queue.Empty:
            if intake.out_of_time():
                stop.set("duration")
            continue
        if item is None:
            finished += 1
            continue
        if isinstance(item, BaseException):
            return item
        if not intake.add(rename[k].get(item.camera, item.camera), item):
            break
    return None


class _Intake:
    """Frames into the session writer, within the limits: ``duration_s`` (of the clock for live sources, of
    timestamps for files), ``max_frames`` per camera, at most ``fps`` per camera chosen by timestamp."""

    def __init__(self, writer: SessionWriter, groups: list[list[CameraInfo]], duration_s: float | None,
                 max_frames: int | None, fps: float | None, live: bool, stop: _Stop) -> None:
        self.writer, self.duration_s, self.max_frames, self.live, self.stop = writer, duration_s, max_frames, live, stop
        self.counts = {c.name: 0 for g in groups for c in g}
        self.first_ts: dict[str, int] = {}
        self.next_due: dict[str, float] = {}
        self.period = 1e9 / fps if fps else None
        self.t_start = time.monotonic()
        self.last_log = self.t_start

    def out_of_time(self) -> bool:
        """A live recording has run ``duration_s`` by the clock."""
        return self.live and self.duration_s is not None and time.monotonic() - self.t_start >= self.duration_s

    def add(self, name: str, frame: Frame) -> bool:
        """Record ``frame`` of camera ``name`` unless the frame rate skips it; False when the duration is over
        (the frame is not recorded)."""
        t = int(frame.timestamp_ns)
        t0 = self.first_ts.setdefault(name, t)
        elapsed = time.monotonic() - self.t_start if self.live else (t - t0) / 1e9
        if self.duration_s is not None and elapsed >= self.duration_s:
            self.stop.set("duration")
            return False
        if self.period is not None:  # keep the first frame at or after each point of the t0 + k * period grid
            tol = 0.1 * self.period
            if t < self.next_due.get(name, t0) - tol:
                return True
            self.next_due[name] = t0 + self.period * (np.floor((t + tol - t0) / self.period) + 1)
        self._write(name, t, frame)
        self.counts[name] += 1
        if self.max_frames is not None and all(c >= self.max_frames for c in self.counts.values()):
            self.stop.set("max_frames")
        if time.monotonic() - self.last_log > 2.0:
            self.last_log = time.monotonic()
            log.info("recorded %s", ", ".join(f"{n}: {c}" for n, c in self.counts.items()))
        return True

    def _write(self, name: str, t: int, frame: Frame) -> None:
        """The frame's images, IMU and pose into the session; a full disk raises with what to do."""
        writer = self.writer
        try:
            writer.add_frame(name, t, frame.rgb, depth=frame.depth, confidence=frame.confidence)
            if frame.imu is not None and len(frame.imu):
                writer.add_imu(name, frame.imu)
        except OSError as e:
            if e.errno == errno.ENOSPC:
                raise HoicapError(
                    f"disk full after {sum(self.counts.values())} frames: {writer.root} keeps every fully written "
                    "frame; free space, then run `hoicap session repair` on it") from None
            raise
        if frame.pose is not None:
            writer.add_pose(name, frame.pose)


def _finish(sources: list[Source], groups: list[list[CameraInfo]], writer: SessionWriter, counts: dict[str, int],
            stop: _Stop, sync_tolerance_ms: float | None) -> RecordResult:
    """Close the session with its synchronisation report and the sources' warnings; what was recorded."""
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
