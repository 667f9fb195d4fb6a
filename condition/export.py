"""Exporters: a Scan into the formats of the tools users already have.

``export_scan(scan_root, out, to)`` with ``to`` one of:

* ``colmap`` — a COLMAP model ``OUT/sparse/0`` (binary or text, written by pycolmap): one camera from the scan's
  ``K`` and image size, one image per posed frame with its ``cam_from_world``, and points3D from a seeded
  subsample of the scan's points with their colours, each observed in the frame it came from (track length 1,
  so COLMAP's tools that need depth ranges per image work). The frames' RGB images go to ``OUT/images``.
* ``nerfstudio`` — ``OUT/transforms.json`` + ``OUT/images`` + ``OUT/points3D.ply`` (``ply_file_path``, for
  splatfacto's initialisation). nerfstudio's cameras are camera-to-world with OpenGL/Blender axes (x right,
  y up, z backwards): the conversion from hoicap's OpenCV ``cam_from_world`` happens here and nowhere else.
* ``ply`` — one binary little-endian PLY per frame (``OUT/<frame>.ply``): x, y, z float32 (world metres),
  red, green, blue uchar, confidence float32, label uchar.
* ``das`` — a DaS-style tracking video ``OUT/<clip>_tracking.mp4`` per condition clip of the scan
  (``SCAN/conditions/index.json``), with the clip's reference frame and ``OUT/das.json`` (clip, prompt, fps).

Pixel convention: hoicap's ``K`` puts pixel centres at integer coordinates (OpenCV); COLMAP and nerfstudio put
them at ``i + 0.5``, so both exports write ``cx + 0.5, cy + 0.5`` (focal lengths unchanged).

Every export is built in a temporary folder beside ``OUT`` and renamed into place when complete, so an
interrupted export never leaves a folder that looks finished. ``OUT`` must not exist or be empty, unless
``overwrite`` (then it is replaced).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.errors import InputError, MissingDependencyError
from hoicap.formats.scan import (  # noqa: F401 - the condition index's names, re-exported for its readers
    CONDITION_INDEX,
    CONDITIONS_DIR,
    INDEX_FORMAT,
    INDEX_VERSION,
    Scan,
    ScanImages,
    open_scan,
    read_condition_index,
)
from hoicap.geometry import invert_pose, project_points
from hoicap.log import get_logger, progress

log = get_logger("export")

TARGETS = ("colmap", "nerfstudio", "ply", "das")
EXPORT_FILE = "hoicap_export.json"

#: OpenCV camera axes (x right, y down, z forward) -> OpenGL/Blender (x right, y up, z backwards):
#: right-multiplying a camera-to-world matrix by this flips its y and z columns.
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def sample_points(scan: Scan, frames: list[int], max_points: int, seed: int = 0,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A seeded subsample of the points of ``frames``: xyz float64 [N, 3], colours uint8 [N, 3], frame index
    int64 [N]. Each frame contributes at most ``ceil(max_points / len(frames))`` points."""
    rng = np.random.default_rng(seed)
    with_pts = [i for i in frames if scan.has_points(i)]
    quota = -(-max_points // max(len(with_pts), 1))
    xyz, rgb, idx = [], [], []
    for i in with_pts:
        p = scan.points(i)
        take = rng.choice(len(p), size=quota, replace=False) if len(p) > quota else np.arange(len(p))
        take.sort()
        xyz.append(p.xyz[take].astype(np.float64))
        rgb.append(p.colors[take])
        idx.append(np.full(len(take), i, dtype=np.int64))
    if not xyz:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int64)
    return np.concatenate(xyz), np.concatenate(rgb), np.concatenate(idx)


# -- output folder handling ----------------------------------------------------------------------------
def _build(out: Path, overwrite: bool, make: Callable[[Path], None], scan_root: Path | None = None) -> Path:
    """Run ``make(tmp)`` in a temporary folder beside ``out``, then move it into place (the rules of
    :mod:`hoicap.outdir`: empty, absent or an earlier export, never inside the scan; one writer)."""
    from hoicap.outdir import OutputLock, check_output

    check_output(out, "export", [scan_root] if scan_root else [], overwrite=overwrite)
    with OutputLock(out, beside=True), hio.atomic_directory(out) as tmp:
        make(tmp)
    return out


def _write_images(scan: Scan, images: ScanImages, frames: list[int], folder: Path) -> dict[int, str]:
    names = {}
    for i in progress(frames, "images"):
        name = f"{scan.frame_names[i]}.png"
        rgb = images.rgb(i)
        assert rgb is not None
        hio.write_rgb(folder / name, rgb)
        names[i] = name
    return names


def _export_record(scan: Scan, to: str, **extra: Any) -> dict[str, Any]:
    import hoicap

    return {"format": "hoicap.export", "schema_version": 1, "to": to, "scan": str(scan.root.resolve()),
            "hoicap": getattr(hoicap, "__version__", "?"), **extra}


def _posed_frames(scan: Scan, to: str) -> list[int]:
    frames = [int(i) for i in np.flatnonzero(scan.posed)]
    if not frames:
        raise InputError(f"{scan.root}: no frame has a camera pose, so there is nothing to export to {to}; "
                         "run the poses stage (`hoicap reconstruct --poses ...`)")
    return frames


def _colmap_camera_params(K: np.ndarray, dist: list[float]) -> tuple[str, list[float]]:
    """COLMAP model name and params for OpenCV ``K`` (pixel centres at integers) and distortion."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    d = [float(x) for x in dist]
    if not any(d):
        return "PINHOLE", [fx, fy, cx, cy]
    if len(d) > 8:
        raise InputError(f"COLMAP cameras take at most 8 OpenCV distortion coefficients, the scan has {len(d)}")
    d = d + [0.0] * (8 - len(d))
    if not any(d[4:]):
        return "OPENCV", [fx, fy, cx, cy, *d[:4]]
    return "FULL_OPENCV", [fx, fy, cx, cy, *d]


# -- the exporters ---------------------------------------------------------------------------------------
def _colmap(scan: Scan, tmp: Path, *, max_points: int, seed: int, binary: bool, write_images: bool) -> None:
    try:
        import pycolmap
    except ImportError:
        raise MissingDependencyError("pycolmap (COLMAP export)", "pip install pycolmap") from None
    frames = _posed_frames(scan, "colmap")
    images = ScanImages(scan)
    W, H = scan.image_size
    model, params = _colmap_camera_params(scan.K, images.dist)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=W, height=H, params=params, camera_id=1))
    xyz, rgb, src = sample_points(scan, frames, max_points, seed)
    uv = np.zeros((len(xyz), 2))
    inside = np.zeros(len(xyz), dtype=bool)
    for i in frames:
        sel = src == i
        if sel.any():
            uv_i, z = project_points(scan.K, scan.cam_from_world[i], xyz[sel])
            uv[sel] = uv_i
            inside[sel] = (z > 0) & (uv_i[:, 0] > -0.5) & (uv_i[:, 0] < W - 0.5) & (uv_i[:, 1] > -0.5) & (
                uv_i[:, 1] < H - 0.5)
    if not inside.all():
        log.info("colmap: %d of %d sampled points project outside their frame and are left out",
                 int((~inside).sum()), len(xyz))
    names = {i: f"{scan.frame_names[i]}.png" for i in frames}
    for i in frames:
        sel = np.flatnonzero((src == i) & inside)
        image = pycolmap.Image(name=names[i], keypoints=uv[sel] + 0.5, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(scan.cam_from_world[i][:3, :4]))
        for k, j in enumerate(sel):
            track = pycolmap.Track()
            track.add_element(i + 1, k)
            rec.add_point3D(xyz[j], track, rgb[j])
    model_dir = tmp / "sparse" / "0"
    model_dir.mkdir(parents=True)
    (rec.write_binary if binary else rec.write_text)(str(model_dir))
    wrote_images = write_images and images.available
    if wrote_images:
        _write_images(scan, images, frames, tmp / "images")
    elif write_images:
        log.warning("colmap: model written without images: %s", images.why)
    hio.atomic_write_json(tmp / EXPORT_FILE, _export_record(
        scan, "colmap", model="sparse/0", binary=binary, camera_model=model, images=len(frames),
        points3D=int(rec.num_points3D()), images_folder="images" if wrote_images else None,
        unposed_frames=[scan.frame_names[i] for i in np.flatnonzero(~scan.posed)],
        pixel_convention="COLMAP: pixel centres at i + 0.5 (hoicap K's cx, cy + 0.5)"))
    log.info("colmap: %d images, %d points3D -> %s", len(frames), rec.num_points3D(), model_dir)


def nerfstudio_from_cam_from_world(cam_from_world: np.ndarray) -> np.ndarray:
    """OpenCV ``cam_from_world`` [..., 4, 4] -> nerfstudio ``transform_matrix`` (camera-to-world, OpenGL axes)."""
    return invert_pose(cam_from_world) @ OPENCV_TO_OPENGL


def cam_from_world_from_nerfstudio(transform_matrix: np.ndarray) -> np.ndarray:
    """Inverse of :func:`nerfstudio_from_cam_from_world`."""
    return invert_pose(np.asarray(transform_matrix, dtype=np.float64) @ OPENCV_TO_OPENGL)


def _nerfstudio(scan: Scan, tmp: Path, *, max_points: int, seed: int) -> None:
    frames = _posed_frames(scan, "nerfstudio")
    images = ScanImages(scan)
    if not images.available:
        raise InputError(f"nerfstudio needs the frames' images and {images.why}")
    names = _write_images(scan, images, frames, tmp / "images")
    W, H = scan.image_size
    K = scan.K
    d = (images.dist + [0.0] * 5)[:5] if any(images.dist) else [0.0] * 5
    if len(images.dist) > 5 and any(images.dist[5:]):
        raise InputError("nerfstudio's OPENCV camera takes k1, k2, p1, p2, k3; the scan's camera has more "
                         "distortion coefficients")
    doc: dict[str, Any] = {
        "camera_model": "OPENCV", "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5,
        "w": W, "h": H, "k1": d[0], "k2": d[1], "p1": d[2], "p2": d[3], "k3": d[4],
        "frames": [{"file_path": f"images/{names[i]}",
                    "transform_matrix": nerfstudio_from_cam_from_world(scan.cam_from_world[i]).tolist(),
                    "timestamp_ns": int(scan.timestamps_ns[i])} for i in frames],
    }
    xyz, rgb, _ = sample_points(scan, frames, max_points, seed)
    if len(xyz):
        write_ply(tmp / "points3D.ply", xyz, rgb, comment="hoicap scan points (world frame, metres)")
        doc["ply_file_path"] = "points3D.ply"
    hio.atomic_write_json(tmp / "transforms.json", doc)
    hio.atomic_write_json(tmp / EXPORT_FILE, _export_record(
        scan, "nerfstudio", frames=len(frames), points=len(xyz),
        unposed_frames=[scan.frame_names[i] for i in np.flatnonzero(~scan.posed)],
        convention="transform_matrix = world_from_cam with OpenGL axes (y up, z backwards): "
                   "inv(cam_from_world) @ diag(1, -1, -1, 1); cx, cy = hoicap K + 0.5 (pixel centres at i + 0.5)"))
    log.info("nerfstudio: %d frames, %d init points -> %s", len(frames), len(xyz), tmp)


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray, confidence: np.ndarray | None = None,
              labels: np.ndarray | None = None, comment: str = "") -> Path:
    """Write a binary little-endian PLY point cloud (atomically): x, y, z float32; red, green, blue uchar;
    optional confidence float32 [N] and label uchar [N]."""
    xyz = np.asarray(xyz)
    n = len(xyz)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if confidence is not None:
        fields.append(("confidence", "<f4"))
    if labels is not None:
        fields.append(("label", "u1"))
    data = np.empty(n, dtype=fields)
    data["x"], data["y"], data["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    data["red"], data["green"], data["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    if confidence is not None:
        data["confidence"] = confidence
    if labels is not None:
        data["label"] = labels
    ply_type = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {line}" for line in comment.splitlines() if line]
    header += [f"element vertex {n}"] + [f"property {ply_type[t]} {name}" for name, t in fields] + ["end_header"]
    hio.atomic_write_bytes(path, ("\n".join(header) + "\n").encode("ascii") + data.tobytes())
    return Path(path)


def export_ply_frames(scan: Scan, folder: Path, frames: list[int] | None = None) -> dict[int, Path]:
    """One PLY per frame with points (``folder/<frame>.ply``); returns {frame index: path}."""
    names = {str(k): v for k, v in scan.label_names.items()}
    todo = [i for i in (range(len(scan)) if frames is None else frames) if scan.has_points(i)]
    out = {}
    for i in progress(todo, "ply"):
        p = scan.points(i)
        comment = (f"hoicap scan {scan.root.name} frame {scan.frame_names[i]}: world frame, metres\n"
                   f"label 0 background, {', '.join(f'{k} {v}' for k, v in names.items())}")
        out[i] = write_ply(folder / f"{scan.frame_names[i]}.ply", p.xyz, p.colors, p.confidence, p.labels, comment)
    return out


def _ply(scan: Scan, tmp: Path) -> None:
    written = export_ply_frames(scan, tmp)
    if not written:
        raise InputError(f"{scan.root}: no frame has points; run the points stage first")
    hio.atomic_write_json(tmp / EXPORT_FILE, _export_record(
        scan, "ply", frames=[scan.frame_names[i] for i in written],
        properties="x y z float32 (world m), red green blue uchar, confidence float32 [0, 1], label uchar",
        label_names={str(k): v for k, v in scan.label_names.items()}))
    log.info("ply: %d frames -> %s", len(written), tmp)


def _das(scan: Scan, tmp: Path, *, point_radius_px: int) -> None:
    from hoicap.condition.tracking import tracking_frames
    from hoicap.formats.condition import ConditionClip
    from hoicap.video import write_video

    clips = read_condition_index(scan.root)
    if not clips:
        raise InputError(f"{scan.root} has no condition clips ({CONDITIONS_DIR}/{CONDITION_INDEX} is missing or "
                         "empty); build them first (`hoicap scan`)")
    rows = []
    for entry in progress(clips, "das"):
        clip = ConditionClip.read(scan.root / CONDITIONS_DIR / entry["file"])
        frames = tracking_frames(clip.world_points(), clip.labels, clip.K, clip.cam_from_world, clip.image_size,
                                 point_radius_px)
        video = f"{entry['name']}_tracking.mp4"
        write_video(tmp / video, frames, clip.fps)
        ref = None
        if clip.reference is not None and clip.reference.is_file():
            ref = f"{entry['name']}.png"
            shutil.copyfile(clip.reference, tmp / ref)
        rows.append({"name": entry["name"], "tracking_video": video, "reference": ref, "prompt": clip.prompt,
                     "fps": clip.fps, "frames": clip.num_frames, "image_size": list(clip.image_size)})
    hio.atomic_write_json(tmp / "das.json", {"clips": rows, "colouring": "first-frame camera (u/W, v/H, "
                                             "normalised 1/z) of each point's world position; see "
                                             "hoicap.condition.tracking"})
    hio.atomic_write_json(tmp / EXPORT_FILE, _export_record(scan, "das", clips=len(rows),
                                                            point_radius_px=point_radius_px))
    log.info("das: %d tracking videos -> %s", len(rows), tmp)


def export_scan(scan_root: str | Path, out: str | Path, to: str, *, overwrite: bool = False,
                max_points: int = 100_000, seed: int = 0, binary: bool = True, images: bool = True,
                point_radius_px: int = 2) -> Path:
    """Export the scan at ``scan_root`` into the folder ``out`` as ``to`` (colmap, nerfstudio, ply, das).

    ``max_points``: points3D (colmap) / initial points (nerfstudio), a seeded subsample over the posed frames.
    ``binary``: COLMAP binary (else text) model. ``images``: write the RGB frames with the COLMAP model.
    ``point_radius_px``: splat radius of the DaS tracking videos. Returns ``out``.
    """
    if to not in TARGETS:
        raise InputError(f"unknown export target {to!r}; choose one of {', '.join(TARGETS)}")
    if max_points < 1:
        raise InputError(f"max_points must be >= 1, got {max_points}")
    scan = open_scan(scan_root)
    out = Path(out)
    if out.resolve() == scan.root.resolve():
        raise InputError("the export folder cannot be the scan folder itself")
    makers: dict[str, Callable[[Path], None]] = {
        "colmap": lambda t: _colmap(scan, t, max_points=max_points, seed=seed, binary=binary, write_images=images),
        "nerfstudio": lambda t: _nerfstudio(scan, t, max_points=max_points, seed=seed),
        "ply": lambda t: _ply(scan, t),
        "das": lambda t: _das(scan, t, point_radius_px=point_radius_px),
    }
    return _build(out, overwrite, makers[to], scan.root)
