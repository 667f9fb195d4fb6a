"""Scan: what reconstruction writes (format ``hoicap.scan``, schema version 2).

Layout (docs/formats.md has every field)::

    SCAN/
      manifest.json              frames, intrinsics, label names, every stage's config/inputs/status
      frames.npz                 timestamps_ns int64 [F]; cam_from_world float64 [F, 4, 4] (NaN = not posed)
      points/<frame>.npz         xyz float32 [N, 3] world m; colors uint8 [N, 3]; confidence float32 [N] in [0, 1];
                                 labels uint8 [N]
      masks/<frame>.png          uint8 label map (written by the mask stage)
      depth/<frame>.png          uint16 mm, confidence/<frame>.png uint8 (written by the depth stage)
      sfm/                       COLMAP model when SfM ran, with pycolmap's log
      conditions/index.json      the condition clips built from the scan (:func:`read_condition_index`)

The RGB frames are the source session's (:class:`ScanImages` finds it).

Per-frame files are written atomically one by one; the manifest records which
stages finished, and from which inputs (each record's ``fingerprint``), so a
killed run resumes where it stopped and a changed input reruns what it feeds.
Schema 1 manifests (no fingerprints) are read; every stage of one is stale.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from hoicap import io as hio
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.formats._check import (
    check_array,
    check_declared,
    check_header,
    check_intrinsics,
    check_labels,
    check_pose_stack,
    label_names_from_json,
)
from hoicap.formats._model import Strict, parse_model

FORMAT = "hoicap.scan"
SCHEMA_VERSION = 2
MANIFEST_FILE = "manifest.json"
FRAMES_FILE = "frames.npz"


#: deflate level of the per-frame points files (~50k points each): 1 writes ~2.5x faster than numpy's 6
POINTS_NPZ_LEVEL: int | None = 1


class StageRecord(Strict):
    """One stage's entry in the manifest."""

    status: Literal["running", "done", "failed"]
    #: the stage's resolved configuration (every parameter, defaults included)
    config: dict[str, Any] = Field(default_factory=dict)
    #: what the stage read (paths, and what it chose automatically, with why)
    inputs: dict[str, Any] = Field(default_factory=dict)
    #: what it measured (registered fraction, reprojection error, flagged frames, ...)
    info: dict[str, Any] = Field(default_factory=dict)
    started: str = ""
    finished: str = ""
    #: the hoicap version that ran it ("" before 0.1.0 recorded it): another version reruns the stage
    version: str = ""
    #: digest of what the stage's outputs derive from: its config, the hoicap version, the upstream stage's
    #: fingerprint and its own inputs (the input's identity, the prompts); "" (schema 1) never matches
    fingerprint: str = ""
    #: the frames this stage flagged, {frame_name: [reasons]} (its part of the manifest's ``flags``)
    flags: dict[str, list[str]] = Field(default_factory=dict)


class ScanDoc(Strict):
    """The contents of ``manifest.json``."""

    format: Literal["hoicap.scan"] = FORMAT
    schema_version: int = SCHEMA_VERSION
    #: the input the scan was made from: {"path": ..., "kind": "session" | "video" | ...}
    input: dict[str, Any] = Field(default_factory=dict)
    #: name of the camera whose frames, intrinsics and poses the scan holds (the rig's reference)
    camera: str = "cam0"
    K: list[list[float]]
    #: [width, height] in pixels
    image_size: list[int]
    frame_names: list[str]
    label_names: dict[str, str] = Field(default_factory=dict)
    stages: dict[str, StageRecord] = Field(default_factory=dict)
    #: frames flagged by a stage: {frame_name: [reasons]}
    flags: dict[str, list[str]] = Field(default_factory=dict)

    @field_validator("image_size")
    @classmethod
    def _size(cls, v: list[int]) -> list[int]:
        if len(v) != 2 or min(v) <= 0:
            raise ValueError("expected [width, height] > 0")
        return v

    @field_validator("frame_names")
    @classmethod
    def _names(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError("frame names must be unique")
        if any(not n or "/" in n or "\x00" in n for n in v):
            raise ValueError("frame names must be non-empty file stems")
        return v


@dataclass(frozen=True)
class FramePoints:
    """The points of one frame, in the world frame."""

    xyz: np.ndarray  # float32 [N, 3] metres
    colors: np.ndarray  # uint8 [N, 3]
    confidence: np.ndarray  # float32 [N] in [0, 1]
    labels: np.ndarray  # uint8 [N]

    def __len__(self) -> int:
        return len(self.xyz)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _check_points(path: Path, arrays: dict[str, np.ndarray], label_names: dict[int, str]) -> FramePoints:
    dims: dict[str, int] = {}
    xyz = check_array(path, "xyz", arrays.get("xyz"), ("N", 3), np.float32, dims, finite=True)
    colors = check_array(path, "colors", arrays.get("colors"), ("N", 3), np.uint8, dims)
    conf = check_array(path, "confidence", arrays.get("confidence"), ("N",), np.float32, dims, finite=True)
    labels = check_array(path, "labels", arrays.get("labels"), ("N",), np.uint8, dims)
    if len(conf) and (conf.min() < 0 or conf.max() > 1):
        raise FormatError(path, f"must lie in [0, 1], found [{conf.min():.3g}, {conf.max():.3g}]", "confidence")
    check_labels(path, "labels", labels, label_names)
    return FramePoints(xyz, colors, conf, labels)


class Scan:
    """A reconstruction, read from its folder. Use :func:`hoicap.load` or :meth:`Scan.read`."""

    def __init__(self, root: Path, doc: ScanDoc, timestamps_ns: np.ndarray, cam_from_world: np.ndarray) -> None:
        self.root = root
        self.doc = doc
        self.timestamps_ns = timestamps_ns
        #: float64 [F, 4, 4]; all-NaN for frames that could not be posed
        self.cam_from_world = cam_from_world
        self.label_names: dict[int, str] = label_names_from_json(root / MANIFEST_FILE, doc.label_names)

    @classmethod
    def read(cls, path: str | Path) -> Scan:
        root = Path(path)
        file = root / MANIFEST_FILE
        if not file.is_file():
            raise NotFoundError(file, "scan manifest", "is this a scan folder?")
        raw = hio.read_json(file)
        check_header(file, raw, FORMAT, SCHEMA_VERSION)
        doc = parse_model(ScanDoc, file, raw)
        check_intrinsics(file, "K", doc.K)
        frames_path = root / FRAMES_FILE
        dims = {"F": len(doc.frame_names)}
        arrays = _load_npz(frames_path, {"timestamps_ns": (("F",), np.int64),
                                         "cam_from_world": (("F", 4, 4), (np.float64, np.float32))}, dict(dims))
        ts = check_array(frames_path, "timestamps_ns", arrays.get("timestamps_ns"), ("F",), np.int64, dims)
        if np.any(np.diff(ts) <= 0):
            raise FormatError(frames_path, "timestamps must increase", "timestamps_ns")
        poses = check_pose_stack(frames_path, "cam_from_world", arrays.get("cam_from_world"), dims, "F",
                                 allow_nan=True)
        return cls(root, doc, ts, poses.astype(np.float64))

    @property
    def K(self) -> np.ndarray:
        """Intrinsics [3, 3] of the scan's camera."""
        return np.asarray(self.doc.K, dtype=np.float64)

    @property
    def frame_names(self) -> list[str]:
        return self.doc.frame_names

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.doc.image_size[0]), int(self.doc.image_size[1])

    @property
    def stages(self) -> dict[str, StageRecord]:
        return self.doc.stages

    def __len__(self) -> int:
        return len(self.doc.frame_names)

    def _name(self, i: int) -> str:
        if not 0 <= i < len(self):
            raise InputError(f"frame {i} is out of range: the scan has {len(self)} frames (0..{len(self) - 1})")
        return self.doc.frame_names[i]

    def points(self, i: int) -> FramePoints:
        """World xyz, colours, confidence and labels of frame ``i``."""
        path = self.root / "points" / f"{self._name(i)}.npz"
        if not path.is_file():
            raise NotFoundError(path, "frame points", "the points stage has not run for this frame")
        return _check_points(path, _load_npz(path, POINTS_ARRAYS), self.label_names)

    def masks(self, i: int) -> np.ndarray | None:
        """Label map uint8 [H, W] of frame ``i``, or None before the mask stage ran."""
        path = self.root / "masks" / f"{self._name(i)}.png"
        if not path.is_file():
            return None
        m = hio.read_gray(path)
        if m.dtype != np.uint8 or m.shape != (self.image_size[1], self.image_size[0]):
            raise FormatError(path, f"expected uint8 [{self.image_size[1]}, {self.image_size[0]}], "
                              f"got {m.dtype} {m.shape}")
        check_labels(path, "labels", m, self.label_names)
        return m

    def depth(self, i: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Depth float32 [H, W] (m, NaN = none) and confidence [H, W] in [0, 1], or None before depth ran."""
        name = self._name(i)
        d, c = self.root / "depth" / f"{name}.png", self.root / "confidence" / f"{name}.png"
        if not d.is_file():
            return None
        return hio.depth_from_png(hio.read_gray(d)), hio.confidence_from_png(hio.read_gray(c))

    @property
    def posed(self) -> np.ndarray:
        """bool [F]: frames with a (finite) ``cam_from_world``."""
        return np.all(np.isfinite(self.cam_from_world.reshape(len(self), -1)), axis=1)

    def has_points(self, i: int) -> bool:
        """Whether frame ``i`` has a points file (the points stage wrote it)."""
        return (self.root / "points" / f"{self._name(i)}.npz").is_file()

    def summary(self) -> dict[str, Any]:
        """What ``hoicap inspect`` shows: frames, stages with configs, points per frame, labels."""
        posed = int(np.isfinite(self.cam_from_world[:, 0, 0]).sum())
        counts, conf_hist, label_counts = [], np.zeros(10, dtype=np.int64), {}
        for i in range(len(self)):
            if not (self.root / "points" / f"{self.frame_names[i]}.npz").is_file():
                counts.append(None)
                continue
            p = self.points(i)
            counts.append(len(p))
            conf_hist += np.histogram(p.confidence, bins=10, range=(0, 1))[0]
            for lab, n in zip(*np.unique(p.labels, return_counts=True), strict=True):
                label_counts[int(lab)] = label_counts.get(int(lab), 0) + int(n)
        files = [c for c in counts if c is not None]
        have = [c for c in files if c > 0]
        dur = float(self.timestamps_ns[-1] - self.timestamps_ns[0]) / 1e9 if len(self) > 1 else 0.0
        return {
            "kind": "scan", "path": str(self.root), "schema_version": self.doc.schema_version,
            "input": self.doc.input, "camera": self.doc.camera, "image_size": list(self.image_size),
            "frames": len(self), "posed_frames": posed, "duration_s": round(dur, 3),
            "stages": {k: v.model_dump() for k, v in self.doc.stages.items()},
            "label_names": {str(k): v for k, v in self.label_names.items()},
            # frames with at least one point (as `hoicap scan` counts them); min/median/max over those
            "points_per_frame": {"frames_with_points": len(have), "frames_with_points_file": len(files),
                                 "min": min(have) if have else None, "median": int(np.median(have)) if have else None,
                                 "max": max(have) if have else None},
            "points_by_label": {self.label_names.get(k, "background" if k == 0 else str(k)): v
                                for k, v in sorted(label_counts.items())},
            "confidence_histogram": {"bins": np.linspace(0, 1, 11).round(2).tolist(), "counts": conf_hist.tolist()},
            "flagged_frames": self.doc.flags,
            "problems": self.problems(),
        }

    def problems(self) -> list[str]:
        """Why this scan is not a valid result: stages that failed or never finished (empty when none)."""
        out = []
        for name, rec in self.doc.stages.items():
            if rec.status == "failed":
                out.append(f"stage '{name}' failed: {rec.info.get('error', 'no reason recorded')}")
            elif rec.status == "running":
                out.append(f"stage '{name}' did not finish (killed, or still running)")
        return out


def open_scan(scan_root: str | Path) -> Scan:
    """Read the scan at ``scan_root`` (one clear error when it is not a scan folder)."""
    root = Path(scan_root)
    if not root.exists():
        raise NotFoundError(root, "scan folder")
    if not (root / MANIFEST_FILE).is_file():
        raise InputError(f"{root} is not a scan (no manifest.json); give the folder `hoicap reconstruct` or "
                         "`hoicap scan` wrote")
    return Scan.read(root)


class ScanImages:
    """RGB frames of a scan, read from the session it was made from (a scan holds no RGB of its own).

    The session is ``manifest.input.session`` (a bare video recorded into ``SCAN/session``) or
    ``manifest.input.path`` (a session folder), else ``SCAN/session``; scan frame ``i`` is session frame
    ``stages.frames.inputs.session_frames[i]``. ``available`` is False (with ``why``) when none is found.
    """
    def __init__(self, scan: Scan) -> None:
        self.scan = scan
        self.session: Any = None
        self.why = ""
        self._frames: list[int] = []
        from hoicap.formats.session import Session

        inp = scan.doc.input
        candidates = [inp.get("session"), inp.get("path") if inp.get("kind") == "session" else None,
                      str(scan.root / "session")]
        for c in [Path(c) for c in candidates if c]:
            if (c / "session.json").is_file():
                try:
                    s = Session.read(c)
                    cam = s.camera(scan.doc.camera)
                except (FormatError, InputError, NotFoundError, ValueError) as e:
                    self.why = f"session {c} cannot be read: {e}"
                    continue
                if (cam.width, cam.height) != scan.image_size:
                    self.why = f"session {c} camera '{cam.name}' is {cam.width}x{cam.height}, the scan " \
                               f"{scan.image_size[0]}x{scan.image_size[1]}"
                    continue
                self.session, self.camera = s, cam
                break
        else:
            looked = ", ".join(str(c) for c in candidates if c)
            self.why = self.why or f"the scan's source session is not found (looked in: {looked})"
        frames_stage = scan.stages.get("frames")
        sel = frames_stage.inputs.get("session_frames") if frames_stage else None
        if isinstance(sel, list) and len(sel) == len(scan):
            self._frames = [int(k) for k in sel]
        else:
            self._frames = [int(n) if n.isdigit() else i for i, n in enumerate(scan.frame_names)]

    @property
    def available(self) -> bool:
        return self.session is not None

    @property
    def dist(self) -> list[float]:
        """OpenCV distortion of the scan's camera as the session records it ([] = none / unknown)."""
        return [float(d) for d in self.camera.dist] if self.available else []

    def rgb(self, i: int) -> np.ndarray | None:
        """RGB uint8 [H, W, 3] of scan frame ``i``, or None without a session."""
        if not self.available:
            return None
        return self.session.rgb(self.camera.name, self._frames[i])


#: ``SCAN/conditions/index.json``: the condition clips the condition stage built from the scan
CONDITIONS_DIR = "conditions"
CONDITION_INDEX = "index.json"
INDEX_FORMAT = "hoicap.condition-index"
#: 2 (this hoicap): ``skipped`` lists {name, reason, scan_frames, clip_frames}; 1 listed clip names
INDEX_VERSION = 2


def read_condition_index(scan_root: str | Path) -> list[dict[str, Any]] | None:
    """The clips of ``SCAN/conditions/index.json`` (name, file, scan_frames, flags), or None when absent."""
    path = Path(scan_root) / CONDITIONS_DIR / CONDITION_INDEX
    if not path.is_file():
        return None
    doc = hio.read_json(path)
    check_header(path, doc, INDEX_FORMAT, INDEX_VERSION)
    clips = doc.get("clips")
    if not isinstance(clips, list) or any(not isinstance(c, dict) or "name" not in c or "file" not in c
                                          for c in clips):
        raise FormatError(path, "expected a list of {name, file, scan_frames, flags}", "clips")
    for i, c in enumerate(clips):  # exports name their files after a clip: a name is a plain file stem
        if not isinstance(c["name"], str) or not c["name"] or c["name"] != Path(c["name"]).name \
                or c["name"] in (".", "..") or "\x00" in c["name"]:
            raise FormatError(path, f"clip name {c['name']!r} is not a file name", f"clips.{i}.name")
        hio.inside(path.parent, c["file"], f"clips.{i}.file", path)
    return clips


#: a scan's derived outputs, which a fresh scan (``--overwrite``) removes (``session`` is re-recorded instead)
SCAN_OUTPUTS = ("points", "depth", "confidence", "masks", "sfm", "conditions", "report")


def clear_scan(root: str | Path) -> None:
    """Drop a scan's outputs. Its manifest first loses every stage (so a crash here leaves a scan that reruns
    them all, still recognised as a scan), and goes last."""
    import shutil

    root = Path(root)
    file = root / MANIFEST_FILE
    if file.is_file():
        try:
            raw = hio.read_json(file)
        except FormatError:
            raw = None
        if isinstance(raw, dict):
            hio.atomic_write_json(file, {**raw, "stages": {}, "flags": {}})
    for name in SCAN_OUTPUTS:
        if (root / name).is_dir():
            shutil.rmtree(root / name)
    for name in ("frames.npz", "report.html", MANIFEST_FILE):
        (root / name).unlink(missing_ok=True)


#: the arrays of ``points/<frame>.npz``: {field: (shape, dtype)}
POINTS_ARRAYS: dict[str, tuple[tuple[Any, ...], Any]] = {
    "xyz": (("N", 3), np.float32), "colors": (("N", 3), np.uint8), "confidence": (("N",), np.float32),
    "labels": (("N",), np.uint8)}


def _load_npz(path: Path, specs: dict[str, tuple[tuple[Any, ...], Any]] | None = None,
              dims: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """The arrays of ``path``; with ``specs`` their declared shapes are checked before they are decompressed."""
    check = None if specs is None else lambda members: check_declared(path, members, specs, dims if dims else {})
    return hio.load_npz(path, check=check)


class ScanWriter:
    """Creates or reopens a scan folder; stages record themselves with :meth:`stage`."""

    def __init__(self, root: str | Path, doc: ScanDoc, timestamps_ns: np.ndarray,
                 cam_from_world: np.ndarray | None = None) -> None:
        self.root = Path(root)
        self.doc = doc
        ts = np.asarray(timestamps_ns, dtype=np.int64)
        if ts.shape != (len(doc.frame_names),):
            raise InputError(f"{len(doc.frame_names)} frame names but {ts.shape} timestamps")
        self.timestamps_ns = ts
        #: float64 [F, 4, 4]; all-NaN rows until a pose stage sets them
        self.cam_from_world = (np.full((len(ts), 4, 4), np.nan) if cam_from_world is None
                               else np.asarray(cam_from_world, dtype=np.float64))
        self.label_names = label_names_from_json(self.root / MANIFEST_FILE, doc.label_names)
        self._running: str | None = None
        self._staged: dict[str, Path] = {}

    @classmethod
    def create(cls, root: str | Path, *, K: np.ndarray, image_size: tuple[int, int], frame_names: list[str],
               timestamps_ns: np.ndarray, input: dict[str, Any], camera: str = "cam0",
               label_names: dict[int, str] | None = None) -> ScanWriter:
        """Start a new scan (the folder may exist: its manifest and poses are replaced, not read)."""
        doc = ScanDoc(input=input, camera=camera, K=np.asarray(K, dtype=np.float64).tolist(),
                      image_size=[int(image_size[0]), int(image_size[1])], frame_names=list(frame_names),
                      label_names={str(k): v for k, v in (label_names or {}).items()})
        w = cls(root, doc, timestamps_ns)
        w.save()
        return w

    @classmethod
    def open(cls, root: str | Path) -> ScanWriter:
        """Reopen an existing scan to resume or add stages (a schema 1 scan: every stage is stale, its flags go)."""
        scan = Scan.read(root)
        if scan.doc.schema_version < SCHEMA_VERSION:
            scan.doc.schema_version = SCHEMA_VERSION
            scan.doc.flags = {}  # set by stages that all rerun (no fingerprints), which set them again
        return cls(root, scan.doc, scan.timestamps_ns, scan.cam_from_world.copy())

    def save(self) -> None:
        """Write ``frames.npz`` then ``manifest.json``, each atomically."""
        hio.atomic_save_npz(self.root / FRAMES_FILE,
                            {"timestamps_ns": self.timestamps_ns, "cam_from_world": self.cam_from_world})
        hio.atomic_write_json(self.root / MANIFEST_FILE, self.doc.model_dump(mode="json"))

    def set_label_names(self, label_names: dict[int, str]) -> None:
        self.doc.label_names = {str(k): v for k, v in label_names.items()}
        self.label_names = dict(label_names)

    def set_poses(self, cam_from_world: np.ndarray) -> None:
        """Per-frame ``cam_from_world`` [F, 4, 4] (rows of NaN for unposed frames)."""
        T = np.asarray(cam_from_world, dtype=np.float64)
        if T.shape != self.cam_from_world.shape:
            raise InputError(f"expected poses of shape {self.cam_from_world.shape}, got {T.shape}")
        check_pose_stack(self.root / FRAMES_FILE, "cam_from_world", T, {"F": len(T)}, "F", allow_nan=True)
        self.cam_from_world = T

    def write_points(self, i: int, xyz: np.ndarray, colors: np.ndarray, confidence: np.ndarray,
                     labels: np.ndarray) -> Path:
        """Write frame ``i``'s world points (validated first); returns the file."""
        path = self.folder("points") / f"{self.doc.frame_names[i]}.npz"
        arrays = {"xyz": np.asarray(xyz, np.float32), "colors": np.asarray(colors, np.uint8),
                  "confidence": np.asarray(confidence, np.float32), "labels": np.asarray(labels, np.uint8)}
        _check_points(path, arrays, self.label_names)
        hio.atomic_save_npz(path, arrays, level=POINTS_NPZ_LEVEL)
        return path

    def write_mask(self, i: int, labels: np.ndarray) -> Path:
        """Write frame ``i``'s label map uint8 [H, W]."""
        path = self.folder("masks") / f"{self.doc.frame_names[i]}.png"
        W, H = self.doc.image_size
        if labels.shape != (H, W):
            raise InputError(f"mask must be [{H}, {W}], got {labels.shape}")
        check_labels(path, "labels", labels, self.label_names)
        hio.write_gray(path, np.asarray(labels, dtype=np.uint8))
        return path

    def write_depth(self, i: int, depth_m: np.ndarray, confidence: np.ndarray) -> None:
        """Write frame ``i``'s depth (m) and confidence ([0, 1])."""
        name = self.doc.frame_names[i]
        hio.write_gray(self.folder("confidence") / f"{name}.png", hio.confidence_to_png(confidence))
        hio.write_gray(self.folder("depth") / f"{name}.png", hio.depth_to_png(depth_m))

    def folder(self, name: str) -> Path:
        """Where the per-frame files of output ``name`` (points, masks, depth, confidence) are written now:
        ``SCAN/.NAME.partial`` while a stage that began them with :meth:`begin_outputs` runs, else ``SCAN/NAME``."""
        return self._staged.get(name, self.root / name)

    def begin_outputs(self, *names: str) -> None:
        """Write outputs ``names`` aside until the running stage finishes: then they replace the old folders
        whole; a failed stage leaves the old ones (and its partial folders are removed)."""
        import shutil

        for name in names:
            partial = self.root / f".{name}.partial"
            if partial.exists():
                shutil.rmtree(partial)  # a killed run's
            partial.mkdir(parents=True)
            self._staged[name] = partial

    def _end_outputs(self, keep: bool) -> None:
        import shutil

        for name, partial in self._staged.items():
            if keep:
                hio.replace_directory(partial, self.root / name)
            else:
                shutil.rmtree(partial, ignore_errors=True)
        self._staged = {}

    def stage_done(self, name: str) -> bool:
        rec = self.doc.stages.get(name)
        return rec is not None and rec.status == "done"

    def fingerprint(self, config: dict[str, Any], upstream: str | None, inputs: Any = None) -> str:
        """The fingerprint a stage with ``config`` would record now: its config, the hoicap version, the
        fingerprint of the ``upstream`` stage (None: the scan's input, ``input["fingerprint"]``) and ``inputs``
        (what else it reads: prompts, a folder's identity)."""
        from hoicap import __version__
        from hoicap.outdir import digest

        if upstream is None:
            up = str(self.doc.input.get("fingerprint", ""))
        else:
            rec = self.doc.stages.get(upstream)
            up = rec.fingerprint if rec is not None and rec.status == "done" else ""
        return digest({"config": config, "version": __version__, "upstream": up, "inputs": inputs})

    def stage_current(self, name: str, config: dict[str, Any], finished: bool = True, *,
                      fingerprint: str | None = None) -> bool:
        """Whether stage ``name`` ran with exactly ``config`` under this hoicap version and (``finished``) is done:
        a rerun skips it; with ``finished=False`` a killed run of it may resume. With ``fingerprint``
        (:meth:`fingerprint`), the record's must match too: another input reruns the stage."""
        from hoicap import __version__

        rec = self.doc.stages.get(name)
        return (rec is not None and (rec.status == "done" or not finished) and rec.config == config
                and rec.version == __version__ and (fingerprint is None or rec.fingerprint == fingerprint))

    def start_stage(self, name: str, config: dict[str, Any], inputs: dict[str, Any] | None = None,
                    fingerprint: str = "") -> None:
        """Record stage ``name`` as running; the flags its earlier run set are dropped (it sets them again)."""
        from hoicap import __version__

        old = self.doc.stages.get(name)
        if old is not None:
            for frame, reasons in old.flags.items():
                left = list(self.doc.flags.get(frame, []))
                for r in reasons:
                    if r in left:
                        left.remove(r)
                if left:
                    self.doc.flags[frame] = left
                else:
                    self.doc.flags.pop(frame, None)
        self.doc.stages[name] = StageRecord(status="running", config=config, inputs=inputs or {}, started=_now(),
                                            version=__version__, fingerprint=fingerprint)
        self._running = name
        self.save()

    def finish_stage(self, name: str, info: dict[str, Any] | None = None, failed: bool = False) -> None:
        self._end_outputs(keep=not failed)
        rec = self.doc.stages[name]
        rec.status = "failed" if failed else "done"
        rec.info = info or {}
        rec.finished = _now()
        self._running = None
        self.save()

    def flag(self, i: int, reason: str) -> None:
        """Flag frame ``i`` (recorded under the running stage too, so that its rerun drops the flag)."""
        name = self.doc.frame_names[i]
        self.doc.flags.setdefault(name, []).append(reason)
        rec = self.doc.stages.get(self._running) if self._running else None
        if rec is not None:
            rec.flags.setdefault(name, []).append(reason)
