"""``hoicap.load``: detect which format a path holds and read it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hoicap.errors import FormatError, NotFoundError


def detect(path: str | Path) -> str:
    """Which format ``path`` holds: ``"session"``, ``"scan"`` or ``"condition"``."""
    from hoicap.formats import condition, scan, session

    p = Path(path)
    if not p.exists():
        raise NotFoundError(p, "path")
    if p.is_dir():
        if (p / session.SESSION_FILE).is_file():
            return "session"
        if (p / scan.MANIFEST_FILE).is_file():
            return "scan"
        raise FormatError(p, f"is not a hoicap folder: it has neither {session.SESSION_FILE} (a session) "
                          f"nor {scan.MANIFEST_FILE} (a scan)")
    if p.name == session.SESSION_FILE:
        return "session"
    if p.name == scan.MANIFEST_FILE:
        return "scan"
    if p.suffix == condition.SUFFIX:
        return "condition"
    raise FormatError(p, "is not a hoicap file: expected a session or scan folder, or a condition clip (.npz)")


def load(path: str | Path, **kwargs: Any) -> Any:
    """Read a Session, Scan or ConditionClip from ``path`` (validated; raises FormatError when invalid)."""
    from hoicap.formats.condition import ConditionClip
    from hoicap.formats.scan import Scan
    from hoicap.formats.session import Session

    kind = detect(path)
    p = Path(path)
    if kind == "session":
        return Session.read(p.parent if p.is_file() else p, **kwargs)
    if kind == "scan":
        return Scan.read(p.parent if p.is_file() else p, **kwargs)
    return ConditionClip.read(p, **kwargs)
