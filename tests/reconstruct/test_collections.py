"""Image folders as photo collections: no frame rate, name order, a camera per photo when the sizes differ."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hoicap import io as hio
from hoicap.capture.sources.files import FileSource
from hoicap.cli.main import app
from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session, SessionWriter
from hoicap.reconstruct.depth.resized import ResizedSession, scale_K, to_frame_size
from hoicap.reconstruct.inputs import open_input
from hoicap.reconstruct.metrics import ate

from .fox import FOX
from .helpers import synthetic


def _texture(seed: int, w: int, h: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def _photos(folder: Path, images: list[np.ndarray], names: list[str]) -> Path:
    for name, rgb in zip(names, images, strict=True):
        hio.write_rgb(folder / name, rgb)
    return folder


def test_collection_session_keeps_each_photo_size_and_reads_back(tmp_path):
    imgs = [_texture(0, 64, 48), _texture(1, 40, 30), _texture(2, 64, 48)]
    cam = SessionWriter.camera("cam0", 64, 48, None, collection=True)
    with SessionWriter(tmp_path / "s", [cam], source={"kind": "test"}) as w:
        for i, rgb in enumerate(imgs):
            w.add_frame("cam0", i * 1_000_000_000, rgb)
    s = Session.read(tmp_path / "s")
    assert s.doc.schema_version == 2 and s.camera().collection and s.mixed_sizes()
    assert [s.frame_size(None, i) for i in range(3)] == [(64, 48), (40, 30), (64, 48)]
    for i, rgb in enumerate(imgs):
        np.testing.assert_array_equal(s.rgb(None, i), rgb)
    # a session without a collection camera is still written (and read) as version 1, five columns
    plain = SessionWriter.camera("cam0", 64, 48, None)
    with SessionWriter(tmp_path / "v1", [plain], source={"kind": "test"}) as w:
        w.add_frame("cam0", 0, imgs[0])
    assert json.loads((tmp_path / "v1" / "session.json").read_text())["schema_version"] == 1
    assert (tmp_path / "v1" / "cam0" / "frames.csv").read_text().splitlines()[0] == \
        "index,timestamp_ns,rgb,depth,confidence"
    assert Session.read(tmp_path / "v1").frame_size(None, 0) == (64, 48)


def test_image_folder_without_a_frame_rate_is_a_collection_in_name_order(tmp_path):
    names = ["shot_10.jpg", "shot_2.png", "shot_1.png"]  # natural order: 1, 2, 10
    imgs = [_texture(10, 48, 64), _texture(2, 64, 48), _texture(1, 64, 48)]
    folder = _photos(tmp_path / "photos", imgs, names)
    session, rec = open_input(folder, tmp_path / "scan")
    cam = session.camera()
    assert rec["kind"] == "images" and cam.collection and cam.fps is None
    assert session.timestamps_ns().tolist() == [0, 1_000_000_000, 2_000_000_000]
    assert [session.frame_size(None, i) for i in range(3)] == [(64, 48), (64, 48), (48, 64)]
    np.testing.assert_array_equal(session.rgb(None, 0), imgs[2])
    np.testing.assert_array_equal(session.rgb(None, 1), imgs[1])
    assert session.summary()["cameras"][0]["duration_s"] is None


def test_one_K_for_photos_of_several_sizes_is_refused(tmp_path):
    folder = _photos(tmp_path / "p", [_texture(0, 64, 48), _texture(1, 40, 30)], ["a.png", "b.png"])
    K = np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]])
    with pytest.raises(InputError, match=r"photos have 2 sizes \(40x30, 64x48\); leave --intrinsics out"):
        FileSource(folder, K=K).open()


def test_a_rig_folder_without_a_frame_rate_names_the_option(tmp_path):
    for cam in ("a", "b"):
        _photos(tmp_path / "rig" / cam, [_texture(0, 32, 24)], ["x.png"])
    eye = np.eye(3).tolist()
    (tmp_path / "rig" / "calibration.json").write_text(json.dumps(
        {c: {"K": [[50, 0, 16], [0, 50, 12], [0, 0, 1]], "R": eye, "T": [0, 0, 0]} for c in ("a", "b")}))
    r = CliRunner().invoke(app, ["reconstruct", str(tmp_path / "rig"), "-o", str(tmp_path / "scan")])
    assert r.exit_code == 1
    assert "pass --input-fps to give the frame rate" in str(r.exception) + r.output


def test_photos_of_several_sizes_refuse_dense_depth_in_one_line(tmp_path):
    folder = _photos(tmp_path / "p", [_texture(0, 64, 48), _texture(1, 40, 30)], ["a.png", "b.png"])
    r = CliRunner().invoke(app, ["reconstruct", str(folder), "-o", str(tmp_path / "scan"), "--depth", "video-mvs"])
    assert r.exit_code == 1
    assert "have 2 sizes and depth needs one" in str(r.exception) + r.output


def test_resized_depth_view_scales_K_like_the_image(tmp_path):
    """A point projected with the scaled K lands where the resized image shows it (pixel centres at integers)."""
    K = np.array([[50.0, 0, 31.5], [0, 48, 23.5], [0, 0, 1]])  # a K of the 64x48 camera below
    X = np.array([0.1, -0.05, 1.0])
    u = K @ X
    u = u[:2] / u[2]
    Ks = scale_K(K, 0.5, 0.5)
    us = Ks @ X
    np.testing.assert_allclose(us[:2] / us[2], (u + 0.5) * 0.5 - 0.5)
    cam = SessionWriter.camera("cam0", 64, 48, K)
    with SessionWriter(tmp_path / "s", [cam], source={"kind": "test"}) as w:
        w.add_frame("cam0", 0, _texture(0, 64, 48))
    view = ResizedSession(Session.read(tmp_path / "s"), 32)
    assert view.rgb("cam0", 0).shape == (24, 32, 3) and (view.camera().width, view.camera().height) == (32, 24)
    np.testing.assert_allclose(view.camera().intrinsics, scale_K(K, 0.5, 0.5))
    d, c = to_frame_size(np.arange(4, dtype=np.float32).reshape(2, 2), np.ones((2, 2), np.float32), 4, 4)
    np.testing.assert_array_equal(d, [[0, 0, 1, 1], [0, 0, 1, 1], [2, 2, 3, 3], [2, 2, 3, 3]])


def _reconstruct_photos(tmp_path: Path, folder: Path, *extra: str) -> Scan:
    r = CliRunner().invoke(app, ["reconstruct", str(folder), "-o", str(tmp_path / "scan"), *extra])
    assert r.exit_code == 0, (r.output, r.exception)
    return Scan.read(tmp_path / "scan")


@pytest.mark.slow
def test_cli_photos_of_two_sizes_from_a_synthetic_capture(tmp_path):
    """A handheld capture's frames saved as photos (names without time, every third resized): registered with a
    camera per photo, no frame rate asked; poses against the capture's ground truth."""
    import cv2

    s = Session.read(synthetic(scene="pour", camera_path="handheld", frames=12, width=320, height=240, seed=11))
    folder = tmp_path / "photos"
    for i in range(s.num_frames()):
        rgb = s.rgb(None, i)
        if i % 3 == 1:
            rgb = cv2.resize(rgb, (240, 180), interpolation=cv2.INTER_AREA)
        hio.write_rgb(folder / f"view_{i + 1}.jpg", rgb)
    scan = _reconstruct_photos(tmp_path, folder)
    poses = scan.stages["poses"].info
    assert poses["registered_keyframes"] == 12 and poses["cameras"].startswith("one per photo (2 sizes")
    assert poses["mean_reprojection_error_px"] < 1.0
    assert scan.stages["depth"].inputs["source"] == "none"
    a = ate(scan.cam_from_world, s.gt.cam_from_world("cam0"))
    assert a["rotation_max_deg"] < 1.0, a


def _fox_photos(folder: Path, step: int, mixed: bool) -> tuple[Path, np.ndarray, list[float]]:
    """Every ``step``-th fox photo (long side 480; with ``mixed`` every third at 360) named ``fox_<k>.jpg`` (natural
    order differs from the lexicographic one), the reference cam_from_world and each photo's reference focal."""
    import cv2

    from hoicap.geometry import invert_pose

    d = json.loads((FOX / "transforms.json").read_text())
    frames = [f for f in sorted(d["frames"], key=lambda f: f["file_path"]) if (FOX / f["file_path"]).is_file()][::step]
    gt, focal = [], []
    for i, f in enumerate(frames):
        long_side = 360 if mixed and i % 3 == 1 else 480
        s = long_side / 1920
        img = hio.read_rgb(FOX / f["file_path"])
        hio.write_rgb(folder / f"fox_{i + 1}.jpg", cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))
        c2w = np.asarray(f["transform_matrix"], dtype=np.float64)
        c2w[:3, 1:3] *= -1  # OpenGL -> OpenCV
        gt.append(invert_pose(c2w))
        focal.append(d["fl_x"] * s)
    return folder, np.stack(gt), focal


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.skipif(not FOX.is_dir(), reason="../shared/data/real/sfm/fox is absent")
def test_cli_fox_photos_of_two_sizes_register_with_a_camera_each(tmp_path):
    import pycolmap

    folder, gt, focal = _fox_photos(tmp_path / "fox", 4, mixed=True)
    scan = _reconstruct_photos(tmp_path, folder)
    assert scan.stages["poses"].info["registered_keyframes"] == len(gt) == 13
    a = ate(scan.cam_from_world, gt)
    print("fox 13 photos of two sizes:", scan.stages["poses"].info["mean_reprojection_error_px"], "px,", a)
    assert a["rotation_mean_deg"] < 1.0, a
    rec = pycolmap.Reconstruction(str(tmp_path / "scan" / "sfm" / "model"))
    for im in rec.images.values():
        k = int(im.name[:6])
        f = rec.cameras[im.camera_id].calibration_matrix()[0, 0]
        # SfM's focal of one of 13 real photos varies by a few per cent from run to run (threads; 3.3 % once in
        # a CI dry run); one camera shared by both sizes would be 25-33 % off on a third of them
        assert abs(f / focal[k] - 1) < 0.05, (im.name, f, focal[k])


def test_unmatchable_photos_name_the_matching_option(tmp_path):
    folder = _photos(tmp_path / "p", [_texture(i, 64, 48) for i in range(3)], ["a.png", "b.png", "c.png"])
    r = CliRunner().invoke(app, ["reconstruct", str(folder), "-o", str(tmp_path / "scan"), "--matching", "retrieval"])
    assert r.exit_code == 1
    assert "--matching retrieval was used: --matching exhaustive matches every pair" in str(r.exception)


def test_sfm_progress_counts_pycolmaps_own_log_lines(tmp_path):
    """The progress of feature extraction is read from pycolmap's log (never its database, whose writer aborts on
    a reader's lock): one 'Processed file' line per image, as the installed pycolmap writes it."""
    import pycolmap

    from hoicap.reconstruct.poses.sfm import _log_count, redirect_native_log

    folder = _photos(tmp_path / "p", [_texture(i, 96, 72) for i in range(3)], ["a.png", "b.png", "c.png"])
    log = tmp_path / "colmap.log"
    log.write_text("Processed file [9/9] from an earlier run\n")
    count = _log_count(log, r"Processed file \[")
    with redirect_native_log(log):
        pycolmap.extract_features(tmp_path / "db.db", folder, device=pycolmap.Device.cpu)
    assert count() == 3


def test_an_interrupted_collection_is_repaired_with_each_photo_size(tmp_path):
    from hoicap.capture.session_ops import repair

    imgs = [_texture(0, 64, 48), _texture(1, 40, 30), _texture(2, 32, 24)]
    cam = SessionWriter.camera("cam0", 64, 48, None, collection=True)
    w = SessionWriter(tmp_path / "s", [cam], source={"kind": "test"})
    for i, rgb in enumerate(imgs):
        w.add_frame("cam0", i * 1_000_000_000, rgb)
    w.close_files()  # a crash: status stays 'recording'
    index = tmp_path / "s" / "cam0" / "frames.csv"
    index.write_text(index.read_text()[:-1])  # and the last row lost its newline
    repair(tmp_path / "s")
    s = Session.read(tmp_path / "s")
    assert [s.frame_size(None, i) for i in range(s.num_frames())] == [(64, 48), (40, 30)]
    np.testing.assert_array_equal(s.rgb(None, 1), imgs[1])


@pytest.mark.slow
def test_cli_depth_size_runs_mvs_on_smaller_images_and_returns_full_size_depth(tmp_path):
    """rig-mvs at --depth-size 160 on a 320x240 rig: depth maps at the frame size, correct against the ground truth
    (a K not scaled with the images would put the depth far off)."""
    from hoicap.reconstruct.gt_eval import evaluate_scan

    rig = synthetic(scene="pour", cameras=4, frames=1, width=320, height=240, seed=5)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"depth": {"sweep": {"refine": "none"}}}))
    r = CliRunner().invoke(app, ["reconstruct", str(rig), "-o", str(tmp_path / "scan"), "--depth-size", "160",
                                 "--config", str(cfg)])
    assert r.exit_code == 0, (r.output, r.exception)
    scan = Scan.read(tmp_path / "scan")
    assert scan.stages["depth"].inputs["source"] == "rig-mvs"
    assert scan.stages["depth"].info["depth_size"] == [160, 120]
    assert scan.depth(0)[0].shape == (240, 320)
    res = evaluate_scan(scan, Session.read(rig), min_confidence=0.5)
    assert res["depth_abs_rel"] < 0.03, res["depth_abs_rel"]
