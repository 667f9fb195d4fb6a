"""ConditionClip: one HVG-3D condition package (format ``hoicap.condition``, schema version 1).

On disk, ``NAME.npz`` holds the arrays below plus ``meta``, a JSON string (no
pickles: it loads with ``allow_pickle=False``). Beside it lie the clip's
reference frame ``NAME.png`` (its first frame) and its RGB video ``NAME.mp4``.

=================  ==============  ===================================================
field              dtype, shape    meaning
=================  ==============  ===================================================
points             float32 T,P,3   normalised points, P = 8192: ``(world - center) / scale``
labels             uint8 T,P       0 unused, 1 left hand, 2 right hand, 3.. objects
colors             uint8 T,P,3     RGB of each point
n_real             int32 T         distinct real points before resampling to P
center             float64 3       world-frame centre of the clip's bounding box (m)
scale              float64         radius (m) that maps the clip into the unit sphere
K                  float64 3,3     intrinsics of the clip's camera (pixels of ``image_size``)
cam_from_world     float64 T,4,4   per-frame camera pose
image_size         int32 2         [width, height]
fps                float64         clip frame rate
timestamps_ns      int64 T         source timestamp of every frame
=================  ==============  ===================================================

``meta``: ``format``, ``schema_version``, ``prompt``, ``label_names``, ``params``
(every parameter used), ``provenance`` (input, stages, versions), ``flags``,
``reference`` and ``video`` (file names beside the npz).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import CONDITION_POINTS, HAND_LABELS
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

FORMAT = "hoicap.condition"
SCHEMA_VERSION = 1
SUFFIX = ".npz"
#: {field: (shape, dtype)} of the arrays, as their .npy headers must declare them
DECLARED: dict[str, tuple[tuple[Any, ...], Any]] = {
    "points": (("T", "P", 3), np.float32), "labels": (("T", "P"), np.uint8), "colors": (("T", "P", 3), np.uint8),
    "n_real": (("T",), (np.int32, np.int64)), "center": ((3,), (np.float64, np.float32)),
    "scale": ((), (np.float64, np.float32)), "K": ((3, 3), None), "cam_from_world": (("T", 4, 4), None),
    "image_size": ((2,), (np.int32, np.int64)), "fps": ((), (np.float64, np.float32)),
    "timestamps_ns": (("T",), np.int64)}
ARRAY_FIELDS = ("points", "labels", "colors", "n_real", "center", "scale", "K", "cam_from_world", "image_size",
                "fps", "timestamps_ns")


@dataclass
class ConditionClip:
    """An HVG-3D condition clip; see the module docstring for the fields and units."""

    points: np.ndarray
    labels: np.ndarray
    colors: np.ndarray
    n_real: np.ndarray
    center: np.ndarray
    scale: float
    K: np.ndarray
    cam_from_world: np.ndarray
    image_size: tuple[int, int]
    fps: float
    timestamps_ns: np.ndarray
    prompt: str = ""
    label_names: dict[int, str] = field(default_factory=lambda: dict(HAND_LABELS))
    params: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    flags: dict[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION
    #: where the clip was read from (None for a clip built in memory)
    path: Path | None = None
    reference_name: str | None = None
    video_name: str | None = None

    # -- construction -----------------------------------------------------------------------------
    @staticmethod
    def normalisation(world_points: np.ndarray) -> tuple[np.ndarray, float]:
        """Per-clip ``(center, scale)`` of world points [..., 3]: bounding-box centre, unit-sphere radius."""
        pts = np.asarray(world_points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise InputError("cannot normalise: no points, or points with NaN")
        center = (pts.min(axis=0) + pts.max(axis=0)) / 2
        scale = float(np.linalg.norm(pts - center, axis=1).max())
        return center, scale if scale > 0 else 1.0

    @classmethod
    def from_world(cls, world_points: np.ndarray, **fields: Any) -> ConditionClip:
        """Build a clip from world-frame points [T, P, 3], computing the clip's normalisation."""
        center, scale = cls.normalisation(world_points)
        pts = ((np.asarray(world_points, dtype=np.float64) - center) / scale).astype(np.float32)
        return cls(points=pts, center=center, scale=scale, **fields)

    # -- derived ----------------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.points.shape[0])

    def world_points(self) -> np.ndarray:
        """Points in the world frame, float64 [T, P, 3] (metres): ``points * scale + center``."""
        return self.points.astype(np.float64) * self.scale + self.center

    @property
    def reference(self) -> Path | None:
        """Path of the reference frame PNG beside the clip (None if not read from disk)."""
        return None if self.path is None or self.reference_name is None else self.path.parent / self.reference_name

    @property
    def video(self) -> Path | None:
        """Path of the clip's RGB video beside the clip (None if not read from disk)."""
        return None if self.path is None or self.video_name is None else self.path.parent / self.video_name

    # -- validation -------------------------------------------------------------------------------
    def validate(self, path: Path | str = "<memory>") -> None:
        """Check every field; raises :class:`FormatError` naming the field."""
        path = Path(path)
        dims: dict[str, int] = {"P": CONDITION_POINTS}
        check_array(path, "points", self.points, ("T", "P", 3), np.float32, dims, finite=True)
        if dims["T"] < 1:
            raise FormatError(path, "a clip needs at least one frame", "points")
        labels = check_array(path, "labels", self.labels, ("T", "P"), np.uint8, dims)
        check_labels(path, "labels", labels, self.label_names)
        check_array(path, "colors", self.colors, ("T", "P", 3), np.uint8, dims)
        n_real = check_array(path, "n_real", self.n_real, ("T",), (np.int32, np.int64), dims)
        if np.any(n_real < 0):
            raise FormatError(path, "real point counts must be >= 0", "n_real")
        check_array(path, "center", self.center, (3,), (np.float64, np.float32), finite=True)
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise FormatError(path, f"must be a finite positive radius in metres, got {self.scale}", "scale")
        check_intrinsics(path, "K", self.K)
        check_pose_stack(path, "cam_from_world", self.cam_from_world, dims, "T")
        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise FormatError(path, f"expected [width, height] > 0, got {self.image_size}", "image_size")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise FormatError(path, f"must be > 0, got {self.fps}", "fps")
        ts = check_array(path, "timestamps_ns", self.timestamps_ns, ("T",), np.int64, dims)
        if np.any(np.diff(ts) <= 0):
            raise FormatError(path, "timestamps must increase", "timestamps_ns")
        if not isinstance(self.prompt, str):
            raise FormatError(path, f"expected a string, got {type(self.prompt).__name__}", "prompt")

    # -- IO ---------------------------------------------------------------------------------------
    def meta(self) -> dict[str, Any]:
        return {"format": FORMAT, "schema_version": SCHEMA_VERSION, "prompt": self.prompt,
                "label_names": {str(k): v for k, v in self.label_names.items()}, "params": self.params,
                "provenance": self.provenance, "flags": self.flags, "reference": self.reference_name,
                "video": self.video_name}

    def write(self, path: str | Path) -> Path:
        """Validate, then write ``path`` (``.npz``) atomically; returns the path."""
        path = Path(path)
        if path.suffix != SUFFIX:
            raise InputError(f"a condition clip is written as {SUFFIX}, got {path.name}")
        self.validate(path)
        arrays = {
            "points": self.points, "labels": self.labels, "colors": self.colors,
            "n_real": np.asarray(self.n_real, dtype=np.int32), "center": np.asarray(self.center, dtype=np.float64),
            "scale": np.float64(self.scale), "K": np.asarray(self.K, dtype=np.float64),
            "cam_from_world": np.asarray(self.cam_from_world, dtype=np.float64),
            "image_size": np.asarray(self.image_size, dtype=np.int32), "fps": np.float64(self.fps),
            "timestamps_ns": np.asarray(self.timestamps_ns, dtype=np.int64),
            "meta": np.array(hio.dumps_json(self.meta())),
        }
        hio.atomic_save_npz(path, arrays)
        self.path = path
        return path

    @staticmethod
    def _load(path: Path, meta_only: bool) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The npz's arrays (none with ``meta_only``: npz members decompress one by one) and its checked meta."""
        if not path.is_file():
            raise NotFoundError(path, "condition clip")

        def declared(members: dict[str, tuple[tuple[int, ...], np.dtype]]) -> None:
            if "meta" not in members:
                raise FormatError(path, "missing (not a hoicap condition clip?)", "meta")
            if members["meta"][1].kind != "U" or members["meta"][1].itemsize > 4 * hio.MAX_JSON_BYTES:
                raise FormatError(path, f"expected a JSON string, got {members['meta'][1]}", "meta")
            if not meta_only:  # every array's shape and dtype from its header, before any is decompressed
                check_declared(path, members, DECLARED, {"P": CONDITION_POINTS})

        arrays = hio.load_npz(path, names=["meta"] if meta_only else None, check=declared)
        try:
            meta = json.load(io.StringIO(str(arrays["meta"])))
        except json.JSONDecodeError as e:
            raise FormatError(path, f"is not valid JSON ({e})", "meta") from None
        check_header(path, meta, FORMAT, SCHEMA_VERSION)
        for key in ("reference", "video"):  # file names beside the clip: refused when they lead elsewhere
            if meta.get(key) is not None:
                hio.inside(path.parent, meta[key], f"meta.{key}", path)
        return arrays, meta

    @classmethod
    def read_meta(cls, path: str | Path) -> dict[str, Any]:
        """The clip's ``meta`` alone (format and schema checked), without decompressing its arrays."""
        return cls._load(Path(path), meta_only=True)[1]

    @classmethod
    def read(cls, path: str | Path) -> ConditionClip:
        """Read and validate a clip."""
        path = Path(path)
        arrays, meta = cls._load(path, meta_only=False)
        for name in ARRAY_FIELDS:
            if name not in arrays:
                raise FormatError(path, "missing", name)
        size = check_array(path, "image_size", arrays["image_size"], (2,), (np.int32, np.int64))
        for name in ("scale", "fps"):
            check_array(path, name, arrays[name], (), (np.float64, np.float32))
        clip = cls(
            points=arrays["points"], labels=arrays["labels"], colors=arrays["colors"], n_real=arrays["n_real"],
            center=arrays["center"], scale=float(arrays["scale"]), K=arrays["K"],
            cam_from_world=arrays["cam_from_world"], image_size=(int(size[0]), int(size[1])),
            fps=float(arrays["fps"]), timestamps_ns=arrays["timestamps_ns"], prompt=meta.get("prompt", ""),
            label_names=label_names_from_json(path, meta.get("label_names", {})),
            params=meta.get("params", {}), provenance=meta.get("provenance", {}), flags=meta.get("flags", {}),
            schema_version=meta["schema_version"], path=path,
            reference_name=meta.get("reference"), video_name=meta.get("video"),
        )
        clip.validate(path)
        return clip

    def summary(self) -> dict[str, Any]:
        """What ``hoicap inspect`` shows."""
        per_label = {self.label_names.get(int(k), str(int(k))): int(v)
                     for k, v in zip(*np.unique(self.labels, return_counts=True), strict=True)}
        return {
            "kind": "condition", "path": str(self.path), "schema_version": self.schema_version,
            "frames": self.num_frames, "points_per_frame": int(self.points.shape[1]), "fps": self.fps,
            "duration_s": round(float(self.timestamps_ns[-1] - self.timestamps_ns[0]) / 1e9, 3),
            "image_size": list(self.image_size), "prompt": self.prompt,
            "label_names": {str(k): v for k, v in self.label_names.items()},
            "points_by_label": per_label,
            "n_real": {"min": int(self.n_real.min()), "median": int(np.median(self.n_real)),
                       "max": int(self.n_real.max())},
            "center_m": np.round(self.center, 4).tolist(), "scale_m": round(self.scale, 4),
            "reference": str(self.reference) if self.reference else None,
            "reference_exists": bool(self.reference and self.reference.is_file()),
            "video": str(self.video) if self.video else None,
            "video_exists": bool(self.video and self.video.is_file()),
            "params": self.params, "provenance": self.provenance, "flags": self.flags,
        }
