"""The reconstruct stage: ``run(input, out, config) -> Path`` writes a Scan (poses, depth, masks, points).

Sub-stages recorded in the manifest, each skipped when it finished before with the same configuration
(unless ``overwrite``): ``frames`` -> ``masks`` (only with ``--masks gt`` or a folder) -> ``poses`` ->
``depth`` -> ``points``. A changed configuration reruns that sub-stage and every one after it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.errors import HoicapError, InputError
from hoicap.formats.scan import MANIFEST_FILE, Scan, ScanWriter, clear_scan
from hoicap.formats.session import Session
from hoicap.log import get_logger, progress
from hoicap.outdir import path_identity
from hoicap.reconstruct.config import ReconstructConfig, as_dict, from_dict, replace
from hoicap.reconstruct.frames import resample
from hoicap.reconstruct.inputs import check_session, guess_intrinsics, intrinsics_warning, open_input
from hoicap.reconstruct.labels import FolderLabels, LabelSource, NoLabels, open_labels

log = get_logger("reconstruct")
STAGES = ("frames", "masks", "poses", "depth", "points")


def run(input: str | Path, out: str | Path, config: ReconstructConfig | dict[str, Any] | None = None,
        overwrite: bool = False, *, intrinsics: np.ndarray | None = None, input_fps: float | None = None,
        wait: bool = False) -> Path:
    """Reconstruct ``input`` (session folder, video, image folder, RGB-D folder) into the scan folder ``out``.

    ``intrinsics`` K [3, 3] and ``input_fps`` apply when a bare video / image folder is recorded first into
    ``out/session``. ``out`` must be absent, empty or a scan, outside the input (:mod:`hoicap.outdir`); one
    writer at a time (``wait``: wait for another one to finish). Returns ``out``.
    """
    from hoicap.outdir import writing

    cfg = config if isinstance(config, ReconstructConfig) else from_dict(ReconstructConfig, config)
    with writing(out, "scan", [input], wait=wait, allowed=SCAN_LEFTOVERS) as out:
        return _run(input, out, cfg, overwrite, intrinsics, input_fps)


#: what a scan folder may hold before its manifest exists (a first run killed after recording the session)
SCAN_LEFTOVERS = ("session",)


@dataclass
class _Job:
    """What every sub-stage of one reconstruct run reads: the input, the frames kept, the scan being written."""

    session: Session
    camera: str
    cfg: ReconstructConfig
    sel: list[int]
    w: ScanWriter
    out: Path
    #: the camera's intrinsics guess (None: it has K) and how it was guessed
    K_guess: np.ndarray | None
    K_how: str | None
    labels: LabelSource = field(default_factory=NoLabels)

    @property
    def cam(self) -> Any:
        return self.session.camera(self.camera)


def _run(input: str | Path, out: Path, cfg: ReconstructConfig, overwrite: bool, intrinsics: np.ndarray | None,
         input_fps: float | None) -> Path:
    """frames -> masks -> poses -> depth -> points, each skipped when current (see the module docstring)."""
    job = _open(input, out, cfg, overwrite, intrinsics, input_fps)
    cam, sel, w = job.cam, job.sel, job.w
    ts = job.session.timestamps_ns(job.camera)[sel]
    rerun = _stage(w, "frames", {"frames": as_dict(job.cfg.frames), "camera": job.camera}, overwrite,
                   lambda: ({"session_frames": sel, "fps_out": None if cam.collection else _fps(ts)},
                            {"source_frames": job.session.num_frames(job.camera), "kept": len(sel)}), None)
    # the stages after the labels read them: their fingerprints follow the masks' (the scan's or this one's)
    upstream = ["frames"]
    rerun = _masks(job, rerun)
    if not isinstance(job.labels, NoLabels):
        upstream.append("masks")
    rerun, pose_src = _poses(job, rerun, upstream)
    _depth_and_points(job, rerun, pose_src)
    return out


def _open(input: str | Path, out: Path, cfg: ReconstructConfig, overwrite: bool, intrinsics: np.ndarray | None,
          input_fps: float | None) -> _Job:
    """Open (or record) the input, check it, choose the frames and open the scan writer."""
    out.mkdir(parents=True, exist_ok=True)
    session, input_rec = open_input(input, out, K=intrinsics, fps=input_fps, overwrite=overwrite)
    camera = cfg.camera or session.camera_names[0]
    cam = session.camera(camera)
    # one RGB camera without K: a guess (the file's focal length, else a default field of view), refined by SfM
    # where the camera moves; everything else needs K
    mono = not cam.has_depth and "poses" not in cam.streams and len(session.cameras) == 1
    sfm_calib = cam.K is None and cfg.poses.source in ("auto", "sfm", "rig") and mono
    check_session(session, camera, sfm_can_calibrate=sfm_calib)
    from hoicap.reconstruct.choose import mixed_sizes_depth

    mixed_sizes_depth(cfg, session, camera)  # refuse depth for photos of several sizes before SfM runs
    K_guess, K_how = (guess_intrinsics(session, camera) if cam.K is None and not session.mixed_sizes(camera)
                      else (None, None))
    if sfm_calib:
        if K_how is not None:
            log.warning("%s", intrinsics_warning(camera, K_how, cfg.poses.source != "rig"))
        cfg = replace(cfg, **{"poses.sfm.intrinsics": "shared"})
    sel = resample(session.timestamps_ns(camera), cfg.frames.fps, cfg.frames.max_frames)
    names = [f"{i:06d}" for i in sel]
    ts = session.timestamps_ns(camera)[sel]
    check_frames(session, camera, sel)
    w = _open_writer(out, names, ts, cam, input_rec, overwrite, K_guess)
    return _Job(session, camera, cfg, sel, w, out, K_guess, K_how)


def _masks(job: _Job, rerun: bool) -> bool:
    """The label source (``job.labels``); given masks (a folder, ``gt``) are copied into the scan."""
    session, camera, sel, w, out = job.session, job.camera, job.sel, job.w, job.out
    cam = job.cam
    labels = job.labels = _labels(job.cfg, session, camera, sel, w.doc.frame_names, (cam.width, cam.height), w)
    if isinstance(labels, NoLabels) or (isinstance(labels, FolderLabels) and labels.root == out / "masks"):
        return rerun

    def masks() -> tuple[dict, dict]:
        w.set_label_names(labels.label_names)
        n = 0
        for k in range(len(sel)):
            m = labels.labels_for_frame(k)
            if m is not None:
                w.write_mask(k, m)
                n += 1
        return dict(labels.description), {"frames_with_masks": n}
    folder = isinstance(labels, FolderLabels)
    return _stage(w, "masks", {"masks": job.cfg.masks}, rerun, masks, ["frames"],
                  path_identity(labels.root) if folder else None, ("masks",))


def _poses(job: _Job, rerun: bool, upstream: list[str]) -> tuple[bool, str]:
    """The poses sub-stage; returns (whether later stages rerun, the pose source used)."""
    from hoicap.reconstruct.choose import choose_poses, needs_camera_motion
    from hoicap.reconstruct.poses.motion import MotionConfig

    cfg, session, camera, sel, w, out, labels = job.cfg, job.session, job.camera, job.sel, job.w, job.out, job.labels
    cam, K_how = job.cam, job.K_how
    by_motion = needs_camera_motion(cfg, session, camera)
    if by_motion:  # decided inside the stage (a resumed scan does not measure it again)
        pose_src, pose_why = "auto", "one RGB camera: static or moving, from the frames"
        pose_config = {"source": "auto", "requested": "auto", "motion": as_dict(MotionConfig()),
                       **_pose_cfg(cfg, "sfm")}
    else:
        pose_src, pose_why = choose_poses(cfg, session, camera)
        pose_config = {"source": pose_src, "requested": cfg.poses.source, **_pose_cfg(cfg, pose_src)}
    K0 = cam.intrinsics if cam.K is not None else job.K_guess

    def poses() -> tuple[dict, dict]:
        src, why, res, extra = pose_src, pose_why, None, {}
        if K_how is not None:
            extra["intrinsics"] = K_how
        if by_motion:
            src, why, res, more = _poses_by_motion(cfg, session, camera, sel, out, labels, K0)
            extra.update(more)
        else:
            res = _run_poses(src, cfg, session, camera, sel, out, labels)
            if src == "rig" and K0 is not None and res.K is None:
                res.K = K0
        w.set_poses(res.cam_from_world)
        w.doc.K = np.asarray(res.K, dtype=np.float64).tolist()
        posed = int(np.isfinite(res.cam_from_world[:, 0, 0]).sum())
        for k in np.flatnonzero(~np.isfinite(res.cam_from_world[:, 0, 0])):
            w.flag(int(k), f"not posed by {src}")
        from hoicap.reconstruct.poses.motion import MOVING_FLAG

        for k in res.info.get("moving_frames", []):
            w.flag(int(k), MOVING_FLAG)
        return {"source": src, "why": why}, {**res.info, **extra, "posed_frames": posed, "frames": len(sel)}
    rerun = _stage(w, "poses", pose_config, rerun, poses, upstream)
    return rerun, w.doc.stages["poses"].inputs.get("source", pose_src)  # the source used (also when skipped)


def _depth_and_points(job: _Job, rerun: bool, pose_src: str) -> None:
    """The depth sub-stage (source chosen for the poses used), then the points."""
    from hoicap.reconstruct.choose import choose_depth

    cfg, session, camera, sel, w, labels = job.cfg, job.session, job.camera, job.sel, job.w, job.labels
    depth_src, depth_why = choose_depth(cfg, session, camera, pose_src)

    def depth() -> tuple[dict, dict]:
        from hoicap.reconstruct.depth import MEANINGS

        t0, c0 = time.perf_counter(), time.process_time()
        info = _run_depth(depth_src, cfg, session, camera, sel, w, labels)
        dt = time.perf_counter() - t0
        info["seconds_per_frame"] = round(dt / max(len(sel), 1), 4)
        info["cpu_seconds_per_frame"] = round((time.process_time() - c0) / max(len(sel), 1), 4)  # all threads
        meaning = MEANINGS[depth_src]
        if depth_src == "hand-lift" and cfg.depth.objects == "table":
            from hoicap.reconstruct.depth.tabletop import MEANING

            meaning = f"hands: {meaning}; {MEANING}"
        return {"source": depth_src, "why": depth_why, "confidence_meaning": meaning}, info
    rerun = _stage(w, "depth", {"source": depth_src, "requested": cfg.depth.source, **_depth_cfg(cfg, depth_src)},
                   rerun, depth, ["poses"], _depth_inputs(cfg, depth_src), outputs=("depth", "confidence"))

    def points() -> tuple[dict, dict]:
        mode, why = _consistency_mode(cfg, session, camera, depth_src, pose_src)
        t0 = time.perf_counter()
        info = _run_points(cfg, session, camera, sel, w, labels, mode)
        info["seconds_per_frame"] = round((time.perf_counter() - t0) / max(len(sel), 1), 4)
        return {"masks": labels.description, "consistency": mode, "consistency_why": why}, info
    _stage(w, "points", as_dict(cfg.points), rerun, points, ["depth"], outputs=("points",))


# -- helpers ---------------------------------------------------------------------------------------
def _fps(ts: np.ndarray) -> float | None:
    return round((len(ts) - 1) / ((ts[-1] - ts[0]) / 1e9), 4) if len(ts) > 1 and ts[-1] > ts[0] else None


def check_frames(session: Session, camera: str, sel: list[int]) -> None:
    """Refuse black frames and frames whose size differs from the camera's."""
    cam = session.camera(camera)
    black = 0
    for i in sel:
        rgb = session.rgb(camera, i)
        if cam.collection:  # photos keep their own sizes (frames.csv records them)
            w, h = session.frame_size(camera, i)
            if rgb.shape[:2] != (h, w):
                raise InputError(f"{session.root}: photo {i} of camera '{camera}' is {rgb.shape[1]}x{rgb.shape[0]}, "
                                 f"frames.csv says {w}x{h}; record the folder again (--overwrite)")
        elif rgb.shape[:2] != (cam.height, cam.width):
            raise InputError(f"{session.root}: frame {i} of camera '{camera}' is {rgb.shape[1]}x{rgb.shape[0]}, "
                             f"the camera is {cam.width}x{cam.height}; all frames must have one size (resize them)")
        if rgb.max() <= 8:
            black += 1
    if black == len(sel):
        raise InputError(f"{session.root}: every frame of camera '{camera}' is black (max value <= 8); check the "
                         "lens cap, exposure or the video decoding")
    if black:
        log.warning("%d of %d frames are black; they get no points", black, len(sel))


def check_same_frames(out: Path, had: list[str], had_camera: str, names: list[str], camera: str) -> None:
    """Refuse to reuse a scan made of other frames, saying what differs and why it may (a scan's frames are the
    input's frames at ``--fps``/``--max-frames``; a new hoicap version can choose the rate differently)."""
    if had == names and had_camera == camera:
        return
    def _span(n: list[str]) -> str:
        return f"{len(n)} frames ({n[0]}..{n[-1]})" if n else "no frames"
    what = (f"camera '{had_camera}', not '{camera}'" if had_camera != camera else
            f"{_span(had)} where this run takes {_span(names)}")
    raise InputError(f"{out} holds a scan of {what} (another --fps, --max-frames, input or hoicap version "
                     "picks other frames); pass --overwrite to replace it, or choose another output folder")


def _open_writer(out: Path, names: list[str], ts: np.ndarray, cam: Any, input_rec: dict, overwrite: bool,
                 K_guess: np.ndarray | None = None) -> ScanWriter:
    """Reopen the scan in ``out`` (its input record updated: the stages' fingerprints start from it), or start
    a fresh one (``overwrite``, or none there yet; the caller checked that ``out`` may be written) whose K is the
    camera's, else ``K_guess``."""
    from hoicap.reconstruct.inputs import provisional_K

    if (out / MANIFEST_FILE).is_file() and not overwrite:
        w = ScanWriter.open(out)
        check_same_frames(out, w.doc.frame_names, w.doc.camera, names, cam.name)
        if w.doc.input.get("fingerprint") != input_rec.get("fingerprint"):
            log.info("the input differs from the one %s was made from (%s): its stages rerun", out,
                     w.doc.input.get("path", "?"))
        w.doc.input = input_rec
        return w
    clear_scan(out)
    K = cam.intrinsics if cam.K is not None else K_guess if K_guess is not None else provisional_K(cam.width,
                                                                                                    cam.height)
    return ScanWriter.create(out, K=K, image_size=(cam.width, cam.height), frame_names=names,
                             timestamps_ns=ts, input=input_rec, camera=cam.name)


def _stage(w: ScanWriter, name: str, config: dict[str, Any], rerun: bool, fn: Any, upstream: list[str] | None,
           inputs: Any = None, outputs: tuple[str, ...] = ()) -> bool:
    """Run sub-stage ``name`` unless it finished with the same config, hoicap version and fingerprint (the
    ``upstream`` stages' fingerprints, None = the scan's input, and ``inputs``); returns whether later stages
    must rerun. Its per-frame ``outputs`` folders are built aside and swapped in when it finishes."""
    config = _jsonable(config)
    fp = _fingerprint(w, config, upstream, inputs)
    if not rerun and w.stage_current(name, config, fingerprint=fp):
        log.info("%s: done before with the same configuration, inputs and hoicap version; skipped", name)
        return False
    if not rerun and w.stage_current(name, config):
        log.info("%s: its inputs changed since it ran; rerunning it and the stages after it", name)
    log.info("%s: %s", name, config)
    w.start_stage(name, config, fingerprint=fp)
    w.begin_outputs(*outputs)
    try:
        inputs, info = fn()
    except HoicapError as e:
        w.doc.stages[name].info = {"error": str(e)}
        w.finish_stage(name, {"error": str(e)}, failed=True)
        raise
    except Exception as e:
        w.finish_stage(name, {"error": f"{type(e).__name__}: {e}"}, failed=True)
        raise
    w.doc.stages[name].inputs = _jsonable(inputs)
    w.finish_stage(name, _jsonable(info))
    return True


def _fingerprint(w: ScanWriter, config: dict[str, Any], upstream: list[str] | None, inputs: Any) -> str:
    """A stage's fingerprint from several upstream stages (:meth:`ScanWriter.fingerprint` takes one)."""
    if upstream is None or len(upstream) <= 1:
        return w.fingerprint(config, upstream[0] if upstream else None, inputs)
    return w.fingerprint(config, upstream[0], {"inputs": inputs, "also": {
        u: (w.doc.stages[u].fingerprint if u in w.doc.stages else "") for u in upstream[1:]}})


def _jsonable(x: Any) -> Any:
    import json

    return json.loads(json.dumps(x, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _labels(cfg: ReconstructConfig, session: Session, camera: str, sel: list[int], names: list[str],
            size: tuple[int, int], w: ScanWriter) -> LabelSource:
    if cfg.masks in ("", "none") and w.stage_done("masks") and (w.root / "masks").is_dir():
        return FolderLabels(w.root, names, size)  # the mask stage ran on this scan
    return open_labels(cfg.masks, session, camera, sel, names, size)


def _pose_cfg(cfg: ReconstructConfig, src: str) -> dict[str, Any]:
    if src == "sfm":
        return {"sfm": as_dict(cfg.poses.sfm), "frames": as_dict(cfg.frames)}
    if src == "rgbd-odometry":
        return {"odometry": as_dict(cfg.poses.odometry)}
    return {}


def _depth_cfg(cfg: ReconstructConfig, src: str) -> dict[str, Any]:
    if src in ("rig-mvs", "video-mvs"):
        return {"sweep": as_dict(cfg.depth.sweep), "max_size": cfg.depth.max_size,
                **({"hands": _hand_scale_cfg(cfg)} if src == "video-mvs" else {})}
    if src == "learned":
        return {"learned": as_dict(cfg.depth.learned), "fit": as_dict(cfg.depth.fit)}
    if src == "import":
        return {"imported": as_dict(cfg.depth.imported), "fit": as_dict(cfg.depth.fit)}
    if src == "hand-lift":
        return {"objects": cfg.depth.objects, **({"table": as_dict(cfg.depth.table)} if cfg.depth.objects == "table"
                                                 else {})}
    return {}


def _hand_scale_cfg(cfg: ReconstructConfig) -> dict[str, Any]:
    """video-mvs: how the hands get hand-lift's depth in SfM's units (:mod:`hoicap.reconstruct.depth.handscale`)."""
    from hoicap.reconstruct.depth import handscale as hs

    return {"hand_lift": "metric factor", "min_confidence": cfg.depth.fit.hand_min_confidence,
            "min_clues": hs.MIN_CLUES, "window": hs.WINDOW, "still_rms_m": hs.STILL_RMS_M,
            "scale_se_half": hs.SCALE_SE_HALF, "objects": cfg.depth.objects,
            **({"held": {k: getattr(cfg.depth.table, k) for k in ("min_hand_confidence", "touch_fraction", "memory",
                                                                  "memory_move_tol", "memory_tau_frames")}}
               if cfg.depth.objects == "table" else {})}


def _depth_inputs(cfg: ReconstructConfig, src: str) -> Any:
    """What the depth stage reads besides the scan: the imported folder's identity (a changed file reruns it)."""
    return path_identity(Path(cfg.depth.imported.folder)) if src == "import" and cfg.depth.imported.folder else None


def _run_poses(src: str, cfg: ReconstructConfig, session: Session, camera: str, sel: list[int], out: Path,
               labels: LabelSource) -> Any:
    from hoicap.reconstruct import poses as P

    if src == "session":
        return P.session_poses(session, camera, sel)
    if src == "rig":
        return P.rig_poses(session, camera, sel)
    if src == "sfm":
        from hoicap.reconstruct.poses.sfm import sfm_poses

        return sfm_poses(session, camera, sel, out / "sfm", cfg.poses.sfm, cfg.frames, labels)
    if src == "rgbd-odometry":
        from hoicap.reconstruct.poses.odometry import odometry_poses

        return odometry_poses(session, camera, sel, cfg.poses.odometry, labels)
    raise InputError(f"unknown pose source {src!r}")


def _poses_by_motion(cfg: ReconstructConfig, session: Session, camera: str, sel: list[int], out: Path,
                     labels: LabelSource, K: np.ndarray | None) -> tuple[str, str, Any, dict[str, Any]]:
    """One RGB camera, poses 'auto': (source used, why, :class:`PoseResult`, info) from the camera's motion.

    Static -> the static path (world = camera frame). Moving or partly moving -> SfM; when SfM refuses or poses
    fewer than half the frames, the static path for the whole clip (one warning; frames outside the longest
    static segment are posed in their own camera frame and flagged): never an SfM error.
    """
    from hoicap.reconstruct.choose import choose_poses
    from hoicap.reconstruct.poses import PoseRefusal
    from hoicap.reconstruct.poses.motion import MotionConfig, camera_motion, static_poses

    motion = camera_motion(lambda k: session.rgb(camera, sel[k]), len(sel), labels, MotionConfig())
    src, why = choose_poses(cfg, session, camera, motion)
    info: dict[str, Any] = {"camera_motion": motion.as_info()}
    log.info("poses: %s -> %s (%.2f s)", motion.why(), src, motion.evidence.get("seconds", 0.0))
    if src == "static":
        return src, why, static_poses(len(sel), _need_K(K, session, camera), motion), info
    try:
        res = _run_poses("sfm", cfg, session, camera, sel, out, labels)
        posed = int(np.isfinite(res.cam_from_world[:, 0, 0]).sum())
        if posed < 0.5 * len(sel):
            raise PoseRefusal(f"SfM posed {posed} of {len(sel)} frames (< 50%)")
        return src, why, res, info
    except PoseRefusal as e:
        reason = _first_clause(str(e))
    res = static_poses(len(sel), _need_K(K, session, camera), motion, reason)
    seg = motion.longest
    log.warning("the camera moves (%s) but SfM could not pose it (%s): the static path instead, world = the camera "
                "frame; %d of %d frames lie outside the longest static segment (%s) and are posed in their own "
                "camera frame (flagged 'camera moving')", motion.decision, reason, len(res.info["moving_frames"]),
                len(sel), f"scan frames {seg[0]}-{seg[1]}" if seg else "none")
    info["sfm_refused"] = reason
    return "static", f"{why}; SfM could not pose it ({reason}): the static path (world = camera frame)", res, info


def _first_clause(message: str) -> str:
    """The part of ``message`` before its first '; ' outside parentheses (a refusal's cause, without its advice)."""
    depth = 0
    for i, ch in enumerate(message):
        depth += (ch == "(") - (ch == ")")
        if depth == 0 and message.startswith("; ", i):
            return message[:i]
    return message


def _need_K(K: np.ndarray | None, session: Session, camera: str) -> np.ndarray:
    if K is None:  # photos of several sizes have no one K to guess; the static path needs one
        raise InputError(f"camera '{camera}' of {session.root} has no intrinsics and no one image size; pass "
                         "--intrinsics fx,fy,cx,cy (pixels)")
    return K


def _run_depth(src: str, cfg: ReconstructConfig, session: Session, camera: str, sel: list[int], w: ScanWriter,
               labels: LabelSource) -> dict[str, Any]:
    from hoicap.reconstruct.depth.resized import ResizedSession, to_frame_size

    W, H = w.doc.image_size
    # image-based depth on the images resized to depth.max_size (0 = full resolution), brought back to W x H
    view = ResizedSession(session, cfg.depth.max_size)
    small = view.camera(camera)
    info: dict[str, Any] = {}
    placed = False  # hand-lift with objects placed by depth.objects='table'
    if src in ("rig-mvs", "video-mvs"):
        from hoicap.reconstruct.depth.sweep import resolve_method

        info["depth_size"] = [small.width, small.height]
        info["mvs_method"] = resolve_method(cfg.depth.sweep, src).method  # 'auto' resolved: sgbm or fast
    if src == "none":
        it: Any = iter(())
    elif src == "sfm-points":
        from hoicap.reconstruct.depth.sparse import sfm_point_depth

        it = sfm_point_depth(w.root / "sfm" / "model", sel, W, H)
    elif src == "sensor":
        from hoicap.reconstruct.depth import sensor_depth

        it = sensor_depth(session, camera, sel)
    elif src in ("rig-mvs", "video-mvs"):
        it = _mvs_depth(src, cfg, view, camera, sel, w, labels)
    elif src == "hand-lift":
        from hoicap.reconstruct.depth.handlift import hand_lift_depth

        # the mask stage's landmarks when the masks folder has them; hands smoothed over the clip; each hand's depth
        # only on its own mask. ``hand_info["track"]``: the lifted joints [F, 2, 21, 3] and confidences [F, 2]
        hand_info: dict[str, Any] = {}
        it = hand_lift_depth(session, camera, sel, np.asarray(w.doc.K), labels=labels.labels_for_frame,
                             landmarks=getattr(labels, "root", w.root / "masks"), info=hand_info,
                             frame_names=w.doc.frame_names)
        if cfg.depth.objects == "table":  # objects on the clip's table plane / in the hand holding them
            from hoicap.reconstruct.depth.tabletop import place_on_table

            it, placed = place_on_table(it, labels.labels_for_frame, np.asarray(w.doc.K), w.cam_from_world,
                                        cfg.depth.table, info)
    elif src == "import":
        from hoicap.reconstruct.depth.imported import imported_depth

        it = imported_depth(session, camera, sel, cfg.depth, w, labels, info)
    elif src == "learned":
        from hoicap.reconstruct.depth.learned import learned_depth

        it = learned_depth(session, camera, sel, cfg.depth.learned, w, labels=labels, fit_cfg=cfg.depth.fit, info=info)
    else:
        raise InputError(f"unknown depth source {src!r}")
    valid, confs = [], []
    for k, (d, c) in enumerate(progress(it, f"depth ({src}{', objects' if placed else ''})", total=len(sel))):
        d, c = to_frame_size(d, c, W, H)
        if src == "hand-lift":  # the capsule surface is only the hand: never give other labels its depth
            lab = labels.labels_for_frame(k)
            if lab is not None:
                own = np.isin(lab, list(HAND_LABELS)) | ((lab >= FIRST_OBJECT_LABEL) if placed else False)
                d = np.where(own, d, np.nan).astype(np.float32)
        c = np.where(np.isfinite(d), np.clip(c, 0.0, 1.0), 0.0).astype(np.float32)
        w.write_depth(k, d, c)
        valid.append(float(np.isfinite(d).mean()))
        confs.append(float(np.mean(c[np.isfinite(d)])) if np.isfinite(d).any() else 0.0)
    w.save()
    if src == "hand-lift":
        info["hand_lift"] = {k: v for k, v in hand_info.items() if k != "track"}
    if src == "video-mvs":  # the hands from hand-lift, in SfM's units by the clip's metric factor
        from hoicap.reconstruct.depth.handscale import scale_hands

        info["hand_scale"] = scale_hands(session, camera, sel, w, labels, cfg.depth.fit,
                                         cfg.depth.table if cfg.depth.objects == "table" else None)
    return {**info, "valid_fraction_mean": round(float(np.mean(valid)), 4) if valid else 0.0,
            "confidence_mean": round(float(np.mean(confs)), 4) if confs else 0.0}


def _mvs_depth(src: str, cfg: ReconstructConfig, view: Any, camera: str, sel: list[int], w: ScanWriter,
               labels: LabelSource) -> Any:
    """Rig-MVS or video-MVS depth and confidence per frame, at ``view``'s (resized) image size, computed only
    where the points stage keeps points (``depth.sweep.region``)."""
    from hoicap.reconstruct.depth.resized import scale_K
    from hoicap.reconstruct.depth.sweep import mvs_region, rig_mvs, video_mvs

    small = view.camera(camera)
    W, H = w.doc.image_size

    def regions(k: int) -> np.ndarray | None:  # MVS only where the points stage keeps points
        lab = labels.labels_for_frame(k)
        if lab is not None and lab.shape != (small.height, small.width):  # label maps at the depth size
            import cv2

            lab = cv2.resize(lab, (small.width, small.height), interpolation=cv2.INTER_NEAREST)
        return mvs_region(lab, cfg.depth.sweep)
    if src == "rig-mvs":
        return rig_mvs(view, camera, sel, cfg.depth.sweep, regions)
    K_small = scale_K(np.asarray(w.doc.K), small.width / W, small.height / H)
    return video_mvs(view, camera, sel, w.cam_from_world, K_small, cfg.depth.sweep,
                     _sfm_depth_ranges(w.root / "sfm" / "model", w.cam_from_world), regions)


def _sfm_depth_ranges(model: Path, cam_from_world: np.ndarray) -> list[tuple[float, float] | None] | None:
    """Per frame: the depth range (2nd..98th percentile, widened 25 %) of the SfM points in front of it."""
    if not (model / "points3D.bin").is_file():
        return None
    import pycolmap

    rec = pycolmap.Reconstruction(str(model))
    pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    out: list[tuple[float, float] | None] = []
    for T in cam_from_world:
        if not np.isfinite(T).all() or len(pts) < 10:
            out.append(None)
            continue
        z = pts @ T[2, :3] + T[2, 3]
        z = z[z > 0]
        out.append((float(np.quantile(z, 0.02)) * 0.8, float(np.quantile(z, 0.98)) * 1.25) if len(z) >= 10 else None)
    return out


def _consistency_mode(cfg: ReconstructConfig, session: Session, camera: str, depth_src: str, pose_src: str
                      ) -> tuple[str, str]:
    """The points stage's multi-view check ('off', 'views', 'frames') and why."""
    req = cfg.points.consistency
    others = [c for c in session.cameras if c.name != camera and c.has_depth and c.cam_from_rig is not None]
    if req == "views" and not others:
        raise InputError("points.consistency=views needs other calibrated cameras with depth in the session")
    if req != "auto":
        return req, "requested"
    if depth_src == "video-mvs":
        return "frames", "video-mvs: a point must agree with a neighbouring frame's depth (moving parts do not)"
    if depth_src == "sensor" and others and session.camera(camera).cam_from_rig is not None:
        return "views", f"sensor depth on a rig: checked against {len(others)} other camera(s) at the same time"
    return "off", (f"{depth_src}: checked inside the depth source" if depth_src == "rig-mvs"
                   else f"{depth_src}: no other view of the same time, and neighbouring frames of this input do "
                        "not agree for moving hands")


def _other_views(session: Session, camera: str, sel: list[int], cam_from_world: np.ndarray
                 ) -> Any:
    """Per scan frame k: the rig's other depth cameras at the same time as (depth, confidence, cam_from_world, K)."""
    from hoicap.capture.sync import match_frames
    from hoicap.geometry import invert_pose

    ref = session.camera(camera)
    others = [c for c in session.cameras if c.name != camera and c.has_depth and c.cam_from_rig is not None]
    ts = {camera: session.timestamps_ns(camera), **{c.name: session.timestamps_ns(c.name) for c in others}}
    matches = {m[camera]: m for m in match_frames(ts)}

    def views(k: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        m = matches.get(sel[k])
        if m is None:
            return []
        out = []
        for c in others:
            d = session.depth(c.name, m[c.name])
            conf = session.confidence(c.name, m[c.name])
            conf = np.isfinite(d).astype(np.float32) if conf is None else conf
            out.append((d, conf, c.rig_pose @ invert_pose(ref.rig_pose) @ cam_from_world[k], c.intrinsics))
        return out
    return views


def _run_points(cfg: ReconstructConfig, session: Session, camera: str, sel: list[int], w: ScanWriter,
                labels: LabelSource, consistency: str = "off") -> dict[str, Any]:
    from hoicap.reconstruct.depth.handscale import held_frames
    from hoicap.reconstruct.points import consistent_pixels, frame_points

    scan = Scan.read(w.root)
    K = scan.K
    cam = session.camera(camera)
    # the session's own K: undistort the rays; an SfM-estimated/refined K is used as a pinhole
    dist = cam.dist if cam.K is not None and np.allclose(K, cam.intrinsics) else []
    if labels.label_names:
        w.set_label_names({**w.label_names, **labels.label_names})
    rng = np.random.default_rng(cfg.points.seed)
    counts, dropped, rejected = [], 0, 0
    views = _other_views(session, camera, sel, scan.cam_from_world) if consistency == "views" else None
    scaled = scan.stages["depth"].info.get("hand_scale", {}) if "depth" in scan.stages else {}
    lifted_hands = bool(scaled.get("applied"))
    held = held_frames(scaled, len(sel))  # objects placed in a lifted hand move with it, like the hands
    for k, i in enumerate(progress(sel, "points", total=len(sel))):
        T = scan.cam_from_world[k]
        dc = scan.depth(k)
        if not np.isfinite(T).all() or dc is None:
            w.flag(k, "no points: not posed" if dc is not None else "no points: no depth")
            w.write_points(k, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
            counts.append(0)
            continue
        lab = labels.labels_for_frame(k)
        keep = None
        if consistency != "off":
            if views is not None:
                others = views(k)
            else:
                n = cfg.points.consistency_neighbours
                others = [(*dj, scan.cam_from_world[j], K) for j in range(max(0, k - n), min(len(sel), k + n + 1))
                          if j != k and (dj := scan.depth(j)) is not None]
            keep = consistent_pixels(dc[0], dc[1], T, K, others, cfg.points, require_seen=views is None)
            if lifted_hands and lab is not None:  # hand-lift's hands move: checked by the lift, not the frames
                keep |= np.isin(lab, [*HAND_LABELS, *held[k]])
            rejected += int((~keep & (dc[1] >= cfg.points.min_confidence) & np.isfinite(dc[0])).sum())
        cloud, info = frame_points(session.rgb(camera, i), dc[0], dc[1], lab, K, T, cfg.points, dist, keep=keep,
                                   rng=rng)
        dropped += info["outliers_removed"]
        if len(cloud.xyz) == 0:
            w.flag(k, "no points")
        w.write_points(k, cloud.xyz, cloud.colors, cloud.confidence, cloud.labels)
        counts.append(len(cloud.xyz))
    w.save()
    return {"points_per_frame_median": int(np.median(counts)) if counts else 0,
            "points_total": int(np.sum(counts)), "outliers_removed": dropped, "inconsistent_removed": rejected,
            "frames_without_points": int(np.sum(np.asarray(counts) == 0))}
