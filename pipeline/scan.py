"""The scan pipeline: input -> session -> masks -> reconstruct (poses, depth, points) -> condition clips -> report.

:func:`run_scan` is what ``hoicap scan`` runs (it raises); :func:`scan_item` runs one input of a batch and
returns its summary, the seconds each stage took and its error as one line instead of raising.
Every stage records itself in ``SCAN/manifest.json``; a rerun skips what finished with the same configuration,
a killed scan resumes, ``overwrite`` starts afresh. See docs/scan.md.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.condition.build import build_clips
from hoicap.condition.config import ConditionConfig
from hoicap.config import replace
from hoicap.errors import InputError, NotFoundError, one_line
from hoicap.formats.scan import MANIFEST_FILE, ScanWriter, clear_scan
from hoicap.log import get_logger
from hoicap.pipeline.options import MASK_TRACKERS, ScanOptions
from hoicap.pipeline.summary import ScanSummary, summarise

log = get_logger("scan")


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
             wait: bool = False, seconds: dict[str, float] | None = None) -> ScanSummary:
    """Scan ``input`` (video, image folder, RGB-D folder, session) into ``out`` (default ``./<name>_scan``).

    ``reconstruct``: dotted overrides of :class:`hoicap.reconstruct.config.ReconstructConfig`
    (``{"depth.source": "sensor", ...}``); ``condition``: the condition stage's config. ``out`` must be absent,
    empty or a scan, outside the input (:mod:`hoicap.outdir`); one writer at a time (``wait``: wait for the other).
    ``seconds``, when given, receives each stage's wall time as it finishes (also those before a failure).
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
        return _run(input, out, rcfg, ccfg, opts, intrinsics, input_fps, overwrite, {} if seconds is None
                    else seconds)


@dataclass
class ItemResult:
    """One input scanned by :func:`scan_item`: its summary, or the error that stopped it (one line)."""

    input: str
    out: Path
    #: None when the scan failed
    summary: ScanSummary | None = None
    #: the error as ``hoicap`` prints it (one line, cause and fix); "" when the scan finished
    error: str = ""
    #: wall time of each stage that finished (input, masks, reconstruct, condition, report), seconds
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.summary is not None


def scan_item(input: str | Path, out: str | Path | None = None, **kwargs: Any) -> ItemResult:
    """:func:`run_scan` for a batch runner: never raises for a bad input or a failed stage (interrupts do).

    ``kwargs`` are :func:`run_scan`'s. The scan folder keeps what finished, so a rerun resumes the item.
    """
    out = Path(out) if out is not None else default_output(input)
    seconds: dict[str, float] = {}
    try:
        summary = run_scan(input, out, seconds=seconds, **kwargs)
    except Exception as e:  # noqa: BLE001 - one item's failure is its result, the batch goes on
        log.error("scan of %s failed", input, exc_info=True)  # the traceback, in the item's log
        return ItemResult(str(input), out, None, one_line(e), {k: round(v, 2) for k, v in seconds.items()})
    return ItemResult(str(input), out, summary, "", dict(summary.seconds))


def _run(input: str | Path, out: Path, rcfg: Any, ccfg: ConditionConfig, opts: ScanOptions,
         intrinsics: np.ndarray | None, input_fps: float | None, overwrite: bool, seconds: dict[str, float]
         ) -> ScanSummary:
    if overwrite:
        clear_scan(out)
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
    from hoicap.reconstruct.pipeline import check_same_frames

    if (out / MANIFEST_FILE).is_file():
        w = ScanWriter.open(out)
        check_same_frames(out, w.doc.frame_names, w.doc.camera, names, cam.name)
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
