"""Session: what a capture records (format ``hoicap.session``, schema version 2; version 1 reads unchanged).

Layout (docs/formats.md has every field)::

    SESSION/
      session.json            metadata, cameras, streams, status
      <camera>/frames.csv     index,timestamp_ns,rgb,depth,confidence[,width,height] (one row per frame; the
                              size columns only for a ``collection`` camera: photos whose sizes may differ)
      <camera>/rgb/000000.png RGB (PNG/JPEG), or one video file
      <camera>/depth/...png   uint16 millimetres, 0 = none          (optional)
      <camera>/confidence/... uint8, value/255 in [0, 1]             (optional)
      gt/                     ground truth (synthetic captures only, see :mod:`hoicap.formats.gt`)

The frame index is a CSV appended row by row while recording, so a crash loses
at most the frame being written; ``session.json`` says ``status: recording``
until the writer finalises it to ``complete``.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from hoicap import io as hio
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.formats._check import check_header
from hoicap.formats._model import Strict, parse_model

FORMAT = "hoicap.session"
#: 2 added ``collection`` cameras (per-frame sizes in frames.csv); a session without one is written as version 1
SCHEMA_VERSION = 2
SESSION_FILE = "session.json"
FRAMES_FILE = "frames.csv"
FRAME_COLUMNS = ("index", "timestamp_ns", "rgb", "depth", "confidence")
#: frames.csv of a ``collection`` camera: each photo's own size (pixels)
SIZE_COLUMNS = ("width", "height")
#: rgb (required), depth, confidence: per frame; imu: one CSV of samples; poses: per-frame poses given by the
#: input (a dataset's tracked poses), not estimated by hoicap
STREAMS = ("rgb", "depth", "confidence", "imu", "poses")
IMAGE_ENCODINGS = ("png", "jpeg", "png16-mm", "png8-unit")
IMU_COLUMNS = ("timestamp_ns", "ax", "ay", "az", "gx", "gy", "gz")


class Stream(Strict):
    """One stream of a camera: where its data lies and how it is encoded."""

    encoding: Literal["png", "jpeg", "video", "png16-mm", "png8-unit", "csv-imu", "npz-poses"]
    #: folder (image encodings) or file (``video``), relative to the session folder
    path: str
    #: depth PNG values per metre (``png16-mm``: 1000); finite and > 0 when given
    scale: float | None = None
    #: what the values mean (e.g. how a device's confidence was mapped to [0, 1])
    meaning: str = ""

    @field_validator("scale")
    @classmethod
    def _scale(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"depth scale must be a finite number of values per metre > 0 (1000 for "
                             f"millimetres), got {v}; fix it in session.json")
        return v


#: How far (in image sizes) the principal point may lie outside the image before K is refused: a K of another
#: resolution (e.g. the sensor's full size for a scaled stream) puts it there.
PRINCIPAL_POINT_MARGIN = 0.5


class CameraInfo(Strict):
    """A camera of the session: intrinsics, distortion, pose in the rig, streams."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    serial: str = ""
    model: str = ""
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    #: pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels; None = unknown
    K: list[list[float]] | None = None
    #: OpenCV distortion (k1, k2, p1, p2[, k3...]); empty = none
    dist: list[float] = Field(default_factory=list)
    #: rig extrinsics: 4x4 ``cam_from_rig`` (the rig frame is the reference camera's); None = unknown
    cam_from_rig: list[list[float]] | None = None
    fps: float | None = Field(default=None, gt=0)
    #: a photo collection, not a video: no frame rate (timestamps are nominal, 1 s apart in name order) and the
    #: photos may differ in size (each frame's own in frames.csv; ``width``/``height`` are the first photo's)
    collection: bool = False
    streams: dict[str, Stream]

    @field_validator("K")
    @classmethod
    def _k(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is not None:
            K = np.asarray(v, dtype=np.float64)
            if K.shape == (3, 3) and not np.isfinite(K).all():
                raise ValueError("holds NaN or infinite values; calibrate the camera again or give a finite K")
            if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
                raise ValueError("expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        return v

    @field_validator("cam_from_rig")
    @classmethod
    def _pose(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is not None:
            T = np.asarray(v, dtype=np.float64)
            if T.shape == (4, 4) and not np.isfinite(T).all():
                raise ValueError("holds NaN or infinite values; run `hoicap calibrate rig` again")
            if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]):
                raise ValueError("expected a 4x4 rigid transform with last row [0, 0, 0, 1]")
            R = T[:3, :3]
            if np.abs(R @ R.T - np.eye(3)).max() > 1e-4:
                raise ValueError("rotation part is not orthonormal")
        return v

    @field_validator("streams")
    @classmethod
    def _streams(cls, v: dict[str, Stream]) -> dict[str, Stream]:
        if "rgb" not in v:
            raise ValueError("every camera needs an 'rgb' stream")
        unknown = set(v) - set(STREAMS)
        if unknown:
            raise ValueError(f"unknown streams {sorted(unknown)}; known: {', '.join(STREAMS)}")
        return v

    @model_validator(mode="after")
    def _principal_point(self) -> CameraInfo:
        if self.K is not None:
            cx, cy = self.K[0][2], self.K[1][2]
            m = PRINCIPAL_POINT_MARGIN
            if not (-m * self.width <= cx <= (1 + m) * self.width and -m * self.height <= cy <= (1 + m) * self.height):
                raise ValueError(f"K: principal point ({cx:g}, {cy:g}) lies far outside the {self.width}x"
                                 f"{self.height} image; is K for another resolution? Scale K to the stream's size")
        return self

    @property
    def intrinsics(self) -> np.ndarray | None:
        """K as a float64 [3, 3] array, or None when unknown."""
        return None if self.K is None else np.asarray(self.K, dtype=np.float64)

    @property
    def rig_pose(self) -> np.ndarray | None:
        """``cam_from_rig`` as float64 [4, 4], or None."""
        return None if self.cam_from_rig is None else np.asarray(self.cam_from_rig, dtype=np.float64)

    @property
    def has_depth(self) -> bool:
        return "depth" in self.streams

    @property
    def frame_columns(self) -> tuple[str, ...]:
        """The header of this camera's frames.csv."""
        return FRAME_COLUMNS + SIZE_COLUMNS if self.collection else FRAME_COLUMNS


class Take(Strict):
    """What a lab records with a take."""

    #: the task's text description; becomes the condition clip's prompt
    task: str = ""
    objects: list[str] = Field(default_factory=list)
    operator: str = ""
    take: int | None = None
    notes: str = ""


class SessionDoc(Strict):
    """The contents of ``session.json``."""

    format: Literal["hoicap.session"] = FORMAT
    schema_version: int = SCHEMA_VERSION
    created: str = ""
    status: Literal["recording", "complete"] = "recording"
    #: where the frames came from: {"kind": "synthetic" | "file" | "v4l2" | "oak", ...parameters}
    source: dict[str, Any] = Field(default_factory=dict)
    take: Take = Field(default_factory=Take)
    cameras: list[CameraInfo]
    #: per-camera synchronisation report (clock offsets in ns, dropped frames)
    sync: dict[str, Any] = Field(default_factory=dict)
    #: True when ``gt/`` holds ground truth (synthetic captures)
    has_gt: bool = False
    #: what was done to the session after recording (``hoicap session repair``, calibration), oldest first
    history: list[dict[str, Any]] = Field(default_factory=list)

    @field_validator("cameras")
    @classmethod
    def _cams(cls, v: list[CameraInfo]) -> list[CameraInfo]:
        if not v:
            raise ValueError("a session needs at least one camera")
        names = [c.name for c in v]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        return v


@dataclass(frozen=True)
class FrameIndex:
    """The frames of one camera: timestamps (int64 ns) and file names per stream."""

    timestamps_ns: np.ndarray
    rgb: list[str]
    depth: list[str]
    confidence: list[str]
    #: per-frame (width, height) in pixels, int [F, 2]; None = every frame has the camera's size
    sizes: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.timestamps_ns)


def _read_frames_csv(path: Path, camera: CameraInfo) -> FrameIndex:
    if not path.is_file():
        raise FormatError(path, f"frame index of camera '{camera.name}' is missing")
    hio.check_file_size(path, hio.MAX_INDEX_BYTES, "frame index")
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise FormatError(path, f"is not UTF-8 text ({e}); the file is corrupt") from None
    rows = list(csv.reader(io.StringIO(text)))
    columns = camera.frame_columns
    if not rows or tuple(rows[0]) != columns:
        raise FormatError(path, f"expected header {','.join(columns)}", "header")
    if text and not text.endswith("\n"):
        raise FormatError(path, "last row is truncated (no newline); run `hoicap session repair`", "rows")
    ts: list[int] = []
    cols: dict[str, list[str]] = {"rgb": [], "depth": [], "confidence": []}
    sizes: list[tuple[int, int]] = []
    for n, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            raise FormatError(path, f"line {n}: expected {len(columns)} columns, got {len(row)}", "rows")
        try:
            index, t = int(row[0]), int(row[1])
        except ValueError:
            raise FormatError(path, f"line {n}: index and timestamp_ns must be integers", "rows") from None
        if not -2**63 <= t < 2**63:
            raise FormatError(path, f"line {n}: timestamp {t} ns does not fit int64", "timestamp_ns")
        if index != n - 2:
            raise FormatError(path, f"line {n}: frame index {index}, expected {n - 2}", "index")
        if ts and t <= ts[-1]:
            raise FormatError(path, f"line {n}: timestamps must increase ({t} after {ts[-1]})", "timestamp_ns")
        ts.append(t)
        for key, value in zip(("rgb", "depth", "confidence"), row[2:5], strict=True):
            if key in camera.streams and not value:
                raise FormatError(path, f"line {n}: no {key} file although the camera has a {key} stream",
                                  key)
            cols[key].append(value)
        if camera.collection:
            try:
                size = int(row[5]), int(row[6])
            except ValueError:
                size = (0, 0)
            if min(size) <= 0:
                raise FormatError(path, f"line {n}: width and height must be positive integers", "width")
            sizes.append(size)
    return FrameIndex(np.asarray(ts, dtype=np.int64), cols["rgb"], cols["depth"], cols["confidence"],
                      np.asarray(sizes, dtype=np.int64).reshape(-1, 2) if camera.collection else None)


def _check_entries(path: Path, camera: CameraInfo, index: FrameIndex) -> None:
    """Every file named in a frame index stays inside its stream folder (checked from the text: frame files are
    resolved, symlinks followed, when they are read); a video's rgb entries are frame numbers."""
    for key in ("rgb", "depth", "confidence"):
        stream = camera.streams.get(key)
        if stream is None:
            continue
        entries = getattr(index, key)
        if stream.encoding == "video":
            bad = next((e for e in entries if not (e.isascii() and e.isdigit())), None)
            if bad is not None:
                raise FormatError(path, f"entry {bad!r} is not a frame number of the video", key)
            continue
        for entry in entries:
            if "/" in entry or entry in ("", ".", "..") or "\x00" in entry:  # a plain file name needs no more
                hio.inside(stream.path, entry, key, path, resolve=False)


def check_depth_png(path: Path, raw: np.ndarray, hw: tuple[int, int], field: str = "depth") -> None:
    """Refuse a depth image that is not uint16 ``[H, W]`` of the camera's size (e.g. an 8-bit PNG, which is no
    millimetre map, or depth of another resolution)."""
    if raw.dtype != np.uint16:
        raise FormatError(path, f"depth PNG is {raw.dtype.itemsize * 8}-bit; depth must be a 16-bit PNG of "
                          "millimetres (or the stream's scale): re-export it as uint16", field)
    if raw.shape != hw:
        raise FormatError(path, f"depth is {raw.shape[1]}x{raw.shape[0]} but the camera is {hw[1]}x{hw[0]}; "
                          "give depth registered to the RGB frames at their size", field)


class Session:
    """A recorded session, read from its folder. Use :func:`hoicap.load` or :meth:`Session.read`.

    Frame data is read lazily, one frame at a time.
    """

    def __init__(self, root: Path, doc: SessionDoc, frames: dict[str, FrameIndex]) -> None:
        self.root = root
        self.doc = doc
        self._frames = frames
        self._gt: Any = None
        self._video_cache: dict[str, Any] = {}

    @classmethod
    def read(cls, path: str | Path, allow_incomplete: bool = False) -> Session:
        """Read and validate a session folder (or its ``session.json``)."""
        root = Path(path)
        if root.name == SESSION_FILE:
            root = root.parent
        file = root / SESSION_FILE
        if not file.is_file():
            raise NotFoundError(file, "session file", "is this a session folder?")
        raw = hio.read_json(file)
        check_header(file, raw, FORMAT, SCHEMA_VERSION)
        doc = parse_model(SessionDoc, file, raw)
        if doc.status != "complete" and not allow_incomplete:
            raise FormatError(file, "the session was not finalised (recording stopped abnormally); "
                              "run `hoicap session repair` on it", "status")
        frames = {}
        for cam in doc.cameras:
            index = _read_frames_csv(root / cam.name / FRAMES_FILE, cam)
            for key, stream in cam.streams.items():
                target = hio.inside(root, stream.path, f"{cam.name}.streams.{key}.path", file)
                if stream.encoding in ("video", "csv-imu", "npz-poses"):
                    if not target.is_file():
                        raise FormatError(file, f"{key} file {target} is missing", f"{cam.name}.streams.{key}")
                elif not target.is_dir():
                    raise FormatError(file, f"stream folder {target} is missing", f"{cam.name}.streams.{key}")
            _check_entries(root / cam.name / FRAMES_FILE, cam, index)
            frames[cam.name] = index
        return cls(root, doc, frames)

    # -- metadata ---------------------------------------------------------------------------------
    @property
    def cameras(self) -> list[CameraInfo]:
        return self.doc.cameras

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.doc.cameras]

    def camera(self, name: str | None = None) -> CameraInfo:
        """The camera called ``name`` (default: the first, the rig's reference)."""
        if name is None:
            return self.doc.cameras[0]
        for cam in self.doc.cameras:
            if cam.name == name:
                return cam
        raise InputError(f"no camera '{name}' in {self.root}; cameras: {', '.join(self.camera_names)}")

    @property
    def take(self) -> Take:
        return self.doc.take

    @property
    def status(self) -> str:
        return self.doc.status

    def frames(self, camera: str | None = None) -> FrameIndex:
        """The frame index (timestamps and file names) of a camera."""
        return self._frames[self.camera(camera).name]

    def num_frames(self, camera: str | None = None) -> int:
        return len(self.frames(camera))

    def timestamps_ns(self, camera: str | None = None) -> np.ndarray:
        """Frame timestamps of a camera, int64 ns [F]."""
        return self.frames(camera).timestamps_ns

    def frame_size(self, camera: str | None, i: int) -> tuple[int, int]:
        """(width, height) in pixels of frame ``i`` (a collection's photos may differ; others: the camera's)."""
        cam = self.camera(camera)
        self._check_index(cam, i)
        sizes = self._frames[cam.name].sizes
        return (cam.width, cam.height) if sizes is None else (int(sizes[i, 0]), int(sizes[i, 1]))

    def mixed_sizes(self, camera: str | None = None) -> bool:
        """True when the frames of ``camera`` do not all have one size (a collection of photos)."""
        sizes = self.frames(camera).sizes
        return sizes is not None and len(np.unique(sizes, axis=0)) > 1

    def duration_s(self, camera: str | None = None) -> float:
        ts = self.timestamps_ns(camera)
        return float(ts[-1] - ts[0]) / 1e9 if len(ts) > 1 else 0.0

    # -- frame data -------------------------------------------------------------------------------
    def _check_index(self, camera: CameraInfo, i: int) -> None:
        n = len(self._frames[camera.name])
        if not 0 <= i < n:
            raise InputError(f"frame {i} is out of range: camera '{camera.name}' has {n} frames (0..{n - 1})")

    def rgb(self, camera: str | None, i: int) -> np.ndarray:
        """RGB uint8 [H, W, 3] of frame ``i``."""
        cam = self.camera(camera)
        self._check_index(cam, i)
        stream = cam.streams["rgb"]
        if stream.encoding == "video":
            return self._video_frame(cam, i)
        return hio.read_rgb(self._file(cam, "rgb", i))

    def _file(self, cam: CameraInfo, key: str, i: int) -> Path:
        """The ``key`` file of frame ``i``, refused unless it resolves inside its stream folder."""
        folder = self.root / cam.streams[key].path
        return hio.inside(folder, getattr(self._frames[cam.name], key)[i], key, self.root / cam.name / FRAMES_FILE)

    def _video_frame(self, cam: CameraInfo, i: int) -> np.ndarray:
        from hoicap.video import VideoReader

        reader = self._video_cache.get(cam.name)
        if reader is None:
            reader = self._video_cache[cam.name] = VideoReader(self.root / cam.streams["rgb"].path)
        return reader.frame(int(self._frames[cam.name].rgb[i]))

    def depth(self, camera: str | None, i: int) -> np.ndarray | None:
        """Depth float32 [H, W] in metres (NaN = no measurement), or None without a depth stream."""
        cam = self.camera(camera)
        self._check_index(cam, i)
        stream = cam.streams.get("depth")
        if stream is None:
            return None
        path = self._file(cam, "depth", i)
        raw = hio.read_gray(path)
        check_depth_png(path, raw, (cam.height, cam.width), f"{cam.name}.streams.depth")
        return hio.depth_from_png(raw, hio.DEPTH_SCALE_MM if stream.scale is None else stream.scale)

    def confidence(self, camera: str | None, i: int) -> np.ndarray | None:
        """Confidence float32 [H, W] in [0, 1], or None without a confidence stream."""
        cam = self.camera(camera)
        self._check_index(cam, i)
        stream = cam.streams.get("confidence")
        if stream is None:
            return None
        return hio.confidence_from_png(hio.read_gray(self._file(cam, "confidence", i)))

    def poses(self, camera: str | None = None) -> np.ndarray | None:
        """Per-frame ``cam_from_world`` [F, 4, 4] given by the input (e.g. a dataset's tracked poses), or None."""
        cam = self.camera(camera)
        stream = cam.streams.get("poses")
        if stream is None:
            return None
        from hoicap.formats._check import check_pose_stack

        path = self.root / stream.path
        try:
            with np.load(path, allow_pickle=False) as z:
                poses = z["cam_from_world"]
        except Exception as e:  # noqa: BLE001 - BadZipFile, KeyError, EOFError
            raise FormatError(path, f"cannot be read ({type(e).__name__}: {e})") from None
        return check_pose_stack(path, "cam_from_world", poses, {"F": self.num_frames(cam.name)}, "F", allow_nan=True)

    def imu(self, camera: str | None = None) -> np.ndarray | None:
        """IMU samples [N, 7]: timestamp_ns, accelerometer (m/s^2, xyz), gyroscope (rad/s, xyz); or None."""
        cam = self.camera(camera)
        stream = cam.streams.get("imu")
        if stream is None:
            return None
        path = self.root / stream.path
        try:
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as e:
            raise FormatError(path, f"is not a valid IMU CSV ({e})") from None
        if data.size and data.shape[1] != len(IMU_COLUMNS):
            raise FormatError(path, f"expected columns {','.join(IMU_COLUMNS)}")
        return data.reshape(-1, len(IMU_COLUMNS))

    # -- ground truth -----------------------------------------------------------------------------
    @property
    def gt(self) -> Any:
        """Ground truth (:class:`hoicap.formats.gt.GroundTruth`) of a synthetic capture, else None."""
        if not self.doc.has_gt:
            return None
        if self._gt is None:
            from hoicap.formats.gt import GroundTruth

            self._gt = GroundTruth.read(self.root / "gt")
        return self._gt

    def summary(self) -> dict[str, Any]:
        """What ``hoicap inspect`` shows."""
        cams = []
        for cam in self.cameras:
            ts = self.timestamps_ns(cam.name)
            cams.append({
                "name": cam.name, "serial": cam.serial, "model": cam.model, "size": [cam.width, cam.height],
                "K": cam.K, "dist": cam.dist, "streams": sorted(cam.streams), "frames": len(ts),
                "duration_s": None if cam.collection else round(self.duration_s(cam.name), 3),
                "fps": round((len(ts) - 1) / self.duration_s(cam.name), 3) if len(ts) > 1 and not cam.collection
                else None,
                "collection": cam.collection,
                "sizes": (sorted({tuple(int(v) for v in wh) for wh in self.frames(cam.name).sizes})
                          if cam.collection else None),
                "rig_pose": cam.cam_from_rig is not None,
            })
        return {"kind": "session", "path": str(self.root), "schema_version": self.doc.schema_version,
                "status": self.doc.status, "source": self.doc.source, "take": self.doc.take.model_dump(),
                "cameras": cams, "ground_truth": self.doc.has_gt}


class SessionWriter:
    """Writes a session frame by frame; crash-safe (see the module docstring).

    Usage::

        with SessionWriter(out, cameras, source={"kind": "file"}) as w:
            w.add_frame("cam0", t_ns, rgb, depth=d, confidence=c)
    """

    def __init__(self, root: str | Path, cameras: Sequence[CameraInfo], source: dict[str, Any] | None = None,
                 take: Take | None = None, overwrite: bool = False, rgb_format: str = "png",
                 created: str | None = None) -> None:
        self.root = Path(root)
        if (self.root / SESSION_FILE).exists() and not overwrite:
            raise InputError(f"{self.root} already holds a session; pass --overwrite to replace it")
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"{self.root} exists and is not a folder")
        if rgb_format not in ("png", "jpg"):
            raise InputError(f"rgb_format must be png or jpg, got {rgb_format!r}")
        self.rgb_ext = rgb_format
        self.root.mkdir(parents=True, exist_ok=True)
        self.doc = SessionDoc(created=created or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                              source=dict(source or {}), take=take or Take(), cameras=list(cameras))
        # version 2 only where it is needed: a session without a collection camera stays readable by version 1
        self.doc.schema_version = SCHEMA_VERSION if any(c.collection for c in self.doc.cameras) else 1
        self._counts: dict[str, int] = {}
        self._last_ts: dict[str, int] = {}
        self._csv: dict[str, Any] = {}
        self._imu: dict[str, Any] = {}
        self._poses: dict[str, list[np.ndarray]] = {}
        self._ts: dict[str, list[int]] = {c.name: [] for c in self.doc.cameras}
        for cam in self.doc.cameras:
            cam_dir = self.root / cam.name
            cam_dir.mkdir(parents=True, exist_ok=True)
            for stream in cam.streams.values():
                if stream.encoding in IMAGE_ENCODINGS:
                    (self.root / stream.path).mkdir(parents=True, exist_ok=True)
            f = open(cam_dir / FRAMES_FILE, "w", newline="")  # noqa: SIM115 - closed in close()
            f.write(",".join(cam.frame_columns) + "\n")
            f.flush()
            self._csv[cam.name] = f
            self._counts[cam.name] = 0
            if "imu" in cam.streams:
                g = open(self.root / cam.streams["imu"].path, "w", newline="")  # noqa: SIM115
                g.write(",".join(IMU_COLUMNS) + "\n")
                g.flush()
                self._imu[cam.name] = g
        self._write_doc()

    @staticmethod
    def camera(name: str, width: int, height: int, K: np.ndarray | None, *, depth: bool = False,
               confidence: bool = False, rgb_encoding: str = "png", imu: bool = False, poses: bool = False,
               **kw: Any) -> CameraInfo:
        """A :class:`CameraInfo` with the standard stream folders under ``<name>/``."""
        streams = {"rgb": Stream(encoding=rgb_encoding, path=f"{name}/rgb")}  # type: ignore[arg-type]
        if imu:
            streams["imu"] = Stream(encoding="csv-imu", path=f"{name}/imu.csv",
                                    meaning="accelerometer m/s^2, gyroscope rad/s, device axes")
        if poses:
            streams["poses"] = Stream(encoding="npz-poses", path=f"{name}/poses.npz",
                                      meaning=kw.pop("poses_meaning", "cam_from_world given by the input"))
        if depth:
            streams["depth"] = Stream(encoding="png16-mm", path=f"{name}/depth", scale=hio.DEPTH_SCALE_MM)
        meaning = kw.pop("confidence_meaning", "")
        if confidence:
            streams["confidence"] = Stream(encoding="png8-unit", path=f"{name}/confidence", meaning=meaning)
        K_list = None if K is None else np.asarray(K, dtype=np.float64).tolist()
        try:
            return CameraInfo(name=name, width=width, height=height, K=K_list, streams=streams, **kw)
        except ValidationError as e:  # e.g. --intrinsics for another resolution: one line, the field named
            err = e.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            raise InputError(f"camera '{name}' ({width}x{height}): {where + ': ' if where else ''}{err['msg']}; "
                             "check the intrinsics or calibration given") from None

    def _write_doc(self) -> None:
        hio.atomic_write_json(self.root / SESSION_FILE, self.doc.model_dump(mode="json"))

    def add_frame(self, camera: str, timestamp_ns: int, rgb: np.ndarray, depth: np.ndarray | None = None,
                  confidence: np.ndarray | None = None) -> int:
        """Write one frame of ``camera``; returns its index. Depth in metres, confidence in [0, 1]."""
        cam = next((c for c in self.doc.cameras if c.name == camera), None)
        if cam is None:
            raise InputError(f"unknown camera '{camera}'")
        if rgb.shape[:2] != (cam.height, cam.width) and not cam.collection:
            raise InputError(f"camera '{camera}' is {cam.width}x{cam.height}, frame is "
                             f"{rgb.shape[1]}x{rgb.shape[0]}")
        timestamp_ns = int(timestamp_ns)
        if camera in self._last_ts and timestamp_ns <= self._last_ts[camera]:
            raise InputError(f"camera '{camera}': timestamp {timestamp_ns} ns does not increase "
                             f"(last {self._last_ts[camera]} ns)")
        i = self._counts[camera]
        name = f"{i:06d}"
        row = [str(i), str(timestamp_ns), f"{name}.{self.rgb_ext}", "", ""]
        if cam.collection:
            row += [str(rgb.shape[1]), str(rgb.shape[0])]
        hio.write_rgb(self.root / cam.streams["rgb"].path / row[2], rgb)
        for col, key, data, encode in ((3, "depth", depth, hio.depth_to_png),
                                       (4, "confidence", confidence, hio.confidence_to_png)):
            if key in cam.streams:
                if data is None:
                    raise InputError(f"camera '{camera}' has a {key} stream: every frame needs {key}")
                row[col] = f"{name}.png"
                hio.write_gray(self.root / cam.streams[key].path / row[col], encode(data))
        f = self._csv[camera]
        f.write(",".join(row) + "\n")
        f.flush()
        os.fsync(f.fileno())
        self._counts[camera] = i + 1
        self._last_ts[camera] = timestamp_ns
        self._ts[camera].append(timestamp_ns)
        return i

    def add_imu(self, camera: str, samples: np.ndarray) -> None:
        """Append IMU samples [N, 7] (timestamp_ns, ax, ay, az in m/s^2, gx, gy, gz in rad/s)."""
        f = self._imu.get(camera)
        if f is None:
            raise InputError(f"camera '{camera}' has no imu stream")
        samples = np.asarray(samples, dtype=np.float64).reshape(-1, len(IMU_COLUMNS))
        for row in samples:
            f.write(f"{int(row[0])}," + ",".join(f"{v:.9g}" for v in row[1:]) + "\n")
        f.flush()

    def add_pose(self, camera: str, cam_from_world: np.ndarray) -> None:
        """The pose [4, 4] (given by the input) of the frame last added to ``camera``; written on close."""
        cam = next((c for c in self.doc.cameras if c.name == camera), None)
        if cam is None or "poses" not in cam.streams:
            raise InputError(f"camera '{camera}' has no poses stream")
        self._poses.setdefault(camera, []).append(np.asarray(cam_from_world, dtype=np.float64).reshape(4, 4))

    def timestamps_ns(self, camera: str) -> np.ndarray:
        """Timestamps of the frames written so far to ``camera``, int64 [F]."""
        return np.asarray(self._ts[camera], dtype=np.int64)

    @property
    def counts(self) -> dict[str, int]:
        """Frames written so far per camera."""
        return dict(self._counts)

    def close_files(self) -> None:
        """Close the index files without finalising (the session stays 'recording')."""
        self._close_files()

    def _close_files(self) -> None:
        for f in [*self._csv.values(), *self._imu.values()]:
            if not f.closed:
                f.close()

    def close(self, status: str = "complete") -> Path:
        """Close the frame index files and finalise ``session.json``; returns the session folder."""
        self._close_files()
        for camera, pose_list in self._poses.items():
            poses = np.stack(pose_list)
            if len(poses) != self._counts[camera]:
                raise InputError(f"camera '{camera}': {len(poses)} poses for {self._counts[camera]} frames")
            cam = next(c for c in self.doc.cameras if c.name == camera)
            hio.atomic_save_npz(self.root / cam.streams["poses"].path, {"cam_from_world": poses})
        if status == "complete":
            empty = [n for n, c in self._counts.items() if c == 0]
            if empty:
                raise InputError(f"cameras {empty} recorded no frames; the session is left as 'recording'")
        self.doc.status = status  # type: ignore[assignment]
        self._write_doc()
        return self.root

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:  # leave it marked 'recording': a reader refuses it until it is repaired
            self._close_files()
