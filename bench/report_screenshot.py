"""Render a scan's report.html in headless Chromium: a screenshot and a check that its scripts ran cleanly.

    python bench/report_screenshot.py SCAN [--out report.png] [--size 1280x2000] [--write] [--view 'yaw=0.8']

``--write`` (re)writes the report first and times it. Needs Debian's ``chromium`` (``apt-get install -y
chromium``). Exit code 1 when the page reports a JavaScript error or never marks itself ready.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hoicap.condition.report import REPORT_FILE, write_report
from hoicap.config import parse_size
from hoicap.errors import HoicapError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "condition"))
from chromium import chromium_render, page_state  # noqa: E402 - the tests' headless-Chromium harness


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scan", type=Path)
    ap.add_argument("--out", type=Path, default=Path("report.png"))
    ap.add_argument("--size", default="1280x2000", help="window WxH in pixels")
    ap.add_argument("--write", action="store_true", help="write the report first")
    ap.add_argument("--view", default="", help="3D view start, e.g. 'yaw=0.8&pitch=0.3&zoom=1.5&color=label'")
    args = ap.parse_args(argv)
    if args.write or not (args.scan / REPORT_FILE).is_file():
        t0 = time.perf_counter()
        try:
            write_report(args.scan)
        except HoicapError as e:  # not a scan, or a broken one: one line, exit 2
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"write_report: {time.perf_counter() - t0:.2f} s")
    try:
        w, h = parse_size(args.size)
    except HoicapError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    dom = chromium_render(args.scan / REPORT_FILE, screenshot=args.out, window=(w, h), fragment=args.view)
    print(f"chromium (dump-dom + screenshot): {time.perf_counter() - t0:.2f} s -> {args.out}")
    state = page_state(dom)
    print(f"ready marker: {state.ready}; viewer: {state.status or '?'}")
    if state.errors:
        print(f"JavaScript errors:\n{state.errors}")
        return 1
    return 0 if state.ready else 1


if __name__ == "__main__":
    sys.exit(main())
