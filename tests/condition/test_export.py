"""Exporters read back by their reference readers (pycolmap, Open3D, nerfstudio's camera maths) and compared
with the scan they came from."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap import io as hio
from hoicap.condition.export import (
    _colmap_camera_params,
    cam_from_world_from_nerfstudio,
    export_scan,
)
from hoicap.condition.tracking import tracking_frames
from hoicap.conventions import CONDITION_POINTS
from hoicap.errors import InputError, NotFoundError
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import Scan, ScanWriter
from hoicap.geometry import invert_pose, look_at, project_points

LABELS = {1: "left_hand", 2: "right_hand", 3: "mug"}
N_FRAMES = 4
UNPOSED = 2  # frame without a pose (NaN), as a failed SfM registration leaves it


def make_scan(root: Path, session: Path | None, *, size: tuple[int, int] = (64, 48), posed: bool = True,
              masks: bool = True, points: bool = True, n_points: int = 300, seed: int = 0) -> Path:
    """A scan with known ground truth: varied poses (frame UNPOSED unposed), per-frame points that project into
    their own frame, random colours/confidence/labels, random masks. ``session``: the RGB source (or None)."""
    rng = np.random.default_rng(seed)
    if session is not None:
        s = hoicap.load(session)
        cam = s.cameras[0]
        K, size = np.asarray(cam.K), (cam.width, cam.height)
        inp = {"path": str(session), "kind": "session"}
    else:
        K = np.array([[50.0, 0, (size[0] - 1) / 2], [0, 52.0, (size[1] - 1) / 2], [0, 0, 1]])
        inp = {"path": "/nonexistent/video.mp4", "kind": "video"}
    W, H = size
    names = [f"{i:06d}" for i in range(N_FRAMES)]
    w = ScanWriter.create(root, K=K, image_size=size, frame_names=names,
                          timestamps_ns=np.arange(N_FRAMES, dtype=np.int64) * 50_000_000, input=inp,
                          label_names=LABELS)
    w.start_stage("frames", {}, {"session_frames": list(range(N_FRAMES))})
    w.finish_stage("frames", {"kept": N_FRAMES})
    poses = np.stack([look_at([0.4 * np.cos(a), 0.3 * np.sin(a), -1.5], [0.0, 0.0, 0.2], [0, -1, 0])
                      for a in np.linspace(0, 2, N_FRAMES)])
    if posed:
        poses[UNPOSED] = np.nan
        w.start_stage("poses", {"source": "test"}, {"source": "test", "why": "ground truth"})
        w.set_poses(poses)
        w.finish_stage("poses", {"posed_frames": N_FRAMES - 1})
    if masks:
        w.start_stage("masks", {}, {"kind": "test"})
        for i in range(N_FRAMES):
            w.write_mask(i, rng.integers(0, 4, (H, W)).astype(np.uint8))
        w.finish_stage("masks", {})
    if points:
        w.start_stage("points", {}, {})
        for i in range(N_FRAMES):
            pose = poses[i] if np.all(np.isfinite(poses[i])) else poses[0]
            uv = rng.uniform([0, 0], [W - 1, H - 1], (n_points, 2))
            z = rng.uniform(1.0, 2.5, n_points)
            cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
            xyz = cam @ invert_pose(pose)[:3, :3].T + invert_pose(pose)[:3, 3]
            w.write_points(i, xyz, rng.integers(0, 256, (n_points, 3)), rng.uniform(0.5, 1, n_points),
                           rng.integers(0, 4, n_points))
        w.finish_stage("points", {})
    w.save()
    return root


def add_clips(scan_root: Path, n_clips: int = 1, size: tuple[int, int] | None = None) -> list[str]:
    """Condition clips from the scan's posed frames in the lead's layout (SCAN/conditions/index.json)."""
    scan = Scan.read(scan_root)
    frames = [i for i in range(len(scan)) if np.all(np.isfinite(scan.cam_from_world[i]))]
    rng = np.random.default_rng(1)
    W, H = size or scan.image_size
    K = scan.K.copy()
    K[0] *= W / scan.image_size[0]
    K[1] *= H / scan.image_size[1]
    entries, names = [], []
    for c in range(n_clips):
        world, labels, colors, n_real = [], [], [], []
        for i in frames:
            p = scan.points(i)
            take = rng.choice(len(p), CONDITION_POINTS, replace=True)
            world.append(p.xyz[take])
            labels.append(np.where(p.labels[take] == 0, 1, p.labels[take]))
            colors.append(p.colors[take])
            n_real.append(len(p))
        labels[0][:100] = 0  # padding
        clip = ConditionClip.from_world(
            np.stack(world), labels=np.stack(labels).astype(np.uint8), colors=np.stack(colors),
            n_real=np.array(n_real, np.int32), K=K, cam_from_world=scan.cam_from_world[frames],
            image_size=(W, H), fps=20.0, timestamps_ns=scan.timestamps_ns[frames], prompt="pour the mug",
            label_names=LABELS, reference_name=f"clip_{c:03d}.png", video_name=f"clip_{c:03d}.mp4")
        name = f"clip_{c:03d}"
        clip.write(scan_root / "conditions" / f"{name}.npz")
        hio.write_rgb(scan_root / "conditions" / f"{name}.png", np.full((H, W, 3), 90, np.uint8))
        entries.append({"name": name, "file": f"{name}.npz", "scan_frames": frames, "flags": {}})
        names.append(name)
    hio.atomic_write_json(scan_root / "conditions" / "index.json",
                                {"format": "hoicap.condition-index", "schema_version": 1, "clips": entries})
    return names


@pytest.fixture
def session(synthetic_session: Callable[..., Path]) -> Path:
    return synthetic_session(frames=N_FRAMES, size="64x48")


@pytest.fixture
def scan(tmp_path: Path, session: Path) -> Path:
    return make_scan(tmp_path / "scan", session)


def _posed(scan: Scan) -> list[int]:
    return [i for i in range(len(scan)) if np.all(np.isfinite(scan.cam_from_world[i]))]


@pytest.mark.parametrize("binary", [True, False])
def test_colmap_model_reads_back_with_the_scan_poses(scan: Path, tmp_path: Path, binary: bool) -> None:
    import pycolmap

    out = export_scan(scan, tmp_path / "colmap", "colmap", binary=binary, max_points=600)
    s = Scan.read(scan)
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert (out / "sparse" / "0" / ("images.bin" if binary else "images.txt")).is_file()
    cam = rec.cameras[1]
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == s.image_size
    K = s.K
    np.testing.assert_allclose(cam.params, [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5], atol=1e-12)
    posed = _posed(s)
    assert sorted(im.name for im in rec.images.values()) == [f"{s.frame_names[i]}.png" for i in posed]
    for im in rec.images.values():
        i = s.frame_names.index(Path(im.name).stem)
        M = np.eye(4)
        M[:3] = im.cam_from_world().matrix()
        np.testing.assert_allclose(M, s.cam_from_world[i], atol=1e-6)
        assert (out / "images" / im.name).is_file()
        np.testing.assert_array_equal(hio.read_rgb(out / "images" / im.name),
                                      hoicap.load(s.doc.input["path"]).rgb("cam0", i))
    # points3D: a subsample of the scan's points with their colours, observed where they project
    assert 0 < rec.num_points3D() <= 600
    scan_pts = {i: s.points(i) for i in posed}
    for pid, pt in list(rec.points3D.items())[::7]:
        (el,) = pt.track.elements
        im = rec.images[el.image_id]
        p = scan_pts[s.frame_names.index(Path(im.name).stem)]
        k = np.argmin(np.linalg.norm(p.xyz - pt.xyz, axis=1))
        np.testing.assert_allclose(pt.xyz, p.xyz[k], atol=1e-6)
        np.testing.assert_array_equal(pt.color, p.colors[k])
        # COLMAP's own projection (pixel centres at i + 0.5) = hoicap's (centres at i) + 0.5
        uv, _ = project_points(K, s.cam_from_world[s.frame_names.index(Path(im.name).stem)], pt.xyz[None])
        np.testing.assert_allclose(im.project_point(pt.xyz), uv[0] + 0.5, atol=1e-6)
        np.testing.assert_allclose(im.points2D[el.point2D_idx].xy, uv[0] + 0.5, atol=1e-6)
        assert im.points2D[el.point2D_idx].point3D_id == pid


def test_colmap_camera_models_follow_the_distortion() -> None:
    K = np.array([[100.0, 0, 31.5], [0, 101.0, 23.5], [0, 0, 1]])
    assert _colmap_camera_params(K, []) == ("PINHOLE", [100.0, 101.0, 32.0, 24.0])
    assert _colmap_camera_params(K, [0.1, -0.02, 0.001, 0.002]) == ("OPENCV", [100.0, 101.0, 32.0, 24.0, 0.1,
                                                                               -0.02, 0.001, 0.002])
    model, params = _colmap_camera_params(K, [0.1, -0.02, 0.001, 0.002, 0.005])
    assert model == "FULL_OPENCV" and params[8] == 0.005 and len(params) == 12


def test_nerfstudio_transforms_convert_back_to_the_scan_poses(scan: Path, tmp_path: Path) -> None:
    import open3d as o3d

    out = export_scan(scan, tmp_path / "ns", "nerfstudio", max_points=500)
    doc = json.loads((out / "transforms.json").read_text())
    s = Scan.read(scan)
    K = s.K
    assert doc["camera_model"] == "OPENCV" and (doc["w"], doc["h"]) == s.image_size
    assert (doc["fl_x"], doc["fl_y"], doc["cx"], doc["cy"]) == (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)
    posed = _posed(s)
    assert len(doc["frames"]) == len(posed)
    for i, fr in zip(posed, doc["frames"], strict=True):
        assert fr["file_path"] == f"images/{s.frame_names[i]}.png" and (out / fr["file_path"]).is_file()
        c2w = np.asarray(fr["transform_matrix"])
        np.testing.assert_allclose(cam_from_world_from_nerfstudio(c2w), s.cam_from_world[i], atol=1e-9)
        # nerfstudio's own ray maths (cameras.py: pixel centres at +0.5, direction (x, -y, -1) in an OpenGL
        # camera, rotated by c2w): the ray through a point's pixel reaches the point at its depth
        p = s.points(i)
        uv, z = project_points(K, s.cam_from_world[i], p.xyz)
        px, py = uv[:, 0] + 0.5, uv[:, 1] + 0.5
        d_cam = np.stack([(px - doc["cx"]) / doc["fl_x"], -(py - doc["cy"]) / doc["fl_y"], -np.ones(len(px))], 1)
        hits = c2w[:3, 3] + (d_cam @ c2w[:3, :3].T) * z[:, None]
        np.testing.assert_allclose(hits, p.xyz, atol=1e-5)
    pc = o3d.io.read_point_cloud(str(out / doc["ply_file_path"]))
    assert 0 < len(pc.points) <= 500 + len(posed)


def test_ply_frames_read_back_in_open3d(scan: Path, tmp_path: Path) -> None:
    import open3d as o3d

    out = export_scan(scan, tmp_path / "ply", "ply")
    s = Scan.read(scan)
    for i, name in enumerate(s.frame_names):
        p = s.points(i)
        pc = o3d.io.read_point_cloud(str(out / f"{name}.ply"))
        np.testing.assert_array_equal(np.asarray(pc.points, np.float32), p.xyz)
        np.testing.assert_array_equal(np.rint(np.asarray(pc.colors) * 255).astype(np.uint8), p.colors)
        t = o3d.t.io.read_point_cloud(str(out / f"{name}.ply"))
        np.testing.assert_array_equal(t.point.confidence.numpy()[:, 0], p.confidence)
        np.testing.assert_array_equal(t.point.label.numpy()[:, 0], p.labels)


def test_das_writes_one_tracking_video_per_clip(scan: Path, tmp_path: Path) -> None:
    from hoicap.video import read_video

    names = add_clips(scan, n_clips=2, size=(160, 120))
    out = export_scan(scan, tmp_path / "das", "das", point_radius_px=2)
    doc = json.loads((out / "das.json").read_text())
    assert [c["name"] for c in doc["clips"]] == names
    clip = ConditionClip.read(scan / "conditions" / f"{names[0]}.npz")
    expected = tracking_frames(clip.world_points(), clip.labels, clip.K, clip.cam_from_world, clip.image_size, 2)
    video = read_video(out / f"{names[0]}_tracking.mp4")
    assert video.shape == expected.shape
    # H.264 (crf 18, 4:2:0 chroma) smears isolated coloured dots, so not equality: the decoded video must be far
    # closer to the render than a black video is (measured 5.4 vs 22 grey levels mean abs error)
    err = np.abs(video.astype(int) - expected).mean()
    assert err < 0.35 * expected.mean()
    assert (out / f"{names[0]}.png").is_file()


def test_bad_inputs_are_one_clear_error(scan: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown export target"):
        export_scan(scan, tmp_path / "x", "blender")
    (tmp_path / "notascan").mkdir()
    with pytest.raises(InputError, match="not a scan"):
        export_scan(tmp_path / "notascan", tmp_path / "x", "ply")
    with pytest.raises(NotFoundError):
        export_scan(tmp_path / "missing", tmp_path / "x", "ply")
    with pytest.raises(InputError, match="no condition clips"):
        export_scan(scan, tmp_path / "x", "das")
    assert not (tmp_path / "x").exists() and not list(tmp_path.glob(".x.*"))  # nothing half-written
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("user data")
    with pytest.raises(InputError, match="not empty"):
        export_scan(scan, busy, "ply")
    with pytest.raises(InputError, match="not a hoicap export"):
        export_scan(scan, busy, "ply", overwrite=True)
    assert (busy / "keep.txt").read_text() == "user data"
    first = export_scan(scan, tmp_path / "again", "ply")
    with pytest.raises(InputError, match="--overwrite"):
        export_scan(scan, first, "ply")
    assert export_scan(scan, first, "ply", overwrite=True) == first


def test_no_posed_frames_refuses_colmap_and_nerfstudio(tmp_path: Path, session: Path) -> None:
    root = make_scan(tmp_path / "unposed", session, posed=False, masks=False)
    for to in ("colmap", "nerfstudio"):
        with pytest.raises(InputError, match="no frame has a camera pose"):
            export_scan(root, tmp_path / to, to)
    assert export_scan(root, tmp_path / "ply", "ply").is_dir()


def test_nerfstudio_needs_the_images(tmp_path: Path) -> None:
    root = make_scan(tmp_path / "norgb", None)
    with pytest.raises(InputError, match="nerfstudio needs the frames' images"):
        export_scan(root, tmp_path / "ns", "nerfstudio")
    out = export_scan(root, tmp_path / "colmap", "colmap")  # the model alone is still useful
    assert (out / "sparse" / "0" / "images.bin").is_file() and not (out / "images").exists()


def test_export_command(scan: Path, tmp_path: Path) -> None:
    import typer
    from typer.testing import CliRunner

    from hoicap.condition.export_cli import export_command

    app = typer.Typer()
    app.command()(export_command)
    res = CliRunner().invoke(app, [str(scan), "--to", "colmap", "-o", str(tmp_path / "c"), "--text"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "c" / "sparse" / "0" / "cameras.txt").is_file()
    res = CliRunner().invoke(app, [str(scan), "--to", "nope", "-o", str(tmp_path / "d")])
    assert res.exit_code != 0 and isinstance(res.exception, InputError)




def test_a_distorted_camera_exports_its_distortion(tmp_path: Path, synthetic_session: Callable[..., Path]) -> None:
    import pycolmap

    sess = synthetic_session(frames=N_FRAMES, size="64x48", distortion="mild")
    dist = hoicap.load(sess).cameras[0].dist
    assert any(dist)
    root = make_scan(tmp_path / "scan", sess, masks=False, n_points=50)
    rec = pycolmap.Reconstruction(str(export_scan(root, tmp_path / "c", "colmap", images=False) / "sparse" / "0"))
    model, params = _colmap_camera_params(Scan.read(root).K, dist)
    assert rec.cameras[1].model.name == model and model in ("OPENCV", "FULL_OPENCV")
    np.testing.assert_allclose(rec.cameras[1].params, params, atol=1e-12)
    doc = json.loads((export_scan(root, tmp_path / "n", "nerfstudio") / "transforms.json").read_text())
    padded = list(dist) + [0.0] * (5 - len(dist))
    assert [doc[k] for k in ("k1", "k2", "p1", "p2", "k3")] == pytest.approx(padded[:5])
