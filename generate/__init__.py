"""Generate stage: the point-cloud-ControlNet image-to-video generator."""

from __future__ import annotations

from typing import Any


def probes() -> list[dict[str, Any]]:
    """For ``hoicap env``: which generator backends can run here (:func:`hoicap.generate.sample.backends_status`)."""
    from hoicap.generate.sample import backends_status

    return backends_status()
