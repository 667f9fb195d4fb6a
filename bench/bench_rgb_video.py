"""Benchmark of hand-lift on one RGB camera without depth (a measurement, not a test).

1. Synthetic, one camera (static, then hand-held moving), every preset with hands, seeds no test uses
   (default 301; landmark noise seeds 301000-301004: five draws per capture, each with its own per-track
   size bias), 49 frames at 480x360. MediaPipe does not fire on rendered hands, so the landmarks are the
   ground-truth joints with MediaPipe-sized noise (:class:`hoicap.reconstruct.depth.handlift.LandmarkNoise`,
   measured on the shared real clips: part 3 prints both). The masks are the ground truth (the lift is
   measured without mask errors). Per preset: the median distance (mm) of the hand points (confidence >= 0.5)
   to the ground-truth hand surface (:func:`hoicap.reconstruct.metrics.surface_distance`: to the tangent
   plane of the nearest surface sample, the samples being a few mm apart), the median depth error on those
   pixels against the rendered depth, the median 3D error of the lifted joints against the GT joints (a surface
   distance can shrink when a hand sits too deep: its points then meet the back of the GT hand), the share of
   hand-frames (a hand with >= 30 px of mask and landmarks)
   that keep hand points, and seconds per frame of lift + smoothing + rasterising; the baseline in the same
   run is the previous hand-lift (plain PnP on all joints, no smoothing, confidence
   ``exp(-(RMSE / hand size) / 0.1) x score``).
2. Speed at 1280x720 on the real clip 03_blocks (MediaPipe landmarks of its first frames): the new capsule
   rasteriser vs the reference sphere ray caster (the previous renderer) on the same joints, and their depth
   difference.
3. The noise model against the real clips: MediaPipe's 2D jitter (robust std of second differences / sqrt 6,
   as a share of the hand's size), the lift's fit (inlier RMSE / size) and per-frame depth jitter, real
   (MediaPipe on the shared clips, guessed K: f = 1000 px at 1280x720, 1.2 x the long side otherwise) and
   simulated (the synthetic runs of part 1).

Usage: ``python bench/bench_rgb_video.py [--presets lift,pour] [--seed 301] [--paths static,handheld]
[--size 480x360] [--frames 49] [--skip-real] [--noise-seeds 5] [--fuse] [--baseline pnp|no-2d]`` (``--fuse``: two
independent landmark draws per capture fused, as hand-lift fuses the mask folder's landmarks with MediaPipe's
again; ``--baseline no-2d``: "old" is the current hand-lift without the palms' 2D size in its smoother).
Runs on the CPU; on a loaded machine the timings are upper bounds.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
PRESETS = ("lift", "pour", "slide", "handover", "bimanual", "charuco")


def _jitter(x: np.ndarray, present: np.ndarray) -> float:
    """Robust std of the frame-to-frame noise of ``x`` [F, ...]: 1.4826 x median |2nd difference| / sqrt 6."""
    ok = present[:-2] & present[1:-1] & present[2:]
    d2 = x[2:] - 2 * x[1:-1] + x[:-2]
    return float(1.4826 * np.median(np.abs(d2[ok])) / np.sqrt(6)) if ok.any() else float("nan")


def lift_stats(l2: np.ndarray, l3: np.ndarray, sc: np.ndarray, K: np.ndarray, t_s: np.ndarray) -> dict:
    """2D jitter / size, fit, raw depth jitter (relative) of the hands of a clip's landmarks."""
    from hoicap.reconstruct.depth import handlift as hl

    raw = hl.track_hands(l2, l3, sc, K, t_s, smooth=False)
    out = {"uv_jitter": [], "fit": [], "depth_jitter": [], "size_sd": [], "size_jitter": []}
    for h in range(2):
        bones = np.linalg.norm(l3[:, h, hl.BONES[:, 1]] - l3[:, h, hl.BONES[:, 0]], axis=-1)
        has = np.isfinite(bones).all(1)
        if has.sum() >= 5:  # the world landmarks' size (sum of the bone lengths): spread and frame-to-frame jitter
            size = np.log(np.where(has, bones.sum(1), np.nan))
            out["size_sd"].append(float(np.nanstd(size)))
            out["size_jitter"].append(_jitter(size, has))
        pres = np.isfinite(l2[:, h, 0, 0]) & np.isfinite(raw.raw_joints[:, h, 0, 0])
        if pres.sum() < 5:
            continue
        size = np.nanmedian([np.ptp(l2[k, h], 0).max() for k in np.flatnonzero(pres)])
        out["uv_jitter"].append(_jitter(l2[:, h], pres) / size)
        z = np.where(pres, np.nanmean(raw.raw_joints[:, h][:, list(hl.PALM), 2], 1), np.nan)
        out["depth_jitter"].append(_jitter(np.log(z), pres))
        for k in np.flatnonzero(pres):
            lf = hl.lift_hand(hl.Hand("x", l2[k, h], l3[k, h], 1.0), K)
            if lf is not None:
                out["fit"].append(lf.fit)
    return {k: float(np.median(v)) if v else float("nan") for k, v in out.items()}


def old_track(l2: np.ndarray, l3: np.ndarray, sc: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The previous hand-lift: plain PnP on all joints, no smoothing, exp(-(rmse / size) / 0.1) x score."""
    from hoicap.reconstruct.depth import handlift as hl

    F = len(l2)
    J, C = np.full((F, 2, 21, 3), np.nan), np.zeros((F, 2))
    for k in range(F):
        for h in range(2):
            if np.isfinite(l2[k, h]).all():
                hand = hl.Hand("x", l2[k, h], l3[k, h], float(sc[k, h]))
                X, rmse = hl.lift(hand, K)
                J[k, h], C[k, h] = X, np.exp(-(rmse / max(float(np.ptp(l2[k, h], 0).max()), 1.0)) / 0.1) * sc[k, h]
    return J, C


def synthetic_run(scene: str, path: str, seed: int, size: tuple[int, int], frames: int, noise_seeds: int = 5,
                  fuse: bool = False, baseline: str = "pnp") -> dict | None:
    """One capture, ``noise_seeds`` draws of the landmark noise (each with its own per-track size bias): the
    medians over all hand-frames of all draws. ``fuse``: "new" is the track of each draw fused with a second,
    independent draw (``track_hands(also=...)``, as hand-lift does with the mask folder's landmarks and
    MediaPipe's again). ``baseline``: "old" is the previous hand-lift (``pnp``) or this one without the palms' 2D
    size in the smoother (``no-2d``: ``track_hands(use_2d=False)``, on the same landmarks)."""
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.formats.session import Session
    from hoicap.geometry import invert_pose, transform_points
    from hoicap.reconstruct.depth import handlift as hl
    from hoicap.reconstruct.metrics import surface_distance

    s = Session.read(cached_capture(scene, cameras=1, frames=frames, width=size[0], height=size[1], seed=seed,
                                    camera_path=path))
    gt, cam = s.gt, s.camera("cam0")
    K, sel = cam.intrinsics, list(range(s.num_frames("cam0")))
    t_s = (s.timestamps_ns("cam0") - s.timestamps_ns("cam0")[0]) / 1e9
    acc: dict = {m: {"errs": [], "derrs": [], "jerrs": [], "kept": 0, "visible": 0, "t": 0.0} for m in ("new", "old")}
    cfw = gt.cam_from_world("cam0")
    true_j = np.stack([np.stack([transform_points(cfw[k], gt.hand_joints(k)[h]) for h in range(2)]) for k in sel])
    stats = []
    for ns in range(noise_seeds):
        l2, l3, sc = hl.gt_landmarks(gt, "cam0", sel, hl.LandmarkNoise(), seed=1000 * seed + ns)
        if not np.isfinite(l2[..., 0, 0]).any():
            return None
        stats.append(lift_stats(l2, l3, sc, K, t_s))
        t0 = time.perf_counter()
        also = hl.gt_landmarks(gt, "cam0", sel, hl.LandmarkNoise(), seed=1000 * seed + 500 + ns) if fuse else None
        new = hl.track_hands(l2, l3, sc, K, t_s, also=also)
        acc["new"]["t"] += time.perf_counter() - t0
        if baseline == "no-2d":
            prev = hl.track_hands(l2, l3, sc, K, t_s, also=also, use_2d=False)
            old_J, old_C = prev.joints, prev.confidence
        else:
            old_J, old_C = old_track(l2, l3, sc, K)
        for name, (J, C) in {"new": (new.joints, new.confidence), "old": (old_J, old_C)}.items():
            a = acc[name]
            for k in sel:
                lab = gt.masks("cam0", k)
                t1 = time.perf_counter()
                d, c = hl.frame_depth(J[k], C[k], K, (cam.width, cam.height), lab)
                a["t"] += time.perf_counter() - t1
                g_xyz, g_lab = gt.points(k)
                g_n, g_d = gt.normals(k), gt.depth("cam0", k)
                world_from_cam = invert_pose(gt.cam_from_world("cam0")[k])
                for h in range(2):
                    if (lab == h + 1).sum() < 30 or not np.isfinite(l2[k, h]).all():
                        continue
                    a["visible"] += 1
                    on = (lab == h + 1) & np.isfinite(d) & (c >= 0.5)
                    if not on.any():
                        continue
                    a["kept"] += 1
                    a["jerrs"].append(float(np.median(np.linalg.norm(J[k, h] - true_j[k, h], axis=-1))))
                    v, u = np.nonzero(on)
                    z = d[v, u]
                    xyz = np.c_[(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z]
                    a["derrs"].append(float(np.nanmedian(np.abs(z - g_d[v, u]))))
                    surf = g_xyz[g_lab == h + 1]
                    if len(surf):
                        dist = surface_distance(transform_points(world_from_cam, xyz), surf,
                                                None if g_n is None else g_n[g_lab == h + 1])
                        a["errs"].append(float(np.median(dist)))
    res: dict = {"stats": {k: float(np.nanmedian([st[k] for st in stats])) for k in stats[0]}}
    for name, a in acc.items():
        res[name] = {"median_mm": 1000 * float(np.median(a["errs"])) if a["errs"] else float("nan"),
                     "depth_mm": 1000 * float(np.median(a["derrs"])) if a["derrs"] else float("nan"),
                     "joint_mm": 1000 * float(np.median(a["jerrs"])) if a["jerrs"] else float("nan"),
                     "coverage": a["kept"] / max(a["visible"], 1), "hand_frames": a["visible"],
                     "s_per_frame": a["t"] / (len(sel) * noise_seeds)}
    return res


def real_speed() -> None:
    import cv2

    from hoicap.reconstruct.depth import handlift as hl

    clip = REAL / "hoi-video" / "03_blocks.mp4"
    if not clip.is_file():
        print("real: ../shared/data/real is absent; skipped")
        return
    from hoicap.reconstruct.masks.config import HandConfig
    from hoicap.reconstruct.masks.hands import MediaPipeHands

    det = MediaPipeHands(HandConfig(), static=False)
    cap, frames = cv2.VideoCapture(str(clip)), []
    while len(frames) < 60:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    H, W = frames[0].shape[:2]
    K = np.array([[1000.0, 0, W / 2], [0, 1000.0, H / 2], [0, 0, 1]])
    F = len(frames)
    l2, l3, sc = np.full((F, 2, 21, 2), np.nan), np.full((F, 2, 21, 3), np.nan), np.full((F, 2), np.nan)
    t0 = time.perf_counter()
    for k, rgb in enumerate(frames):
        for d in det.detect(rgb)[:2]:
            l2[k, d.side], l3[k, d.side], sc[k, d.side] = d.xy, d.xyz, d.score
    t_mp = (time.perf_counter() - t0) / F
    t0 = time.perf_counter()
    tr = hl.track_hands(l2, l3, sc, K, np.arange(F) / 30.0)
    t_track = (time.perf_counter() - t0) / F
    t_new, t_old, diffs = [], [], []
    for k in range(F):
        t1 = time.perf_counter()
        hl.frame_depth(tr.joints[k], tr.confidence[k], K, (W, H))
        if (tr.confidence[k] > 0).any():  # frames with a hand
            t_new.append(time.perf_counter() - t1)
        if len(t_old) < 3:  # the reference ray caster takes seconds per frame: the first three hands
            for h in range(2):
                if np.isfinite(tr.joints[k, h]).all():
                    t1 = time.perf_counter()
                    ref = hl.capsule_depth(tr.joints[k, h], K, (W, H))
                    t_old.append(time.perf_counter() - t1)
                    new = hl.render_capsules(tr.joints[k, h], K, (W, H))
                    both = np.isfinite(ref) & np.isfinite(new)
                    diffs.append((float(np.median(np.abs(ref[both] - new[both]))) * 1000,
                                  float((np.isfinite(ref) ^ np.isfinite(new)).sum() / max(np.isfinite(ref).sum(), 1))))
    print(f"real 03_blocks {W}x{H}, {F} frames: MediaPipe {t_mp:.3f} s/frame; lift+smooth {t_track:.4f} s/frame; "
          f"rasterise the hands of a frame with hands: median {np.median(t_new):.4f} s (max {np.max(t_new):.4f}, "
          f"{len(t_new)} frames); reference ray "
          f"caster {np.median(t_old):.2f} s per hand; depth difference median "
          f"{np.median([d[0] for d in diffs]):.4f} mm, pixels covered by one only {np.max([d[1] for d in diffs]):.4%}")
    stats = lift_stats(l2, l3, sc, K, np.arange(F) / 30.0)
    print(f"real 03_blocks noise: uv jitter {stats['uv_jitter']:.3%} of the hand, fit {stats['fit']:.3%}, "
          f"depth jitter {stats['depth_jitter']:.3%}, world-landmark size sd {stats['size_sd']:.1%} jitter "
              f"{stats['size_jitter']:.1%}")
    for name, sub in (("02_cups", "hoi-video/02_cups.mp4"), ("teddy", "handheld/teddy.mp4")):
        cap, F2 = cv2.VideoCapture(str(REAL / sub)), 60
        det = MediaPipeHands(HandConfig(), static=False)
        m2, m3, ms = np.full((F2, 2, 21, 2), np.nan), np.full((F2, 2, 21, 3), np.nan), np.full((F2, 2), np.nan)
        for k in range(F2):
            ok, bgr = cap.read()
            if not ok:
                break
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            for d in det.detect(rgb)[:2]:
                m2[k, d.side], m3[k, d.side], ms[k, d.side] = d.xy, d.xyz, d.score
        h, w = rgb.shape[:2]
        f = 1000.0 * w / 1280 if w == 1280 else 1.2 * max(w, h)
        stats = lift_stats(m2, m3, ms, np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]]), np.arange(F2) / 30.0)
        print(f"real {name} noise: uv jitter {stats['uv_jitter']:.3%} of the hand, fit {stats['fit']:.3%}, "
              f"depth jitter {stats['depth_jitter']:.3%}, world-landmark size sd {stats['size_sd']:.1%} jitter "
              f"{stats['size_jitter']:.1%}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--paths", default="static,handheld")
    ap.add_argument("--seed", type=int, default=301)
    ap.add_argument("--size", default="480x360")
    ap.add_argument("--frames", type=int, default=49)
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--noise-seeds", type=int, default=5, help="landmark-noise draws per capture")
    ap.add_argument("--fuse", action="store_true", help="'new' fuses each draw with a second, independent draw")
    ap.add_argument("--baseline", choices=("pnp", "no-2d"), default="pnp",
                    help="'old': the previous plain-PnP hand-lift, or this one without the palms' 2D size")
    a = ap.parse_args()
    from hoicap.config import parse_size

    size = parse_size(a.size)
    print(f"noise model: {__import__('hoicap.reconstruct.depth.handlift', fromlist=['x']).LandmarkNoise()}")
    for path in a.paths.split(","):
        rows = []
        for scene in a.presets.split(","):
            r = synthetic_run(scene, path, a.seed, size, a.frames, a.noise_seeds, a.fuse,  # type: ignore[arg-type]
                              a.baseline)
            if r is None:
                print(f"{path:8s} {scene:9s} no hand in view; skipped")
                continue
            rows.append(r)
            st = r["stats"]
            print(f"{path:8s} {scene:9s} new: {r['new']['median_mm']:5.1f} mm (depth {r['new']['depth_mm']:5.1f} mm, "
                  f"joints {r['new']['joint_mm']:5.1f} mm), "
                  f"coverage {r['new']['coverage']:.1%} "
                  f"of {r['new']['hand_frames']} hand-frames, {r['new']['s_per_frame']:.4f} s/frame | old: "
                  f"{r['old']['median_mm']:5.1f} mm (depth {r['old']['depth_mm']:5.1f}, joints "
                  f"{r['old']['joint_mm']:5.1f}), coverage "
                  f"{r['old']['coverage']:.0%} | simulated noise: uv "
                  f"{st['uv_jitter']:.2%}, fit {st['fit']:.2%}, depth jitter {st['depth_jitter']:.2%}, size sd "
                  f"{st['size_sd']:.1%} jitter {st['size_jitter']:.1%}", flush=True)
        if rows:
            med = {k: np.median([r["new"][k] for r in rows]) for k in ("median_mm", "depth_mm", "coverage",
                                                                       "s_per_frame")}
            old = {k: np.median([r["old"][k] for r in rows]) for k in ("median_mm", "depth_mm", "coverage")}
            print(f"{path:8s} median over presets: new {med['median_mm']:.1f} mm (depth {med['depth_mm']:.1f}), "
                  f"coverage {med['coverage']:.0%}, {med['s_per_frame']:.4f} s/frame | old {old['median_mm']:.1f} mm "
                  f"(depth {old['depth_mm']:.1f}), coverage {old['coverage']:.0%}")
    if not a.skip_real:
        real_speed()


if __name__ == "__main__":
    main()
