"""The condition stage: a Scan's per-frame points -> HVG-3D condition clips in ``SCAN/conditions/``.

Per clip ``NAME`` (``clip_000``, ``clip_001``, ...)::

    NAME.npz                ConditionClip (written last: its presence means the clip is complete)
    NAME.png                reference frame (the clip's first frame, at the clip size)
    NAME.mp4                RGB video at the clip fps and size
    NAME_normals.mp4        surface normals from the depth, (n + 1) / 2 in OpenCV camera axes
    NAME_segmentation.mp4   label colours (hoicap.condition.maps.label_color)
    NAME_skeleton.mp4       2D hand skeletons (black when the mask stage found no landmarks)
    NAME_tracking.mp4       DaS-style tracking video (hoicap.condition.tracking)
    index.json              the clips, their scan frames and flags

``build_clips(scan)`` is resumable: a finished stage with the same configuration and points is skipped, and a
killed run keeps the clips whose ``.npz`` was written with the same parameters. New clips are built aside
(``SCAN/.conditions.partial``) and swapped in whole: a failed rebuild leaves the earlier ones.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import __version__
from hoicap import io as hio
from hoicap.condition.config import ConditionConfig
from hoicap.condition.export import INDEX_VERSION
from hoicap.condition.frames import Fit, Window, windows
from hoicap.condition.sampling import resolve_cutoff, select_frame
from hoicap.condition.sources import FramePoints, FrameSource, GroundTruthFrames, ScanFrames
from hoicap.config import as_dict
from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.errors import InputError
from hoicap.formats.condition import ConditionClip
from hoicap.log import get_logger, progress

log = get_logger("condition")
STAGE = "condition"
INDEX_FILE = "index.json"
INDEX_FORMAT = "hoicap.condition-index"
MAP_KINDS = ("normals", "segmentation", "skeleton", "tracking")


def _keep_labels(cfg: ConditionConfig, label_names: dict[int, str]) -> set[int] | None:
    if cfg.labels == "all":
        return None
    if cfg.labels == "hands":
        return set(HAND_LABELS)
    return {k for k in label_names if k >= FIRST_OBJECT_LABEL} or {FIRST_OBJECT_LABEL}


# -- one clip --------------------------------------------------------------------------------------
def make_clip(src: FrameSource, window: Window, cfg: ConditionConfig, rng_seed: int = 0,
              counts: dict[str, int] | None = None) -> tuple[ConditionClip, dict[str, Any]] | None:
    """The ConditionClip of one window (not written), and per-frame details; None if no frame has points.

    Frames are sampled with ``rng = default_rng([seed, source frame])``, so a frame samples the same way in
    every window it falls in.
    """
    keep_labels = _keep_labels(cfg, src.label_names)
    frames = window.frames
    poses = src.cam_from_world[frames]
    unposed = [t for t in range(len(frames)) if not np.all(np.isfinite(poses[t]))]
    if unposed:
        raise InputError(f"clip frames {unposed} (source frames {[frames[t] for t in unposed]}) have no camera "
                         "pose; reconstruct with a pose source that registers them")
    raw: dict[int, FramePoints | None] = {f: src.points(f) for f in sorted(set(frames))}
    cutoff = resolve_cutoff(
        [p.confidence[(p.labels > 0) if keep_labels is None else np.isin(p.labels, sorted(keep_labels))]
         for p in raw.values() if p is not None], cfg.confidence_mode, cfg.min_confidence,
        cfg.confidence_percentile)
    if counts is not None:  # what was there, for a precise error when nothing survives
        for p in raw.values():
            if p is None:
                continue
            inside = (p.labels > 0) if keep_labels is None else np.isin(p.labels, sorted(keep_labels))
            counts["points"] = counts.get("points", 0) + len(p.labels)
            counts["labelled"] = counts.get("labelled", 0) + int(inside.sum())
            counts["kept"] = counts.get("kept", 0) + int((inside & (p.confidence >= cutoff)).sum())
    sel = {}
    t0 = time.perf_counter()
    for f, p in raw.items():
        if p is None:
            sel[f] = None
            continue
        rng = np.random.default_rng([cfg.seed + rng_seed, f])
        sel[f] = select_frame(p.xyz, p.colors, p.labels, p.confidence, cutoff=cutoff, max_points=cfg.max_points,
                              n=cfg.points, rng=rng, fps_height=cfg.fps_height, keep_labels=keep_labels)
    sample_s = (time.perf_counter() - t0) / max(len(raw), 1)
    empty = [t for t, f in enumerate(frames) if sel[f] is None]
    if len(empty) == len(frames):
        return None
    T, P = len(frames), cfg.points
    have = np.concatenate([sel[f].xyz for f in frames if sel[f] is not None])
    center, scale = ConditionClip.normalisation(have)
    world = np.repeat(center[None, None], T, axis=0).repeat(P, axis=1)  # empty frames: the centre, label 0
    labels = np.zeros((T, P), np.uint8)
    colors = np.zeros((T, P, 3), np.uint8)
    n_real = np.zeros(T, np.int32)
    for t, f in enumerate(frames):
        s = sel[f]
        if s is not None:
            world[t], labels[t], colors[t], n_real[t] = s.xyz, s.labels, s.colors, s.n_real
    fit = Fit(src.size, cfg.clip_size(src.size), cfg.resize)
    flags: dict[str, Any] = {}
    if empty:
        flags["empty_frames"] = empty
    if T < cfg.frames:
        flags["short"] = {"frames": T, "expected": cfg.frames}
    if window.repeated:
        flags["repeated_frames"] = window.repeated
    if window.max_offset_s > 0.75 / cfg.fps:
        flags["timing_gap_s"] = round(window.max_offset_s, 4)
    params = {**as_dict(cfg), "confidence_cutoff": cutoff, "sampler": "fpsample.bucket_fps_kdline_sampling",
              "source_size": list(src.size), "fit": {"scale": [fit.resized[0] / src.size[0],
                                                               fit.resized[1] / src.size[1]],
                                                     "offset": list(fit.offset), "policy": fit.policy,
                                                     "size": list(fit.dst), "orientation": _orientation(cfg, src.size)}}
    provenance = {**src.provenance, "source_frames": list(frames),
                  "session_frames": [src.session_index(f) for f in frames], "hoicap": __version__}
    # the normalisation comes from the real points only, not from the padding at the centre
    clip = ConditionClip(
        points=((world - center) / scale).astype(np.float32), center=center, scale=scale, labels=labels,
        colors=colors, n_real=n_real, K=fit.K(src.K), cam_from_world=poses,
        image_size=fit.dst, fps=float(cfg.fps), timestamps_ns=window.timestamps_ns,
        prompt=cfg.prompt or src.prompt, label_names=dict(src.label_names), params=params,
        provenance=provenance, flags=flags)
    return clip, {"sample_seconds_per_frame": sample_s, "empty_frames": empty, "fit": fit}


def _orientation(cfg: ConditionConfig, size: tuple[int, int]) -> str:
    """How the clip size follows the source: "portrait" / "landscape" / "square", and whether it was turned."""
    kind = "portrait" if size[1] > size[0] else "landscape" if size[0] > size[1] else "square"
    turned = cfg.clip_size(size) != (cfg.width, cfg.height)
    return f"{kind} source, " + (f"clip size turned to {cfg.height}x{cfg.width}" if turned else
                                 f"clip size {cfg.width}x{cfg.height} as configured")


def write_clip(src: FrameSource, clip: ConditionClip, fit: Fit, out: Path, name: str, maps: bool = True
               ) -> Path:
    """Write the clip's videos, reference frame and maps, then ``NAME.npz`` (last); returns the npz path."""
    from hoicap.video import write_video

    frames = clip.provenance["source_frames"]
    rgb = np.stack([fit.image(src.rgb(f)) for f in frames])
    hio.write_rgb(out / f"{name}.png", rgb[0])
    write_video(out / f"{name}.mp4", rgb, clip.fps)
    if maps:
        for kind, video in condition_maps(src, clip, fit).items():
            write_video(out / f"{name}_{kind}.mp4", video, clip.fps)
    clip.reference_name, clip.video_name = f"{name}.png", f"{name}.mp4"
    return clip.write(out / f"{name}.npz")


def condition_maps(src: FrameSource, clip: ConditionClip, fit: Fit) -> dict[str, np.ndarray]:
    """The 2D condition videos of a clip, each uint8 [T, H, W, 3] at the clip size."""
    from hoicap.condition.maps import normal_map, normals_from_depth, scale_landmarks, segmentation_map, skeleton_map
    from hoicap.condition.tracking import tracking_frames

    frames = clip.provenance["source_frames"]
    T = len(frames)
    size = tuple(clip.image_size)
    blank = np.zeros((T, size[1], size[0], 3), np.uint8)
    normals, seg, skel = blank.copy(), blank.copy(), blank.copy()
    sx, sy = fit.resized[0] / fit.src[0], fit.resized[1] / fit.src[1]
    for t, f in enumerate(frames):
        d = src.depth(f)
        if d is not None:
            normals[t] = fit.image(normal_map(normals_from_depth(d, src.K)), nearest=True)
        lab = src.labels(f)
        if lab is not None:  # fitted first, coloured after: the same map as colouring at full size
            seg[t] = segmentation_map(fit.image(lab, nearest=True))
        lm = src.landmarks(f)
        if lm is not None and np.isfinite(lm).any():
            skel[t] = skeleton_map(scale_landmarks(lm, (sx, sy), fit.offset), size)
    track = tracking_frames(clip.world_points(), clip.labels, clip.K, clip.cam_from_world, size)
    return {"normals": normals, "segmentation": seg, "skeleton": skel, "tracking": track}


# -- a whole scan ----------------------------------------------------------------------------------
def _clip_params_match(path: Path, params: dict[str, Any]) -> bool:
    """Whether ``path`` is a readable clip made with ``params`` (resume after a kill)."""
    if not path.is_file():
        return False
    try:
        clip = ConditionClip.read(path)
    except Exception:  # noqa: BLE001 - a broken leftover is simply redone
        return False
    return {k: clip.params.get(k) for k in params} == json.loads(hio.dumps_json(params))


def write_clips(src: FrameSource, out: str | Path, cfg: ConditionConfig | dict[str, Any] | None = None,
                resume: bool = True) -> list[dict[str, Any]]:
    """Make and write every clip of ``src`` into the folder ``out``; returns the index entries.

    Raises :class:`InputError` when no frame of any clip has a hand or object point.
    """
    cfg = cfg if isinstance(cfg, ConditionConfig) else ConditionConfig.from_dict(cfg)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wins = windows(src.timestamps_ns, cfg.fps, cfg.frames, cfg.stride)
    if len(wins) == 1 and len(wins[0].frames) < cfg.frames:
        log.warning("the input spans %d frames at %g fps, fewer than the %d of a clip: one short clip (flagged)",
                    len(wins[0].frames), cfg.fps, cfg.frames)
    fit = Fit(src.size, cfg.clip_size(src.size), cfg.resize)
    lost = 1 - min(1.0, (fit.dst[0] * fit.dst[1]) / (fit.resized[0] * fit.resized[1]))
    log.info("condition: %dx%d frames -> %dx%d clips (%s; %s%s)", *src.size, *fit.dst,
             _orientation(cfg, src.size), fit.policy,
             f", {lost:.0%} of each frame cropped away" if fit.policy == "crop" and lost > 0.005 else "")
    entries: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    counts: dict[str, int] = {}
    for k, win in enumerate(progress(wins, "condition clips", total=len(wins))):
        name = f"clip_{k:03d}"
        path = out / f"{name}.npz"
        cfg_params = as_dict(cfg)
        if resume and _clip_params_match(path, cfg_params):
            clip = ConditionClip.read(path)
            log.info("%s: written before with the same parameters; kept", name)
        else:
            made = make_clip(src, win, cfg, counts=counts)
            if made is None:
                skipped.append({"name": name, "reason": "no hand or object point",
                                "scan_frames": [int(win.frames[0]), int(win.frames[-1])],
                                "clip_frames": len(win.frames)})
                log.warning("%s (source frames %d..%d): no hand or object point in any frame; no clip written",
                            name, win.frames[0], win.frames[-1])
                continue
            clip, info = made
            write_clip(src, clip, info["fit"], out, name, cfg.maps)
        entries.append({"name": name, "file": f"{name}.npz", "scan_frames": list(clip.provenance["source_frames"]),
                        "frames": clip.num_frames, "n_real_min": int(clip.n_real.min()),
                        "n_real_median": int(np.median(clip.n_real)), "flags": clip.flags})
    if not entries:
        raise InputError(f"no condition clip can be made: {_why_no_clip(src, counts)}")
    skipped += _tail(src.timestamps_ns, wins, cfg)
    for s in skipped:
        if s["reason"] != "no hand or object point":
            log.warning("scan frames %d..%d (%d clip frames, %.2f s, %s) fill no %d-frame clip; they are in no clip "
                        "(index.json lists them); --stride or --clip-frames change the windows",
                        *s["scan_frames"], s["clip_frames"], s["seconds"], s["reason"], cfg.frames)
    hio.atomic_write_json(out / INDEX_FILE, {"format": INDEX_FORMAT, "schema_version": INDEX_VERSION,
                                             "params": as_dict(cfg), "clips": entries, "skipped": skipped})
    return entries


def _tail(timestamps_ns: np.ndarray, wins: list[Window], cfg: ConditionConfig) -> list[dict[str, Any]]:
    """Index ``skipped`` entries for the source frames whose time no window spans: the tail after the last
    whole window (``reason`` "tail") and gaps between windows when the stride exceeds the clip length."""
    ts = np.asarray(timestamps_ns, dtype=np.int64)
    if not wins or len(wins[-1].frames) < cfg.frames:
        return []  # a source shorter than one clip: its one short clip holds every frame
    half = 0.5e9 / cfg.fps
    covered = np.zeros(len(ts), bool)
    for w in wins:
        covered |= (ts >= w.timestamps_ns[0] - half) & (ts <= w.timestamps_ns[-1] + half)
    out = []
    idx = np.nonzero(~covered)[0]
    for run in np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1) if len(idx) else []:
        a, b = int(run[0]), int(run[-1])
        seconds = float(ts[b] - ts[a]) / 1e9 + 1 / cfg.fps
        period = 2 * half  # the clip grid (from the first timestamp, as windows() lays it) in that span
        k_lo = int(np.ceil((ts[a] - half - ts[0]) / period - 1e-9))
        k_hi = min(int(np.floor((ts[b] + half - ts[0]) / period + 1e-9)),
                   int(np.floor((ts[-1] - ts[0]) / period + 1e-6)))
        out.append({"name": None, "reason": "tail" if ts[a] > wins[-1].timestamps_ns[-1] else "between windows",
                    "scan_frames": [a, b], "clip_frames": max(1, k_hi - k_lo + 1), "seconds": round(seconds, 3)})
    return out


def _why_no_clip(src: FrameSource, counts: dict[str, int]) -> str:
    """Why no window holds a hand or object point, from what the stages actually produced (with numbers)."""
    n, lab = counts.get("points", 0), counts.get("labelled", 0)
    if lab > 0:
        return (f"all {lab:,} hand/object points have confidence below the cutoff; lower --min-confidence or "
                "use --confidence-mode percentile")
    diagnose = getattr(src, "diagnose", None)
    found = diagnose() if diagnose is not None else None
    if found:
        return found
    if diagnose is not None:  # poses, masks and confident depth on them are there, yet no labelled point
        return (f"the scan's masks hold hand/object pixels with confident depth, but none of its {n:,} points is "
                "labelled a hand or object: its points do not follow its masks (an edited or mixed scan "
                "folder?); rerun with --overwrite")
    if n == 0:
        return ("the source holds no points at all (see the depth and points stages in manifest.json: a depth "
                "source whose confidence is below the points stage's cutoff keeps none)")
    return (f"none of the source's {n:,} points lies inside a hand or object mask: the masks are empty "
            "everywhere; check the mask stage (hoicap masks --preview) or give prompts (--object)")


def build_clips(scan_root: str | Path, cfg: ConditionConfig | dict[str, Any] | None = None,
                overwrite: bool = False, wait: bool = False) -> list[Path]:
    """The condition stage on a scan folder: writes ``SCAN/conditions/`` and the manifest's ``condition`` record.

    Skipped when it finished before with the same configuration and points (the points stage's fingerprint),
    unless ``overwrite``. The clips are built in ``SCAN/.conditions.partial`` and swapped in whole, so a failed
    rebuild leaves the earlier clips; a killed one resumes there. One writer per scan (``wait``: wait for the
    other). Returns the clip paths.
    """
    from hoicap.outdir import OutputLock, check_output

    root = check_output(scan_root, "scan")
    if not (root / "manifest.json").is_file():
        from hoicap.errors import NotFoundError

        raise NotFoundError(root / "manifest.json", "scan manifest", "is this a scan folder?")
    with OutputLock(root, wait=wait):
        return _build_clips(root, cfg if isinstance(cfg, ConditionConfig) else ConditionConfig.from_dict(cfg),
                            overwrite)


def _build_clips(root: Path, cfg: ConditionConfig, overwrite: bool) -> list[Path]:
    from hoicap.formats.scan import Scan, ScanWriter

    w = ScanWriter.open(root)
    out = root / "conditions"
    partial = root / f".{out.name}.partial"
    config = as_dict(cfg)
    fp = w.fingerprint(config, "points")
    if not overwrite and w.stage_current(STAGE, config, fingerprint=fp) and (out / INDEX_FILE).is_file():
        log.info("condition: done before with the same configuration, points and hoicap version; skipped")
        index = hio.read_json(out / INDEX_FILE)
        return [out / e["file"] for e in index["clips"]]
    if "points" not in w.doc.stages or w.doc.stages["points"].status != "done":
        raise InputError(f"{root}: the points stage has not finished; run `hoicap reconstruct` (or `hoicap scan`) "
                         "first")
    scan = Scan.read(root)
    src = ScanFrames(scan)
    resume = not overwrite and w.stage_current(STAGE, config, finished=False, fingerprint=fp)
    if not resume and partial.is_dir():
        shutil.rmtree(partial)  # clips of another configuration or other points (or --overwrite): redone
    w.start_stage(STAGE, config, {"scan": str(root.resolve()), "session": str(src.session.root)}, fingerprint=fp)
    t0 = time.perf_counter()
    try:
        entries = write_clips(src, partial, cfg, resume=resume)  # a killed run resumes its clips
    except Exception as e:  # an error (not a kill, which resumes in partial): the earlier clips stay as they were
        shutil.rmtree(partial, ignore_errors=True)
        w.finish_stage(STAGE, {"error": f"{type(e).__name__}: {e}" if not isinstance(e, InputError) else str(e),
                               "kept": "the clips of the earlier run" if out.is_dir() else "none"}, failed=True)
        raise
    hio.replace_directory(partial, out)
    for e in entries:
        for t in e["flags"].get("empty_frames", []):
            w.flag(e["scan_frames"][t], f"condition: {e['name']} frame {t} has no hand or object point")
    index = hio.read_json(out / INDEX_FILE)
    w.finish_stage(STAGE, {"clips": len(entries), "clip_names": [e["name"] for e in entries],
                           "skipped": index.get("skipped", []),
                           "seconds": round(time.perf_counter() - t0, 3),
                           "flagged_clips": {e["name"]: e["flags"] for e in entries if e["flags"]}})
    return [out / e["file"] for e in entries]


def gt_clips(session: Any, out: str | Path, cfg: ConditionConfig | dict[str, Any] | None = None,
             camera: str | None = None, visible_only: bool = True) -> list[Path]:
    """Condition clips from a synthetic session's ground truth, written into ``out`` like :func:`build_clips`.

    The same sampler, windows and resize as the scan path; points are the GT surface samples a camera sees
    (``visible_only``), confidence 1. For training data and as references in measurements.
    """
    import hoicap

    s = hoicap.load(session) if isinstance(session, str | Path) else session
    src = GroundTruthFrames(s, camera, visible_only=visible_only)
    entries = write_clips(src, out, cfg)
    return [Path(out) / e["file"] for e in entries]


def config_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(ConditionConfig)]
