"""Shared fixtures: synthetic captures rendered on demand (cached for the test session)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture(scope="session")
def synthetic_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where :func:`synthetic_session` renders: ``$HOICAP_CACHE`` when set, else a fresh folder per test run."""
    env = os.environ.get("HOICAP_CACHE")
    return Path(env) if env else tmp_path_factory.mktemp("synthetic-cache")


@pytest.fixture(scope="session")
def synthetic_session(synthetic_cache_dir: Path) -> Callable[..., Path]:
    """``synthetic_session(scene="pour", frames=4, size="96x72", depth=True, seed=0, ...) -> Path``.

    Renders a synthetic capture (options as :class:`hoicap.capture.synthetic.SyntheticConfig` or the CLI)
    once per distinct option set and returns its session folder; read it with ``hoicap.load(path)``.
    """
    from hoicap.capture.synthetic.cache import cached_capture

    def make(scene: str = "pour", **options: Any) -> Path:
        return cached_capture(scene, cache_dir=synthetic_cache_dir, **options)

    return make
