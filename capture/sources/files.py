"""File sources: videos, image folders, and the RGB-D / multi-view dataset layouts labs already have.

=================  ======================================================================  ============
layout             what the folder holds                                                    depth scale
=================  ======================================================================  ============
video              any FFmpeg-readable file; timestamps from the container (VFR kept)      -
images             a folder of .png/.jpg; timestamps from Unix-time names or ``--fps``;     -
                   without either a photo collection (name order, sizes may differ)
tum                ``rgb.txt``, ``depth.txt`` (+ ``groundtruth.txt``), TUM RGB-D            5000 / m
7scenes            ``frame-XXXXXX.color.jpg/.depth.png/.pose.txt``, ``camera-intrinsics``   1000 / m (mm)
taco-ego           ``color.mp4`` + ``egocentric_depth.avi`` (16-bit), TACO egocentric       4000 / m
taco-allo / rig    one video (or image folder) per camera + ``calibration.json`` (K, R, T)  -
=================  ======================================================================  ============

Everything is read lazily, frame by frame.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.capture.sources.base import Frame, Source, SourceInfo
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.formats.session import CameraInfo, SessionWriter, check_depth_png
from hoicap.geometry import invert_pose
from hoicap.log import get_logger

log = get_logger("capture")

VIDEO_EXTS = {".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".ts"}
IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
TUM_DEPTH_SCALE = 5000.0
TACO_DEPTH_SCALE = 4000.0
SEVEN_SCENES_DEPTH_SCALE = 1000.0
SEVEN_SCENES_FPS = 30.0
SEVEN_SCENES_K = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
#: TUM RGB-D intrinsics per sensor (vision.in.tum.de "File Formats"); the default PrimeSense values otherwise
TUM_K = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
    "default": (525.0, 525.0, 319.5, 239.5),
}
ASSOCIATE_TOLERANCE_NS = 20_000_000  # TUM associate.py's 0.02 s


def parse_intrinsics(value: str | Path | None) -> np.ndarray | None:
    """``"fx,fy,cx,cy"`` or a file (3x3 text matrix, or JSON with ``K``/``intrinsic_matrix``) -> K [3, 3]."""
    if value is None:
        return None
    text = str(value)
    if re.fullmatch(r"\s*[-+0-9.eE]+(\s*,\s*[-+0-9.eE]+){3}\s*", text):
        fx, fy, cx, cy = (float(v) for v in text.split(","))
        if fx <= 0 or fy <= 0:
            raise InputError(f"intrinsics {text!r}: fx and fy must be > 0")
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    path = Path(text)
    if not path.is_file():
        raise InputError(f"intrinsics {text!r}: give 'fx,fy,cx,cy' (pixels) or a file holding K")
    if path.suffix == ".json":
        doc = json.loads(path.read_text())
        if "K" in doc:
            K = np.asarray(doc["K"], dtype=np.float64).reshape(3, 3)
        elif "intrinsic_matrix" in doc:  # Open3D PinholeCameraIntrinsic JSON: column-major
            K = np.asarray(doc["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        else:
            raise FormatError(path, "expected a 'K' (3x3) or 'intrinsic_matrix' (Open3D) field")
    else:
        K = np.loadtxt(path).reshape(3, 3)
    if not np.isfinite(K).all():
        raise FormatError(path, f"K holds NaN or infinite values: {K.tolist()}; give a finite pinhole matrix", "K")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise FormatError(path, f"not a pinhole matrix: {K.tolist()}")
    return K


def _stem_number(name: str) -> float | None:
    try:
        return float(Path(name).stem)
    except ValueError:
        return None


def _natural_key(path: Path) -> list[Any]:
    """Sort key that orders ``img2`` before ``img10`` (digit runs compare as numbers)."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", path.name)]


class _Stream:
    """One camera's frames from files: rgb paths or a video, optional depth, timestamps.

    ``sizes``: per-frame (width, height) of a photo collection, whose photos may differ in size.
    """

    def __init__(self, name: str, timestamps_ns: np.ndarray, rgb: list[Path] | Path, width: int, height: int,
                 depth: list[Path | None] | Path | None = None, depth_scale: float = 1000.0,
                 poses: np.ndarray | None = None, sizes: list[tuple[int, int]] | None = None) -> None:
        self.name, self.timestamps_ns, self.rgb = name, timestamps_ns, rgb
        self.width, self.height = width, height
        self.depth, self.depth_scale, self.poses = depth, depth_scale, poses
        #: frames the video container declares (None: unknown or not a video), checked once it is decoded
        self.declared_frames: int | None = None
        #: what reading found wrong but did not stop the recording (copied into ``session.json`` ``source``)
        self.warnings: list[str] = []
        self.sizes = sizes
        #: a video's display rotation (degrees counter-clockwise, a multiple of 90): frames are turned upright
        self.rotation = 0

    def __iter__(self) -> Iterator[Frame]:
        if isinstance(self.rgb, list):
            timed: Iterator[tuple[int, np.ndarray]] = zip(
                (int(t) for t in self.timestamps_ns), (hio.read_rgb(p) for p in self.rgb), strict=False)
        else:  # a video: the timestamps of the decoded frames themselves (a packet may decode to no frame)
            timed = _video_rgb(self.rgb, self.rotation)
        if self.depth is None:
            depth_iter: Iterator[np.ndarray | None] = iter(lambda: None, 0)
        elif isinstance(self.depth, list):
            depth_iter = (None if p is None else hio.depth_from_png(self._depth_png(p), self.depth_scale)
                          for p in self.depth)
        else:
            depth_iter = (hio.depth_from_png(d, self.depth_scale) for d in _video_gray16(self.depth))
        t0: int | None = None
        last = -1
        i = -1
        for i, ((t, rgb), depth) in enumerate(zip(timed, depth_iter, strict=False)):
            t0 = t if t0 is None else t0
            t -= t0
            if t <= last:
                log.warning("camera %s: frame %d repeats timestamp %d ns; skipped", self.name, i, t)
                continue
            last = t
            if self.sizes is not None:  # a collection: each photo keeps its own size
                if (rgb.shape[1], rgb.shape[0]) != self.sizes[i]:
                    raise FormatError(Path(str(self.rgb[i])), f"decodes to {rgb.shape[1]}x{rgb.shape[0]}, its "  # type: ignore[index]
                                      f"header says {self.sizes[i][0]}x{self.sizes[i][1]}; re-save the image")
            elif rgb.shape[:2] != (self.height, self.width):
                raise FormatError(self.rgb[i] if isinstance(self.rgb, list) else self.rgb,
                                  f"frame {i} is {rgb.shape[1]}x{rgb.shape[0]}, the first was {self.width}x"
                                  f"{self.height}; all frames of a camera must have one size")
            if depth is not None and depth.shape != rgb.shape[:2]:
                raise InputError(f"camera {self.name}: depth is {depth.shape[1]}x{depth.shape[0]} but RGB is "
                                 f"{self.width}x{self.height}; depth must be registered to RGB")
            pose = None if self.poses is None else self.poses[i]
            conf = None if depth is None else np.isfinite(depth).astype(np.float32)
            yield Frame(self.name, int(t), rgb, depth=depth, confidence=conf, pose=pose)
        if self.declared_frames and i + 1 < self.declared_frames:
            msg = (f"camera {self.name}: {self.rgb} declares {self.declared_frames} frames but only {i + 1} decode; "
                   "the file is truncated (the session holds the frames that decode)")
            log.warning(msg)
            self.warnings.append(msg)


    def _depth_png(self, path: Path) -> np.ndarray:
        """A depth image of this camera: uint16 at the RGB size (an 8-bit PNG is no depth map)."""
        raw = hio.read_gray(path)
        check_depth_png(path, raw, (self.height, self.width))
        return raw


def _video_rgb(path: Path, rotation: int = 0) -> Iterator[tuple[int, np.ndarray]]:
    """``(timestamp_ns, rgb)`` of every frame, turned upright by ``rotation`` (degrees counter-clockwise)."""
    from hoicap.video import VideoReader

    k = (rotation // 90) % 4
    for t, rgb in VideoReader(path).frames():
        yield t, (np.ascontiguousarray(np.rot90(rgb, k)) if k else rgb)


def video_rotation(path: Path) -> int:
    """The display rotation of a video (its display-matrix side data, as phones record portrait video): the
    degrees counter-clockwise (0, 90, 180 or 270) that turn the stored frames upright; 0 when it has none."""
    import av

    from hoicap.video import _open

    c = _open(Path(path))
    try:
        frame = next(c.decode(video=0), None)
        deg = int(getattr(frame, "rotation", 0) or 0) if frame is not None else 0
    except av.error.FFmpegError:
        deg = 0
    finally:
        c.close()
    if deg % 90:
        log.warning("%s: display rotation %d degrees is not a multiple of 90; frames are read unrotated", path,
                    deg)
        return 0
    return deg % 360


def _video_gray16(path: Path) -> Iterator[np.ndarray]:
    import av

    with av.open(str(path)) as c:
        for frame in c.decode(video=0):
            yield frame.to_ndarray(format="gray16le")


def _video_timestamps(path: Path) -> tuple[np.ndarray, int, int]:
    """Packet timestamps (ns, from 0; an estimate of the frames: the frames' own are used when decoding) and
    the frame size of a video. Raises when the video holds no frame."""
    from hoicap.video import VideoReader

    reader = VideoReader(path)
    ts = reader.timestamps_ns()
    if len(ts) == 0 or next(reader.frames(), None) is None:
        raise FormatError(path, "holds no video frames")
    return ts - ts[0], reader.width, reader.height


def _declared_frames(path: Path) -> int | None:
    """The frame count a video's container declares (MP4/MOV sample tables), or None when it declares none."""
    import av

    with av.open(str(path)) as c:
        n = int(c.streams.video[0].frames or 0)
    return n or None


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image as :func:`hoicap.io.read_rgb` decodes it (EXIF orientation applied), from the
    header when Pillow can read it."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            w, h = im.size
            return (h, w) if im.getexif().get(0x0112, 1) in (5, 6, 7, 8) else (w, h)
    except Exception:  # noqa: BLE001 - any file Pillow cannot parse: decode it
        rgb = hio.read_rgb(path)
        return rgb.shape[1], rgb.shape[0]


class FileSource(Source):
    """Frames from files in one of the layouts of the module docstring (``layout="auto"`` detects it)."""

    LAYOUTS = ("auto", "video", "images", "tum", "7scenes", "taco-ego", "rig")

    def __init__(self, path: str | Path, layout: str = "auto", K: np.ndarray | None = None, fps: float | None = None,
                 depth_scale: float | None = None, calibration: str | Path | None = None,
                 calibration_units: str = "m", realtime: bool = False, fps_option: str = "--fps") -> None:
        """``fps_option``: the command-line option that gives ``fps`` (named in the errors)."""
        self.path = Path(path)
        self.fps_option = fps_option
        #: replay at the speed of the timestamps, like a live device (for testing live pipelines)
        self.realtime = self.live = realtime
        if layout not in self.LAYOUTS:
            raise InputError(f"unknown layout {layout!r}; choose from {', '.join(self.LAYOUTS)}")
        self.layout = layout
        self.K = K
        self.fps = fps
        if depth_scale is not None and not (np.isfinite(depth_scale) and depth_scale > 0):
            raise InputError(f"--depth-scale {depth_scale}: give the depth values per metre, a number > 0 "
                             "(1000 for millimetres, TUM 5000, TACO 4000)")
        self.depth_scale = depth_scale
        self.calibration = Path(calibration) if calibration else None
        if calibration_units not in ("m", "cm", "mm"):
            raise InputError(f"calibration units must be m, cm or mm, got {calibration_units!r}")
        self.calibration_units = calibration_units
        self._streams: list[_Stream] = []
        self._cameras: list[CameraInfo] = []

    # -- detection --------------------------------------------------------------------------------
    def detect(self) -> str:
        p = self.path
        if not p.exists():
            raise NotFoundError(p, "input", "give a video file or a folder of frames")
        if p.is_file():
            if p.suffix.lower() in VIDEO_EXTS:
                return "video"
            raise InputError(f"{p} is not a video (unknown extension {p.suffix!r}); give a video file "
                             f"({', '.join(sorted(VIDEO_EXTS))}) or a folder of frames")
        if (p / "rgb.txt").is_file() and (p / "depth.txt").is_file():
            return "tum"
        if any(p.glob("frame-*.color.*")):
            return "7scenes"
        if (p / "color.mp4").is_file() and (any(p.glob("*depth*.avi")) or any(p.glob("*depth*.mkv"))):
            return "taco-ego"
        if self.calibration or (p / "calibration.json").is_file():
            return "rig"
        if any(f.suffix.lower() in IMAGE_EXTS for f in p.iterdir()):
            return "images"
        raise InputError(f"{p} holds no video, images or known RGB-D layout (TUM rgb.txt/depth.txt, 7-Scenes "
                         "frame-*.color.jpg, TACO color.mp4 + egocentric_depth.avi, a rig with calibration.json)")

    # -- Source -----------------------------------------------------------------------------------
    def open(self) -> None:
        layout = self.detect() if self.layout == "auto" else self.layout
        self.layout = layout
        getattr(self, "_open_" + layout.replace("-", "_").replace("7", "seven_"))()
        if not self._streams:
            raise InputError(f"{self.path}: no frames found")
        for s in self._streams:
            if len(s.timestamps_ns) == 0:
                raise InputError(f"{self.path}: camera {s.name} has zero frames")
        log.info("file source %s: layout %s, %d camera(s), %s frames", self.path, layout, len(self._streams),
                 "/".join(str(len(s.timestamps_ns)) for s in self._streams))

    def cameras(self) -> list[CameraInfo]:
        return self._cameras

    def frames(self) -> Iterator[Frame]:
        if not self.realtime:
            yield from self._frames()
            return
        import time

        start: float | None = None
        t0 = 0
        for frame in self._frames():
            if start is None:
                start, t0 = time.monotonic(), frame.timestamp_ns
            delay = (frame.timestamp_ns - t0) / 1e9 - (time.monotonic() - start)
            if delay > 0:
                time.sleep(delay)
            yield frame

    def _frames(self) -> Iterator[Frame]:
        if len(self._streams) == 1:
            yield from self._streams[0]
            return
        # several cameras: merge by timestamp so a rig's frames arrive in time order
        import heapq

        iters = [iter(s) for s in self._streams]
        heap: list[tuple[int, int, Frame]] = []
        for k, it in enumerate(iters):
            f = next(it, None)
            if f is not None:
                heap.append((f.timestamp_ns, k, f))
        heapq.heapify(heap)
        while heap:
            _, k, f = heapq.heappop(heap)
            yield f
            nxt = next(iters[k], None)
            if nxt is not None:
                heapq.heappush(heap, (nxt.timestamp_ns, k, nxt))

    def info(self) -> SourceInfo:
        return SourceInfo("file", {"path": str(self.path.resolve()), "layout": self.layout, "fps": self.fps,
                                   "realtime": self.realtime,
                                   "depth_scale": self.depth_scale,
                                   "calibration": str(self.calibration) if self.calibration else None,
                                   "recording_key": self.recording_key()})

    def recording_key(self) -> dict[str, Any]:
        """What a recording of this source depends on: the input's identity (path, size, mtime, the content of
        its small files; :func:`hoicap.outdir.path_identity`) and the options; equal keys, equal sessions."""
        from hoicap.outdir import path_identity

        return {"identity": path_identity(self.path), "K": None if self.K is None else np.asarray(self.K).tolist(),
                "fps": self.fps, "depth_scale": self.depth_scale, "upright": 1,
                "calibration": None if self.calibration is None else path_identity(self.calibration)}

    # -- layouts ----------------------------------------------------------------------------------
    def _add(self, stream: _Stream, K: np.ndarray | None, depth: bool, **cam: Any) -> None:
        self._streams.append(stream)
        self._cameras.append(SessionWriter.camera(stream.name, stream.width, stream.height, K, depth=depth,
                                                  confidence=depth, poses=stream.poses is not None,
                                                  confidence_meaning="1 where the sensor gave depth, 0 where not"
                                                  if depth else "", **cam))

    def _open_video(self) -> None:
        ts, w, h = _video_timestamps(self.path)
        rotation = video_rotation(self.path)
        if rotation in (90, 270):
            w, h = h, w
        stream = _Stream("cam0", ts, self.path, w, h)
        stream.rotation = rotation
        if rotation:
            log.info("%s: the video carries a display rotation of %d degrees; frames are turned upright (%dx%d)",
                     self.path, rotation, w, h)
        stream.declared_frames = _declared_frames(self.path)
        self._add(stream, self.K, depth=False)

    @property
    def warnings(self) -> list[str]:
        """What reading the files found wrong without stopping the recording (e.g. a truncated video)."""
        return [w for s in self._streams for w in s.warnings]

    def _image_list(self, folder: Path) -> list[Path]:
        return sorted((f for f in folder.iterdir() if f.suffix.lower() in IMAGE_EXTS), key=lambda f: f.name)

    def _open_images(self) -> None:
        files = self._image_list(self.path)
        ts = self._folder_timestamps(files, collection=True)
        if ts is not None:  # frames of a video: a frame rate, or timestamps in the names
            w, h = _image_size(files[0])
            self._add(_Stream("cam0", ts, files, w, h), self.K, depth=False)
            return
        # a photo collection: no time, so no frame rate; the order is the names' (natural: img2 before img10)
        files = sorted(files, key=_natural_key)
        sizes = [_image_size(f) for f in files]
        distinct = sorted(set(sizes))
        if self.K is not None and len(distinct) > 1:
            raise InputError(f"{self.path}: --intrinsics give one camera but the photos have {len(distinct)} sizes "
                             f"({', '.join(f'{w}x{h}' for w, h in distinct[:4])}); leave --intrinsics out (SfM "
                             "estimates a camera per photo) or resize the photos to one size")
        ts = np.arange(len(files), dtype=np.int64) * 1_000_000_000  # nominal: one second apart, in name order
        log.info("%s: a photo collection of %d images (no frame rate; names give the order), %d size(s)", self.path,
                 len(files), len(distinct))
        self._add(_Stream("cam0", ts, files, *sizes[0], sizes=sizes), self.K, depth=False, collection=True)

    def _folder_timestamps(self, files: list[Path], collection: bool = False) -> np.ndarray | None:
        """Timestamps (ns) from the frame rate or Unix-time names; None (``collection``) when there are neither."""
        if self.fps:
            return np.rint(np.arange(len(files)) * 1e9 / self.fps).astype(np.int64)
        numbers = [_stem_number(f.name) for f in files]
        if all(n is not None for n in numbers) and len(set(numbers)) == len(numbers) and len(files) > 1:
            t = np.asarray(numbers, dtype=np.float64)
            if np.median(t) > 1e6:  # Unix-time names (TUM style): seconds
                return np.rint((t - t[0]) * 1e9).astype(np.int64)
        if collection:
            return None
        raise InputError(f"{files[0].parent}: image names carry no timestamps and the cameras of a rig must be "
                         f"synchronised; pass {self.fps_option} to give the frame rate")

    def _open_tum(self) -> None:
        def read_list(name: str) -> tuple[np.ndarray, list[str]]:
            rows = [ln.split() for ln in (self.path / name).read_text().splitlines()
                    if ln.strip() and not ln.startswith("#")]
            return np.array([round(float(r[0]) * 1e9) for r in rows], dtype=np.int64), [r[1] for r in rows]

        t_rgb, rgb = read_list("rgb.txt")
        t_d, dep = read_list("depth.txt")
        if len(t_rgb) == 0:
            raise InputError(f"{self.path}/rgb.txt lists no frames")
        j = np.searchsorted(t_d, t_rgb).clip(1, max(len(t_d) - 1, 1)) if len(t_d) > 1 else np.zeros(len(t_rgb), int)
        j = np.where(np.abs(t_d[j - 1] - t_rgb) < np.abs(t_d[j] - t_rgb), j - 1, j) if len(t_d) > 1 else j
        depth_files: list[Path | None] = [self.path / dep[k] if abs(t_d[k] - t) <= ASSOCIATE_TOLERANCE_NS else None
                                          for k, t in zip(j, t_rgb, strict=True)]
        keep = [i for i, d in enumerate(depth_files) if d is not None]
        if not keep:
            raise InputError(f"{self.path}: no depth frame lies within 20 ms of an RGB frame")
        if len(keep) < len(t_rgb):
            log.warning("TUM: %d RGB frames have no depth within 20 ms and are skipped", len(t_rgb) - len(keep))
        poses = None
        gt = self.path / "groundtruth.txt"
        if gt.is_file():
            poses = _tum_poses(gt, t_rgb[keep])
        rgb_files = [self.path / rgb[i] for i in keep]
        w, h = _image_size(rgb_files[0])
        K = self.K
        if K is None:
            key = next((k for k in TUM_K if k in self.path.resolve().as_posix()), "default")
            fx, fy, cx, cy = TUM_K[key]
            K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
            log.warning("TUM: intrinsics from the %s table (%s); pass --intrinsics to override", key, TUM_K[key])
        ts = t_rgb[keep] - t_rgb[keep][0]
        self._add(_Stream("cam0", ts, rgb_files, w, h, [depth_files[i] for i in keep],
                          self.depth_scale or TUM_DEPTH_SCALE, poses), K, depth=True)

    def _open_seven_scenes(self) -> None:
        colors = sorted(self.path.glob("frame-*.color.*"))
        numbers = [int(re.match(r"frame-(\d+)", c.name).group(1)) for c in colors]  # type: ignore[union-attr]
        depth = [self.path / f"frame-{n:06d}.depth.png" for n in numbers]
        missing = [d.name for d in depth if not d.is_file()]
        if missing:
            raise InputError(f"{self.path}: {len(missing)} depth files are missing, e.g. {missing[0]}")
        poses = None
        pose_files = [self.path / f"frame-{n:06d}.pose.txt" for n in numbers]
        if all(p.is_file() for p in pose_files):  # camera-to-world -> cam_from_world
            poses = invert_pose(np.stack([np.loadtxt(p).reshape(4, 4) for p in pose_files]))
            poses[~np.isfinite(poses).all(axis=(1, 2))] = np.nan
        K = self.K
        if K is None:
            kfile = self.path / "camera-intrinsics.txt"
            K = parse_intrinsics(kfile) if kfile.is_file() else SEVEN_SCENES_K
        fps = self.fps or SEVEN_SCENES_FPS
        ts = np.rint((np.asarray(numbers) - numbers[0]) * 1e9 / fps).astype(np.int64)
        w, h = _image_size(colors[0])
        self._add(_Stream("cam0", ts, colors, w, h, list(depth), self.depth_scale or SEVEN_SCENES_DEPTH_SCALE,
                          poses), K, depth=True)

    def _open_taco_ego(self) -> None:
        color = self.path / "color.mp4"
        depth = next(iter(sorted(self.path.glob("*depth*.avi")) + sorted(self.path.glob("*depth*.mkv"))))
        ts, w, h = _video_timestamps(color)
        ts_d, wd, hd = _video_timestamps(depth)
        if (wd, hd) != (w, h):
            raise InputError(f"TACO: depth video is {wd}x{hd} but colour is {w}x{h}; depth must be registered")
        n = min(len(ts), len(ts_d))
        if len(ts) != len(ts_d):
            log.warning("TACO: %d colour and %d depth frames; keeping the first %d", len(ts), len(ts_d), n)
        if self.K is None:
            log.warning("TACO egocentric: no intrinsics given (--intrinsics); the session records K as unknown")
        self._add(_Stream("cam0", ts[:n], color, w, h, depth, self.depth_scale or TACO_DEPTH_SCALE), self.K,
                  depth=True)

    def _open_rig(self) -> None:
        calib_path = self.calibration or self.path / "calibration.json"
        if not calib_path.is_file():
            raise NotFoundError(calib_path, "rig calibration", "pass --calibration FILE")
        calib = _read_rig_calibration(calib_path, self.calibration_units)
        entries = []
        for name in sorted(calib):
            videos = [f for f in self.path.iterdir() if f.stem == name and f.suffix.lower() in VIDEO_EXTS]
            folder = self.path / name
            if videos:
                ts, w, h = _video_timestamps(videos[0])
                entries.append((name, ts, videos[0], w, h))
            elif folder.is_dir():
                files = self._image_list(folder)
                if not files:
                    raise InputError(f"{folder}: no images")
                w, h = _image_size(files[0])
                entries.append((name, self._folder_timestamps(files), files, w, h))
            else:
                raise InputError(f"{calib_path} names camera {name!r} but {self.path} has no {name}.mp4 or {name}/")
        ref_name = entries[0][0]
        ref_from_world = calib[ref_name]["cam_from_world"]
        for name, ts, rgb, w, h in entries:
            c = calib[name]
            cam_from_rig = c["cam_from_world"] @ invert_pose(ref_from_world)
            safe = re.sub(r"[^A-Za-z0-9_.-]", "_", name)
            self._add(_Stream(safe, ts, rgb, w, h), c["K"], depth=False, dist=c["dist"],
                      cam_from_rig=cam_from_rig.tolist(), serial=name)


def _read_rig_calibration(path: Path, units: str) -> dict[str, dict[str, Any]]:
    """``{camera: {"K", "R", "T"[, "dist"]}}`` (``x_cam = R x_world + T``) -> K, dist, cam_from_world (m)."""
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise FormatError(path, f"not valid JSON ({e})") from None
    if isinstance(doc, dict) and "cameras" in doc:
        doc = doc["cameras"]
    if isinstance(doc, list):
        doc = {str(c.get("serial", c.get("name", i))): c for i, c in enumerate(doc)}
    if not isinstance(doc, dict) or not doc:
        raise FormatError(path, "expected {camera: {K, R, T}} for at least one camera")
    scale = {"m": 1.0, "cm": 0.01, "mm": 0.001}[units]
    out = {}
    for name, c in doc.items():
        try:
            K = np.asarray(c["K"], dtype=np.float64).reshape(3, 3)
            R = np.asarray(c["R"], dtype=np.float64).reshape(3, 3)
            T = np.asarray(c["T"], dtype=np.float64).reshape(3) * scale
        except (KeyError, ValueError, TypeError) as e:
            raise FormatError(path, f"camera {name!r}: needs K (3x3), R (3x3) and T (3) ({e})") from None
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4:
            raise FormatError(path, f"camera {name!r}: R is not a rotation")
        T_cw = np.eye(4)
        T_cw[:3, :3], T_cw[:3, 3] = R, T
        out[str(name)] = {"K": K, "dist": [float(v) for v in np.ravel(c.get("dist", c.get("D", [])))],
                          "cam_from_world": T_cw}
    return out


def _tum_poses(path: Path, t_ns: np.ndarray) -> np.ndarray:
    """TUM ``groundtruth.txt`` (t tx ty tz qx qy qz qw, world_from_cam) -> cam_from_world at ``t_ns`` (NaN if none
    within 20 ms)."""
    from scipy.spatial.transform import Rotation

    rows = np.array([[float(v) for v in ln.split()] for ln in path.read_text().splitlines()
                     if ln.strip() and not ln.startswith("#")])
    t_gt = np.rint(rows[:, 0] * 1e9).astype(np.int64)
    out = np.full((len(t_ns), 4, 4), np.nan)
    for i, t in enumerate(t_ns):
        k = int(np.argmin(np.abs(t_gt - t)))
        if abs(t_gt[k] - t) <= ASSOCIATE_TOLERANCE_NS:
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(rows[k, 4:8]).as_matrix()
            T[:3, 3] = rows[k, 1:4]
            out[i] = invert_pose(T)
    return out
