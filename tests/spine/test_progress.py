"""Progress bars: a time estimate for work done elsewhere (a native call), drawn where the caller says."""

from __future__ import annotations

import io
import re
import time

from hoicap.log import get_logger, set_progress, setup_logging, watch


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_watch_polls_the_count_and_shows_done_total_and_time_left():
    logger = get_logger()
    saved = (list(logger.handlers), logger.level, logger.propagate)
    setup_logging()
    try:
        out, calls = _Terminal(), [0]

        def count() -> int:
            calls[0] += 1
            return calls[0]
        with watch("SfM features", 10, count, interval_s=0.05, file=out):
            deadline = time.monotonic() + 20
            while calls[0] < 12 and time.monotonic() < deadline:  # the body runs while the count is polled
                time.sleep(0.05)
        text = out.getvalue()
        assert calls[0] >= 12
        assert "SfM features" in text and "10/10" in text and "left" in text
        assert re.search(r" [1-9]/10", text)  # an intermediate state was drawn, not only the end
    finally:
        for h in list(logger.handlers):
            logger.removeHandler(h)
        for h in saved[0]:
            logger.addHandler(h)
        logger.setLevel(saved[1])
        logger.propagate = saved[2]
        set_progress(True)


def test_watch_without_a_handler_draws_nothing_and_runs_the_body():
    out, ran = _Terminal(), []
    logger = get_logger()
    saved = list(logger.handlers)
    for h in saved:
        logger.removeHandler(h)
    try:
        with watch("x", 3, lambda: 1, file=out):
            ran.append(1)
    finally:
        for h in saved:
            logger.addHandler(h)
    assert ran == [1] and out.getvalue() == ""


def _restore(saved: dict) -> None:
    for name, (handlers, level, propagate) in saved.items():
        lg = get_logger(name)
        for h in list(lg.handlers):
            lg.removeHandler(h)
        for h in handlers:
            lg.addHandler(h)
        lg.setLevel(level)
        lg.propagate = propagate
    set_progress(True)


def test_without_a_terminal_progress_and_watch_log_lines_with_time_left_on_stderr(capsys):
    """A log file or a batch job gets progress lines with the time left, on stderr (stdout keeps the log)."""
    from hoicap.log import progress

    saved = {n: (list(get_logger(n).handlers), get_logger(n).level, get_logger(n).propagate)
             for n in (None, "progress")}
    setup_logging()
    try:
        assert list(progress(range(20), "depth (x)", total=20)) == list(range(20))
        calls = [0]

        def count() -> int:
            calls[0] += 1
            return calls[0]
        with watch("SfM matching", 10, count, interval_s=0.02):
            deadline = time.monotonic() + 20
            while calls[0] < 12 and time.monotonic() < deadline:
                time.sleep(0.02)
        captured = capsys.readouterr()
    finally:
        _restore(saved)
    err = " ".join(captured.err.split())
    assert re.search(r"depth \(x\): 2/20, [0-9.]+ s each, about \d+s left", err), err
    assert "depth (x): 20/20" in err
    assert re.search(r"SfM matching: [1-9]/10, [0-9.]+ s each, about \d+s left", err), err
    assert "depth (x)" not in captured.out and "SfM matching" not in captured.out
