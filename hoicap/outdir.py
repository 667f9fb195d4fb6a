"""Output folders: which ones a command may write, one writer at a time, and what an input is (its fingerprint).

The rules every writing command follows (docs/scan.md "Output folders"):

* an output folder is written only when it is absent, empty, or a hoicap folder of the command's kind (a scan:
  its ``manifest.json`` says ``hoicap.scan``); ``--overwrite`` replaces only such a folder;
* an output equal to, or inside, an input is refused (``reconstruct TUM -o TUM`` would replace the dataset's
  own ``depth/``);
* one writer per output folder: :class:`OutputLock` holds ``OUT/.hoicap.lock`` (the holder's PID, host and
  command), its mtime refreshed every ``HEARTBEAT_S``; a second run refuses with one line, or waits with
  ``--wait``; the lock of a dead process on this host, or one whose heartbeat stopped ``STALE_S`` ago on another
  host (a dead cluster node), is taken over.

Fingerprints (:func:`path_identity`, :func:`digest`) say what a stage read, so a rerun reuses a stage only when
its inputs are the same.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from hoicap.errors import InputError
from hoicap.log import get_logger

log = get_logger("outdir")
LOCK_FILE = ".hoicap.lock"
#: files at most this large, and every index file (:data:`INDEX_SUFFIXES`: session.json, frames.csv, rgb.txt, ...),
#: are identified by a content hash as well as size and mtime; larger ones (videos, frames) by size and mtime (ns)
SMALL_FILE_BYTES = 64 << 10
INDEX_SUFFIXES = (".json", ".csv", ".txt")
#: marker file and ``format`` of each output kind
KINDS = {"scan": ("manifest.json", "hoicap.scan"), "session": ("session.json", "hoicap.session"),
         "masks": ("quality.json", "hoicap.masks"), "export": ("hoicap_export.json", "hoicap.export"),
         "batch": ("batch.json", "hoicap.batch")}
#: how messages name each kind
KIND_NAMES = {"scan": "scan", "session": "session", "masks": "mask folder", "export": "export", "batch": "batch folder"}


# -- what an input is -------------------------------------------------------------------------------
def _file_identity(path: Path) -> dict[str, Any]:
    st = path.stat()
    ident: dict[str, Any] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if st.st_size <= SMALL_FILE_BYTES or path.suffix.lower() in INDEX_SUFFIXES:
        ident["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return ident


def path_identity(path: str | Path, skip: Iterable[str] = ()) -> dict[str, Any]:
    """What ``path`` is now: its resolved path and, per file (a folder: every file below it, names sorted),
    size, mtime (ns) and, for small and index files (:data:`SMALL_FILE_BYTES`), the SHA-256 of the content.

    ``skip``: top-level names of a folder left out (e.g. a scan's own ``session`` inside its input).
    """
    p = Path(path).resolve()
    if p.is_file():
        return {"path": str(p), **_file_identity(p)}
    files: dict[str, Any] = {}
    skip = set(skip)
    for f in sorted(p.rglob("*")):
        rel = f.relative_to(p)
        if rel.parts[0] in skip or rel.parts[0] == LOCK_FILE or not f.is_file():
            continue
        files[rel.as_posix()] = _file_identity(f)
    return {"path": str(p), "files": digest(files), "count": len(files)}


def digest(obj: Any) -> str:
    """SHA-256 (hex, 16 characters) of ``obj`` as canonical JSON: a stage's fingerprint."""
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- which folders may be written ---------------------------------------------------------------------
def is_kind(out: Path, kind: str) -> bool:
    """Whether ``out`` holds a hoicap folder of ``kind`` (its marker file names the format)."""
    marker, fmt = KINDS[kind]
    try:
        doc = json.loads((out / marker).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("format") == fmt


def check_output(out: str | Path, kind: str, inputs: Iterable[str | Path] = (), *, allowed: Iterable[str] = (),
                 overwrite: bool | None = None) -> Path:
    """Refuse an output folder a command must not write (the rules of the module docstring); returns ``out``.

    ``allowed``: top-level names a non-empty folder may hold without being of ``kind`` (a scan folder that a
    killed first run left with only its ``session`` recorded). ``overwrite``: None for commands that resume an
    existing folder of ``kind`` (scan); False refuses one (pass --overwrite), True lets the caller replace it.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder; choose another output (-o)")
    res = out.resolve()
    for i in inputs:
        ip = Path(i).resolve()
        if ip.is_dir() and res.is_relative_to(ip):
            raise InputError(f"the output {out} is {'the input' if res == ip else 'inside the input'} {i}: hoicap "
                             "would write into your data; choose an output folder outside it (-o)")
    if not out.is_dir():
        return out
    if is_kind(out, kind):
        if overwrite is False:
            raise InputError(f"{out} already holds a {KIND_NAMES[kind]}; pass --overwrite to replace it")
        return out
    entries = {e.name for e in out.iterdir()} - {LOCK_FILE}
    leftovers = {n for n in entries if n.startswith(".") and n.endswith((".partial", ".old", ".tmp"))}
    if entries and not entries <= set(allowed) | leftovers:
        shown = ", ".join(sorted(entries)[:3]) + (", ..." if len(entries) > 3 else "")
        raise InputError(f"{out} is not empty ({shown}) and is not a hoicap {KIND_NAMES[kind]}: hoicap writes only "
                         "into an empty folder or one of its own; choose another output (-o) (--overwrite does not "
                         "apply)")
    return out


# -- one writer per folder ------------------------------------------------------------------------
_HELD: dict[Path, int] = {}
_BEATS: dict[Path, threading.Event] = {}  # the heartbeat of each lock this process holds


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read_lock(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}  # being written this instant, or garbage: treated as held (a garbage one ages out below)
    return doc if isinstance(doc, dict) else {}


#: seconds between a holder's refreshes of its lock file's mtime (a heartbeat other hosts can see)
HEARTBEAT_S = 30.0
#: a lock from another host whose heartbeat is older than this (s) belongs to a run that is gone (a dead node)
STALE_S = 300.0


def _heartbeat(path: Path, every_s: float, stop: threading.Event) -> None:
    """Touch ``path`` every ``every_s`` seconds until ``stop`` is set (a daemon thread per held lock)."""
    while not stop.wait(every_s):
        with contextlib.suppress(OSError):
            os.utime(path)


class OutputLock:
    """``with OutputLock(out, wait=False):`` one writer per output folder, across processes and hosts.

    Re-entrant in one process (``scan`` holds the lock its reconstruct and condition stages take again). The
    holder refreshes the lock file's mtime every ``heartbeat_s`` seconds; a lock whose holder is gone is taken
    over with a warning: on this host when its PID no longer runs, from another host (a cluster node that died)
    when its heartbeat is older than ``stale_s`` seconds.
    """

    def __init__(self, out: str | Path, wait: bool = False, poll_s: float = 0.5, beside: bool = False,
                 heartbeat_s: float = HEARTBEAT_S, stale_s: float = STALE_S) -> None:
        """``beside``: the lock file is ``.NAME.hoicap.lock`` next to ``out``, for a folder swapped in whole."""
        self.root = Path(out).resolve()
        self.path = self.root.parent / f".{self.root.name}{LOCK_FILE}" if beside else self.root / LOCK_FILE
        self.wait = wait
        self.poll_s = poll_s
        self.heartbeat_s = heartbeat_s
        self.stale_s = stale_s

    def _gone(self, holder: dict[str, Any], host: str) -> str | None:
        """Why the holder of an existing lock is gone (None: it may still run)."""
        try:
            age = time.time() - self.path.stat().st_mtime
        except FileNotFoundError:
            return "released"
        if not holder:
            return "an unreadable lock" if age > 10 else None
        if holder.get("host") == host and isinstance(holder.get("pid"), int):
            return None if _alive(holder["pid"]) else "no longer running"
        if age > self.stale_s:
            return f"silent for {age:.0f} s (its heartbeat is every {self.heartbeat_s:g} s)"
        return None

    def _try(self) -> dict[str, Any] | None:
        """Take the lock; returns None when taken, else the holder's record."""
        me = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(sys.argv)[:300],
              "since": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = _read_lock(self.path)
            if holder is None:
                return self._try()  # released between the two calls
            why = self._gone(holder, me["host"])
            if why is not None:
                log.warning("%s: taking over the lock of process %s on %s (%s)", self.root,
                            holder.get("pid", "?"), holder.get("host", "?"), why)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self.path)
                return self._try()
            return holder
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        return None

    def __enter__(self) -> OutputLock:
        if self.root in _HELD:
            _HELD[self.root] += 1
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        waited = False
        while (holder := self._try()) is not None:
            if not self.wait:
                raise InputError(f"{self.root} is being written by process {holder.get('pid', '?')} on "
                                 f"{holder.get('host', '?')} (since {holder.get('since', '?')}); wait for it to "
                                 "finish, pass --wait, or choose another output (-o)")
            if not waited:
                log.info("%s is being written by process %s on %s; waiting", self.root, holder.get("pid", "?"),
                         holder.get("host", "?"))
                waited = True
            time.sleep(self.poll_s)
        _HELD[self.root] = 1
        _BEATS[self.root] = stop = threading.Event()
        threading.Thread(target=_heartbeat, args=(self.path, self.heartbeat_s, stop), daemon=True,
                         name=f"hoicap-lock-heartbeat {self.root.name}").start()
        return self

    def __exit__(self, *exc: Any) -> None:
        _HELD[self.root] -= 1
        if _HELD[self.root] == 0:
            del _HELD[self.root]
            _BEATS.pop(self.root).set()
            holder = _read_lock(self.path)
            if holder and holder.get("pid") == os.getpid():
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self.path)


@contextlib.contextmanager
def writing(out: str | Path, kind: str, inputs: Iterable[str | Path] = (), *, wait: bool = False,
            allowed: Iterable[str] = (), overwrite: bool | None = None) -> Iterator[Path]:
    """Check ``out`` (:func:`check_output`) and hold its lock while the body writes it."""
    out = check_output(out, kind, inputs, allowed=allowed, overwrite=overwrite)
    created = not out.exists()
    try:
        with OutputLock(out, wait=wait):
            yield out
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # a failed first step leaves no empty folder behind
