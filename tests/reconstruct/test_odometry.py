"""RGB-D odometry (Open3D frame-to-model tracking; keyframes + pose graph) on 7-Scenes and on a synthetic handheld
RGB-D capture."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hoicap.capture.record import record
from hoicap.capture.sources.files import FileSource
from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import rotation_error
from hoicap.reconstruct.config import OdometryConfig
from hoicap.reconstruct.gt_eval import evaluate_scan
from hoicap.reconstruct.metrics import ate
from hoicap.reconstruct.pipeline import run
from hoicap.reconstruct.poses.odometry import _normal_spread, odometry_poses

from .helpers import REAL, synthetic

SEVEN = REAL / "rgbd" / "7scenes"


def test_auto_picks_odometry_for_a_moving_rgbd_camera(tmp_path):
    handheld = synthetic(scene="pour", camera_path="handheld", frames=20, width=320, height=240, depth=True, seed=3)
    scan = Scan.read(run(handheld, tmp_path / "scan", {"masks": "gt"}))
    assert scan.stages["poses"].inputs["source"] == "rgbd-odometry"
    # the table top fills the view: point-to-plane ICP would slide along it, so auto takes the keyframe graph
    info = scan.stages["poses"].info
    assert info["tracker"] == "keyframes" and info["normal_spread_median"] < 0.1, info
    res = evaluate_scan(scan, Session.read(handheld))
    assert res["ate"]["rmse_fraction_of_length"] <= 0.01, res["ate"]
    assert 0.98 < res["ate"]["scale"] < 1.02  # odometry is metric
    for name, d in res["chamfer_max_frame_m"].items():
        assert d <= 0.005, (name, d)


def test_normal_spread_of_a_plane_is_zero_and_of_a_box_corner_a_third():
    """The "nearly one plane" measure: one plane has every normal alike; the inside corner of a box seen along its
    diagonal shows three orthogonal walls in equal parts, so the normals' second moment is I/3."""
    K = np.array([[100.0, 0, 63.5], [0, 100.0, 63.5], [0, 0, 1]])
    v, u = np.mgrid[0:128, 0:128].astype(float)
    rays = np.stack([(u - 63.5) / 100, (v - 63.5) / 100, np.ones_like(u)], -1)
    tilted = 1.0 / (rays @ np.array([0.2, -0.3, 1.0]))  # the plane 0.2 x - 0.3 y + z = 1
    assert _normal_spread(tilted.astype(np.float32), K) < 1e-6
    # corner: camera on the diagonal of the cube [0, 1]^3 looking at the origin; depth to the nearest wall
    z, x = -np.ones(3) / np.sqrt(3), np.array([1.0, -1.0, 0.0]) / np.sqrt(2)
    R = np.stack([x, np.cross(z, x), z], 1)  # columns: the camera's x, y, z axes in world
    c = np.array([1.0, 1.0, 1.0])
    dirs = rays @ R.T  # world directions of the rays
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dirs < 0, -c / dirs, np.inf).min(-1)  # hit of the walls x=0, y=0, z=0
    depth = (t * (dirs @ R[:, 2])).astype(np.float32)
    assert _normal_spread(depth, K) == pytest.approx(1 / 3, abs=0.03)


def test_odometry_config_names_the_trackers():
    with pytest.raises(InputError, match="odometry.tracker must be one of auto, model, keyframes"):
        OdometryConfig(tracker="icp")


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.skipif(not SEVEN.is_dir(), reason="../shared/data/real/rgbd/7scenes is absent")
def test_seven_scenes_ate_under_3cm(tmp_path):
    """Frame-to-model tracking (auto picks it in a room) on the first 50 frames: 2.0 cm when written (the
    keyframe tracker 2.5 cm)."""
    root = tmp_path / "session"
    record(FileSource(SEVEN), root, max_frames=50, handle_signals=False)
    session = Session.read(root)
    res = odometry_poses(session, "cam0", list(range(50)), OdometryConfig())
    a = ate(res.cam_from_world, session.poses("cam0"), with_scale=False)
    assert a["trajectory_length_m"] > 1.0
    assert a["rmse_m"] < 0.03, a["rmse_m"]
    assert res.info["tracker"] == "model" and res.info["failed"] == 0 and res.info["normal_spread_median"] > 0.1


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.skipif(not SEVEN.is_dir(), reason="../shared/data/real/rgbd/7scenes is absent")
def test_seven_scenes_keyframes_full_resolution_does_not_run_away(tmp_path):
    """At odometry.scale 1.0 frame-to-keyframe edges fell into wrong basins from frame ~70 on and each pulled
    the chain 0.1-0.15 m (ATE 5.5 m over 100 frames); they are rejected when they move the estimate more than
    ``keyframe_max_correction``. Since the poses stay on SE(3) (the edges' initial guesses were off it) none was
    rejected on these 80 frames (2.7 cm ATE when written)."""
    root = tmp_path / "session"
    record(FileSource(SEVEN), root, max_frames=80, handle_signals=False)
    session = Session.read(root)
    res = odometry_poses(session, "cam0", list(range(80)), OdometryConfig(tracker="keyframes", scale=1.0))
    a = ate(res.cam_from_world, session.poses("cam0"), with_scale=False)
    assert a["rmse_m"] < 0.05, a["rmse_m"]


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.skipif(not SEVEN.is_dir(), reason="../shared/data/real/rgbd/7scenes is absent")
def test_cli_reconstructs_seven_scenes_with_odometry(tmp_path):
    """``hoicap reconstruct <7-Scenes folder> --poses rgbd-odometry`` finishes (it used to fail the scan's
    orthonormality check at the end of the pose stage) and its poses match the dataset's KinectFusion poses."""
    out = tmp_path / "scan"
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(SEVEN), "-o", str(out),
                           "--poses", "rgbd-odometry", "--max-frames", "20", "--max-points", "2000"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    scan = Scan.read(out)  # validates frames.npz (rigid poses) and the manifest
    assert scan.stages["poses"].inputs["source"] == "rgbd-odometry"
    assert scan.stages["poses"].info["tracker"] == "model"
    T = scan.cam_from_world
    assert np.isfinite(T).all() and len(T) == 20
    assert rotation_error(T).max() < 1e-9
    gt = Session.read(out / "session").poses("cam0")[:20]
    a = ate(T, gt, with_scale=False)
    assert a["rmse_m"] < 0.03, a
    assert len(scan.points(19).xyz) > 1000
