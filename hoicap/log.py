"""The one ``hoicap`` logger and progress helpers.

Library code only calls :func:`get_logger`; the CLI attaches handlers with
:func:`setup_logging`, so importing hoicap never configures logging.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TextIO, TypeVar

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
    """Iterate over ``items`` with a progress bar (time elapsed, time left) on stderr when progress is enabled.

    Without a terminal (a log file, a batch job) it logs a line every ``every`` items (default: every tenth of
    ``total``, else every 10) with the seconds per item and the time left.
    """
    if not _progress_enabled or not get_logger().handlers:
        yield from items
        return
    from rich.console import Console

    if Console(stderr=True).is_terminal:
        with _bar(description, total, None) as bar:
            yield from bar.track(items, total=total, description=description)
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


def _bar(description: str, total: int | None, file: TextIO | None) -> Any:
    """A rich progress display (not started): description, bar, done/total, time elapsed and time left."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(file=file) if file is not None else Console(stderr=True)
    return Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=console,
                    transient=True)


@contextlib.contextmanager
def watch(description: str, total: int | None, count: Callable[[], int], interval_s: float = 0.5,
          file: TextIO | None = None) -> Iterator[None]:
    """A progress bar with a time estimate for work done elsewhere (a native library call): ``count()`` (items
    done of ``total``) is polled every ``interval_s`` seconds in a thread while the body runs. ``file``: where
    to draw (default stderr; pass a copy of it while the native library's output is redirected)."""
    if not _progress_enabled or not get_logger().handlers:
        yield
        return
    bar = _bar(description, total, file)
    task = bar.add_task(description, total=total)
    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(interval_s):
            try:
                done = count()
            except Exception:  # noqa: BLE001 - a busy database, a file not there yet: try again
                continue
            bar.update(task, completed=min(done, total) if total else done)

    thread = threading.Thread(target=poll, daemon=True)
    with bar:
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()
