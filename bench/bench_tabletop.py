"""Benchmark of object placement without depth (``depth.objects = 'table'``; a measurement, not a test).

Synthetic static RGB cameras (no depth stream), every preset, seeds no test uses (40-42 by default; the
thresholds were looked at on seeds 50-51), ground-truth masks, hand depth from

* ``gt``: the ground-truth depth on the hand pixels (confidence 1): the placement's own error;
* ``gtplane``: GT hand depth and the GT table plane: the error of the object shapes alone;
* ``lift``: hand-lift (PnP + capsules, :mod:`hoicap.reconstruct.depth.handlift`) from landmarks made from the GT
  joints with MediaPipe-sized noise. Noise model: 2D landmarks jitter i.i.d. Gaussian ``--noise-px`` (default 1.5
  px at 320x240, i.e. ~3 px at 640x480, the frame-to-frame jitter MediaPipe shows on a still hand) and its metric
  hand-centred landmarks carry i.i.d. Gaussian ``--noise-mm`` (default 4 mm) per joint and frame.

Per preset and mode: the table plane's error against the GT table (normal angle, degrees; height error at the
image centre's table point, mm), its source; object points (confidence >= 0.5): median distance to the GT
surface of the same object (nearest GT surface sample, mm), the fraction of frames with object points among
the frames where an object is visible, and the same for the alternative shape (``facing``).

Usage: ``python bench/bench_tabletop.py [--seeds 40,41,42] [--presets lift,pour] [--frames 24]
[--modes gt,lift] [--out /tmp/hoicap-bench-tabletop] [--set contact_tol_m=0.02]``
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

PRESETS = ("lift", "pour", "slide", "handover", "bimanual", "charuco")


def _gt_table(T: np.ndarray) -> tuple[np.ndarray, float]:
    """The GT table top (world z = 0) in the camera: up normal [3] and offset (n . x + d = 0)."""
    n = T[:3, 2]
    return n, -float(n @ T[:3, 3])


def _hand_depth(mode: str, session: Any, i: int, rng: np.random.Generator, noise_px: float, noise_mm: float
                ) -> tuple[np.ndarray, np.ndarray]:
    from hoicap.conventions import HAND_LABELS
    from hoicap.reconstruct.depth import handlift

    gt = session.gt
    lab = gt.masks("cam0", i)
    hand = np.isin(lab, list(HAND_LABELS))
    if mode == "gt":
        d = np.where(hand, gt.depth("cam0", i), np.nan).astype(np.float32)
        return d, np.isfinite(d).astype(np.float32)
    uv, xyz = gt.joints_2d("cam0", i), gt.hand_joints(i)
    hands = []
    for h, name in enumerate(("left", "right")):
        if np.isnan(uv[h]).any():
            continue
        local = xyz[h] - xyz[h][0] + rng.normal(0, noise_mm / 1000, xyz[h].shape)
        hands.append(handlift.Hand(name, uv[h] + rng.normal(0, noise_px, uv[h].shape), local))
    rgb = session.rgb("cam0", i)
    d, c, _ = handlift.hand_depth(rgb, session.camera("cam0").intrinsics, hands)
    return d, c


def run_one(scene: str, seed: int, frames: int, mode: str, noise_px: float, noise_mm: float,
            overrides: dict[str, float] | None = None) -> dict[str, Any]:
    from scipy.spatial import cKDTree

    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.conventions import FIRST_OBJECT_LABEL
    from hoicap.formats.session import Session
    from hoicap.geometry import transform_points
    from hoicap.reconstruct.depth import tabletop as tt

    s = Session.read(cached_capture(scene, cameras=1, frames=frames, width=320, height=240, seed=seed))
    gt, K = s.gt, s.camera("cam0").intrinsics
    T = gt.cam_from_world("cam0")[0]
    rng = np.random.default_rng(seed)
    hand = [_hand_depth("gt" if mode == "gtplane" else mode, s, i, rng, noise_px, noise_mm) for i in range(frames)]
    known = tt.TablePlane(*_gt_table(T), "known") if mode == "gtplane" else None
    labels = [gt.masks("cam0", i) for i in range(frames)]
    res: dict[str, Any] = {"scene": scene, "seed": seed, "mode": mode}
    t0 = time.perf_counter()
    for shape in ("vertical", "facing"):
        cfg = replace(tt.TableConfig(), shape=shape, **(overrides or {}))
        info: dict[str, Any] = {}
        out = list(tt.with_table_objects(hand, lambda k: labels[k], K, cfg, info, plane=known))
        if shape == "vertical":
            res["seconds_per_frame"] = round((time.perf_counter() - t0) / frames, 4)
            res["table"] = info["table"]
            if "normal" in info["table"]:
                n_gt, d_gt = _gt_table(T)
                n = np.asarray(info["table"]["normal"])
                res["plane_angle_deg"] = round(float(np.degrees(np.arccos(np.clip(n @ n_gt, -1, 1)))), 2)
                # height error where the image centre's ray meets the GT table
                r = np.linalg.inv(K) @ [K[0, 2], K[1, 2], 1.0]
                X = r * (-d_gt / (r @ n_gt))
                res["plane_height_err_mm"] = round(float(X @ n + info["table"]["offset_m"]) * 1000, 1)
        dists, with_obj, visible = [], 0, 0
        for i, (d, c) in enumerate(out):
            lab = labels[i]
            if (lab >= FIRST_OBJECT_LABEL).any():
                visible += 1
            keep = (lab >= FIRST_OBJECT_LABEL) & np.isfinite(d) & (c >= 0.5)
            if not keep.any():
                continue
            with_obj += 1
            v, u = np.nonzero(keep)
            X = tt.rays(K, u.astype(float), v.astype(float)) * d[v, u][:, None]
            g_xyz, g_lab = gt.points(i)
            g_cam = transform_points(gt.cam_from_world("cam0")[i], g_xyz)
            for o in np.unique(lab[keep]):
                sel = lab[v, u] == o
                tree = cKDTree(g_cam[g_lab == o])
                dists.append(tree.query(X[sel])[0])
        dd = np.concatenate(dists) if dists else np.zeros(0)
        key = "" if shape == "vertical" else "facing_"
        res[f"{key}object_median_mm"] = round(float(np.median(dd)) * 1000, 1) if len(dd) else None
        res[f"{key}object_frames"] = round(with_obj / visible, 3) if visible else 0.0
        if shape == "vertical":
            res["objects_placed"] = info.get("objects_placed")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="40,41,42")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--modes", default="gt,lift")
    ap.add_argument("--noise-px", type=float, default=1.5)
    ap.add_argument("--noise-mm", type=float, default=4.0)
    ap.add_argument("--out", default="/tmp/hoicap-bench-tabletop")
    ap.add_argument("--set", action="append", default=[], help="a depth.table option, e.g. contact_tol_m=0.02")
    a = ap.parse_args()
    overrides = {k: float(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    rows = []
    for mode in a.modes.split(","):
        for scene in a.presets.split(","):
            for seed in (int(x) for x in a.seeds.split(",")):
                r = run_one(scene, seed, a.frames, mode, a.noise_px, a.noise_mm, overrides)
                rows.append(r)
                print(f"{mode:4s} {scene:9s} seed {seed}: table {r['table'].get('source')} "
                      f"angle {r.get('plane_angle_deg')} deg height {r.get('plane_height_err_mm')} mm | objects "
                      f"median {r['object_median_mm']} mm in {r['object_frames']} of frames (facing "
                      f"{r['facing_object_median_mm']} mm) placed {r.get('objects_placed')}", flush=True)
    print("\nmedians over the runs of the presets with hands (errors: over the runs with object points):")
    for mode in a.modes.split(","):
        runs = [r for r in rows if r["mode"] == mode and r["scene"] != "charuco"]
        if not runs:
            continue

        def med(k: str, sub: list[dict[str, Any]] = runs) -> float:
            vals = [abs(r[k]) for r in sub if r.get(k) is not None]
            return round(float(np.median(vals)), 3) if vals else float("nan")
        n_obj = sum(r["object_median_mm"] is not None for r in runs)
        print(f"  {mode}: object {med('object_median_mm')} mm (facing {med('facing_object_median_mm')} mm; "
              f"{n_obj} of {len(runs)} runs have object points), frames with objects {med('object_frames')} "
              f"(mean {np.mean([r['object_frames'] or 0 for r in runs]):.3f}), plane angle "
              f"{med('plane_angle_deg')} deg, |height| {med('plane_height_err_mm')} mm")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tabletop.json").write_text(json.dumps(rows, indent=1))
    print(f"wrote {out / 'tabletop.json'}")


if __name__ == "__main__":
    main()
