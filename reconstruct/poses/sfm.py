"""SfM with pycolmap: masked SIFT on keyframes, sequential / exhaustive matching, incremental mapping + BA.

Only SIFT is used: pycolmap's learned features (ALIKED, LightGlue, ...) abort the process without ONNX support.
Frames that are not keyframes are registered afterwards by PnP against the model's 3D points (OpenCV SIFT
matches to the nearest registered keyframe). pycolmap's log goes to ``SCAN/sfm/colmap.log``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from hoicap import io as hio
from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.log import get_logger, progress, watch
from hoicap.reconstruct.config import FramesConfig, SfmConfig
from hoicap.reconstruct.frames import select_keyframes
from hoicap.reconstruct.labels import LabelSource, NoLabels
from hoicap.reconstruct.poses import PoseRefusal, PoseResult

log = get_logger("reconstruct")

FEW = ("more overlap between frames (a higher --fps or slower motion), more texture, or known intrinsics "
       "help; ")
ALTERNATIVES = ("a static camera gives SfM no parallax: use --poses rig for a calibrated static camera "
                "(world = camera frame) with --depth hand-lift / sensor, a second calibrated camera (rig-mvs), "
                "or move the camera around the scene")


def _log_count(log: Path, pattern: str) -> Callable[[], int]:
    """A counter of the lines matching ``pattern`` that pycolmap writes to ``log`` from now on (progress). The log,
    never the database: a reader there makes pycolmap's writer fail with "database is locked" and abort."""
    import re

    start = log.stat().st_size if log.is_file() else 0
    rx = re.compile(pattern)

    def count() -> int:
        with open(log, "rb") as f:
            f.seek(start)
            return sum(1 for line in f.read().decode(errors="replace").splitlines() if rx.search(line))
    return count


#: pycolmap's log lines per block of pairs (exhaustive, imported pairs) and per image (sequential, vocabulary tree)
BLOCK_LINE = r"Processing block \["
IMAGE_LINE = r"Processing image \["


def _hint(collection: bool, matching: str) -> str:
    """What would help an SfM that registered too little, naming the option."""
    if collection:
        return ("photos that overlap more or have more texture help" + (" (every pair was matched)" if matching ==
                "exhaustive" else f"; --matching {matching} was used: --matching exhaustive matches every pair"))
    unordered = ("" if matching != "sequential" else "; an unordered image set needs --matching exhaustive or "
                 "retrieval (an image folder without --input-fps is read as a photo collection)")
    return FEW + ALTERNATIVES + unordered


#: a skin mask covering more of the image than this is taken to be scenery, not hands, and not used
SKIN_MAX_FRACTION = 0.2


@contextlib.contextmanager
def redirect_native_log(path: Path) -> Iterator[TextIO]:
    """Send everything written to the process's stdout/stderr (pycolmap's glog included) into ``path``; yields
    a text stream that still reaches the real stderr (for progress bars).

    glog's INFO level is switched on meanwhile (another library may have set ``GLOG_minloglevel``).
    """
    import pycolmap

    lg = pycolmap.logging
    saved_levels = (lg.minloglevel, lg.logtostderr)
    lg.minloglevel, lg.logtostderr = 0, True
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        terminal = os.fdopen(os.dup(saved[1]), "w")
        try:
            yield terminal
        finally:
            terminal.close()
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            lg.minloglevel, lg.logtostderr = saved_levels


def skin_mask(rgb: np.ndarray) -> np.ndarray:
    """Cheap hand mask: YCrCb skin range (Cr 135..180, Cb 85..135), opened and dilated. bool [H, W]."""
    import cv2

    ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    m = ((ycc[..., 1] >= 135) & (ycc[..., 1] <= 180) & (ycc[..., 2] >= 85) & (ycc[..., 2] <= 135)).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return cv2.dilate(m, np.ones((7, 7), np.uint8)) > 0


def dynamic_mask(rgb: np.ndarray, labels: np.ndarray | None) -> np.ndarray:
    """Pixels to exclude from features: labelled hands/objects (dilated), else the skin mask (when it covers
    at most ``SKIN_MAX_FRACTION`` of the image). bool [H, W]."""
    import cv2

    if labels is not None:
        return cv2.dilate((labels > 0).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    m = skin_mask(rgb)
    # skin-coloured surroundings (wood, a brown table): the guess is not hands; mask nothing
    return m if m.mean() <= SKIN_MAX_FRACTION else np.zeros_like(m)


def _camera_params(K: np.ndarray, dist: list[float], s: float) -> tuple[str, str]:
    fx, fy, cx, cy = K[0, 0] * s, K[1, 1] * s, (K[0, 2] + 0.5) * s - 0.5, (K[1, 2] + 0.5) * s - 0.5
    if dist and np.any(dist):
        d = (list(dist) + [0, 0, 0, 0])[:4]
        return "OPENCV", ",".join(f"{v:.10g}" for v in (fx, fy, cx, cy, *d))
    return "PINHOLE", ",".join(f"{v:.10g}" for v in (fx, fy, cx, cy))


def loop_candidates(db_path: Path, overlap: int, per_image: int, seed: int = 0, words: int = 256
                    ) -> list[tuple[str, str]]:
    """Loop-closure candidates for sequential matching without a vocabulary file: a bag of visual words
    learnt on the clip's own SIFT descriptors (k-means, ``words`` words, TF-IDF, cosine similarity); per
    keyframe the ``per_image`` most similar keyframes more than ``2 * overlap`` keyframes away (sequential
    matching covers the nearer ones; ``overlap=0``: retrieval among unordered photos). Returns image-name pairs
    (each once); geometric verification rejects the wrong ones."""
    import cv2
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        ims = sorted(db.read_all_images(), key=lambda im: im.name)
        desc = [np.asarray(db.read_descriptors(im.image_id).data, np.float32) for im in ims]
    finally:
        db.close()
    n = len(ims)
    if n <= 2 * overlap + 1 or any(len(d) == 0 for d in desc):
        return []
    rng = np.random.default_rng(seed)
    pool = np.concatenate([d[rng.choice(len(d), min(len(d), 400), replace=False)] for d in desc])
    k = min(words, len(pool) // 4)
    cv2.setRNGSeed(seed)
    _, _, centres = cv2.kmeans(pool, k, None, (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 20, 1e-3), 1,
                               cv2.KMEANS_PP_CENTERS)
    c2 = (centres ** 2).sum(1)
    hist = np.zeros((n, k))
    for i, d in enumerate(desc):
        w = np.argmin(c2[None] - 2 * d @ centres.T, axis=1)
        hist[i] = np.bincount(w, minlength=k)
    idf = np.log(n / np.maximum((hist > 0).sum(0), 1))
    v = hist / np.maximum(hist.sum(1, keepdims=True), 1) * idf
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    sim = v @ v.T
    idx = np.arange(n)
    sim[np.abs(idx[:, None] - idx[None]) <= 2 * overlap] = -1
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        for j in np.argsort(-sim[i])[:per_image]:
            if sim[i, j] > 0:
                pairs.add((min(i, int(j)), max(i, int(j))))
    return [(ims[a].name, ims[b].name) for a, b in sorted(pairs)]


def _verified(db_path: Path, pairs: list[tuple[str, str]], min_inliers: int = 15) -> int:
    """How many of the image-name ``pairs`` have a verified two-view geometry with >= ``min_inliers``."""
    import pycolmap

    if not pairs:
        return 0
    db = pycolmap.Database.open(str(db_path))
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
        n_in = dict(zip(pair_ids, inliers, strict=True))
        return sum(n_in.get(pycolmap.image_pair_to_pair_id(ids[a], ids[b]), 0) >= min_inliers for a, b in pairs)
    finally:
        db.close()


@dataclass
class _SfmRun:
    """One SfM of a scan: its inputs, the keyframes chosen and the images written for pycolmap."""

    session: Session
    camera: str
    frames: list[int]
    workdir: Path
    cfg: SfmConfig
    labels: LabelSource
    cam: Any
    #: the camera's intrinsics [3, 3] (None: unknown)
    K: np.ndarray | None
    #: the photos differ in size: a camera per photo
    mixed: bool
    #: indices into ``frames`` of the keyframes, and how they were chosen
    keys: list[int]
    kinfo: dict[str, Any]
    #: per keyframe: its full size (W, H) and the scale of the image SfM matches on (one value unless the photos
    #: differ in size)
    sizes: dict[int, tuple[int, int]] = field(default_factory=dict)
    scale: dict[int, float] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)

    @property
    def s(self) -> float:
        """The first keyframe's matching scale (the shared camera's)."""
        return self.scale[self.keys[0]]

    @property
    def log_path(self) -> Path:
        return self.workdir / "colmap.log"

    @property
    def threads(self) -> int:
        return self.cfg.threads or os.cpu_count() or 2


def sfm_poses(session: Session, camera: str, frames: list[int], workdir: Path, cfg: SfmConfig,
              fcfg: FramesConfig, labels: LabelSource | None = None) -> PoseResult:
    """Poses of the scan's ``frames`` (session indices) by SfM; raises :class:`PoseRefusal` when impossible."""
    run = _keyframes(session, camera, frames, workdir, cfg, fcfg, labels or NoLabels())
    _write_images(run, fcfg)
    rec, matching, loop_info, refit = _reconstruct(run)
    if rec is None:
        raise PoseRefusal(f"SfM registered no model from {len(run.keys)} keyframes (too little texture, overlap or "
                          f"parallax; see {run.log_path}); " + _hint(run.cam.collection, matching))
    rec.write(workdir / "model")
    registered = {im.name: im for im in rec.images.values() if im.has_pose}
    info = _model_info(run, rec, registered, matching, loop_info, refit)
    key_of = {f"{frames[k]:06d}.png": k for k in run.keys}
    K_full, cam_model, s = _scan_K(run, rec, registered, key_of, info)
    T = np.full((len(frames), 4, 4), np.nan)
    for name, im in registered.items():
        M = np.eye(4)
        M[:3] = im.cam_from_world().matrix()
        T[key_of[name]] = M
    _check_parallax(T, key_of, rec, cfg, info)
    if run.cam.has_depth:
        _make_metric(run, rec, registered, key_of, s, T, info)
    info.setdefault("scale", "arbitrary (SfM); align with Sim(3) or a metric source")
    # PnP with the shared camera for frames SfM did not register (none for photos of several sizes)
    info["pnp_registered"] = 0 if run.mixed else _register_rest(session, camera, frames, run.keys, T, rec, registered,
                                                                key_of, s, K_full, cam_model, run.labels)
    return PoseResult(T, K_full if cfg.intrinsics != "fixed" else run.K, info)


def _keyframes(session: Session, camera: str, frames: list[int], workdir: Path, cfg: SfmConfig,
               fcfg: FramesConfig, labels: LabelSource) -> _SfmRun:
    """The inputs checked and the keyframes chosen (every photo of a collection); refuses a camera that does not
    move."""
    n = len(frames)
    if n < 2:
        raise PoseRefusal(f"SfM needs at least 2 frames, the input has {n}; " + ALTERNATIVES)
    cam = session.camera(camera)
    K = cam.intrinsics
    mixed = session.mixed_sizes(camera)
    if cfg.intrinsics != "shared" and K is None:
        raise InputError(f"sfm.intrinsics={cfg.intrinsics!r} needs the camera's K; pass --intrinsics or use 'shared'")
    if mixed and cfg.intrinsics != "shared":
        raise InputError(f"{session.root}: the photos differ in size, so one K cannot fit them; use "
                         "poses.sfm.intrinsics=shared (a camera per photo, estimated by SfM)")
    if cam.collection:  # photos: every one is used, none is a video neighbour of another
        keys, kinfo = list(range(n)), {"keyframes": n, "blurry": [], "motion_px": None}
    else:
        keys, kinfo = select_keyframes(lambda k: session.rgb(camera, frames[k]), n, fcfg.max_keyframes,
                                       fcfg.blur_fraction)
        if kinfo["motion_px"] < 0.5 * max(n - 1, 1) and kinfo["motion_px"] < 5.0:
            raise PoseRefusal(f"the camera does not move (median background motion {kinfo['motion_px']} px over {n} "
                              f"frames): no parallax for SfM; " + ALTERNATIVES)
    return _SfmRun(session, camera, frames, workdir, cfg, labels, cam, K, mixed, keys, kinfo)


def _write_images(run: _SfmRun, fcfg: FramesConfig) -> None:
    """The keyframes at matching size into ``workdir/images`` (a fresh ``workdir``), and with
    ``sfm.mask_dynamic`` their masks of the static scene into ``workdir/masks``."""
    import cv2

    session, camera, frames = run.session, run.camera, run.frames
    if run.workdir.exists():
        shutil.rmtree(run.workdir)
    img_dir, mask_dir = run.workdir / "images", run.workdir / "masks"
    run.sizes = {k: session.frame_size(camera, frames[k]) for k in run.keys}
    run.scale = {k: min(1.0, fcfg.match_size / max(run.sizes[k])) for k in run.keys}
    for k in progress(run.keys, "SfM images", total=len(run.keys)):
        rgb = session.rgb(camera, frames[k])
        name = f"{frames[k]:06d}.png"
        sk = run.scale[k]
        small = cv2.resize(rgb, None, fx=sk, fy=sk, interpolation=cv2.INTER_AREA) if sk < 1 else rgb
        hio.write_rgb(img_dir / name, small)
        if run.cfg.mask_dynamic:
            dyn = dynamic_mask(rgb, run.labels.labels_for_frame(k))
            keep = cv2.resize((~dyn).astype(np.uint8) * 255, (small.shape[1], small.shape[0]),
                              interpolation=cv2.INTER_NEAREST)
            hio.write_gray(mask_dir / f"{name}.png", keep.astype(np.uint8))
        run.names.append(name)


def _reconstruct(run: _SfmRun) -> tuple[Any, str, dict[str, int] | None, dict[str, Any] | None]:
    """Features, matching and incremental mapping, pycolmap's log into ``workdir/colmap.log``: the largest model
    (None: none), the matching used, the loop / retrieval pairs verified and the focal-length refit."""
    import pycolmap

    cfg, workdir = run.cfg, run.workdir
    db = workdir / "database.db"
    reader = pycolmap.ImageReaderOptions()
    if cfg.intrinsics != "shared":
        reader.camera_model, reader.camera_params = _camera_params(run.K, run.cam.dist, run.s)
    if cfg.mask_dynamic:
        reader.mask_path = str(workdir / "masks")
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = cfg.max_features
    extraction.num_threads = run.threads
    match_opts = pycolmap.FeatureMatchingOptions()
    match_opts.num_threads = run.threads
    nk = len(run.keys)
    matching = cfg.matching if cfg.matching != "auto" else (
        "exhaustive" if nk <= cfg.exhaustive_max else "retrieval" if run.cam.collection else "sequential")
    pycolmap.set_random_seed(cfg.seed)
    # a camera per photo when the photos differ in size, one shared camera when they do not
    camera_mode = pycolmap.CameraMode.PER_IMAGE if run.mixed else pycolmap.CameraMode.SINGLE
    with redirect_native_log(run.log_path) as terminal:
        with watch("SfM features", nk, _log_count(run.log_path, r"Processed file \["), file=terminal):
            pycolmap.extract_features(db, workdir / "images", image_names=run.names, camera_mode=camera_mode,
                                      reader_options=reader, extraction_options=extraction,
                                      device=pycolmap.Device.cpu)
        loop_info = _match(run, db, matching, match_opts, terminal)
        rec = _mapping(run, db, cfg.intrinsics != "fixed", workdir / "model", terminal)
        refit = None
        if rec is not None and cfg.intrinsics == "known":
            rec, refit = _refit_focal(run, db, rec, terminal)
    return rec, matching, loop_info, refit


def _match(run: _SfmRun, db: Path, matching: str, match_opts: Any, terminal: TextIO) -> dict[str, int] | None:
    """Match the keyframes' features (``matching``: exhaustive, retrieval or sequential); the loop / retrieval
    pairs' candidates and how many were verified (None when none were looked for)."""
    import pycolmap

    nk = len(run.keys)
    if matching == "exhaustive":
        blocks = max(2, -(-nk // 8))  # exhaustive matching in blocks of this many images: about 64 progress steps
        exhaustive = pycolmap.ExhaustivePairingOptions()
        exhaustive.block_size = blocks
        with watch("SfM matching (exhaustive, blocks)", (-(-nk // blocks)) ** 2, _log_count(run.log_path, BLOCK_LINE),
                   file=terminal):
            pycolmap.match_exhaustive(db, matching_options=match_opts, pairing_options=exhaustive,
                                      device=pycolmap.Device.cpu)
        return None
    if matching == "retrieval":  # unordered photos: each matched with its most similar ones
        return _match_retrieval(run, db, match_opts, terminal)
    cfg = run.cfg
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = cfg.overlap
    if cfg.vocab_tree:
        pairing.loop_detection = True
        pairing.vocab_tree_path = cfg.vocab_tree
    with watch("SfM matching (sequential)", nk, _log_count(run.log_path, IMAGE_LINE), file=terminal):
        pycolmap.match_sequential(db, matching_options=match_opts, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
    if cfg.vocab_tree or cfg.loop_pairs <= 0:
        return None
    loops = loop_candidates(db, cfg.overlap, cfg.loop_pairs, cfg.seed)
    if loops:
        _match_pairs(run, db, match_opts, loops, "loop_pairs.txt", "SfM loop pairs (blocks)", terminal)
    return {"candidates": len(loops), "verified": _verified(db, loops)}


def _match_retrieval(run: _SfmRun, db: Path, match_opts: Any, terminal: TextIO) -> dict[str, int] | None:
    """Unordered photos: each matched with its ``sfm.retrieval_pairs`` most similar ones (the vocabulary tree, or
    the clip's own bag of words)."""
    import pycolmap

    cfg = run.cfg
    if cfg.vocab_tree:
        pairing = pycolmap.VocabTreePairingOptions()
        pairing.vocab_tree_path = cfg.vocab_tree
        pairing.num_images = cfg.retrieval_pairs
        with watch("SfM matching (vocabulary tree)", len(run.keys), _log_count(run.log_path, IMAGE_LINE),
                   file=terminal):
            pycolmap.match_vocabtree(db, matching_options=match_opts, pairing_options=pairing,
                                     device=pycolmap.Device.cpu)
        return None
    similar = loop_candidates(db, 0, cfg.retrieval_pairs, cfg.seed)
    _match_pairs(run, db, match_opts, similar, "retrieval_pairs.txt", "SfM matching (retrieval, blocks)", terminal)
    return {"candidates": len(similar), "verified": _verified(db, similar)}


def _match_pairs(run: _SfmRun, db: Path, match_opts: Any, pairs: list[tuple[str, str]], file: str, what: str,
                 terminal: TextIO) -> None:
    """Match the image-name ``pairs`` (written to ``workdir/file``), in blocks of 50."""
    import pycolmap

    path = run.workdir / file
    path.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    imported = pycolmap.ImportedPairingOptions(match_list_path=str(path), block_size=50)
    with watch(what, -(-len(pairs) // 50), _log_count(run.log_path, BLOCK_LINE), file=terminal):
        pycolmap.match_image_pairs(db, matching_options=match_opts, pairing_options=imported,
                                   device=pycolmap.Device.cpu)


def _mapping(run: _SfmRun, db: Path, refine: bool, model_dir: Path, terminal: TextIO) -> Any:
    """Incremental mapping + BA (intrinsics refined when ``refine``): the model with the most registered images,
    or None."""
    import pycolmap

    cfg = run.cfg
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = cfg.seed
    opts.num_threads = run.threads
    opts.min_model_size = 3
    opts.multiple_models = False
    opts.ba_refine_focal_length = refine
    opts.ba_refine_extra_params = refine
    opts.ba_refine_principal_point = False
    registered = [0]  # the initial pair registers two images, each next image one

    def initial_pair() -> None:
        registered[0] = max(registered[0], 2)

    def next_image() -> None:
        registered[0] += 1

    with watch("SfM mapping (images registered)", len(run.keys), lambda: registered[0], file=terminal):
        models = pycolmap.incremental_mapping(db, run.workdir / "images", model_dir, opts,
                                              initial_image_pair_callback=initial_pair,
                                              next_image_callback=next_image)
    return max(models.values(), key=lambda r: r.num_reg_images()) if models else None


def _refit_focal(run: _SfmRun, db: Path, rec: Any, terminal: TextIO) -> tuple[Any, dict[str, Any] | None]:
    """Known K that BA changed by more than ``sfm.max_focal_change``: a nearly planar scene lets BA trade focal
    length for depth, so map again with K held; the model kept (the fixed one when it registers as many images
    at no larger reprojection error) and what was compared (None: no refit)."""
    focal = float(next(iter(rec.cameras.values())).calibration_matrix()[0, 0]) / run.s
    K = run.K
    change = abs(focal / float(K[0, 0]) - 1.0)  # type: ignore[index]
    if change <= run.cfg.max_focal_change:
        return rec, None
    fixed = _mapping(run, db, False, run.workdir / "model_fixed_k", terminal)
    refit = {"refined_focal_px": round(focal, 2), "given_focal_px": round(float(K[0, 0]), 2),  # type: ignore[index]
             "refined_reprojection_px": round(float(rec.compute_mean_reprojection_error()), 4),
             "refined_registered": int(rec.num_reg_images()), "kept": "refined"}
    if fixed is not None:
        refit["fixed_reprojection_px"] = round(float(fixed.compute_mean_reprojection_error()), 4)
        refit["fixed_registered"] = int(fixed.num_reg_images())
        if (fixed.num_reg_images() >= rec.num_reg_images()
                and refit["fixed_reprojection_px"] <= refit["refined_reprojection_px"]):
            rec, refit["kept"] = fixed, "fixed"
    log.warning("SfM refined the focal length by %.0f%% (%.1f -> %.1f px); mapped again with K fixed, "
                "kept the %s model", 100 * change, K[0, 0], focal, refit["kept"])  # type: ignore[index]
    return rec, refit


def _model_info(run: _SfmRun, rec: Any, registered: dict[str, Any], matching: str,
                loop_info: dict[str, int] | None, refit: dict[str, Any] | None) -> dict[str, Any]:
    """What the model holds (the stage's info); warns below 40 % of the keyframes registered and refuses below
    ``sfm.min_registered_fraction``."""
    cfg, keys = run.cfg, run.keys
    frac = len(registered) / len(keys)
    info: dict[str, Any] = {
        "keyframes": len(keys), "registered_keyframes": len(registered), "registered_fraction": round(frac, 4),
        "mean_reprojection_error_px": round(float(rec.compute_mean_reprojection_error()), 4),
        "mean_track_length": round(float(rec.compute_mean_track_length()), 3),
        "points3D": int(rec.num_points3D()), "matching": matching, "match_scale": round(run.s, 4),
        "log": str(run.log_path), "model": str(run.workdir / "model"), "blurry_frames": run.kinfo["blurry"],
        "loop_detection": (None if matching != "sequential" else "vocab tree" if cfg.vocab_tree else
                           f"clip bag of words ({cfg.loop_pairs} per keyframe)" if cfg.loop_pairs else "off"),
        "loop_pairs": loop_info,
        "focal_refit": refit,
    }
    if frac < 0.4 or frac < cfg.min_registered_fraction:
        log.warning("SfM registered only %d of %d keyframes (%.0f%%)", len(registered), len(keys), 100 * frac)
    if frac < cfg.min_registered_fraction:
        raise PoseRefusal(f"SfM registered {len(registered)} of {len(keys)} keyframes ({100 * frac:.0f}% < "
                          f"{100 * cfg.min_registered_fraction:.0f}%); see {run.log_path}; "
                          + _hint(run.cam.collection, matching))
    return info


def _scan_K(run: _SfmRun, rec: Any, registered: dict[str, Any], key_of: dict[str, int], info: dict[str, Any]
            ) -> tuple[np.ndarray, Any, float]:
    """The scan's K at full size [3, 3]: the shared camera's; with a camera per photo, the first registered
    photo's (the others are in sfm/model). Also that camera's pycolmap model and its photo's matching scale."""
    first = min(registered, key=lambda name: key_of[name])
    cam_model = rec.cameras[registered[first].camera_id]
    s = run.scale[key_of[first]]
    Ks = np.asarray(cam_model.calibration_matrix(), dtype=np.float64)
    K_full = Ks.copy()
    K_full[:2] /= s
    K_full[0, 2] = (Ks[0, 2] + 0.5) / s - 0.5
    K_full[1, 2] = (Ks[1, 2] + 0.5) / s - 0.5
    info["cameras"] = (f"one per photo ({len(set(run.sizes.values()))} sizes; scan K = photo "
                       f"{run.frames[key_of[first]]}'s, each photo's in {run.workdir / 'model'})" if run.mixed
                       else "one shared")
    return K_full, cam_model, s


def _check_parallax(T: np.ndarray, key_of: dict[str, int], rec: Any, cfg: SfmConfig, info: dict[str, Any]) -> None:
    """The spread of the registered camera centres relative to the scene depth into ``info["parallax"]``;
    refuses below ``sfm.min_parallax``."""
    posed = [k for k in key_of.values() if np.isfinite(T[k, 0, 0])]
    centres = np.array([-(T[k][:3, :3].T @ T[k][:3, 3]) for k in posed])
    pts = np.array([p.xyz for p in rec.points3D.values()])
    depth = np.median([np.median((pts - c) @ T[k][2, :3]) for c, k in zip(centres, posed, strict=True)])
    spread = float(np.linalg.norm(centres - centres.mean(0), axis=1).max())
    info["parallax"] = round(spread / max(float(depth), 1e-9), 5)
    if info["parallax"] < cfg.min_parallax:
        raise PoseRefusal(f"SfM camera centres spread {info['parallax']:.4f} x the scene depth (< {cfg.min_parallax})"
                          ": too little parallax for reliable poses; " + ALTERNATIVES)


def _make_metric(run: _SfmRun, rec: Any, registered: dict[str, Any], key_of: dict[str, int], s: float,
                 T: np.ndarray, info: dict[str, Any]) -> None:
    """With sensor depth: the model and the poses ``T`` (in place) scaled to metres, when enough points tell."""
    import pycolmap

    scale, used = _metric_scale(run.session, run.camera, run.frames, rec, registered, key_of, s)
    if scale is None:
        return
    rec.transform(pycolmap.Sim3d(scale, pycolmap.Rotation3d(), np.zeros(3)))
    rec.write(run.workdir / "model")
    for k in key_of.values():
        if np.isfinite(T[k, 0, 0]):
            T[k, :3, 3] *= scale
    info["scale"] = f"metric: SfM scaled by {scale:.6g} (median sensor depth / SfM depth of {used} points)"


def _metric_scale(session: Session, camera: str, frames: list[int], rec: Any, registered: dict[str, Any],
                  key_of: dict[str, int], s: float) -> tuple[float | None, int]:
    """Metres per SfM unit: median of sensor depth / SfM depth at the observations of 3D points."""
    ratios = []
    for name, im in registered.items():
        d = session.depth(camera, frames[key_of[name]])
        M = np.eye(4)
        M[:3] = im.cam_from_world().matrix()
        for p in im.points2D:
            if not p.has_point3D():
                continue
            u, v = int(round((p.xy[0] + 0.5) / s - 0.5)), int(round((p.xy[1] + 0.5) / s - 0.5))
            if 0 <= v < d.shape[0] and 0 <= u < d.shape[1] and np.isfinite(d[v, u]):
                z = M[2, :3] @ rec.points3D[p.point3D_id].xyz + M[2, 3]
                if z > 0:
                    ratios.append(d[v, u] / z)
    if len(ratios) < 20:
        return None, len(ratios)
    return float(np.median(ratios)), len(ratios)


def _register_rest(session: Session, camera: str, frames: list[int], keys: list[int], T: np.ndarray, rec: Any,
                   registered: dict[str, Any], key_of: dict[str, int], s: float, K_full: np.ndarray,
                   cam_model: Any, labels: LabelSource) -> int:
    """PnP for the frames that are not keyframes (OpenCV SIFT matched to the nearest registered keyframe)."""
    import cv2
    import pycolmap

    rest = [k for k in range(len(frames)) if not np.isfinite(T[k, 0, 0])]
    if not rest:
        return 0
    reg_keys = sorted(key_of[n] for n in registered)
    if not reg_keys:
        return 0
    sift = cv2.SIFT_create(4000)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    cache: dict[int, tuple[Any, np.ndarray, np.ndarray, np.ndarray]] = {}

    def feats(k: int) -> tuple[Any, np.ndarray]:
        rgb = session.rgb(camera, frames[k])
        small = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rgb
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        dyn = dynamic_mask(rgb, labels.labels_for_frame(k))
        m = cv2.resize((~dyn).astype(np.uint8) * 255, (gray.shape[1], gray.shape[0]),
                       interpolation=cv2.INTER_NEAREST)
        return sift.detectAndCompute(gray, m)

    def key_data(k: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
        if k not in cache:
            kp, des = feats(k)
            im = registered[f"{frames[k]:06d}.png"]
            obs = [(p.xy, rec.points3D[p.point3D_id].xyz) for p in im.points2D if p.has_point3D()]
            xy = np.array([o[0] for o in obs]).reshape(-1, 2)
            xyz = np.array([o[1] for o in obs]).reshape(-1, 3)
            cache[k] = (kp, des, xy, xyz)
        return cache[k]

    from scipy.spatial import cKDTree

    done = 0
    for k in rest:
        near = min(reg_keys, key=lambda r: abs(r - k))
        kp_k, des_k, xy, xyz = key_data(near)
        kp, des = feats(k)
        if des is None or des_k is None or len(xy) < 10:
            continue
        pairs = [m for m, m2 in (p for p in matcher.knnMatch(des, des_k, k=2) if len(p) == 2)
                 if m.distance < 0.8 * m2.distance]
        if len(pairs) < 15:
            continue
        tree = cKDTree(xy)
        p2, p3 = [], []
        for m in pairs:
            d, j = tree.query(kp_k[m.trainIdx].pt)
            if d < 1.5:
                p2.append(kp[m.queryIdx].pt)
                p3.append(xyz[j])
        if len(p2) < 12:
            continue
        ans = pycolmap.estimate_and_refine_absolute_pose(np.asarray(p2, np.float64), np.asarray(p3, np.float64),
                                                         cam_model)
        if ans is None or ans["num_inliers"] < 12:
            continue
        M = np.eye(4)
        M[:3] = ans["cam_from_world"].matrix()
        T[k] = M
        done += 1
    return done
