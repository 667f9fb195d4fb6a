"""Reconstruct stage: Session -> camera poses, depth, masks, per-frame world points (Scan).

``run(input, out, config)`` (:mod:`hoicap.reconstruct.pipeline`) is the stage; ``reconstruct_command``
(:mod:`hoicap.reconstruct.cli`) its CLI; ``backends_status()`` what can run here, and ``probes()`` that plus
the mask backends (what ``hoicap env`` lists).
"""

from __future__ import annotations

from typing import Any


def backends_status() -> list[dict[str, Any]]:
    """Per backend: name, used_by, available, where, enable (see :mod:`hoicap.reconstruct.backends`)."""
    from hoicap.reconstruct.backends import backends_status as _status

    return _status()


def probes() -> list[dict[str, Any]]:
    """For ``hoicap env``: the reconstruct backends, then the mask backends."""
    from hoicap.reconstruct.masks.api import backends_status as masks_status

    return [*backends_status(), *masks_status()]


def run(*args: Any, **kwargs: Any) -> Any:
    """:func:`hoicap.reconstruct.pipeline.run`."""
    from hoicap.reconstruct.pipeline import run as _run

    return _run(*args, **kwargs)
