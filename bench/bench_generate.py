"""Benchmark of the bundled generator on held-out synthetic clips: the numbers in docs/generate.md.

    python bench/bench_generate.py --data /tmp/gen/eval [--weights DIR] [--steps 20] [--json out.json]

``--data`` holds condition clips made by ``python -m hoicap.generate.prepare`` (seeds never used in training
and the whole ``handover`` preset). For every clip the bench generates the video conditioned and with
``--no-condition`` (same seed), plus the trivial baseline "the reference frozen for 48 frames", and scores
frames 1..48 (frame 0 is the given reference) at the model's 96x64 against the ground-truth video
area-resized to 96x64, with hoicap.evaluate's metrics:

* full frame: PSNR, SSIM (per frame and channel, averaged);
* masked region: pixels outside the GROUND-TRUTH hand/object mask (the synthetic session's gt/masks, resized
  nearest) zeroed in both videos, PSNR over the masked pixels (docs/evaluate.md's policy).

Motion swap: clip A's reference with clip B's condition (B: the held-out clip whose hand trajectory is
farthest from A's; clips of one preset and other seeds move their hands almost alike). Hand positions in the
generated frames come from a documented proxy, not from the mask stage (its MediaPipe hand detector was not
tried on 96x64 frames, where a hand is about 10 pixels; colour and template proxies were tried and failed on
the textured synthetic scenes, whose boxes have skin-like colours): the centroid of the pixels that changed
from the reference by more than 30 (RGB distance, 0-255). The proxy is checked on the ground-truth videos
(its error against the GT hand-point projections is reported). Per frame (8..48) the distance from that
centroid to the centroid of B's projected hand points (the condition) and to A's (the original motion) is
measured in pixels of 96x64; the condition controls the motion when the first is the smaller. A second,
detector-free measure: the mean change from the reference inside B's projected hand region (minus A's)
against inside A's (minus B's), for the generated video and, as the check, for A's ground truth.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

CHANGE_THR = 30.0


def gt_masks(clip_path: Path, size: tuple[int, int], frames: int) -> np.ndarray:
    """GT label maps of the clip's synthetic session, resized nearest to ``size``: uint8 [T, h, w]."""
    import cv2

    from hoicap.formats.condition import ConditionClip
    from hoicap.formats.gt import GroundTruth

    clip = ConditionClip.read(clip_path)
    gt = GroundTruth.read(Path(clip.provenance["input"]) / "gt")
    cam = gt.camera_names[0]
    return np.stack([cv2.resize(gt.masks(cam, i), size, interpolation=cv2.INTER_NEAREST) for i in range(frames)])


def hand_centroids_from_points(uv: np.ndarray, labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Per frame centroid (pixels of ``size``) of projected hand points (labels 1, 2); NaN when none: [T, 2]."""
    w, h = size
    out = np.full((uv.shape[0], 2), np.nan)
    for t in range(uv.shape[0]):
        m = np.isin(labels[t], (1, 2)) & (uv[t, :, 0] >= 0) & (uv[t, :, 0] < 1) & (uv[t, :, 1] >= 0) & \
            (uv[t, :, 1] < 1)
        if m.any():
            out[t] = uv[t, m].mean(0) * (w, h) - 0.5
    return out


def change_centroids(video: np.ndarray, thr: float = CHANGE_THR) -> np.ndarray:
    """Proxy hand detector: per frame the centroid of the pixels that differ from frame 0 by more than ``thr``
    (RGB distance, 0-255); NaN when fewer than 3 pixels: [T, 2]."""
    d = np.linalg.norm(video.astype(np.float64) - video[:1].astype(np.float64), axis=-1)
    out = np.full((len(video), 2), np.nan)
    for t in range(len(video)):
        ys, xs = np.nonzero(d[t] > thr)
        if len(xs) >= 3:
            out[t] = (xs.mean(), ys.mean())
    return out


def hand_masks(c, size: tuple[int, int]) -> np.ndarray:
    """Projected hand points (labels 1, 2) of a clip splatted into [T, h, w] bool, dilated 2 pixels."""
    from hoicap.generate.data import splat_mask

    labels = np.where(np.isin(c.labels, (1, 2)), c.labels, 0)
    return splat_mask(c.uv, labels, size, dilate=2) > 0


def change_energy(video: np.ndarray, inside: np.ndarray, outside: np.ndarray) -> float:
    """Mean change from frame 0 (RGB distance) over the pixels in ``inside`` and not in ``outside``."""
    d = np.linalg.norm(video.astype(np.float64) - video[:1].astype(np.float64), axis=-1)
    m = inside & ~outside
    return float(d[m].mean()) if m.any() else float("nan")


def frame_scores(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    from hoicap.evaluate.metrics.pixel import psnr, ssim

    p = torch.from_numpy(pred).permute(0, 3, 1, 2).double()
    g = torch.from_numpy(gt).permute(0, 3, 1, 2).double()
    m = torch.from_numpy(mask > 0)[:, None]
    keep = m.flatten(1).any(1)
    masked = psnr(p * m, g * m, m)[keep]
    return {"psnr": float(psnr(p, g).mean()), "ssim": float(ssim(p.float(), g.float()).mean()),
            "psnr_masked": float(masked.mean()) if len(masked) else float("nan")}


def main(argv: list[str] | None = None) -> dict:
    from hoicap.generate.data import load_clip_tensors
    from hoicap.generate.sample import generate_frames, load_bundled

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="folder of held-out condition clips")
    ap.add_argument("--weights", type=Path, default=None, help="model folder (default: the bundled weights)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--guidance", type=float, default=1.0)
    ap.add_argument("--limit", type=int, default=None, help="at most this many clips")
    ap.add_argument("--swaps", type=int, default=8, help="motion-swap pairs")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--strips", type=Path, default=None, help="folder for PNG strips (GT / conditioned / none)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model = load_bundled(a.weights)
    cfg = model.cfg
    size = (cfg.width, cfg.height)
    paths = sorted(a.data.glob("*.npz"))[:a.limit]
    rows, seconds = [], []
    tensors = {}
    for p in paths:
        c = load_clip_tensors(p, size, cfg.frames, points=8192)
        tensors[p] = c
        masks = gt_masks(p, size, cfg.frames)
        row = {"clip": p.stem, "preset": p.stem.split("_")[0]}
        strip_rows = [c.video[::12]]
        for mode in ("cond", "none"):
            t0 = time.monotonic()
            frames = generate_frames(model, c.video[0], c if mode == "cond" else None, steps=a.steps, seed=a.seed,
                                     guidance=a.guidance, show_progress=False)
            seconds.append(time.monotonic() - t0) if mode == "cond" else None
            for k, v in frame_scores(frames[1:], c.video[1:], masks[1:]).items():
                row[f"{k}_{mode}"] = v
            strip_rows.append(frames[::12])
        copy = np.repeat(c.video[:1], cfg.frames - 1, axis=0)  # trivial baseline: the reference, frozen
        for k, v in frame_scores(copy, c.video[1:], masks[1:]).items():
            row[f"{k}_refcopy"] = v
        rows.append(row)
        print(json.dumps(row), flush=True)
        if a.strips:
            from hoicap import io as hio

            hio.write_rgb(a.strips / f"{p.stem}.png", np.concatenate([np.concatenate(list(r), 1) for r in strip_rows]))

    def mean(key: str, sel=lambda r: True) -> float:
        vals = [r[key] for r in rows if sel(r) and np.isfinite(r[key])]
        return float(np.mean(vals)) if vals else float("nan")

    summary: dict = {"clips": len(rows), "steps": a.steps, "guidance": a.guidance, "size": list(size),
                     "seconds_per_clip": float(np.mean(seconds)) if seconds else None}
    for name, sel in (("all", lambda r: True), ("held_out_seeds", lambda r: r["preset"] != "handover"),
                      ("handover", lambda r: r["preset"] == "handover")):
        summary[name] = {f"{m}_{mode}": mean(f"{m}_{mode}", sel) for m in ("psnr", "ssim", "psnr_masked")
                         for mode in ("cond", "none", "refcopy")}
        summary[name]["masked_psnr_gain_db"] = summary[name]["psnr_masked_cond"] - summary[name]["psnr_masked_none"]

    # motion swap: A's reference with the condition of the clip B whose hands move most differently from A's
    cents = {p: hand_centroids_from_points(tensors[p].uv, tensors[p].labels, size) for p in paths}

    def apart(pa: Path, pb: Path) -> float:
        d = np.linalg.norm(cents[pa][8:] - cents[pb][8:], axis=1)
        return float(np.nanmean(d)) if np.isfinite(d).any() else -1.0

    pairs = [(pa, max((pb for pb in paths if pb != pa), key=lambda pb: apart(pa, pb))) for pa in paths]
    swap_rows = []
    for pa, pb in pairs[::max(1, len(pairs) // max(1, a.swaps))][:a.swaps]:
        A, B = tensors[pa], tensors[pb]
        frames = generate_frames(model, A.video[0], B, steps=a.steps, seed=a.seed, guidance=a.guidance,
                                 show_progress=False)
        gen = change_centroids(frames)
        ca, cb = cents[pa], cents[pb]
        proxy = change_centroids(A.video)
        sel = slice(8, None)  # after the first tubelet: the reference's own hands have had time to move
        d_b = np.linalg.norm(gen[sel] - cb[sel], axis=1)
        d_a = np.linalg.norm(gen[sel] - ca[sel], axis=1)
        d_ab = np.linalg.norm(ca[sel] - cb[sel], axis=1)
        d_proxy = np.linalg.norm(proxy[sel] - ca[sel], axis=1)
        ha, hb = hand_masks(A, size)[sel], hand_masks(B, size)[sel]
        r = {"ref": pa.stem, "condition": pb.stem, "to_condition_px": float(np.nanmean(d_b)),
             "to_original_px": float(np.nanmean(d_a)), "condition_vs_original_px": float(np.nanmean(d_ab)),
             "proxy_error_on_gt_px": float(np.nanmean(d_proxy)),
             "energy_in_condition_hands": change_energy(frames[sel], hb, ha),
             "energy_in_original_hands": change_energy(frames[sel], ha, hb),
             "gt_energy_in_condition_hands": change_energy(A.video[sel], hb, ha),
             "gt_energy_in_original_hands": change_energy(A.video[sel], ha, hb)}
        swap_rows.append(r)
        print(json.dumps(r), flush=True)
    if swap_rows:
        summary["motion_swap"] = {k: float(np.nanmean([r[k] for r in swap_rows])) for k in swap_rows[0]
                                  if k not in ("ref", "condition")}
        summary["motion_swap"]["pairs"] = len(swap_rows)
        summary["motion_swap"]["closer_to_condition"] = int(sum(r["to_condition_px"] < r["to_original_px"]
                                                                for r in swap_rows))
    print(json.dumps(summary, indent=2))
    if a.json:
        a.json.write_text(json.dumps({"summary": summary, "clips": rows, "swaps": swap_rows}, indent=2))
    return summary


if __name__ == "__main__":
    main()
