"""Benchmark of hoicap's evaluation metrics (a measurement, not a test).

1. SSIM over 49 frames of 720x480 RGB: hoicap's ``ssim`` vs ``skimage.metrics.structural_similarity`` (the
   Wang et al. Gaussian configuration hoicap matches, and skimage's default 7x7 uniform window) and
   ``kornia.metrics.ssim`` (11x11 Gaussian), in the same process; medians over repeats and ratios.
2. A 100-clip evaluation: ``evaluate_dirs`` over 100 clip pairs of 49 frames at 720x480 (H.264 MP4s; 10 distinct
   clips linked under 100 names, so encoding does not dominate), with GT masks (full + masked rows), for the
   pixel/temporal metrics; plus the measured cost per Inception frame and per I3D segment, from which the
   FID/FVD share of the same evaluation is extrapolated (stated as such).

3. ``--memory``: peak resident memory of ``hoicap evaluate`` on one long clip pair (default 1,500 frames of
   320x240, H.264 MP4s, with GT masks), for each ``--hoicap`` executable given (e.g. main's and a branch's), run one
   after the other in the same invocation; the peak is the child's ``ru_maxrss``.

Usage: ``python bench/bench_evaluate.py [--clips 100] [--frames 49] [--repeats 3] [--skip-eval]``;
``python bench/bench_evaluate.py --memory [--frames 1500] [--size 320x240] [--metrics l1,psnr,ssim,st_ssim,gmsd_t]
[--hoicap /work/main/.venv/bin/hoicap --hoicap .venv/bin/hoicap]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _videos(T: int, H: int, W: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    gt = np.empty((T, H, W, 3), np.uint8)
    for t in range(T):
        for c in range(3):
            gt[t, ..., c] = (127 + 100 * np.sin(xx / (9 + c) + t / 5) * np.cos(yy / 13 - t / 7)).astype(np.uint8)
    pred = np.clip(gt + rng.normal(0, 12, gt.shape), 0, 255).astype(np.uint8)
    return pred, gt


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def bench_ssim(repeats: int, T: int = 49, H: int = 480, W: int = 720) -> dict:
    from skimage.metrics import structural_similarity

    from hoicap.evaluate.metrics.pixel import ssim

    pred, gt = _videos(T, H, W)
    tp = torch.from_numpy(pred).permute(0, 3, 1, 2).float()
    tg = torch.from_numpy(gt).permute(0, 3, 1, 2).float()
    out: dict = {"frames": T, "size": f"{W}x{H}", "threads": torch.get_num_threads()}
    ours_vals = ssim(tp, tg).numpy()
    out["hoicap_s"] = _median_time(lambda: ssim(tp, tg), repeats)

    def sk(**kw):
        return [structural_similarity(gt[i], pred[i], channel_axis=-1, data_range=255, **kw) for i in range(T)]

    wang = dict(gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    out["max_abs_diff_vs_skimage_gaussian"] = float(np.abs(np.array(sk(**wang)) - ours_vals).max())
    out["skimage_gaussian_s"] = _median_time(lambda: sk(**wang), repeats)
    out["skimage_default_s"] = _median_time(lambda: sk(), repeats)
    try:
        import kornia

        out["kornia_s"] = _median_time(lambda: kornia.metrics.ssim(tp / 255, tg / 255, 11).mean(dim=(1, 2, 3)),
                                       repeats)
    except ImportError:
        out["kornia_s"] = None
    for k in ("skimage_gaussian", "skimage_default", "kornia"):
        if out.get(f"{k}_s"):
            out[f"speedup_vs_{k}"] = out[f"{k}_s"] / out["hoicap_s"]
    out["hoicap_ms_per_frame"] = 1000 * out["hoicap_s"] / T
    out["skimage_gaussian_ms_per_frame"] = 1000 * out["skimage_gaussian_s"] / T
    out["skimage_default_ms_per_frame"] = 1000 * out["skimage_default_s"] / T
    if out["kornia_s"]:
        out["kornia_ms_per_frame"] = 1000 * out["kornia_s"] / T
    return out


def bench_eval(clips: int, T: int, H: int = 480, W: int = 720, distinct: int = 10) -> dict:
    from PIL import Image

    from hoicap.evaluate.runner import evaluate_dirs
    from hoicap.video import write_video

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        src = root / "src"
        t0 = time.perf_counter()
        for i in range(distinct):
            pred, gt = _videos(T, H, W, seed=i)
            write_video(src / f"pred{i}.mp4", pred, 20)
            write_video(src / f"gt{i}.mp4", gt, 20)
            d = src / f"mask{i}"
            d.mkdir()
            for t in range(T):
                m = np.zeros((H, W), np.uint8)
                m[100 + 2 * t:300 + 2 * t, 200:420] = 1
                Image.fromarray(m).save(d / f"{t:06d}.png")
        for sub in ("pred", "gt", "masks"):
            (root / sub).mkdir()
        for k in range(clips):
            i = k % distinct
            os.symlink(src / f"pred{i}.mp4", root / "pred" / f"clip{k:03d}.mp4")
            os.symlink(src / f"gt{i}.mp4", root / "gt" / f"clip{k:03d}.mp4")
            os.symlink(src / f"mask{i}", root / "masks" / f"clip{k:03d}")
        prep = time.perf_counter() - t0
        metrics = ["l1", "psnr", "ssim", "st_ssim", "gmsd_t"]
        t = time.perf_counter()
        r = evaluate_dirs(str(root / "pred"), str(root / "gt"), str(root / "masks"), metrics, "auto")
        wall = time.perf_counter() - t
    out = {"clips": clips, "frames_per_clip": T, "size": f"{W}x{H}", "regions": ["full", "masked"],
           "metrics": metrics, "device": r["preprocessing"]["device"], "wall_s": wall,
           "s_per_clip": wall / clips, "fixture_prep_s": prep}
    # Feature networks: per-unit costs, extrapolated to the same evaluation (pred + gt, full + masked).
    from hoicap.evaluate.metrics.features import I3DFeatures, InceptionFeatures, locate

    dev = r["preprocessing"]["device"]
    if locate("inception").available:
        net = InceptionFeatures(device=dev)
        x = torch.from_numpy(_videos(16, H, W)[1]).permute(0, 3, 1, 2).float()
        s = _median_time(lambda: net(x), 2) / 16
        out["inception_s_per_frame"] = s
        out["fid_extrapolated_s"] = s * clips * T * 2 * 2
    if locate("i3d").available:
        net3 = I3DFeatures(device=dev)
        x = torch.from_numpy(_videos(16, H, W)[1]).permute(0, 3, 1, 2).float()[None]
        s = _median_time(lambda: net3(x), 2)
        out["i3d_s_per_segment"] = s
        out["fvd_extrapolated_s"] = s * clips * (T // 16) * 2 * 2
    return out


_RSS_WRAPPER = """
import os, sys
pid = os.fork()
if pid == 0:
    os.execvp(sys.argv[1], sys.argv[1:])
_, status, usage = os.wait4(pid, 0)
print("maxrss", os.waitstatus_to_exitcode(status), usage.ru_maxrss, file=sys.stderr)
"""


def bench_memory(executables: list[str], T: int, H: int, W: int, metrics: str) -> dict:
    """Peak RSS (MiB) and wall time of ``hoicap evaluate`` on one ``T``-frame pair, per executable."""
    import subprocess
    import sys

    from PIL import Image

    from hoicap.video import write_video

    out: dict = {"frames": T, "size": f"{W}x{H}", "metrics": metrics, "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for sub in ("pred", "gt"):
            (root / sub).mkdir()
        masks = root / "masks" / "clip"
        masks.mkdir(parents=True)
        yy, xx = np.mgrid[:H, :W]
        gt = [np.stack([(127 + 100 * np.sin(xx / (9 + c) + t / 5) * np.cos(yy / 13 - t / 7)).astype(np.uint8)
                        for c in range(3)], -1) for t in range(T)]  # the pattern of _videos, frame by frame
        rng = np.random.default_rng(1)
        write_video(root / "gt" / "clip.mp4", gt, 20)
        write_video(root / "pred" / "clip.mp4",
                    [np.clip(f + rng.normal(0, 12, f.shape), 0, 255).astype(np.uint8) for f in gt], 20)
        del gt
        for t in range(T):
            m = np.zeros((H, W), np.uint8)
            m[H // 4:H // 2 + (t % 20), W // 4:W // 2] = 2
            Image.fromarray(m).save(masks / f"{t:06d}.png")
        for exe in executables:
            cmd = [exe, "--quiet", "evaluate", "--pred", str(root / "pred"), "--gt", str(root / "gt"), "--masks",
                   str(root / "masks"), "-o", str(root / "report"), "--metrics", metrics, "--device", "cpu"]
            t0 = time.perf_counter()
            # A child's ru_maxrss starts at its parent's RSS (fork copies the counters, exec keeps the high-water
            # mark), so a tiny wrapper process starts the command and reports the peak of the command alone.
            proc = subprocess.run([sys.executable, "-S", "-c", _RSS_WRAPPER, *cmd], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
            wall = time.perf_counter() - t0
            *lines, last = proc.stderr.strip().splitlines() or [""]
            rc, maxrss_kib = (int(v) for v in last.split()[1:3])
            err = "\n".join(lines)
            doc = json.loads((root / "report" / "metrics.json").read_text()) if rc == 0 else {}
            out["runs"].append({"hoicap": exe, "rc": rc, "peak_rss_mib": round(maxrss_kib / 1024, 1),
                                "wall_s": round(wall, 1), "error": err.strip()[-300:] if rc else None,
                                "aggregate": doc.get("aggregate")})
            print(json.dumps(out["runs"][-1]), flush=True)
            import shutil

            shutil.rmtree(root / "report", ignore_errors=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=100)
    ap.add_argument("--frames", type=int, default=49)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--size", default=None, help="WxH of the evaluation clips (default 720x480; --memory: 320x240)")
    ap.add_argument("--skip-eval", action="store_true")
    ap.add_argument("--skip-ssim", action="store_true")
    ap.add_argument("--memory", action="store_true", help="peak RSS of `hoicap evaluate` on one long clip pair")
    ap.add_argument("--hoicap", action="append", help="hoicap executable(s) for --memory (default: this one)")
    ap.add_argument("--metrics", default="l1,psnr,ssim,st_ssim,gmsd_t", help="metrics for --memory")
    a = ap.parse_args()
    from hoicap.config import parse_size

    if a.memory:
        import sys

        W, H = parse_size(a.size or "320x240")
        exes = a.hoicap or [str(Path(sys.executable).with_name("hoicap"))]
        frames = 1500 if a.frames == 49 else a.frames
        print(json.dumps(bench_memory(exes, frames, H, W, a.metrics), indent=2))
        return
    res: dict = {"load_average_at_start": os.getloadavg()}
    if not a.skip_ssim:
        res["ssim"] = bench_ssim(a.repeats)
        print(json.dumps(res, indent=2), flush=True)
    if not a.skip_eval:
        W, H = parse_size(a.size or "720x480")
        res["evaluation"] = bench_eval(a.clips, a.frames, H, W)
        res["evaluation"]["load_average_at_end"] = os.getloadavg()
        print(json.dumps(res["evaluation"], indent=2))


if __name__ == "__main__":
    main()
