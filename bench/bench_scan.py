"""Benchmark ``hoicap scan`` per input type, and the per-frame point sampler against Open3D's FPS.

    python bench/bench_scan.py [--frames 49] [--size 320x240] [--repeats 3] [--only rgbd,rig,handheld,fps]

Inputs are synthetic captures (rendered once into the cache): ``rgbd`` one static RGB-D camera; ``rig`` four
static calibrated RGB cameras (rig-mvs depth); ``handheld`` one moving RGB camera (SfM poses, video-mvs
depth). Masks come from first-frame box prompts drawn from the ground truth (what a user would draw),
hands prompted too (MediaPipe does not fire on rendered hands). Prints seconds per frame for every stage
and sub-stage (from the manifest), and the per-label Chamfer of the clips' points against the GT surface.
``fps``: 50,000 -> 8,192 points per frame, fpsample (hoicap's sampler) vs Open3D's legacy
``farthest_point_down_sample``, medians over ``--repeats`` runs in this process.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hoicap.conventions import CONDITION_POINTS


def prompts_from_gt(session_root: Path) -> list[str]:
    import hoicap
    from hoicap.condition.gt_eval import gt_box_prompts

    return gt_box_prompts(hoicap.load(session_root))


def bench_scan(kind: str, frames: int, size: str, work: Path) -> dict:
    import hoicap
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.condition.gt_eval import evaluate_scan_clips
    from hoicap.formats.scan import Scan
    from hoicap.pipeline.scan import ScanOptions, run_scan

    opts = {"rgbd": dict(scene="pour", cameras=1, depth=True),
            "rig": dict(scene="pour", cameras=4, depth=False),
            "handheld": dict(scene="pour", cameras=1, camera_path="handheld", depth=False)}[kind]
    session = cached_capture(frames=frames, size=size, seed=11, **opts)
    out = work / kind
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    summary = run_scan(session, out, condition={"frames": frames, "stride": frames},
                       options=ScanOptions(prompts=tuple(prompts_from_gt(session)), hands="prompt"))
    total = time.perf_counter() - t0
    scan = Scan.read(out)
    n = len(scan)
    stages = {}
    import datetime as dt

    for name, rec in scan.stages.items():
        if rec.started and rec.finished:
            s = (dt.datetime.fromisoformat(rec.finished) - dt.datetime.fromisoformat(rec.started)).total_seconds()
            stages[name] = round(s / n, 3)
    quality = evaluate_scan_clips(out, hoicap.load(session))
    return {"input": kind, "frames": n, "total_s": round(total, 1), "seconds_per_frame": round(total / n, 3),
            "stage_seconds_per_frame": stages, "top_level_seconds": summary.seconds,
            "sources": {k: scan.stages[k].inputs.get("source") for k in ("poses", "depth")},
            "posed": summary.posed, "points_per_frame": summary.points_per_frame,
            "chamfer_mm": {c: {k: round(v * 1000, 2) for k, v in r["chamfer_mean_m"].items()}
                           for c, r in quality["clips"].items()}}


def bench_fps(repeats: int) -> dict:
    import open3d as o3d

    from hoicap.condition.build import ConditionConfig
    from hoicap.condition.sampling import farthest_points

    rng = np.random.default_rng(0)
    # a surface-like cloud: points on a few spheres and a plane, like hands and objects
    parts = [rng.normal(size=(12_500, 3)) for _ in range(4)]
    pts = np.concatenate([p / np.linalg.norm(p, axis=1, keepdims=True) * 0.05 + rng.uniform(-0.3, 0.3, 3)
                          for p in parts])
    ours, theirs = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        idx = farthest_points(pts, CONDITION_POINTS, height=ConditionConfig().fps_height, start=0)
        ours.append(time.perf_counter() - t)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        t = time.perf_counter()
        pc.farthest_point_down_sample(CONDITION_POINTS)
        theirs.append(time.perf_counter() - t)
    assert len(np.unique(idx)) == CONDITION_POINTS
    a, b = statistics.median(ours), statistics.median(theirs)
    return {"points": len(pts), "samples": CONDITION_POINTS, "fpsample_ms": round(a * 1000, 1),
            "open3d_legacy_ms": round(b * 1000, 1), "speedup": round(b / a, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=49)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", default="fps,rgbd,rig,handheld")
    ap.add_argument("--keep", type=Path, default=None, help="write the scans here (default: a temporary folder)")
    args = ap.parse_args()
    from hoicap.log import setup_logging

    setup_logging(quiet=True)
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench-scan-"))
    for kind in args.only.split(","):
        res = bench_fps(args.repeats) if kind == "fps" else bench_scan(kind, args.frames, args.size, work)
        print(json.dumps(res), flush=True)
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
