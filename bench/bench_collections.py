"""Benchmark of photo collections (a measurement, not a test): ``hoicap reconstruct FOLDER -o OUT`` with no
frame-rate option on the shared fox photos (../shared/data/real/sfm/fox, 1080x1920).

Folders: ``fox25`` (every 2nd photo), ``fox50`` (all), ``fox50mixed`` (all, every 3rd photo resized to half,
540x960: two sizes, so a camera per photo). Per folder: wall time and CPU time of the whole command (the default:
SfM + sparse SfM-point depth + points), registered photos, mean reprojection error, and the load average (the
machine is shared: compare CPU seconds, not wall seconds, across runs).

Usage: ``python bench/bench_collections.py [--only fox25,fox50mixed,fox50] [--work /tmp/bench_collections]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

FOX = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "sfm" / "fox"
if not FOX.is_dir():  # a worktree beside shared/
    FOX = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "sfm" / "fox"


def make_folders(work: Path) -> dict[str, Path]:
    import cv2

    files = sorted((FOX / "images").iterdir())
    out = {name: work / name for name in ("fox25", "fox50", "fox50mixed")}
    for folder in out.values():
        folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(files):
        for name, keep in (("fox50", True), ("fox25", i % 2 == 0)):
            if keep and not (out[name] / f.name).exists():
                (out[name] / f.name).symlink_to(f)
        target = out["fox50mixed"] / f.name
        if target.exists() or target.is_symlink():
            continue
        if i % 3 == 1:
            img = cv2.imread(str(f))
            cv2.imwrite(str(target), cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])
        else:
            target.symlink_to(f)
    return out


def run(folder: Path, scan: Path) -> dict[str, object]:
    hoicap = Path(sys.executable).with_name("hoicap")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run([str(hoicap), "--quiet", "reconstruct", str(folder), "-o", str(scan), "--overwrite"],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    row: dict[str, object] = {"folder": folder.name, "rc": r.returncode, "wall_s": round(wall, 1),
                              "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 1),
                              "load": os.getloadavg()}
    if r.returncode:
        row["error"] = (r.stderr or r.stdout).strip().splitlines()[-1:]
        return row
    m = json.loads((scan / "manifest.json").read_text())
    p = m["stages"]["poses"]["info"]
    row.update({"photos": p["keyframes"], "registered": p["registered_keyframes"],
                "reprojection_px": p["mean_reprojection_error_px"], "cameras": p["cameras"],
                "depth": m["stages"]["depth"]["inputs"]["source"],
                "points_per_frame_median": m["stages"]["points"]["info"]["points_per_frame_median"]})
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="fox25,fox50mixed,fox50")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_collections"))
    args = ap.parse_args()
    if not FOX.is_dir():
        sys.exit(f"{FOX} is absent")
    folders = make_folders(args.work)
    for name in args.only.split(","):
        print(json.dumps(run(folders[name], args.work / f"{name}.scan")), flush=True)


if __name__ == "__main__":
    main()
