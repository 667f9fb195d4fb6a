"""Ground truth of a synthetic session (format ``hoicap.gt``, schema version 1), in ``SESSION/gt/``.

Layout::

    gt/gt.json                 cameras (K, distortion, size), label names, objects, scene parameters
    gt/arrays.npz              timestamps_ns [F] int64; cam_from_world__<camera> [F, 4, 4];
                               hand_joints [F, 2, 21, 3] world metres (hand 0 left, 1 right; NaN = absent);
                               joints_2d__<camera> [F, 2, 21, 2] pixels (NaN = absent);
                               object_poses [F, O, 4, 4] ``world_from_object``
    gt/points/000000.npz       xyz float32 [N, 3] world, labels uint8 [N] (surface samples per instance),
                               optional normals float32 [N, 3] (unit, outward)
    gt/masks/<camera>/000000.png   uint8 instance labels
    gt/depth/<camera>/000000.png   uint16 noise-free depth, ``depth_scale`` values per metre (0 = none)
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from hoicap import io as hio
from hoicap.errors import InputError, NotFoundError
from hoicap.formats._check import (
    check_array,
    check_declared,
    check_header,
    check_intrinsics,
    check_pose_stack,
    label_names_from_json,
)
from hoicap.formats._model import Strict, parse_model

FORMAT = "hoicap.gt"
SCHEMA_VERSION = 1
GT_DEPTH_SCALE = 4000.0  # 0.25 mm steps, as TACO


class GTCamera(Strict):
    K: list[list[float]]
    dist: list[float] = Field(default_factory=list)
    width: int = Field(gt=0)
    height: int = Field(gt=0)


class GTDoc(Strict):
    format: Literal["hoicap.gt"] = FORMAT
    schema_version: int = SCHEMA_VERSION
    num_frames: int = Field(gt=0)
    cameras: dict[str, GTCamera]
    label_names: dict[str, str]
    depth_scale: float = GT_DEPTH_SCALE
    objects: list[dict[str, Any]] = Field(default_factory=list)
    scene: dict[str, Any] = Field(default_factory=dict)


class GroundTruth:
    """Read access to ``gt/``; see the module docstring for the layout."""

    def __init__(self, root: Path, doc: GTDoc, arrays: dict[str, np.ndarray]) -> None:
        self.root = root
        self.doc = doc
        self._arrays = arrays
        self.label_names: dict[int, str] = label_names_from_json(root / "gt.json", doc.label_names)

    @classmethod
    def read(cls, root: str | Path) -> GroundTruth:
        root = Path(root)
        file = root / "gt.json"
        if not file.is_file():
            raise NotFoundError(file, "ground-truth file")
        raw = hio.read_json(file)
        check_header(file, raw, FORMAT, SCHEMA_VERSION)
        doc = parse_model(GTDoc, file, raw)
        npz_path = root / "arrays.npz"
        if not npz_path.is_file():
            raise NotFoundError(npz_path, "ground-truth arrays")
        arrays = hio.load_npz(npz_path)
        for name, cam in doc.cameras.items():
            check_intrinsics(file, f"cameras.{name}.K", cam.K)
        dims = {"F": doc.num_frames}
        check_array(npz_path, "timestamps_ns", arrays.get("timestamps_ns"), ("F",), np.int64, dims)
        for cam in doc.cameras:
            check_pose_stack(npz_path, f"cam_from_world__{cam}", arrays.get(f"cam_from_world__{cam}"), dims, "F")
            check_array(npz_path, f"joints_2d__{cam}", arrays.get(f"joints_2d__{cam}"), ("F", 2, 21, 2),
                        (np.float64, np.float32), dims)
        check_array(npz_path, "hand_joints", arrays.get("hand_joints"), ("F", 2, 21, 3),
                    (np.float64, np.float32), dims)
        check_array(npz_path, "object_poses", arrays.get("object_poses"), ("F", len(doc.objects), 4, 4),
                    (np.float64, np.float32), dims, finite=True)
        return cls(root, doc, arrays)

    @property
    def num_frames(self) -> int:
        return self.doc.num_frames

    @property
    def timestamps_ns(self) -> np.ndarray:
        """int64 [F]."""
        return self._arrays["timestamps_ns"]

    @property
    def camera_names(self) -> list[str]:
        return list(self.doc.cameras)

    def _cam(self, camera: str) -> GTCamera:
        if camera not in self.doc.cameras:
            raise InputError(f"no camera '{camera}' in the ground truth; cameras: {', '.join(self.doc.cameras)}")
        return self.doc.cameras[camera]

    def _frame(self, i: int) -> int:
        if not 0 <= i < self.num_frames:
            raise InputError(f"frame {i} is out of range (0..{self.num_frames - 1})")
        return i

    def K(self, camera: str) -> np.ndarray:
        """Intrinsics [3, 3] of ``camera``."""
        return np.asarray(self._cam(camera).K, dtype=np.float64)

    def dist(self, camera: str) -> np.ndarray:
        """OpenCV distortion coefficients of ``camera`` (empty = none)."""
        return np.asarray(self._cam(camera).dist, dtype=np.float64)

    def cam_from_world(self, camera: str) -> np.ndarray:
        """Per-frame ``cam_from_world`` [F, 4, 4] of ``camera``."""
        self._cam(camera)
        return self._arrays[f"cam_from_world__{camera}"]

    def hand_joints(self, frame: int) -> np.ndarray:
        """World hand joints [2, 21, 3] (m; index 0 left, 1 right; NaN where the hand is absent)."""
        return self._arrays["hand_joints"][self._frame(frame)]

    def joints_2d(self, camera: str, frame: int) -> np.ndarray:
        """Projected hand joints [2, 21, 2] in pixels of ``camera`` (distortion applied; NaN = absent)."""
        self._cam(camera)
        return self._arrays[f"joints_2d__{camera}"][self._frame(frame)]

    def object_poses(self, frame: int) -> np.ndarray:
        """``world_from_object`` [O, 4, 4] of every object (order of ``doc.objects``)."""
        return self._arrays["object_poses"][self._frame(frame)]

    def points(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Surface samples of the labelled instances: world xyz float32 [N, 3], labels uint8 [N]."""
        path = self.root / "points" / f"{self._frame(frame):06d}.npz"
        arrays = self._points(path)
        return arrays["xyz"], arrays["labels"]

    @staticmethod
    def _points(path: Path) -> dict[str, np.ndarray]:
        if not path.is_file():
            raise NotFoundError(path, "ground-truth points")
        dims: dict[str, int] = {}
        return hio.load_npz(path, check=lambda m: check_declared(
            path, m, {"xyz": (("N", 3), np.float32), "labels": (("N",), np.uint8)}, dims))

    def normals(self, frame: int) -> np.ndarray | None:
        """Unit outward surface normals float32 [N, 3] of :meth:`points`, or None when not recorded."""
        path = self.root / "points" / f"{self._frame(frame):06d}.npz"
        arrays = self._points(path)
        normals = arrays.get("normals")
        if normals is not None:
            check_array(path, "normals", normals, (len(arrays["xyz"]), 3), np.float32)
        return normals

    def masks(self, camera: str, frame: int) -> np.ndarray:
        """Instance label map uint8 [H, W] of ``camera`` at ``frame``."""
        self._cam(camera)
        return hio.read_gray(self.root / "masks" / camera / f"{self._frame(frame):06d}.png")

    def depth(self, camera: str, frame: int) -> np.ndarray:
        """Noise-free depth float32 [H, W] in metres (NaN = nothing hit)."""
        self._cam(camera)
        raw = hio.read_gray(self.root / "depth" / camera / f"{self._frame(frame):06d}.png")
        return hio.depth_from_png(raw, self.doc.depth_scale)


class GroundTruthWriter:
    """Writes ``gt/`` frame by frame, then the arrays and ``gt.json`` in :meth:`finish`."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def write_frame(self, frame: int, xyz: np.ndarray, labels: np.ndarray, masks: Mapping[str, np.ndarray],
                    depth: Mapping[str, np.ndarray], normals: np.ndarray | None = None) -> None:
        """Per-frame data: GT points (world m) with labels (and optional normals [N, 3]), label maps and
        noise-free depth (m) per camera."""
        name = f"{frame:06d}"
        arrays = {"xyz": np.asarray(xyz, dtype=np.float32), "labels": np.asarray(labels, np.uint8)}
        if normals is not None:
            if np.shape(normals) != arrays["xyz"].shape:
                raise InputError(f"normals must have the shape of xyz {arrays['xyz'].shape}, got {np.shape(normals)}")
            arrays["normals"] = np.asarray(normals, dtype=np.float32)
        hio.atomic_save_npz(self.root / "points" / f"{name}.npz", arrays)
        for cam, m in masks.items():
            hio.write_gray(self.root / "masks" / cam / f"{name}.png", np.asarray(m, dtype=np.uint8))
        for cam, d in depth.items():
            mm = np.rint(np.nan_to_num(d, nan=0.0) * GT_DEPTH_SCALE)
            mm[(mm < 0) | (mm > 65535)] = 0
            hio.write_gray(self.root / "depth" / cam / f"{name}.png", mm.astype(np.uint16))

    def finish(self, *, timestamps_ns: np.ndarray, cameras: Mapping[str, GTCamera],
               cam_from_world: Mapping[str, np.ndarray], hand_joints: np.ndarray,
               joints_2d: Mapping[str, np.ndarray], object_poses: np.ndarray,
               label_names: Mapping[int, str], objects: list[dict[str, Any]],
               scene: dict[str, Any] | None = None) -> None:
        """Write ``arrays.npz`` and ``gt.json`` (last, so an unfinished ``gt/`` does not read)."""
        arrays: dict[str, np.ndarray] = {
            "timestamps_ns": np.asarray(timestamps_ns, dtype=np.int64),
            "hand_joints": np.asarray(hand_joints, dtype=np.float64),
            "object_poses": np.asarray(object_poses, dtype=np.float64),
        }
        for cam in cameras:
            arrays[f"cam_from_world__{cam}"] = np.asarray(cam_from_world[cam], dtype=np.float64)
            arrays[f"joints_2d__{cam}"] = np.asarray(joints_2d[cam], dtype=np.float64)
        hio.atomic_save_npz(self.root / "arrays.npz", arrays)
        doc = GTDoc(num_frames=len(arrays["timestamps_ns"]), cameras=dict(cameras),
                    label_names={str(k): v for k, v in label_names.items()}, objects=objects,
                    scene=scene or {})
        hio.atomic_write_json(self.root / "gt.json", doc.model_dump(mode="json"))
