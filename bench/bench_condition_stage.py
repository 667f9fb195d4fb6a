"""The condition and report stages of one finished scan, this checkout against a baseline checkout, in turns.

    python bench/bench_condition_stage.py SCAN --baseline /work/main/.venv/bin/python [--repeats 2]

Each side works on its own copy of SCAN (without conditions/ and report/; the session is read where the
manifest says) and runs ``hoicap condition COPY --overwrite`` then ``write_report(COPY)`` in a fresh
subprocess; the two sides alternate so the machine's load hits both alike. Prints every run and the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPORT = "import sys; from hoicap.condition.report import write_report; write_report(sys.argv[1])"


def _copy(scan: Path, dst: Path) -> Path:
    shutil.copytree(scan, dst, ignore=shutil.ignore_patterns("conditions", "report", "report.html", "session",
                                                             ".conditions.partial", ".hoicap.lock"))
    return dst


def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    # cwd outside any checkout: ``python -m`` puts the cwd first on sys.path, which would shadow the side's hoicap
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                          cwd=tempfile.gettempdir())
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {proc.stderr[-2000:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scan", type=Path)
    ap.add_argument("--baseline", required=True, help="python of the baseline checkout's environment")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    sides = {"baseline": a.baseline, "this": sys.executable}
    times: dict[str, dict[str, list[float]]] = {k: {"condition": [], "report": []} for k in sides}
    with tempfile.TemporaryDirectory(prefix="bench_condition_") as tmp:
        copies = {k: _copy(a.scan, Path(tmp) / k) for k in sides}
        print("load:", os.getloadavg())
        for r in range(a.repeats):
            for k, py in sides.items():
                c = _timed([py, "-m", "hoicap.cli.main", "condition", str(copies[k]), "--overwrite"])
                rep = _timed([py, "-c", REPORT, str(copies[k])])
                times[k]["condition"].append(c)
                times[k]["report"].append(rep)
                print(f"repeat {r} {k}: condition {c:.1f} s, report {rep:.1f} s (load {os.getloadavg()[0]:.1f})",
                      flush=True)
    print(json.dumps({k: {s: round(statistics.median(v), 1) for s, v in d.items()} for k, d in times.items()},
                     indent=1))


if __name__ == "__main__":
    main()
