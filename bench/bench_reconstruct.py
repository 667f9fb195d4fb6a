"""Benchmarks of the reconstruct stage: time per frame per backend, accuracy against ground truth, and SfM
on a 49-frame clip against pycolmap's exhaustive defaults on the same frames.

    python bench/bench_reconstruct.py [--out results.json] [--quick]
    python bench/bench_reconstruct.py --speed [--depth-only] [--depth-methods sweep,fast]   # 640x480 MVS

Synthetic captures come from the cache (rendered on first use); real data from ../shared/data/real when
present. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def _timed(fn: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _stage_seconds(scan: Any) -> dict[str, float]:
    import datetime as dt

    return {k: (dt.datetime.fromisoformat(v.finished) - dt.datetime.fromisoformat(v.started)).total_seconds()
            for k, v in scan.stages.items()}


def bench_pipeline(name: str, capture: dict[str, Any], config: dict[str, Any], tmp: Path) -> dict[str, Any]:
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.formats.scan import Scan
    from hoicap.formats.session import Session
    from hoicap.reconstruct.gt_eval import evaluate_scan
    from hoicap.reconstruct.pipeline import run

    cap = cached_capture(**capture)
    out, dt = _timed(lambda: run(cap, tmp / name, config, overwrite=True))
    scan = Scan.read(out)
    res = evaluate_scan(scan, Session.read(cap), min_confidence=config.get("points", {}).get("min_confidence", 0.5))
    n = len(scan)
    return {"capture": capture, "config": config, "frames": n, "seconds_total": round(dt, 2),
            "seconds_per_frame": round(dt / n, 3), "stage_seconds": _stage_seconds(scan),
            "poses": scan.stages["poses"].inputs.get("source"), "depth": scan.stages["depth"].inputs.get("source"),
            "chamfer_mean_mm": {k: round(v * 1000, 2) for k, v in res["chamfer_mean_m"].items()},
            "chamfer_worst_frame_mm": {k: round(v * 1000, 2) for k, v in res["chamfer_max_frame_m"].items()},
            "chamfer_static_frames_mm": {k: round(v * 1000, 2) for k, v in res["chamfer_static_mean_m"].items()},
            "chamfer_moving_frames_mm": {k: round(v * 1000, 2) for k, v in res["chamfer_moving_mean_m"].items()},
            "points_per_label_static_frames": res["points_static"],
            "points_per_label_moving_frames": res["points_moving"],
            "inconsistent_removed": scan.stages["points"].info.get("inconsistent_removed"),
            "depth_abs_rel": round(res["depth_abs_rel"], 5),
            "ate": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in res.get("ate", {}).items()},
            "points_per_frame_median": scan.stages["points"].info["points_per_frame_median"],
            "depth_seconds_per_frame": scan.stages["depth"].info.get("seconds_per_frame"),
            "depth_cpu_seconds_per_frame": scan.stages["depth"].info.get("cpu_seconds_per_frame")}


#: the depth-speed runs: name -> depth.sweep options (sweep = the 3-level plane sweep + PatchMatch in the dilated
#: masks, the rig-mvs default before 'fast'; fast = the 2-level sweep + PatchMatch, the rig-mvs default;
#: sgbm = rectified SGBM, the video-mvs default)
DEPTH_METHODS = {"sweep": {"method": "sweep"}, "fast": {"method": "fast"}, "sgbm": {"method": "sgbm"}}


def bench_depth_speed(tmp: Path, rig_frames: int = 1, video_frames: int = 0, size: tuple[int, int] = (640, 480),
                      methods: tuple[str, ...] = ("sweep", "fast"), extra: dict[str, Any] | None = None,
                      rig_seeds: tuple[int, ...] = (5,)) -> dict[str, Any]:
    """MVS at ``size`` with each of ``methods`` (names of :data:`DEPTH_METHODS`) in the same run, in the
    dilated GT masks: depth-stage seconds per frame (wall and CPU), the whole run's CPU seconds, and the
    Chamfer of the labelled points to GT. rig-mvs on 4-camera rigs (``rig_frames`` timesteps of a capture per
    seed of ``rig_seeds``; at least 2 rendered); video-mvs on a handheld clip when ``video_frames`` > 0.
    ``extra``: more depth.sweep options for every method (experiments)."""
    W, H = size
    rigs = [(f"rig-mvs (4 cameras{'' if seed == 5 else f', seed {seed}'})",
             dict(scene="pour", cameras=4, frames=max(2, rig_frames), width=W, height=H, seed=seed), rig_frames)
            for seed in rig_seeds]
    hand = dict(scene="pour", camera_path="handheld", frames=12, width=W, height=H, seed=6)
    out: dict[str, Any] = {}
    runs = rigs + ([("sfm + video-mvs", hand, video_frames)] if video_frames > 0 else [])
    for name, cap, frames in runs:
        for label in methods:
            sweep = {**DEPTH_METHODS[label], **(extra or {})}
            t0, c0 = time.perf_counter(), time.process_time()
            r = bench_pipeline(f"{name[:3]}{cap['seed']}-{label}", cap,
                               {"masks": "gt", "frames": {"max_frames": frames}, "depth": {"sweep": sweep}}, tmp)
            key = f"{name}, {label}"
            out[key] = {"sweep": sweep, "frames": r["frames"], "depth_seconds_per_frame": r["depth_seconds_per_frame"],
                        "depth_cpu_seconds_per_frame": r["depth_cpu_seconds_per_frame"],
                        "chamfer_mean_mm": r["chamfer_mean_mm"],
                        "points_per_label_static_frames": r["points_per_label_static_frames"],
                        "depth_abs_rel": r["depth_abs_rel"], "seconds_total": round(time.perf_counter() - t0, 1),
                        "cpu_seconds_total": round(time.process_time() - c0, 1)}
            print(json.dumps({key: out[key]}), flush=True)
    return out


def bench_points_speed(repeats: int = 3) -> dict[str, Any]:
    """The points stage on 640x480 RGB-D frames (8 frames, GT masks): its seconds per frame (median of
    ``repeats`` reruns of the stage), old (the whole background cleaned, then capped; numpy's deflate level) and
    new (the background sampled to its share of the cap first; deflate level 1) interleaved in the same run; the
    labelled points' count and Chamfer to GT for both; and the share of Open3D's outlier removal."""
    import hoicap.formats.scan as scan_format
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.formats.scan import Scan
    from hoicap.formats.session import Session
    from hoicap.geometry import pixel_rays
    from hoicap.reconstruct import points as points_mod
    from hoicap.reconstruct.gt_eval import evaluate_scan
    from hoicap.reconstruct.pipeline import run
    from hoicap.reconstruct.points import remove_outliers

    cap = cached_capture(scene="pour", cameras=1, frames=8, width=640, height=480, depth=True, seed=1)
    tmp = Path(tempfile.mkdtemp())
    scan = Scan.read(run(cap, tmp / "scan", {"masks": "gt"}))
    s = Session.read(cap)
    stage: dict[str, list[float]] = {"old": [], "new": []}
    cpu: dict[str, list[float]] = {"old": [], "new": []}  # the whole rerun's CPU time (less load-dependent)
    quality: dict[str, Any] = {}
    margin, level = points_mod.BACKGROUND_MARGIN, scan_format.POINTS_NPZ_LEVEL
    for seed in range(1, repeats + 1):  # a changed points config reruns only the points stage
        for mode in ("old", "new"):
            points_mod.BACKGROUND_MARGIN = float("inf") if mode == "old" else margin
            scan_format.POINTS_NPZ_LEVEL = None if mode == "old" else level
            try:
                cfg = {"masks": "gt", "points": {"seed": 2 * seed + (mode == "new")}}
                c0 = time.process_time()
                scan = Scan.read(run(cap, tmp / "scan", cfg))
                cpu[mode].append((time.process_time() - c0) / len(scan))
            finally:
                points_mod.BACKGROUND_MARGIN, scan_format.POINTS_NPZ_LEVEL = margin, level
            stage[mode].append(scan.stages["points"].info["seconds_per_frame"])
            if seed == 1:
                res = evaluate_scan(scan, s, min_confidence=0.5)
                quality[mode] = {"chamfer_mean_mm": {k: round(v * 1000, 3) for k, v in res["chamfer_mean_m"].items()},
                                 "labelled_points": int(sum(
                    int((scan.points(k).labels > 0).sum()) for k in range(len(scan)))),
                    "points": int(sum(len(scan.points(k).xyz) for k in range(len(scan))))}
    o3d_t = []
    for k in range(len(scan)):
        d, c = scan.depth(k)
        ok = np.isfinite(d) & (d > 0) & (c >= 0.5)
        H, W = d.shape
        z = d[ok].astype(np.float64)
        pc = np.concatenate([pixel_rays(scan.K, (W, H))[ok] * z[:, None], z[:, None]], 1)
        lab = s.gt.masks("cam0", k)[ok]
        t = time.perf_counter()
        for v in np.unique(lab):
            remove_outliers(pc[lab == v], 16, 2.0)
        o3d_t.append(time.perf_counter() - t)
    shutil.rmtree(tmp, ignore_errors=True)
    med = {m: float(np.median(v)) for m, v in stage.items()}
    return {"frames": len(scan), "stage_seconds_per_frame_median": {m: round(v, 3) for m, v in med.items()},
            "speedup_old_over_new": round(med["old"] / max(med["new"], 1e-9), 2),
            "rerun_cpu_seconds_per_frame_median": {m: round(float(np.median(v)), 3) for m, v in cpu.items()},
            "stage_seconds_per_frame_runs": {m: [round(t, 3) for t in v] for m, v in stage.items()},
            "quality": quality,
            "outliers_open3d_seconds_per_frame_median": round(float(np.median(o3d_t)), 3)}


def bench_loops(frames: int = 32) -> dict[str, Any]:
    """Sequential SfM with and without the offline loop pairs on a camera that goes out along its arc and
    comes back (the capture's even frames out, its odd frames back)."""
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.formats.session import Session, SessionWriter
    from hoicap.reconstruct.config import FramesConfig, SfmConfig
    from hoicap.reconstruct.metrics import ate
    from hoicap.reconstruct.poses.sfm import sfm_poses

    s = Session.read(cached_capture(scene="pour", camera_path="handheld", frames=frames, width=320, height=240,
                                    seed=11))
    order = list(range(0, frames, 2)) + list(range(frames - 1, 0, -2))
    tmp = Path(tempfile.mkdtemp())
    cam = SessionWriter.camera("cam0", 320, 240, s.camera("cam0").intrinsics)
    with SessionWriter(tmp / "s", [cam], source={"kind": "bench"}) as w:
        for k, i in enumerate(order):
            w.add_frame("cam0", k * 50_000_000, s.rgb("cam0", i))
    ss = Session.read(tmp / "s")
    gt = s.gt.cam_from_world("cam0")[order]
    out = {}
    for lp in (0, 3):
        cfg = SfmConfig(matching="sequential", overlap=2, loop_pairs=lp)
        res, dt = _timed(lambda cfg=cfg: sfm_poses(ss, "cam0", list(range(len(order))), tmp / "sfm", cfg,
                                                   FramesConfig()))
        a = ate(res.cam_from_world, gt)
        out[f"loop_pairs={lp}"] = {"frames": len(order), "seconds": round(dt, 1),
                                   "registered_fraction": res.info["registered_fraction"],
                                   "ate_fraction_of_length": round(a["rmse_fraction_of_length"], 5),
                                   "rotation_mean_deg": round(a["rotation_mean_deg"], 3),
                                   "loop_pairs": res.info["loop_pairs"]}
    shutil.rmtree(tmp, ignore_errors=True)
    return out


def bench_odometry(frames: int, repeats: int = 1) -> dict[str, Any]:
    from hoicap.capture.record import record
    from hoicap.capture.sources.files import FileSource
    from hoicap.formats.session import Session
    from hoicap.reconstruct.config import OdometryConfig
    from hoicap.reconstruct.metrics import ate
    from hoicap.reconstruct.poses.odometry import odometry_poses

    src = REAL / "rgbd" / "7scenes"
    if not src.is_dir():
        return {"skipped": f"{src} absent"}
    tmp = Path(tempfile.mkdtemp())
    record(FileSource(src), tmp / "s", max_frames=frames, handle_signals=False)
    s = Session.read(tmp / "s")
    n = s.num_frames()
    out = {}
    kf = "keyframes"
    for label, cfg in (("frame-to-model (auto: the default)", OdometryConfig()),
                       ("keyframes+loops+pose graph", OdometryConfig(tracker=kf)),
                       ("keyframes, no loops", OdometryConfig(tracker=kf, loop_max=0)),
                       ("frame-to-frame only", OdometryConfig(tracker=kf, loop_max=0, keyframe_translation=1e-9,
                                                              keyframe_rotation_deg=1e-9))):
        runs = []
        for _ in range(repeats if label.startswith("keyframes+loops") else 1):
            res, dt = _timed(lambda cfg=cfg: odometry_poses(s, "cam0", list(range(n)), cfg))
            runs.append((ate(res.cam_from_world, s.poses("cam0"), with_scale=False), dt, res))
        a, dt, res = runs[0]
        out[label] = {"frames": n, "ate_rmse_m": round(a["rmse_m"], 4), "ate_max_m": round(a["max_m"], 4),
                      "trajectory_m": round(a["trajectory_length_m"], 3), "seconds_per_frame": round(dt / n, 3),
                      "edges": res.info.get("edges")}
        if len(runs) > 1:  # Open3D's odometry is not bit-reproducible: the spread over repeated runs
            out[label]["ate_rmse_m_runs"] = [round(r[0]["rmse_m"], 4) for r in runs]
    shutil.rmtree(tmp, ignore_errors=True)
    return out


def bench_fox() -> dict[str, Any]:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from hoicap.formats.session import Session
    from hoicap.reconstruct.config import FramesConfig, SfmConfig
    from hoicap.reconstruct.metrics import ate, camera_centres
    from hoicap.reconstruct.poses.sfm import sfm_poses
    from tests.reconstruct.fox import FOX, fox_session

    if not FOX.is_dir():
        return {"skipped": f"{FOX} absent"}
    out = {}
    for step, side in ((4, 480), (1, 960)):
        tmp = Path(tempfile.mkdtemp())
        root, gt = fox_session(tmp / "fox", step=step, long_side=side)
        res, dt = _timed(lambda root=root, gt=gt, tmp=tmp: sfm_poses(
            Session.read(root), "cam0", list(range(len(gt))), tmp / "sfm", SfmConfig(mask_dynamic=False),
            FramesConfig()))
        a = ate(res.cam_from_world, gt)
        c = camera_centres(gt)
        radius = float(np.linalg.norm(c - c.mean(0), axis=1).max())
        out[f"{len(gt)} frames, long side {side}px"] = {
            "registered_fraction": res.info["registered_fraction"], "seconds": round(dt, 1),
            "rotation_mean_deg": round(a["rotation_mean_deg"], 3), "rotation_max_deg": round(a["rotation_max_deg"], 3),
            "centre_rmse_fraction_of_radius": round(a["rmse_m"] / radius, 5),
            "centre_max_fraction_of_radius": round(a["max_m"] / radius, 5),
            "reprojection_px": res.info["mean_reprojection_error_px"], "track_length": res.info["mean_track_length"]}
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def bench_sfm_vs_defaults(frames: int = 49) -> dict[str, Any]:
    """Ours (keyframes, masks, known K, seeded) vs pycolmap defaults (extract_features + match_exhaustive +
    incremental_mapping, AUTO camera) on the same synthetic handheld clip."""
    import pycolmap

    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.formats.session import Session
    from hoicap.reconstruct.config import FramesConfig, SfmConfig
    from hoicap.reconstruct.metrics import ate
    from hoicap.reconstruct.poses.sfm import redirect_native_log, sfm_poses

    cap = cached_capture(scene="pour", camera_path="handheld", frames=frames, width=320, height=240, seed=11)
    s = Session.read(cap)
    gt = s.gt.cam_from_world("cam0")
    tmp = Path(tempfile.mkdtemp())
    ours, t_ours = _timed(lambda: sfm_poses(s, "cam0", list(range(frames)), tmp / "ours", SfmConfig(), FramesConfig()))
    a_ours = ate(ours.cam_from_world, gt)
    img = tmp / "plain" / "images"
    img.mkdir(parents=True)
    from hoicap import io as hio

    for i in range(frames):
        hio.write_rgb(img / f"{i:06d}.png", s.rgb("cam0", i))

    def plain() -> Any:
        db = tmp / "plain" / "db.db"
        with redirect_native_log(tmp / "plain" / "log.txt"):
            pycolmap.extract_features(db, img)
            pycolmap.match_exhaustive(db)
            return pycolmap.incremental_mapping(db, img, tmp / "plain" / "sparse")

    models, t_plain = _timed(plain)
    rec = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    T = np.full((frames, 4, 4), np.nan)
    if rec is not None:
        for im in rec.images.values():
            if im.has_pose:
                M = np.eye(4)
                M[:3] = im.cam_from_world().matrix()
                T[int(Path(im.name).stem)] = M
    a_plain = ate(T, gt)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"frames": frames,
            "hoicap": {"seconds": round(t_ours, 2), "registered": ours.info["posed_frames"] if "posed_frames" in
                       ours.info else int(np.isfinite(ours.cam_from_world[:, 0, 0]).sum()),
                       "ate_fraction_of_length": round(a_ours["rmse_fraction_of_length"], 5),
                       "keyframes": ours.info["keyframes"], "matching": ours.info["matching"]},
            "pycolmap_defaults": {"seconds": round(t_plain, 2), "registered": int(np.isfinite(T[:, 0, 0]).sum()),
                                  "ate_fraction_of_length": round(a_plain.get("rmse_fraction_of_length", float("nan")),
                                                                  5)},
            "time_ratio_hoicap_over_defaults": round(t_ours / t_plain, 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--quick", action="store_true", help="Fewer frames; skip the full fox and 7-Scenes runs.")
    ap.add_argument("--speed", action="store_true", help="Only the 640x480 depth (old vs new) and points timings.")
    ap.add_argument("--depth-only", action="store_true", help="With --speed: skip the points timings.")
    ap.add_argument("--depth-methods", default="sweep,fast",
                    help=f"With --speed: which MVS methods run, comma-separated ({', '.join(DEPTH_METHODS)}).")
    ap.add_argument("--rig-frames", type=int, default=1, help="With --speed: rig-mvs timesteps per capture.")
    ap.add_argument("--rig-seeds", default="5", help="With --speed: synthetic rig captures (seeds, comma-separated).")
    ap.add_argument("--video-frames", type=int, default=0, help="With --speed: video-mvs frames (of 12; 0 = none).")
    ap.add_argument("--sweep-extra", type=json.loads, default=None,
                    help='With --speed: more depth.sweep options for every method, JSON, e.g. {"pm_iterations": 3}.')
    args = ap.parse_args()
    import torch

    tmp = Path(tempfile.mkdtemp())
    q = args.quick
    res: dict[str, Any] = {"machine": {"platform": platform.platform(), "torch_threads": torch.get_num_threads(),
                                       "cuda": torch.cuda.is_available()}}
    rgbd = dict(scene="pour", cameras=1, frames=8 if q else 20, width=320, height=240, depth=True, seed=1)
    hand = dict(scene="pour", camera_path="handheld", frames=20, width=320, height=240, depth=True, seed=3)
    rigs = {c: dict(scene="pour", cameras=c, frames=2 if q else 4, width=320, height=240, seed=5) for c in (2, 3, 4)}
    rgbd_rig = dict(scene="pour", cameras=3, frames=4, width=320, height=240, seed=5, depth=True)
    mono = dict(scene="pour", camera_path="handheld", frames=16, width=320, height=240, seed=6)
    if args.speed:
        if not args.depth_only:
            res["points stage 640x480 RGB-D"] = bench_points_speed()
        res["depth 640x480, old vs new"] = bench_depth_speed(
            tmp, rig_frames=args.rig_frames, video_frames=args.video_frames,
            methods=tuple(args.depth_methods.split(",")), extra=args.sweep_extra,
            rig_seeds=tuple(int(x) for x in args.rig_seeds.split(",")))
        text = json.dumps(res, indent=2)
        print(text)
        if args.out:
            args.out.write_text(text)
        return
    res["sensor + rig poses"] = bench_pipeline("sensor", rgbd, {"masks": "gt"}, tmp)
    res["sensor + sfm poses"] = bench_pipeline("sfm", hand, {"masks": "gt", "poses": {"source": "sfm"},
                                                             "depth": {"source": "sensor"}}, tmp)
    res["sensor + rgbd-odometry"] = bench_pipeline("odo", hand, {"masks": "gt"}, tmp)
    res["sensor rig (3 cameras), consistency off"] = bench_pipeline(
        "srig0", rgbd_rig, {"masks": "gt", "points": {"consistency": "off"}}, tmp)
    res["sensor rig (3 cameras), consistency views"] = bench_pipeline("srig1", rgbd_rig, {"masks": "gt"}, tmp)
    for c, rig in rigs.items():
        if c == 4 or not q:
            res[f"rig-mvs ({c} cameras)"] = bench_pipeline(f"rig{c}", rig, {"masks": "gt"}, tmp)
    if not q:
        res["rig-mvs (4 cameras), plane sweep only"] = bench_pipeline(
            "rig4n", rigs[4], {"masks": "gt", "depth": {"sweep": {"refine": "none"}}}, tmp)
        res["sfm + video-mvs, plane sweep only, no consistency"] = bench_pipeline(
            "vmvs0", mono, {"masks": "gt", "depth": {"sweep": {"refine": "none"}}, "points": {"consistency": "off"}},
            tmp)
    res["sfm + video-mvs"] = bench_pipeline("vmvs", mono, {"masks": "gt"}, tmp)
    res["sfm loop pairs (out and back)"] = bench_loops(24 if q else 32)
    res["rgbd-odometry 7-Scenes"] = bench_odometry(30 if q else 100, repeats=1 if q else 3)
    if not q:
        res["sfm fox"] = bench_fox()
    res["sfm 49 frames vs pycolmap defaults"] = bench_sfm_vs_defaults(20 if q else 49)
    shutil.rmtree(tmp, ignore_errors=True)
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
