"""Benchmark of the mask stage (a measurement, not a test).

1. Accuracy on synthetic captures: every preset x seeds, 49 frames at 320x240, DAVIS J (IoU) and F (boundary)
   per ground-truth label, mean over the frames where the label is visible, for
   * ``prompt``: one box prompt per instance (hands included) on the first frame where it shows at least half
     of its largest area (MediaPipe does not fire on the rendered hands), with depth;
   * ``prompt-rgb``: the same without the depth stream;
   * ``landmarks-rgb``: without depth, hands drawn from MediaPipe-like landmarks made from the ground-truth
     joints with noise (``evaluation.gt_landmarks``: on the frames where the hand shows >= 25% of its largest
     area, Gaussian noise of 3% of the palm length per hand and 5% per joint, drawn anew every frame),
     objects from box prompts: what a real RGB clip with MediaPipe hands gets;
   * ``auto``: hands from prompts, objects found automatically (depth + table plane); each ground-truth object
     is scored against the automatic object that overlaps it most, split into the objects the hands move
     ("moved object") and the ones nobody touches ("still object", which the automatic path never looks for).
   * ``auto-rgb``: without depth, hands from landmarks as in ``landmarks-rgb``, objects found automatically
     (flow, background plate); also counts the false objects (automatic objects of which less than half
     lies on ground-truth objects).
   J/F are also given over the frames where the instance shows >= 10% of its largest area ("visible").
2. Speed of the classical tracker at 640x480 (synthetic, prompted hands and objects, with and without depth)
   and on the real 1280x720 clip (work size 640, MediaPipe hands), frames/s including everything.
3. Real clips (../shared/data/real): hands found vs MediaPipe alone (static mode, full resolution, per frame),
   left/right swaps, contact sheets.
4. ``--speed-real 640:fast,480:ultrafast``: only frames/s of the whole mask stage on 03_blocks (1280x720) per
   work size and DIS flow preset, interleaved (run it with another checkout's interpreter for a baseline).

The default seeds 0-2 are the evaluation seeds: the tracker's parameters were tuned on seeds 3-9, so report
0-2 and use others to tune.

Usage: ``python bench/bench_masks.py [--seeds 0,1,2] [--presets lift,pour] [--paths prompt,landmarks-rgb]
[--out /tmp/hoicap-bench-masks] [--skip-real] [--skip-accuracy]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

PRESETS = ("lift", "pour", "slide", "handover", "bimanual")
PATHS = ("prompt", "prompt-rgb", "landmarks-rgb", "auto", "auto-rgb")
REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def _auto_scores(track: Any, session: Any) -> dict[str, dict[str, float]]:
    from hoicap.reconstruct.masks.metrics import label_scores, summarize

    gt = session.gt
    n = len(track)
    gts = [gt.masks("cam0", i) for i in range(n)]
    out = {}
    for k, name in gt.label_names.items():
        if k < 3:
            continue
        best, best_j = None, -1.0
        for lab in track.label_names:
            if lab < 3:
                continue
            inter = sum(int(((track.labels(i) == lab) & (gts[i] == k)).sum()) for i in range(n))
            union = sum(int(((track.labels(i) == lab) | (gts[i] == k)).sum()) for i in range(n))
            j = inter / union if union else 0.0
            if j > best_j:
                best, best_j = lab, j
        per = []
        for i in range(n):
            if (gts[i] == k).any():
                pred = (track.labels(i) == best) if best is not None else np.zeros_like(gts[i], bool)
                per.append({k: label_scores(pred.astype(np.uint8), (gts[i] == k).astype(np.uint8), [1])[1]})
        s = summarize(per)
        out[name] = s.get(k, {"J": 0.0, "F": 0.0, "frames": 0})
    return out


def _false_objects(track: Any, session: Any) -> int:
    """Automatic objects that are no ground-truth object: less than half of their pixels (over the clip) lie on
    ground-truth objects (a piece of a hand, the arm, the table, a shadow)."""
    gt = session.gt
    n = len(track)
    gts = [gt.masks("cam0", i) for i in range(n)]
    bad = 0
    for lab in track.label_names:
        if lab < 3:
            continue
        px = sum(int((track.labels(i) == lab).sum()) for i in range(n))
        on = sum(int(((track.labels(i) == lab) & (gts[i] >= 3)).sum()) for i in range(n))
        bad += int(px > 0 and on < 0.5 * px)
    return bad


def _moved_objects(session: Any) -> set[str]:
    """Names of the ground-truth objects that move more than 1 cm during the clip (the manipulated ones)."""
    gt = session.gt
    poses = np.stack([gt.object_poses(i) for i in range(gt.num_frames)])  # [F, O, 4, 4]
    travel = np.linalg.norm(poses[:, :, :3, 3] - poses[:1, :, :3, 3], axis=2).max(axis=0)
    return {o["name"] for o, t in zip(gt.doc.objects, travel, strict=True) if t > 0.01}


def accuracy(seeds: list[int], presets: tuple[str, ...] = PRESETS,
             paths: tuple[str, ...] = PATHS) -> list[dict[str, Any]]:
    import hoicap
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.api import clip_from_session, track_clip
    from hoicap.reconstruct.masks.evaluation import gt_landmarks, gt_prompts, score_track

    rows = []
    for scene in presets:
        for seed in seeds:
            s = hoicap.load(cached_capture(scene, frames=49, width=320, height=240, depth=True, seed=seed))
            for path in paths:
                auto = path in ("auto", "auto-rgb")
                rgb_only = path in ("prompt-rgb", "landmarks-rgb", "auto-rgb")
                drawn = path in ("landmarks-rgb", "auto-rgb")  # hands from given landmarks, not prompts
                cfg = MaskConfig.from_dict({"objects": {"mode": "auto" if auto else "prompt"},
                                            "hands": {"detector": "mediapipe" if drawn else "prompt"}})
                prompts = gt_prompts(s, hands=True)
                if auto:
                    prompts = [p for p in prompts if p.is_hand]
                clip = clip_from_session(s, use_depth=not rgb_only)
                if drawn:
                    prompts = [p for p in prompts if not p.is_hand]
                    clip.landmarks = gt_landmarks(s, seed=seed)
                t0 = time.perf_counter()
                tr = track_clip(clip, cfg, prompts)
                dt = time.perf_counter() - t0
                scores = score_track(tr, s)
                visible = score_track(tr, s, min_visible=0.1)
                false_objects = 0
                if auto:
                    scores.update(_auto_scores(tr, s))
                    false_objects = _false_objects(tr, s)
                moved = _moved_objects(s)
                for name, v in scores.items():
                    if auto and name.endswith("hand"):
                        continue
                    vis = v if auto else visible.get(name, v)
                    kind = "hand" if name.endswith("hand") else "object"
                    if auto:
                        kind = "moved object" if name in moved else "still object"
                    rows.append({"scene": scene, "seed": seed, "path": path, "label": name, "kind": kind,
                                 "J": v["J"], "F": v["F"], "J_visible": vis["J"], "F_visible": vis["F"],
                                 "seconds": dt, "false_objects": false_objects})
                print(scene, seed, path, {r["label"]: round(r["J"], 3) for r in rows
                                          if r["scene"] == scene and r["seed"] == seed and r["path"] == path},
                      f"false objects {false_objects}" if auto else "", flush=True)
    return rows


def speed() -> dict[str, Any]:
    import hoicap
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.api import clip_from_session, clip_from_video, track_clip
    from hoicap.reconstruct.masks.evaluation import gt_prompts

    out: dict[str, Any] = {}
    s = hoicap.load(cached_capture("pour", frames=49, width=640, height=480, depth=True, seed=0))
    for depth in (True, False):
        clip = clip_from_session(s, use_depth=depth)
        frames = [clip.read(i) for i in range(clip.num_frames)]  # decode once: time the tracker, not PNG reads
        clip.read = lambda i, f=frames: f[i]
        if depth:
            depths = [clip.depth(i) for i in range(clip.num_frames)]
            clip.depth = lambda i, d=depths: d[i]
        cfg = MaskConfig.from_dict({"objects": {"mode": "prompt"}, "hands": {"detector": "prompt"}})
        t0 = time.perf_counter()
        tr = track_clip(clip, cfg, gt_prompts(s))
        dt = time.perf_counter() - t0
        out[f"synthetic 640x480 pour, {len(tr.label_names)} labels, depth={depth}"] = round(clip.num_frames / dt, 2)
    video = REAL / "hoi-video" / "02_cups.mp4"
    if video.is_file():
        clip = clip_from_video(video, 150)
        t0 = time.perf_counter()
        tr = track_clip(clip, MaskConfig())
        dt = time.perf_counter() - t0
        out["real 1280x720 (work 640x360), MediaPipe hands"] = round(clip.num_frames / dt, 2)
        out["   of which MediaPipe s/frame"] = round(tr.info["hands"]["seconds"] / clip.num_frames, 4)
    return out


def speed_real(video: Path, frames: int, settings: list[tuple[int, str]], repeats: int = 1) -> list[dict[str, Any]]:
    """frames/s of the whole mask stage (MediaPipe hands, automatic objects, everything but decoding) on a real
    video, per (work size, DIS flow preset), runs interleaved, median of ``repeats``."""
    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.api import clip_from_video, track_clip

    clip = clip_from_video(video, frames)
    times: dict[tuple[int, str], list[float]] = {s: [] for s in settings}
    found: dict[tuple[int, str], int] = {}
    for _ in range(repeats):
        for ws, flow in settings:
            t0 = time.perf_counter()
            tr = track_clip(clip, MaskConfig.from_dict({"work_size": ws, "flow": flow}))
            times[(ws, flow)].append(time.perf_counter() - t0)
            found[(ws, flow)] = len([k for k in tr.label_names if k >= 3])
    return [{"video": video.name, "frames": clip.num_frames, "size": f"{clip.width}x{clip.height}", "work_size": ws,
             "flow": flow, "fps": round(clip.num_frames / float(np.median(times[(ws, flow)])), 2),
             "s_per_frame": round(float(np.median(times[(ws, flow)])) / clip.num_frames, 3),
             "objects": found[(ws, flow)]} for ws, flow in settings]


CLIPS = {"02_cups": ("hoi-video/02_cups.mp4", ["cup_a:574,294,734,540@0", "cup_b:832,294,996,540@0",
                                                "cup_c:260,0,440,200@0", "ball:364,420,436,500@0"]),
         "03_blocks": ("hoi-video/03_blocks.mp4", []),
         "teddy": ("handheld/teddy.mp4", [])}


def real(out: Path) -> list[dict[str, Any]]:
    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.api import clip_from_video, track_clip
    from hoicap.reconstruct.masks.evaluation import count_swaps, hands_found, reference_hands
    from hoicap.reconstruct.masks.preview import write_preview

    rows = []
    for name, (rel, prompts) in CLIPS.items():
        path = REAL / rel
        if not path.is_file():
            continue
        clip = clip_from_video(path)
        ref = reference_hands(clip)
        t0 = time.perf_counter()
        tr = track_clip(clip, MaskConfig(), prompts)
        dt = time.perf_counter() - t0
        found = hands_found(tr, ref)
        sheet = write_preview(tr, clip, out / f"{name}.png")
        rows.append({"clip": name, "frames": clip.num_frames, **found, "swaps": count_swaps(tr),
                     "flagged_frames": len(tr.flagged_frames()), "fps": round(clip.num_frames / dt, 2),
                     "objects": tr.summary()["frames_with_label"], "sheet": str(sheet)})
        print(rows[-1], flush=True)
    return rows


def _table(rows: list[dict[str, Any]]) -> str:
    lines = ["| path | scene | kind | J | F | J (visible) | F (visible) | n |", "|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["path"], r["scene"], r["kind"]) for r in rows})
    for path, scene, kind in keys:
        sel = [r for r in rows if (r["path"], r["scene"], r["kind"]) == (path, scene, kind)]
        lines.append(f"| {path} | {scene} | {kind} | {np.mean([r['J'] for r in sel]):.3f} | "
                     f"{np.mean([r['F'] for r in sel]):.3f} | {np.mean([r['J_visible'] for r in sel]):.3f} | "
                     f"{np.mean([r['F_visible'] for r in sel]):.3f} | {len(sel)} |")
    for path in sorted({r["path"] for r in rows}):
        for kind in ("hand", "object", "moved object", "still object"):
            sel = [r for r in rows if r["path"] == path and r["kind"] == kind]
            if sel:
                lines.append(f"| {path} | **all** | {kind} | {np.mean([r['J'] for r in sel]):.3f} | "
                             f"{np.mean([r['F'] for r in sel]):.3f} | {np.mean([r['J_visible'] for r in sel]):.3f} "
                             f"| {np.mean([r['F_visible'] for r in sel]):.3f} | {len(sel)} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--presets", default=",".join(PRESETS), help="comma-separated synthetic presets")
    ap.add_argument("--paths", default=",".join(PATHS), help=f"comma-separated: {', '.join(PATHS)}")
    ap.add_argument("--out", default="/tmp/hoicap-bench-masks")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--speed-real", default="", help="only the real-clip speed: work sizes x flow presets, e.g. "
                    "640:fast,480:fast,480:ultrafast, on 03_blocks (--speed-frames frames)")
    ap.add_argument("--speed-frames", type=int, default=150)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {}
    if args.speed_real:
        settings = [(int(a), b) for a, b in (x.split(":") for x in args.speed_real.split(","))]
        rows = speed_real(REAL / "hoi-video" / "03_blocks.mp4", args.speed_frames, settings)
        for r in rows:
            print(r, flush=True)
        (out / "speed_real.json").write_text(json.dumps(rows, indent=1))
        return
    if not args.skip_accuracy:
        presets = tuple(p for p in args.presets.split(",") if p)
        paths = tuple(p for p in args.paths.split(",") if p)
        unknown = sorted(set(presets) - set(PRESETS)) + sorted(set(paths) - set(PATHS))
        if unknown:
            ap.error(f"unknown preset or path: {', '.join(unknown)}")
        result["accuracy"] = accuracy([int(s) for s in args.seeds.split(",")], presets, paths)
        (out / "accuracy.md").write_text(_table(result["accuracy"]) + "\n")
        print(_table(result["accuracy"]))
    result["speed_fps"] = speed()
    print(json.dumps(result["speed_fps"], indent=1))
    if not args.skip_real:
        result["real"] = real(out)
    (out / "bench_masks.json").write_text(json.dumps(result, indent=1))
    print("wrote", out)


if __name__ == "__main__":
    main()
