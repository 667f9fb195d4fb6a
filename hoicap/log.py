"""The one ``hoicap`` logger and progress helpers.

Library code only calls :func:`get_logger`; the CLI attaches handlers with
:func:`setup_logging`, so importing hoicap never configures logging.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

LOGGER_NAME = "hoicap"
_progress_enabled = True


def get_logger(name: str | None = None) -> logging.Logger:
    """The ``hoicap`` logger, or its child ``hoicap.<name>``."""
    return logging.getLogger(LOGGER_NAME if not name else f"{LOGGER_NAME}.{name}")


def setup_logging(verbose: bool = False, quiet: bool = False) -> None:
    """Attach a rich console handler to the ``hoicap`` logger (CLI only)."""
    from rich.logging import RichHandler

    global _progress_enabled
    logger = get_logger()
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = RichHandler(show_path=verbose, show_time=verbose, markup=False, rich_tracebacks=False)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    _progress_enabled = not quiet


def set_progress(enabled: bool) -> None:
    """Turn progress bars on or off for this process."""
    global _progress_enabled
    _progress_enabled = enabled


def _eta(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


def progress(items: Iterable[T], description: str, total: int | None = None, every: int | None = None
             ) -> Iterator[T]:
    """Iterate over ``items`` with a progress bar and time estimate on stderr when progress is enabled.

    Without a terminal (a log file, a batch job) it logs a line every ``every`` items (default: every tenth of
    ``total``, else every 10) with the seconds per item and the time left.
    """
    if not _progress_enabled or not get_logger().handlers:
        yield from items
        return
    from rich.console import Console

    console = Console(stderr=True)
    if console.is_terminal:
        from rich.progress import track

        yield from track(items, description=description, total=total, console=console, transient=True)
        return
    import time

    every = every or (max(1, total // 10) if total else 10)
    log, t0, n = get_logger("progress"), time.perf_counter(), 0
    for n, item in enumerate(items, 1):
        yield item
        if n % every == 0 or n == total:
            dt = (time.perf_counter() - t0) / n
            left = f", about {_eta(dt * (total - n))} left" if total and n < total else ""
            log.info("%s: %d/%s, %.2f s each%s", description, n, total or "?", dt, left)
