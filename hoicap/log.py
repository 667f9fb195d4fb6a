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
    """Attach rich console handlers to the ``hoicap`` logger (CLI only).

    The log goes to stdout with the command's output; the progress lines that long stages log without a
    terminal (``hoicap.progress``, see :func:`progress`) go to stderr, as progress bars do, so a batch log
    shows them and a pipe that reads stdout does not get them.
    """
    from rich.console import Console
    from rich.logging import RichHandler

    global _progress_enabled
    logger = get_logger()
    prog = get_logger("progress")
    for lg in (logger, prog):
        for handler in list(lg.handlers):
            lg.removeHandler(handler)
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = RichHandler(show_path=verbose, show_time=verbose, markup=False, rich_tracebacks=False)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    err = RichHandler(console=Console(stderr=True), show_path=False, show_time=verbose, markup=False,
                      rich_tracebacks=False)
    err.setFormatter(logging.Formatter("%(message)s"))
    prog.addHandler(err)
    prog.propagate = False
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
    t0 = time.perf_counter()
    for n, item in enumerate(items, 1):
        yield item
        if n % every == 0 or n == total:
            _line(description, n, total, (time.perf_counter() - t0) / n)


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
    from rich.console import Console

    if not (Console(file=file) if file is not None else Console(stderr=True)).is_terminal:
        with _watch_lines(description, total, count, interval_s):
            yield
        return
    bar = _bar(description, total, file)
    task = bar.add_task(description, total=total)
    with bar, _polled(count, interval_s, lambda done: bar.update(task, completed=min(done, total) if total
                                                                 else done)):
        yield


@contextlib.contextmanager
def _polled(count: Callable[[], int], interval_s: float, update: Callable[[int], None]) -> Iterator[None]:
    """Call ``update(count())`` every ``interval_s`` seconds in a thread while the body runs (a ``count`` that
    raises, e.g. on a busy database or a file not there yet, is tried again at the next tick)."""
    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(interval_s):
            try:
                done = count()
            except Exception:  # noqa: BLE001 - a busy database, a file not there yet: try again
                continue
            update(done)

    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _line(description: str, done: int, total: int | None, seconds_each: float) -> None:
    """One progress line without a terminal (``hoicap.progress``): done/total, seconds per item, time left."""
    left = f", about {_eta(seconds_each * (total - done))} left" if total and done < total else ""
    get_logger("progress").info("%s: %d/%s, %.2f s each%s", description, done, total or "?", seconds_each, left)


@contextlib.contextmanager
def _watch_lines(description: str, total: int | None, count: Callable[[], int], interval_s: float,
                 every_s: float = 20.0) -> Iterator[None]:
    """:func:`watch` without a terminal: a log line (``hoicap.progress``) whenever another tenth of ``total``
    is done or ``every_s`` seconds passed with progress, with the seconds per item and the time left."""
    import time

    t0 = time.perf_counter()
    state = {"logged": 0, "at": t0}
    step = max(1, (total or 10) // 10)

    def update(done: int) -> None:
        done = min(done, total) if total else done
        now = time.perf_counter()
        if done > state["logged"] and (done - state["logged"] >= step or now - state["at"] >= every_s):
            _line(description, done, total, (now - t0) / done)
            state["logged"], state["at"] = done, now

    with _polled(count, interval_s, update):
        yield
