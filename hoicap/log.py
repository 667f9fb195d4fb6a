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


def progress(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate over ``items`` with a progress bar on stderr when progress is enabled."""
    if not _progress_enabled or not get_logger().handlers:
        yield from items
        return
    from rich.console import Console
    from rich.progress import track

    yield from track(items, description=description, total=total, console=Console(stderr=True),
                     transient=True)
