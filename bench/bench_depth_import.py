"""Benchmark of ``--depth import`` with the per-clip metric fit (a measurement, not a test).

Synthetic one-camera RGB captures (static, and hand-held moving: SfM poses), presets with hands and objects,
seeds no test uses (default 501). No depth model runs here: a stand-in
(:func:`hoicap.reconstruct.depth.imported.simulate_model_output`) passes the rendered depth through a random map
(inverse-relative: ``d = alpha / z + beta`` drawn per clip; metric: ``(1 + e) z``, e ~ N(0, 5 %)), a per-frame
jitter of that map (2 %), Gaussian noise (1 % of the median) and a 1 px blur, and writes it as ``.npy``
(relative) or 16-bit PNG mm (metric). The masks folder holds the GT label maps and GT hand landmarks with
MediaPipe-sized noise (:class:`hoicap.reconstruct.depth.handlift.LandmarkNoise`): hand-lift gives the metric
clue (a static camera has no other), SfM points the shape for a moving one. Per run: the median distance (mm)
of the clip's hand / object points (confidence >= 0.5) to the GT surface (after the scan-to-GT alignment:
the first pose for a static camera, Sim(3) on the camera centres for a moving one), the fitted depth's scale
error on the labelled pixels (median of fitted / true depth of each frame's noise-free jittered map through
the fit, its static-camera registration included, times the metres per scan unit the hand clues measured when
the scan has SfM units), the fit's residual and seconds per frame.

Part 2 (``--learned``): a tiny random-config Depth Anything (:func:`hoicap.reconstruct.depth.learned.
save_tiny_depth_anything`) through ``--depth learned`` end to end on the pour capture: depth shape, confidence
range and share >= 0.5, seconds per frame (the plumbing: a random network's depth is not measured).

Usage: ``python bench/bench_depth_import.py [--presets pour,lift] [--paths static,handheld] [--seed 501]
[--kinds inverse-relative,metric] [--frames 49] [--size 320x240] [--smooth 0] [--learned]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def prepare(cap: Path, root: Path, kind: str, seed: int) -> tuple[Path, Path, dict]:
    """The masks folder (GT labels + noisy GT landmarks) and the stand-in depth folder of capture ``cap``."""
    import cv2

    from hoicap.formats.session import Session
    from hoicap.reconstruct.depth import handlift as hl
    from hoicap.reconstruct.depth.imported import simulate_model_output
    from hoicap.reconstruct.masks.result import MaskTrack

    s = Session.read(cap)
    gt, F = s.gt, s.num_frames("cam0")
    l2, l3, sc = hl.gt_landmarks(gt, "cam0", list(range(F)), hl.LandmarkNoise(), seed=seed)
    maps = np.stack([gt.masks("cam0", k) for k in range(F)]).astype(np.uint8)
    masks = root / "masks"
    MaskTrack(maps, dict(gt.label_names), [f"{k:06d}" for k in range(F)], l2.astype(np.float32),
              l3.astype(np.float32), sc.astype(np.float32), [{} for _ in range(F)], {}).save(masks)
    depth = [gt.depth("cam0", k) for k in range(F)]
    out, truth = simulate_model_output(depth, kind, seed=seed)
    folder = root / "depth"
    folder.mkdir()
    for k, d in enumerate(out):
        if kind == "metric":
            cv2.imwrite(str(folder / f"{k:06d}.png"), np.clip(np.rint(d * 1000), 0, 65535).astype(np.uint16))
        else:
            np.save(folder / f"frame_{k:04d}.npy", d)
    return masks, folder, truth


def known_sizes(cap: Path, every: bool) -> list[str]:
    """``NAME=METRES`` of the capture's first object (or of every one): its height from the ground truth."""
    import json

    objects = json.loads((cap / "gt" / "gt.json").read_text())["objects"]
    return [f"{o['name']}={o['height_m']:.4f}" for o in objects[:None if every else 1]]


def measure(cap: Path, scan_dir: Path, kind: str, truth: dict) -> dict:
    """Median hand / object point distances to the GT surface (mm), scale error (%), fit residual."""
    from hoicap.formats.scan import Scan
    from hoicap.formats.session import Session
    from hoicap.geometry import transform_points
    from hoicap.reconstruct.gt_eval import gt_from_scan
    from hoicap.reconstruct.metrics import surface_distance

    s, scan = Session.read(cap), Scan.read(scan_dir)
    gt = s.gt
    sel = [int(n) for n in scan.frame_names]
    T, _ = gt_from_scan(scan, gt.cam_from_world("cam0")[sel])
    dist: dict[str, list[np.ndarray]] = {"hands": [], "objects": []}
    for k, i in enumerate(sel):
        p = scan.points(k)
        ok = p.confidence >= 0.5
        xyz, lab = transform_points(T, p.xyz[ok]), p.labels[ok]
        g, gl = gt.points(i)
        gn = gt.normals(i)
        for lv in np.unique(lab):
            if lv == 0 or not (gl == lv).any():
                continue
            d = surface_distance(xyz[lab == lv], g[gl == lv], gn[gl == lv])
            dist["hands" if lv in (1, 2) else "objects"].append(d)
    fit = scan.stages["depth"].info["metric_fit"]
    a, b, mf = fit["a"], fit["b"], fit.get("metric_factor", 1.0)
    reg = fit.get("align_frames", {})
    s_k, t_k = reg.get("scale") or [1.0] * len(sel), reg.get("shift") or [0.0] * len(sel)
    ratios, obj = [], []
    for k, i in enumerate(sel):  # each frame's fitted map on its noise-free model values vs the truth, labelled px
        z = gt.depth("cam0", i)
        on = (gt.masks("cam0", i) > 0) & np.isfinite(z)
        if not on.any():
            continue
        zt = z[on]
        al, be = truth["frames"][i]  # the frame's jittered map, before the noise and the blur
        q = ((al / zt + be if kind == "inverse-relative" else al * zt) - t_k[k]) / s_k[k]
        zhat = 1.0 / (a * q + b) if kind == "inverse-relative" else a * q
        ratios.append(zhat * mf / zt)
        obj.append(gt.masks("cam0", i)[on] >= 3)
    r, o = np.concatenate(ratios), np.concatenate(obj)
    med = {k: float(np.median(np.concatenate(v))) * 1000 if v else float("nan") for k, v in dist.items()}
    return {"hands_mm": med["hands"], "objects_mm": med["objects"],
            "object_points": int(sum(len(v) for v in dist["objects"])),
            "scale_err_pct": (float(np.median(r)) - 1) * 100,
            "scale_err_hands_pct": (float(np.median(r[~o])) - 1) * 100 if (~o).any() else float("nan"),
            "scale_err_objects_pct": (float(np.median(r[o])) - 1) * 100 if o.any() else float("nan"),
            "residual": fit["residual_median_rel"], "units": fit["units"][:24],
            "walls": fit["clues"].get("table-walls", {}).get("estimates", 0),
            "sizes": {k: v["measured_m"] for k, v in fit["clues"].get("object-size", {}).get("objects", {}).items()},
            "seconds_per_frame": scan.stages["depth"].info["seconds_per_frame"]}


def learned_run(cap: Path, root: Path, seed: int) -> dict:
    """A tiny random Depth Anything through ``--depth learned`` end to end: the plumbing's shapes, confidence
    range and seconds per frame (the model is random: its depth is not measured)."""
    from hoicap.formats.scan import Scan
    from hoicap.reconstruct.depth.learned import save_tiny_depth_anything
    from hoicap.reconstruct.pipeline import run

    masks, _, _ = prepare(cap, root, "metric", seed)
    weights = save_tiny_depth_anything(root / "tiny-da")
    scan = Scan.read(run(cap, root / "scan", {"masks": str(masks), "depth": {"source": "learned", "learned": {
        "weights": str(weights)}}}))
    d, c = scan.depth(0)
    conf = np.concatenate([scan.depth(k)[1].ravel() for k in range(len(scan.frame_names))])
    info = scan.stages["depth"].info
    return {"depth_shape": list(d.shape), "conf_min": float(conf.min()), "conf_max": float(conf.max()),
            "conf_ge_0.5": float(np.mean(conf >= 0.5)), "seconds_per_frame": info["seconds_per_frame"],
            "fit_residual": info["metric_fit"]["residual_median_rel"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="pour,lift")
    ap.add_argument("--paths", default="static,handheld")
    ap.add_argument("--kinds", default="inverse-relative,metric")
    ap.add_argument("--seed", type=int, default=501)
    ap.add_argument("--frames", type=int, default=49)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--smooth", type=float, default=None, help="depth.fit.smooth_s (default: the config's)")
    ap.add_argument("--object-size", default="none", choices=("none", "one", "all"),
                    help="give the GT height of no object, the first one, or every one (depth.fit.object_sizes)")
    ap.add_argument("--no-walls", action="store_true", help="without the table-walls clue")
    ap.add_argument("--learned", action="store_true", help="only part 2: a tiny random Depth Anything end to end")
    args = ap.parse_args()
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.reconstruct.pipeline import run

    if args.learned:
        for path in args.paths.split(","):
            cap = cached_capture("pour", cameras=1, camera_path=path, frames=args.frames, size=args.size,
                                 seed=args.seed)
            with tempfile.TemporaryDirectory(prefix="bench-learned-") as tmp:
                print({"path": path, **learned_run(cap, Path(tmp), args.seed)}, flush=True)
        return
    rows = []
    for path in args.paths.split(","):
        for preset in args.presets.split(","):
            cap = cached_capture(preset, cameras=1, camera_path=path, frames=args.frames, size=args.size,
                                 seed=args.seed)
            for kind in args.kinds.split(","):
                with tempfile.TemporaryDirectory(prefix="bench-import-") as tmp:
                    masks, folder, truth = prepare(cap, Path(tmp), kind, args.seed)
                    cfg: dict = {"masks": str(masks), "depth": {"source": "import", "imported": {
                        "folder": str(folder), "kind": kind}}}
                    fit: dict = {}
                    if args.smooth is not None:
                        fit["smooth_s"] = args.smooth
                    if args.object_size != "none":
                        fit["object_sizes"] = known_sizes(cap, args.object_size == "all")
                    if args.no_walls:
                        fit["clues"] = ("sensor", "sfm", "hand-lift", "object-size")
                    if fit:
                        cfg["depth"]["fit"] = fit
                    t0 = time.perf_counter()
                    run(cap, Path(tmp) / "scan", cfg)
                    row = {"path": path, "preset": preset, "kind": kind, **measure(cap, Path(tmp) / "scan", kind,
                                                                                   truth),
                           "run_s": round(time.perf_counter() - t0, 1)}
                rows.append(row)
                print({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}, flush=True)
    for key in ("hands_mm", "objects_mm"):
        vals = [r[key] for r in rows if np.isfinite(r[key])]
        print(f"{key}: median {np.median(vals):.2f}, max {np.max(vals):.2f} over {len(vals)} runs")
    print(f"|scale error| %: median {np.median([abs(r['scale_err_pct']) for r in rows]):.2f}, "
          f"max {np.max([abs(r['scale_err_pct']) for r in rows]):.2f}")


if __name__ == "__main__":
    main()
