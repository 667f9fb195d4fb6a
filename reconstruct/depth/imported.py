"""``--depth import --depth-from DIR``: per-frame depth (and confidence) from any outside model.

Files in DIR, one per frame: ``.png`` (16-bit, millimetres; 0 = none), ``.npy`` (float [H, W]; metres for
metric depth, the model's values otherwise) or ``.npz`` (``depth``, or its only array; optional
``confidence``). Optional confidence beside them in ``DIR/confidence/<same stem>.png|.npy`` (8-bit / 255,
16-bit / 65535, float in [0, 1]). Frames are matched by the number in the file name (the session's frame
index, from 0; names numbered 1..N for N frames are taken as 1-based, as ffmpeg's ``%d``), else by sorted
order when the count is the session's (or the scan's) frame count. Maps of another size with the frame's
aspect are resized (bilinear; nearest where they have holes).

``depth.imported.kind``: 'metric' (m), 'relative' (up to one scale), 'inverse-relative' (affine-invariant inverse
depth). The clip's map to metric depth (:mod:`hoicap.reconstruct.depth.metric_fit`) is fitted to the scan's
clues and recorded in the manifest (``depth.info.metric_fit``). Confidence: the given confidence when DIR has
it (0 where there is no depth), else the fit's per pixel (``exp(-ln2 x sqrt(e^2 + u^2) / residual_half)``: e
the frame's clue residual, u the map's standard error at the pixel's value; 0 at depth jumps).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.log import get_logger
from hoicap.reconstruct.config import DepthConfig

log = get_logger("reconstruct")
SUFFIXES = (".png", ".npy", ".npz")


def depth_files(folder: Path) -> list[Path]:
    """The depth files of ``folder`` (not its subfolders), sorted by name."""
    if not folder.is_dir():
        raise InputError(f"--depth-from {folder}: not a folder (one depth file per frame: .png mm, .npy, .npz)")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
    if not files:
        raise InputError(f"--depth-from {folder}: no .png / .npy / .npz depth files in it")
    return files


def match_files(files: list[Path], session_frames: int, frames: list[int]) -> tuple[dict[int, Path], str]:
    """Scan frame k -> its file, and how they were matched (frames: the scan's session frame indices)."""
    nums = [re.findall(r"\d+", p.stem) for p in files]
    if all(nums) and len({int(n[-1]) for n in nums}) == len(files):
        idx = [int(n[-1]) for n in nums]
        one_based = min(idx) == 1 and max(idx) == session_frames == len(files)
        by_num = {i - one_based: p for i, p in zip(idx, files, strict=True)}
        how = f"by the number in the name ({'1-based' if one_based else 'the session frame index'})"
        got = {k: by_num[i] for k, i in enumerate(frames) if i in by_num}
        if got:
            return got, how
    if len(files) == session_frames:
        return {k: files[i] for k, i in enumerate(frames)}, "by order (one file per session frame)"
    if len(files) == len(frames):
        return dict(enumerate(files)), "by order (one file per scan frame)"
    raise InputError(f"--depth-from: {len(files)} files whose names match no frame number, and neither the "
                     f"session's {session_frames} nor the scan's {len(frames)} frames: name them by frame index "
                     "(000012.png) or give one per frame")


def _read_array(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(values [h, w] float, confidence or None) of one file; PNG uint16 mm -> m, 0 -> NaN."""
    suf = path.suffix.lower()
    conf = None
    if suf == ".png":
        import cv2

        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if a is None:
            raise InputError(f"{path}: not a readable PNG")
        if a.dtype != np.uint16 or a.ndim != 2:
            raise InputError(f"{path}: depth PNGs must be 16-bit single-channel (millimetres), got {a.dtype} "
                             f"{a.shape}; save metric depth as uint16 mm or floats as .npy")
        return np.where(a > 0, a.astype(np.float32) / 1000.0, np.nan), None
    try:
        if suf == ".npy":
            a = np.load(path, allow_pickle=False)
        else:
            with np.load(path, allow_pickle=False) as z:
                keys = list(z.keys())
                key = "depth" if "depth" in keys else keys[0] if len(keys) == 1 else None
                if key is None:
                    raise InputError(f"{path}: an .npz needs a 'depth' array (has {', '.join(keys)})")
                a = z[key]
                ck = next((k for k in ("confidence", "conf") if k in keys), None)
                conf = z[ck] if ck else None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a readable numpy file ({e})") from None
    a = np.squeeze(np.asarray(a, dtype=np.float32))
    if a.ndim != 2:
        raise InputError(f"{path}: depth must be [H, W], got shape {a.shape}")
    return a, None if conf is None else np.squeeze(np.asarray(conf, np.float32))


def read_confidence(path: Path) -> np.ndarray:
    """A confidence file: PNG 8-bit / 255 or 16-bit / 65535, .npy floats in [0, 1]."""
    if path.suffix.lower() == ".png":
        import cv2

        a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if a is None or a.ndim != 2:
            raise InputError(f"{path}: confidence PNGs must be single-channel 8- or 16-bit")
        return a.astype(np.float32) / (65535.0 if a.dtype == np.uint16 else 255.0)
    return check_confidence(np.squeeze(np.load(path, allow_pickle=False)).astype(np.float32), path)


def check_confidence(c: np.ndarray, where: Any) -> np.ndarray:
    """Refuse confidence outside [0, 1] (NaN -> 0)."""
    c = np.nan_to_num(c, nan=0.0)
    if c.size and (c.min() < -1e-6 or c.max() > 1 + 1e-6):
        raise InputError(f"{where}: confidence must be in [0, 1], got {c.min():.3g}..{c.max():.3g} (map it first: "
                         "VGGT's 1 + exp(x) -> 1 - 1/conf)")
    return c


def to_size(a: np.ndarray, W: int, H: int, where: Any) -> np.ndarray:
    """``a`` [h, w] at the frame size [H, W] (same aspect within 1 %)."""
    import cv2

    h, w = a.shape
    if (h, w) == (H, W):
        return a
    if abs(w / h - W / H) > 0.01 * W / H:
        raise InputError(f"{where}: {w}x{h} does not have the frames' aspect ({W}x{H}); crop or pad it to match")
    interp = cv2.INTER_NEAREST if not np.isfinite(a).all() else cv2.INTER_LINEAR
    return cv2.resize(a, (W, H), interpolation=interp)


class ImportedMaps:
    """The model values and confidence of each scan frame, read from a folder at the frame size (W, H)."""

    def __init__(self, folder: Path, session_frames: int, frames: list[int], size: tuple[int, int]) -> None:
        self.folder = folder
        self.files, self.matched_by = match_files(depth_files(folder), session_frames, frames)
        self.size = size

    def values(self, k: int) -> np.ndarray:
        """Frame ``k``'s values [H, W] (NaN: none, and every pixel of a frame without a file)."""
        W, H = self.size
        if k not in self.files:
            return np.full((H, W), np.nan, np.float32)
        a, _ = _read_array(self.files[k])
        return to_size(a, W, H, self.files[k])

    def confidence(self, k: int) -> np.ndarray | None:
        """Frame ``k``'s given confidence [H, W] in [0, 1], or None when the folder gives none."""
        if k not in self.files:
            return None
        W, H = self.size
        f = self.files[k]
        for cand in (self.folder / "confidence" / f"{f.stem}.png", self.folder / "confidence" / f"{f.stem}.npy"):
            if cand.is_file():
                return to_size(read_confidence(cand), W, H, cand)
        if f.suffix.lower() == ".npz":
            _, c = _read_array(f)
            if c is not None:
                return to_size(check_confidence(c, f), W, H, f)
        return None


def imported_depth(session: Session, camera: str, frames: list[int], cfg: DepthConfig, writer: Any, labels: Any,
                   info: dict[str, Any]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per scan frame: the imported depth through the clip's metric fit, and its confidence (module doc).

    ``info`` receives ``import`` (folder, kind, files, how matched) and ``metric_fit`` (the fit, its residual
    and clues)."""
    from hoicap.reconstruct.depth.metric_fit import Scene, fit_clip, resolve_model, scan_clues, static_camera

    icfg, fcfg = cfg.imported, cfg.fit
    if not icfg.folder:
        raise InputError("--depth import needs --depth-from DIR (one depth file per frame)")
    maps = ImportedMaps(Path(icfg.folder), session.num_frames(camera), frames, tuple(writer.doc.image_size))
    missing = len(frames) - len(maps.files)
    info["import"] = {"folder": str(Path(icfg.folder).resolve()), "kind": icfg.kind, "files": len(maps.files),
                      "matched_by": maps.matched_by, "frames_without_file": missing}
    if missing:
        log.warning("--depth-from %s: %d of %d scan frames have no depth file: they get no depth", icfg.folder,
                    missing, len(frames))
    wants_fit = resolve_model(icfg.kind, fcfg, True) != "none"
    clues, why = scan_clues(session, camera, frames, writer, labels, fcfg) if wants_fit else ([], {})
    ts = session.timestamps_ns(camera)[frames]
    scene = Scene(labels.labels_for_frame, dict(labels.label_names), np.asarray(writer.doc.K),
                  static=static_camera(writer.cam_from_world))
    fit = fit_clip(maps.values, clues, len(frames), icfg.kind, fcfg, (ts - ts[0]) / 1e9, scene)
    why = {**why, **fit.info.pop("missing_clues", {})}
    info["metric_fit"] = {**fit.info, **({"missing_clues": why} if why else {})}
    given = 0
    for k in range(len(frames)):
        p = maps.values(k)
        d = fit.apply(k, p)
        c = maps.confidence(k)
        if c is None:
            c = fit.confidence(k, d, fcfg, p)
        else:
            given += 1
        yield d, np.where(np.isfinite(d), c, 0.0).astype(np.float32)
    info["import"]["confidence"] = ("given (DIR/confidence or the .npz)" if given else
                                    "from the fit: exp(-ln2 x sqrt(e^2 + u^2) / residual_half), 0 at depth jumps")


# -- simulated model outputs from ground truth (tests and benchmarks: no depth model runs here) ---------------
def simulate_model_output(depth: list[np.ndarray], kind: str, seed: int = 0, jitter: float = 0.02,
                          noise: float = 0.01, blur_px: float = 1.0, scale_error: float = 0.05
                          ) -> tuple[list[np.ndarray], dict[str, float]]:
    """A stand-in for a depth model's output on frames whose true depth (m, [H, W] each) is ``depth``.

    'inverse-relative': ``d = alpha / z + beta`` (alpha, beta drawn once per clip), 'relative': ``d = alpha z``,
    'metric': ``d = (1 + e) z`` with e ~ N(0, ``scale_error``); per frame the map's parameters jitter by
    ``jitter`` (relative), then Gaussian noise of ``noise`` x the frame's median value and a Gaussian blur of
    ``blur_px``. Returns the maps and the clip's true parameters (alpha, beta; 1/z = (d - beta) / alpha) with
    each frame's jittered ones (``frames``: [(alpha_k, beta_k)] before the noise and the blur).
    """
    import cv2

    rng = np.random.default_rng(seed)
    zmed = float(np.nanmedian(np.concatenate([z[np.isfinite(z)] for z in depth])))
    if kind == "inverse-relative":
        alpha, beta = float(rng.uniform(0.5, 3.0)), 0.0
        beta = float(rng.uniform(0.1, 0.6)) * alpha / zmed
    elif kind == "relative":
        alpha, beta = float(rng.uniform(0.2, 5.0)), 0.0
    else:
        alpha, beta = float(1.0 + rng.normal(0, scale_error)), 0.0
    out, per = [], []
    for z in depth:
        a = alpha * (1 + rng.normal(0, jitter))
        b = beta + rng.normal(0, jitter) * alpha / zmed if kind == "inverse-relative" else 0.0
        per.append((float(a), float(b)))
        zz = np.where(np.isfinite(z), z, 50.0)
        d = a / zz + b if kind == "inverse-relative" else a * zz
        d = d + rng.normal(0, noise * float(np.median(d)), d.shape)
        if blur_px > 0:
            d = cv2.GaussianBlur(d.astype(np.float32), (0, 0), blur_px)
        out.append(d.astype(np.float32))
    return out, {"alpha": alpha, "beta": beta, "frames": per}
