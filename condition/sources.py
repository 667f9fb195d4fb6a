"""Where a condition clip's frames come from: a Scan (the product path) or a synthetic session's ground truth.

Both give, per source frame: world points with colour/label/confidence, the RGB frame, and (when known) the
label map, depth and 2D hand landmarks, plus intrinsics and ``cam_from_world``. The clip builder treats them
alike, so clips made from ground truth (training data, references for measurements) are sampled, windowed
and resized exactly as the clips ``hoicap scan`` makes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hoicap.conventions import CONFIDENCE_THRESHOLD
from hoicap.errors import InputError, NotFoundError
from hoicap.log import get_logger

log = get_logger("condition")


@dataclass(frozen=True)
class FramePoints:
    xyz: np.ndarray  # float [N, 3] world metres
    colors: np.ndarray  # uint8 [N, 3]
    labels: np.ndarray  # uint8 [N]
    confidence: np.ndarray  # float32 [N] in [0, 1]


class FrameSource(Protocol):
    """What the clip builder reads; indices are the source's frame indices ``0..len-1``."""

    K: np.ndarray  # [3, 3] pixels of ``size``
    size: tuple[int, int]  # (w, h)
    timestamps_ns: np.ndarray  # int64 [F]
    cam_from_world: np.ndarray  # float64 [F, 4, 4], NaN rows = not posed
    label_names: dict[int, str]
    prompt: str
    provenance: dict[str, Any]

    def __len__(self) -> int: ...
    def session_index(self, i: int) -> int: ...
    def points(self, i: int) -> FramePoints | None: ...
    def rgb(self, i: int) -> np.ndarray: ...
    def labels(self, i: int) -> np.ndarray | None: ...
    def depth(self, i: int) -> np.ndarray | None: ...
    def landmarks(self, i: int) -> np.ndarray | None: ...


def _session_of_scan(scan: Any) -> Any:
    from hoicap.formats.session import Session

    inp = scan.doc.input
    path = inp.get("session") or (inp.get("path") if inp.get("kind") == "session" else None)
    if not path:
        raise InputError(f"{scan.root}: the manifest does not say which session the scan was made from "
                         "(input.session / input.path); the condition stage needs its RGB frames")
    path = Path(path)
    if not path.is_dir() and (scan.root / "session").is_dir():
        path = scan.root / "session"  # the scan folder was moved with its recorded session
    if not path.is_dir():
        raise NotFoundError(path, "the scan's session", "the condition stage reads the RGB frames from it")
    return Session.read(path)


class ScanFrames:
    """A :class:`FrameSource` over a Scan and the session it was made from."""

    def __init__(self, scan: Any, session: Any | None = None) -> None:
        self.scan = scan
        self.session = session if session is not None else _session_of_scan(scan)
        self.camera = scan.doc.camera
        rec = scan.stages.get("frames")
        sel = rec.inputs.get("session_frames") if rec is not None else None
        self.session_frames = [int(v) for v in sel] if sel else [int(n) for n in scan.frame_names]
        self.K = scan.K
        self.size = scan.image_size
        self.timestamps_ns = scan.timestamps_ns
        self.cam_from_world = scan.cam_from_world
        self.label_names = dict(scan.label_names)
        self.prompt = self.session.take.task
        st = scan.stages
        self.provenance = {
            "scan": str(Path(scan.root).resolve()), "input": scan.doc.input, "camera": self.camera,
            "poses": st["poses"].inputs.get("source") if "poses" in st else None,
            "depth": st["depth"].inputs.get("source") if "depth" in st else None,
            "masks": (st["masks"].config.get("backend") or st["masks"].inputs.get("kind")) if "masks" in st else None,
        }
        self._landmarks = _read_landmarks(Path(scan.root) / "masks", len(scan))

    def __len__(self) -> int:
        return len(self.scan)

    def session_index(self, i: int) -> int:
        """The session frame of scan frame ``i``."""
        return self.session_frames[i]

    def points(self, i: int) -> FramePoints | None:
        name = self.scan.frame_names[i]
        if not (Path(self.scan.root) / "points" / f"{name}.npz").is_file():
            return None
        p = self.scan.points(i)
        return FramePoints(p.xyz, p.colors, p.labels, p.confidence)

    def rgb(self, i: int) -> np.ndarray:
        return self.session.rgb(self.camera, self.session_frames[i])

    def labels(self, i: int) -> np.ndarray | None:
        return self.scan.masks(i)

    def depth(self, i: int) -> np.ndarray | None:
        d = self.scan.depth(i)
        if d is None:
            return None
        depth, conf = d
        return np.where(conf >= CONFIDENCE_THRESHOLD, depth, np.nan)

    def landmarks(self, i: int) -> np.ndarray | None:
        return None if self._landmarks is None else self._landmarks[i]

    def diagnose(self, max_frames: int = 40) -> str | None:
        """Why the scan holds no hand/object point, from what its stages produced (None: nothing found wrong).

        Checks, on up to ``max_frames`` evenly spread frames: camera poses, mask pixels, depth on the masked
        pixels and their confidence against the points stage's cutoff; returns the first cause with its numbers.
        """
        scan = self.scan
        F = len(scan)
        posed = int(np.isfinite(scan.cam_from_world[:, 0, 0]).sum())
        if posed == 0:
            src = scan.stages["poses"].inputs.get("source", "?") if "poses" in scan.stages else "?"
            return (f"no frame has a camera pose (poses: {src}); a static camera needs --poses rig, a moving one "
                    "a pose source that registers its frames")
        rec = scan.stages.get("points")
        cut = float(rec.config.get("min_confidence", CONFIDENCE_THRESHOLD)) if rec is not None else CONFIDENCE_THRESHOLD
        idx = np.unique(np.linspace(0, F - 1, min(F, max_frames)).round().astype(int))
        masked = with_depth = confident = 0
        conf_of_masked: list[np.ndarray] = []
        for i in idx:
            lab = scan.masks(int(i))
            if lab is None:
                continue
            m = lab > 0
            masked += int(m.sum())
            d = scan.depth(int(i))
            if d is None or not m.any():
                continue
            depth, conf = d
            ok = m & np.isfinite(depth) & (depth > 0)
            with_depth += int(ok.sum())
            confident += int((ok & (conf >= cut)).sum())
            conf_of_masked.append(conf[ok])
        n = len(idx)
        if masked == 0:
            hint = "the mask stage did not run (--masks none)" if "masks" not in scan.stages else _mask_hint(scan)
            return (f"the masks are empty: 0 hand/object pixels in the {n} frames checked ({hint}); check the "
                    "masks (hoicap masks --preview) or give prompts (--object)")
        depth_src = scan.stages["depth"].inputs.get("source", "?") if "depth" in scan.stages else "none"
        if with_depth == 0:
            return (f"the masks hold {masked:,} hand/object pixels in the {n} frames checked, but none has depth "
                    f"(depth: {depth_src}); choose a depth source that covers the hands and objects")
        if confident == 0:
            c = np.concatenate(conf_of_masked)
            return (f"the masks hold {masked:,} hand/object pixels in the {n} frames checked, {with_depth:,} with "
                    f"depth, but none has depth confidence >= {cut:g} (depth: {depth_src}; median "
                    f"{float(np.median(c)):.3f}, max {float(c.max()):.3f}): lower --min-confidence, use "
                    "--confidence-mode percentile, or a depth source that sees them (moving parts get low "
                    "confidence from video-MVS)")
        return None


def _mask_hint(scan: Any) -> str:
    """What the mask stage found, for the empty-masks diagnosis: the hand detector's frames and the objects."""
    rec = scan.stages["masks"]
    lm = rec.info.get("landmark_frames")
    objects = [n for n in rec.info.get("frames_with_label", {}) if n not in ("left_hand", "right_hand")]
    detector = (rec.config.get("hands") or {}).get("detector", "?")
    hands = (f"the hand detector ({detector}) found a hand in none of the {rec.info.get('frames', '?')} frames"
             if isinstance(lm, dict) and not any(lm.values()) else "no hand was labelled")
    return hands + (", and no object was found or prompted" if not objects else "")


def _read_landmarks(folder: Path, n: int) -> np.ndarray | None:
    """2D landmarks [F, 2, 21, 2] written by the mask stage into SCAN/masks/landmarks.npz, if there."""
    f = folder / "landmarks.npz"
    if not f.is_file():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            lm = z["landmarks_2d"]
    except Exception:  # noqa: BLE001 - a broken optional file: no skeleton, said in the log
        log.warning("%s cannot be read; the skeleton maps stay empty", f)
        return None
    if lm.shape != (n, 2, 21, 2):
        log.warning("%s holds landmarks of %s, not of the scan's %d frames; the skeleton maps stay empty", f,
                    lm.shape, n)
        return None
    return lm


class GroundTruthFrames:
    """A :class:`FrameSource` over a synthetic session's ground truth (``gt/``): exact points, masks, depth.

    ``visible_only`` keeps the surface samples a camera sees (projected depth within ``tolerance_m`` of the
    noise-free depth), as a scan would; colours are sampled from the RGB frame at the projection.
    """

    def __init__(self, session: Any, camera: str | None = None, visible_only: bool = True,
                 tolerance_m: float = 0.01) -> None:
        self.session = session
        self.gt = session.gt
        if self.gt is None:
            raise InputError(f"{session.root} has no ground truth (gt/); only synthetic captures do")
        self.camera = session.camera(camera).name
        self.visible_only = visible_only
        self.tolerance_m = tolerance_m
        cam = session.camera(self.camera)
        self.K = self.gt.K(self.camera)
        self.size = (cam.width, cam.height)
        self.timestamps_ns = session.timestamps_ns(self.camera)
        self.cam_from_world = self.gt.cam_from_world(self.camera)
        self.label_names = dict(self.gt.label_names)
        self.prompt = session.take.task
        self.provenance = {"ground_truth": str(Path(session.root).resolve()), "camera": self.camera,
                           "visible_only": visible_only}

    def __len__(self) -> int:
        return self.session.num_frames(self.camera)

    def session_index(self, i: int) -> int:
        return i

    def points(self, i: int) -> FramePoints | None:
        from hoicap.geometry import project_points

        xyz, labels = self.gt.points(i)
        if len(xyz) == 0:
            return None
        uv, z = project_points(self.K, self.cam_from_world[i], xyz)
        w, h = self.size
        px = np.rint(uv).astype(np.int64)
        inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        keep = inside
        if self.visible_only:
            d = self.gt.depth(self.camera, i)
            dz = np.full(len(z), np.inf)
            dz[inside] = np.abs(d[px[inside, 1], px[inside, 0]] - z[inside])
            keep = inside & (dz <= self.tolerance_m)
        rgb = self.rgb(i)
        colors = np.zeros((len(xyz), 3), np.uint8)
        colors[inside] = rgb[px[inside, 1], px[inside, 0]]
        return FramePoints(np.asarray(xyz[keep], np.float64), colors[keep], np.asarray(labels[keep], np.uint8),
                           np.ones(int(keep.sum()), np.float32))

    def rgb(self, i: int) -> np.ndarray:
        return self.session.rgb(self.camera, i)

    def labels(self, i: int) -> np.ndarray | None:
        return self.gt.masks(self.camera, i)

    def depth(self, i: int) -> np.ndarray | None:
        d = np.asarray(self.gt.depth(self.camera, i), dtype=np.float64)
        return np.where(d > 0, d, np.nan)

    def landmarks(self, i: int) -> np.ndarray | None:
        return self.gt.joints_2d(self.camera, i)
