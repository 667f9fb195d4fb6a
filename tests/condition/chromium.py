"""A headless-Chromium harness for the report's checks: the page's DOM after its scripts ran, and a screenshot.

Used by ``tests/condition/test_report.py`` and ``bench/report_screenshot.py``; needs Debian's ``chromium``
(``apt-get install -y chromium``). Not part of the package: users never need a browser to write a report.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from hoicap.errors import HoicapError, MissingDependencyError

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--virtual-time-budget=5000")


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome binary (Debian's ``chromium`` package), or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def chromium_render(page: str | Path, screenshot: str | Path | None = None, window: tuple[int, int] = (1280, 2000),
                    timeout_s: float = 120.0, fragment: str = "") -> str:
    """Open ``page`` in headless Chromium; return the DOM after its scripts ran, and optionally save a PNG.

    ``fragment``: the URL's ``#...`` part, e.g. ``yaw=0.8&pitch=0.3&color=label`` for the 3D view's start.

    Raises :class:`MissingDependencyError` when no Chromium is installed (``apt-get install chromium``).
    """
    exe = find_chromium()
    if exe is None:
        raise MissingDependencyError("Chromium (headless report check)", "apt-get install -y chromium")
    url = Path(page).resolve().as_uri() + (f"#{fragment}" if fragment else "")
    with tempfile.TemporaryDirectory(prefix="hoicap-chromium-") as profile:
        base = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={window[0]},{window[1]}"]
        runs = [[*base, "--dump-dom", url]]
        if screenshot is not None:
            runs.append([*base, f"--screenshot={Path(screenshot).resolve()}", url])
        dom = ""
        for k, cmd in enumerate(runs):
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
            if res.returncode != 0:
                raise HoicapError(f"chromium exited with {res.returncode}: {res.stderr.strip()[-300:]}")
            if k == 0:
                dom = res.stdout
    return dom


@dataclass(frozen=True)
class PageState:
    """What a rendered report's DOM says of its scripts."""

    ready: bool  # ``<body data-report-ready="1">`` and the ready title: the scripts ran to the end
    errors: str | None  # text of ``#js-errors`` (JavaScript errors caught), None when the element is missing
    drawn: int | None  # points the 3D viewer drew (``data-drawn``), None when it drew nothing
    status: str | None  # the viewer's status line


def page_state(dom: str) -> PageState:
    """Read :class:`PageState` from the DOM :func:`chromium_render` returned."""
    from hoicap.condition.report import READY_TITLE

    errors = re.search(r'<div id="js-errors">(.*?)</div>', dom, re.S)
    drawn = re.search(r'data-drawn="(\d+)"', dom)
    status = re.search(r'<p id="viewer-status"[^>]*>(.*?)</p>', dom, re.S)
    return PageState(ready='data-report-ready="1"' in dom and f"<title>{READY_TITLE}</title>" in dom,
                     errors=errors.group(1).strip() if errors else None,
                     drawn=int(drawn.group(1)) if drawn else None, status=status.group(1) if status else None)
