"""Where ``hoicap scan`` spends its time on one input: the summary's seconds per stage and the manifest's
per-stage durations (frames, poses, depth, points are parts of "reconstruct").

    python bench/bench_scan_stages.py CLIP -o /tmp/out [--repeats 1] -- --poses rig --depth hand-lift ...

Everything after ``--`` goes to ``hoicap scan`` as typed. Each repeat is a fresh scan (``--overwrite``) in a
subprocess with ``OMP_NUM_THREADS`` as set by the caller; prints each repeat's numbers and the medians, and
the hand/object points the summary reports. Say the machine's load with the numbers (``uptime`` is printed).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _stage_seconds(manifest: Path) -> dict[str, float]:
    doc = json.loads(manifest.read_text())
    out = {}
    for name, rec in doc.get("stages", {}).items():
        try:
            a, b = dt.datetime.fromisoformat(rec["started"]), dt.datetime.fromisoformat(rec["finished"])
        except (KeyError, TypeError, ValueError):
            continue
        out[name] = (b - a).total_seconds()
    return out


def run_once(clip: str, out: Path, args: list[str]) -> dict[str, object]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "scan", clip, "-o", str(out), "--overwrite",
                           *args], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        err = [ln for ln in proc.stderr.splitlines() if ln.startswith("hoicap: error:")]
        return {"wall_s": wall, "error": err[-1] if err else proc.stderr[-500:]}
    m = re.search(r"seconds: (.+)", proc.stdout)
    summary = {k: float(v) for k, v in (p.rsplit(" ", 1) for p in m.group(1).split(", "))} if m else {}
    lines = [ln.strip() for ln in proc.stdout.splitlines() if ln.startswith("  ")]
    return {"wall_s": wall, "summary_s": summary, "manifest_s": _stage_seconds(out / "manifest.json"),
            "summary": lines}


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip")
    ap.add_argument("-o", "--out", required=True, type=Path)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args(argv)
    print("load:", os.getloadavg(), "OMP_NUM_THREADS", os.environ.get("OMP_NUM_THREADS"))
    runs = [run_once(a.clip, a.out, extra) for _ in range(a.repeats)]
    for k, r in enumerate(runs):
        print(f"run {k}: {json.dumps(r, indent=1)}")
    ok = [r for r in runs if "error" not in r]
    if ok:
        keys = list(ok[0]["summary_s"]) + [f"manifest.{k}" for k in ok[0]["manifest_s"]]
        med = {}
        for k in keys:
            vals = [r["manifest_s"].get(k[9:]) if k.startswith("manifest.") else r["summary_s"].get(k)
                    for r in ok]
            vals = [v for v in vals if v is not None]
            if vals:
                med[k] = statistics.median(vals)
        med["wall"] = statistics.median(r["wall_s"] for r in ok)
        print("median seconds:", json.dumps(med, indent=1))
    print("load after:", os.getloadavg())


if __name__ == "__main__":
    main()
