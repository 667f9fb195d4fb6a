"""``hoicap scan``: input -> session -> masks -> reconstruct (poses, depth, points) -> condition clips -> report.

Every stage records itself in ``SCAN/manifest.json``; a rerun skips what finished with the same configuration,
a killed scan resumes, ``overwrite`` starts afresh. See docs/scan.md.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.condition.build import ConditionConfig, build_clips
from hoicap.config import replace
from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.errors import InputError, NotFoundError
from hoicap.formats.scan import MANIFEST_FILE, Scan, ScanWriter, clear_scan
from hoicap.log import get_logger

log = get_logger("scan")
MASK_TRACKERS = ("auto", "classical", "sam2")


@dataclass(frozen=True)
class ScanOptions:
    """What ``hoicap scan`` chooses beyond the stage configs."""

    #: auto (= classical), classical, sam2, gt (a synthetic session's ground truth: evaluation only), none,
    #: or a folder of <frame>.png label maps from another tool
    masks: str = "auto"
    #: prompts for the mask stage, "name:x0,y0,x1,y1@F" or "name:x,y;x,y@F" (F = scan frame index)
    prompts: tuple[str, ...] = ()
    #: objects: "auto" (the prompts plus automatic discovery), "prompt" (only the prompts), "none" (hands only)
    objects: str = "auto"
    #: hands: "mediapipe" (the hand landmarker), "prompt" (only hands given as prompts), "off"
    hands: str = "mediapipe"
    #: mirrored (selfie) video for MediaPipe's handedness
    mirrored: bool = False
    #: sam2 checkpoint (default: the first sam2*.pt in ~/.cache/hoicap/weights)
    sam2_checkpoint: str | None = None
    report: bool = True

    def __post_init__(self) -> None:
        """Check every option before any work (a bad prompt must not wait for the video to be recorded)."""
        from hoicap.reconstruct.masks.prompts import parse_prompt

        if self.objects not in ("auto", "prompt", "none"):
            raise InputError(f"--objects must be auto, prompt or none, got {self.objects!r}")
        if self.hands not in ("mediapipe", "prompt", "off"):
            raise InputError(f"--hands must be mediapipe, prompt or off, got {self.hands!r}")
        if self.masks not in (*MASK_TRACKERS, "gt", "none") and not Path(self.masks).is_dir():
            raise InputError(f"--masks must be auto, classical, sam2, none, gt or a folder of <frame>.png label "
                             f"maps; {self.masks!r} is none of these (no such folder)")
        if self.prompts and self.masks not in MASK_TRACKERS:
            raise InputError(f"--object prompts need a mask tracker (--masks auto, classical or sam2), not "
                             f"--masks {self.masks}")
        for text in self.prompts:
            p = parse_prompt(text)
            if p.frame < 0:
                raise InputError(f"prompt {text!r}: the frame index @{p.frame} is negative; @F counts scan frames "
                                 "from 0")
            if p.box is not None and (p.box[2] <= p.box[0] or p.box[3] <= p.box[1]):
                raise InputError(f"prompt {text!r}: the box needs x1 > x0 and y1 > y0 (name:x0,y0,x1,y1@F, "
                                 "pixels, top-left then bottom-right)")
            if any(v < 0 for v in (p.box or ()) + tuple(c for pt in p.points for c in pt)):
                raise InputError(f"prompt {text!r}: pixel coordinates must be >= 0")


@dataclass
class ScanSummary:
    """What ``hoicap scan`` prints at the end."""

    root: Path
    frames: int
    posed: int
    #: median number of hand/object points (label > 0) over the frames that have any (None when none has)
    points_per_frame: int | None
    clips: list[Path]
    warnings: list[str]
    seconds: dict[str, float]
    #: frames with any point (background included)
    frames_with_points: int = 0
    #: frames with hand points (labels 1, 2) and with object points (labels >= 3)
    frames_with_hands: int = 0
    frames_with_objects: int = 0
    #: median number of background points (label 0) over the frames with points files (None: none)
    background_per_frame: int | None = None
    #: the pose path the poses stage took and why (its ``inputs["why"]``), when it says
    pose_path: str = ""
    #: the depth source the depth stage used and why (``inputs["source"]``, ``inputs["why"]``)
    depth_path: str = ""

    def lines(self) -> list[str]:
        ppf = "-" if self.points_per_frame is None else f"{self.points_per_frame:,}"
        bg = "" if not self.background_per_frame else f" (background, not in clips: {self.background_per_frame:,})"
        out = [f"scan: {self.root}",
               f"  frames {self.frames}, posed {self.posed}, with points {self.frames_with_points}, with hand points "
               f"{self.frames_with_hands}, with object points {self.frames_with_objects}",
               f"  median hand/object points per frame with points {ppf}{bg}"]
        if self.pose_path:
            out.append(f"  poses: {self.pose_path}")
        if self.depth_path:
            out.append(f"  depth: {self.depth_path}")
        out += [f"  condition clips {len(self.clips)}: " + (", ".join(p.name for p in self.clips) or "none"),
                "  seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in self.seconds.items())]
        if (self.root / "report.html").is_file():
            out.append(f"  report: {self.root / 'report.html'}")
        out += [f"  warning: {w}" for w in self.warnings]
        return out


def default_output(input: str | Path) -> Path:
    """``./<input name>_scan`` in the working directory."""
    p = Path(input)
    return Path.cwd() / f"{(p.stem if p.is_file() else p.name) or 'input'}_scan"


def _mask_config(opts: ScanOptions, backend: str) -> dict[str, Any]:
    options: dict[str, Any] = {}
    if backend == "sam2" and opts.sam2_checkpoint:
        options["checkpoint"] = opts.sam2_checkpoint
    return {"backend": backend, "options": options, "hands": {"detector": opts.hands, "mirrored": opts.mirrored},
            "objects": {"mode": "both" if opts.objects == "auto" else "prompt"}}


def run_scan(input: str | Path, out: str | Path | None = None, *, reconstruct: dict[str, Any] | None = None,
             condition: ConditionConfig | dict[str, Any] | None = None, options: ScanOptions | None = None,
             intrinsics: np.ndarray | None = None, input_fps: float | None = None, overwrite: bool = False,
             wait: bool = False) -> ScanSummary:
    """Scan ``input`` (video, image folder, RGB-D folder, session) into ``out`` (default ``./<name>_scan``).

    ``reconstruct``: dotted overrides of :class:`hoicap.reconstruct.config.ReconstructConfig`
    (``{"depth.source": "sensor", ...}``); ``condition``: the condition stage's config. ``out`` must be absent,
    empty or a scan, outside the input (:mod:`hoicap.outdir`); one writer at a time (``wait``: wait for the other).
    """
    from hoicap.outdir import writing
    from hoicap.reconstruct.config import ReconstructConfig
    from hoicap.reconstruct.pipeline import SCAN_LEFTOVERS

    opts = options or ScanOptions()
    ccfg = condition if isinstance(condition, ConditionConfig) else ConditionConfig.from_dict(condition)
    rcfg = replace(ReconstructConfig(), **(reconstruct or {}))
    out = Path(out) if out is not None else default_output(input)
    if not Path(input).exists():
        raise NotFoundError(Path(input), "input", "give a video, an image folder, an RGB-D folder or a session")
    with writing(out, "scan", [input], wait=wait, allowed=SCAN_LEFTOVERS) as out:
        return _run(input, out, rcfg, ccfg, opts, intrinsics, input_fps, overwrite)


def _run(input: str | Path, out: Path, rcfg: Any, ccfg: ConditionConfig, opts: ScanOptions,
         intrinsics: np.ndarray | None, input_fps: float | None, overwrite: bool) -> ScanSummary:
    if overwrite:
        clear_scan(out)
    seconds: dict[str, float] = {}
    try:
        clips = _stages(input, out, rcfg, ccfg, opts, intrinsics, input_fps, overwrite, seconds)
    except Exception as e:
        if opts.report and (out / MANIFEST_FILE).is_file():
            _failed_report(out, e)
        raise
    if opts.report:
        t = time.perf_counter()
        from hoicap.condition.report import write_report

        write_report(out)
        seconds["report"] = time.perf_counter() - t
    return summarise(out, clips, seconds)


def _failed_report(out: Path, error: BaseException) -> None:
    """report.html of a scan that failed: what finished, and the failed stage with its error."""
    from hoicap.condition.report import write_report

    try:
        write_report(out)
    except Exception as e:  # noqa: BLE001 - the scan's own error is what the user must see
        log.warning("report.html of the failed scan could not be written: %s", e)
    else:
        log.info("the scan failed (%s); what finished is in %s", str(error).splitlines()[0] if str(error) else
                 type(error).__name__, out / "report.html")


def _stages(input: str | Path, out: Path, rcfg: Any, ccfg: ConditionConfig, opts: ScanOptions,
            intrinsics: np.ndarray | None, input_fps: float | None, overwrite: bool, seconds: dict[str, float]
            ) -> list[Path]:
    """input -> masks -> reconstruct -> condition; returns the clips."""
    from hoicap.reconstruct.frames import resample
    from hoicap.reconstruct.inputs import check_session, open_input, provisional_K
    from hoicap.reconstruct.pipeline import check_frames
    from hoicap.reconstruct.pipeline import run as reconstruct_run

    t = time.perf_counter()
    log.info("[1/4] input: %s", input)
    # a bare input is re-recorded when it (or --intrinsics) differs from what SCAN/session was recorded from;
    # every stage's fingerprint starts from the input's, so they all rerun then
    session, input_rec = open_input(input, out, K=intrinsics, fps=input_fps, overwrite=overwrite)
    camera = rcfg.camera or session.camera_names[0]
    cam = session.camera(camera)
    if session.mixed_sizes(camera):
        raise InputError(f"{input}: photos of several sizes; condition clips need frames of one size: resize them, "
                         "or run `hoicap reconstruct` on the folder (poses, a camera per photo)")
    seconds["input"] = time.perf_counter() - t
    log.info("input: %s, camera %s, %d frames", input_rec["kind"], camera, session.num_frames(camera))
    rcfg = _scan_fps(rcfg, ccfg, session, camera)

    t = time.perf_counter()
    log.info("[2/4] masks: %s", opts.masks)
    masks_for_reconstruct = opts.masks
    if opts.masks in MASK_TRACKERS:
        backend = "classical" if opts.masks == "auto" else opts.masks
        sel = resample(session.timestamps_ns(camera), rcfg.frames.fps, rcfg.frames.max_frames)
        # refuse what reconstruct would refuse before spending time on masks
        check_session(session, camera, sfm_can_calibrate=cam.K is None and len(session.cameras) == 1)
        check_frames(session, camera, sel)
        names = [f"{i:06d}" for i in sel]
        ts = session.timestamps_ns(camera)[sel]
        w = _writer(out, names, ts, cam, input_rec, provisional_K)
        _masks_stage(w, session, camera, sel, names, _mask_config(opts, backend), list(opts.prompts))
        masks_for_reconstruct = "none"  # reconstruct finds the scan's own masks
    seconds["masks"] = time.perf_counter() - t

    t = time.perf_counter()
    log.info("[3/4] reconstruct: poses %s, depth %s", rcfg.poses.source, rcfg.depth.source)
    reconstruct_run(input, out, replace(rcfg, masks=masks_for_reconstruct), intrinsics=intrinsics,
                    input_fps=input_fps)
    seconds["reconstruct"] = time.perf_counter() - t

    t = time.perf_counter()
    log.info("[4/4] condition: %d frames per clip at %g fps, %dx%d", ccfg.frames, ccfg.fps, ccfg.width, ccfg.height)
    clips = build_clips(out, ccfg)
    seconds["condition"] = time.perf_counter() - t
    return clips


def _scan_fps(rcfg: Any, ccfg: ConditionConfig, session: Any, camera: str) -> Any:
    """Without ``--fps``, a camera faster than the clips (30 fps video, 20 fps clips) is scanned at the clips'
    rate: the clip windows take the frames nearest to the same grid, so the others would be reconstructed for
    nothing (a third of the time of a 30 fps video)."""
    ts = session.timestamps_ns(camera)
    if rcfg.frames.fps is not None or session.camera(camera).collection or len(ts) < 2 or ts[-1] <= ts[0]:
        return rcfg
    src_fps = (len(ts) - 1) / ((ts[-1] - ts[0]) / 1e9)
    if src_fps <= 1.1 * ccfg.fps:
        return rcfg
    log.info("frames: the input's %.3g fps scanned at the clips' %g fps (the clips use no other frames; --fps %.3g "
             "scans every frame)", src_fps, ccfg.fps, src_fps)
    return replace(rcfg, **{"frames.fps": float(ccfg.fps)})


def _writer(out: Path, names: list[str], ts: np.ndarray, cam: Any, input_rec: dict, provisional_K: Any
            ) -> ScanWriter:
    if (out / MANIFEST_FILE).is_file():
        w = ScanWriter.open(out)
        if w.doc.frame_names != names or w.doc.camera != cam.name:
            raise InputError(f"{out} holds a scan of other frames (or another camera); pass --overwrite to "
                             "replace it, or choose another output folder")
        w.doc.input = input_rec  # the stages' fingerprints start from the input's
        return w
    K = cam.intrinsics if cam.K is not None else provisional_K(cam.width, cam.height)
    return ScanWriter.create(out, K=K, image_size=(cam.width, cam.height), frame_names=names, timestamps_ns=ts,
                             input=input_rec, camera=cam.name)


def _masks_stage(w: ScanWriter, session: Any, camera: str, sel: list[int], names: list[str],
                 config: dict[str, Any], prompts: Sequence[str]) -> None:
    """Track masks on the scan's frames; write label maps, landmarks and quality into SCAN/masks/."""
    from hoicap.reconstruct.masks.api import track_clip
    from hoicap.reconstruct.masks.backends.base import Clip
    from hoicap.reconstruct.masks.config import MaskConfig, to_dict

    cfg = MaskConfig.from_dict(config)
    fp = w.fingerprint(to_dict(cfg), None, {"prompts": list(prompts), "frames": list(names)})
    if w.stage_current("masks", to_dict(cfg), fingerprint=fp) and (w.root / "masks").is_dir():
        log.info("masks: done before with the same configuration, input, prompts and hoicap version; skipped")
        return
    cam = session.camera(camera)
    depth = (lambda k: session.depth(camera, sel[k])) if cam.has_depth else None
    clip = Clip(lambda k: session.rgb(camera, sel[k]), len(sel), cam.width, cam.height, depth, cam.intrinsics,
                f"{session.root}:{camera}")
    w.start_stage("masks", to_dict(cfg), {"prompts_given": list(prompts)}, fingerprint=fp)  # time incl. tracking
    try:
        track = track_clip(clip, cfg, prompts)
    except Exception as e:
        w.finish_stage("masks", {"error": str(e)}, failed=True)
        raise
    track.frame_names = list(names)
    track.info.setdefault("inputs", {})["prompts_given"] = list(prompts)
    # SCAN/masks/ doubles as a `hoicap masks` folder: label maps, landmarks.npz (the skeleton maps) and quality;
    # built aside, it replaces the old one when the stage finishes
    w.begin_outputs("masks")
    track.save(w.folder("masks"))
    track.write_to_scan(w)


def summarise(root: Path, clips: list[Path], seconds: dict[str, float]) -> ScanSummary:
    """The summary of a finished scan: frames, poses, hand/object points per frame (not the background's)."""
    scan = Scan.read(root)
    posed = int(np.isfinite(scan.cam_from_world[:, 0, 0]).sum())
    counts, background = [], []
    hands = objects = with_points = 0
    for i, n in enumerate(scan.frame_names):
        if (root / "points" / f"{n}.npz").is_file():
            lab = scan.points(i).labels
            k = int((lab > 0).sum())
            with_points += bool(len(lab))
            background.append(int((lab == 0).sum()))
            hands += bool(np.isin(lab, list(HAND_LABELS)).any())
            objects += bool((lab >= FIRST_OBJECT_LABEL).any())
            if k:
                counts.append(k)
    warnings = []
    if posed < len(scan):
        warnings.append(f"{len(scan) - posed} of {len(scan)} frames have no camera pose")
    if scan.doc.flags:
        warnings.append(f"{len(scan.doc.flags)} frames flagged (see manifest.json 'flags')")
    rec = scan.stages.get("condition")
    for name, flags in (rec.info.get("flagged_clips", {}) if rec else {}).items():
        warnings.append(f"{name}: {', '.join(sorted(flags))}")
    for s in (rec.info.get("skipped", []) if rec else []):
        if isinstance(s, dict) and s.get("scan_frames"):
            warnings.append(f"not in any clip: scan frames {s['scan_frames'][0]}..{s['scan_frames'][1]} "
                            f"({s.get('reason', '?')})")
    if len(counts) < len(scan):
        warnings.append(f"{len(scan) - len(counts)} of {len(scan)} frames have no hand or object point")
    return ScanSummary(root, len(scan), posed, int(np.median(counts)) if counts else None, clips, warnings,
                       {k: round(v, 2) for k, v in seconds.items()}, with_points, hands, objects,
                       int(np.median(background)) if background else None, _pose_path(scan),
                       _depth_path(scan))


def _depth_path(scan: Scan) -> str:
    """One line on the depth source: which, and why (e.g. the learned model's weights auto found)."""
    rec = scan.stages.get("depth")
    if rec is None or not rec.inputs.get("source"):
        return ""
    return f"{rec.inputs['source']} ({rec.inputs.get('why', '')})"


def _pose_path(scan: Scan) -> str:
    """One line on the pose path: the poses stage's source and its ``why`` (and the camera-motion decision)."""
    rec = scan.stages.get("poses")
    if rec is None:
        return ""
    source = rec.inputs.get("source") or rec.config.get("source", "")
    why = rec.inputs.get("why", "")
    motion = rec.info.get("camera_motion")
    decision = motion.get("decision") if isinstance(motion, dict) else None
    text = str(source) + (f", camera motion: {decision}" if decision else "")
    return text + (f" ({why})" if why else "")


def reconstruct_overrides(**kw: Any) -> dict[str, Any]:
    """CLI values -> dotted ReconstructConfig overrides (None = keep the default)."""
    keys = {"depth": "depth.source", "poses": "poses.source", "fps": "frames.fps", "max_frames": "frames.max_frames",
            "camera": "camera", "min_confidence": "points.min_confidence", "max_points": "points.max_points",
            "device": "depth.sweep.device", "depth_size": "depth.max_size", "depth_from": "depth.imported.folder",
            "depth_kind": "depth.imported.kind", "offline": "depth.learned.offline"}
    return {keys[k]: v for k, v in kw.items() if v is not None}


