"""Evaluate stage: TACO-style video metrics (HVG-3D supplement A.1), full frame and masked region.

Public entry points (imported lazily so ``import hoicap.evaluate`` stays light):

* :func:`feature_networks_status` -- which feature networks are available (for ``hoicap env``);
* :class:`~hoicap.evaluate.runner.Evaluator` -- streaming accumulator (``update`` per clip, ``compute``);
* :func:`~hoicap.evaluate.runner.evaluate_dirs` -- pair two folders by name and evaluate them;
* :mod:`hoicap.evaluate.metrics` -- the stateless metric functions;
* :func:`~hoicap.evaluate.cli.evaluate_command` -- the ``hoicap evaluate`` command.
"""

from __future__ import annotations

from typing import Any


def feature_networks_status() -> list[dict[str, Any]]:
    """For each of FID Inception, I3D, LPIPS, CLIP: name, available, where found, enabling command."""
    from hoicap.evaluate.metrics.features import feature_networks_status as status

    return status()


def probes() -> list[dict[str, Any]]:
    """For ``hoicap env``: :func:`feature_networks_status`."""
    return feature_networks_status()


def __getattr__(name: str) -> Any:
    if name in ("Evaluator", "evaluate_dirs", "METRICS"):
        from hoicap.evaluate import runner

        return getattr(runner, name)
    raise AttributeError(name)


__all__ = ["feature_networks_status", "probes", "Evaluator", "evaluate_dirs", "METRICS"]
