"""Generate stage: the point-cloud-ControlNet image-to-video generator.

Model (:mod:`~hoicap.generate.model`, :mod:`~hoicap.generate.cogvideox`), sampler
(:mod:`~hoicap.generate.scheduler`), pipeline (:mod:`~hoicap.generate.pipeline`), weights
(:mod:`~hoicap.generate.checkpoint`), training (:mod:`~hoicap.generate.config`, :mod:`~hoicap.generate.train`),
data (:mod:`~hoicap.generate.data`) and dataset recipes (:mod:`~hoicap.generate.prepare`); docs/generate.md.
"""

from __future__ import annotations

from typing import Any


def probes() -> list[dict[str, Any]]:
    """For ``hoicap env``: which generator backends can run here (:func:`hoicap.generate.pipeline.backends_status`)."""
    from hoicap.generate.pipeline import backends_status

    return backends_status()
