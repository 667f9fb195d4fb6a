"""SfM with pycolmap: synthetic handheld capture (ATE), the real fox set, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.reconstruct.config import FramesConfig, SfmConfig
from hoicap.reconstruct.gt_eval import evaluate_scan
from hoicap.reconstruct.metrics import ate, camera_centres
from hoicap.reconstruct.pipeline import run
from hoicap.reconstruct.poses import PoseRefusal
from hoicap.reconstruct.poses.sfm import sfm_poses

from .fox import FOX, fox_session
from .helpers import synthetic


@pytest.fixture(scope="module")
def handheld():
    return synthetic(scene="pour", camera_path="handheld", frames=20, width=320, height=240, depth=True, seed=3)


@pytest.mark.slow
def test_sfm_handheld_ate_within_1_percent_and_metric_points(tmp_path, handheld):
    out = run(handheld, tmp_path / "scan", {"masks": "gt", "poses": {"source": "sfm"}, "depth": {"source": "sensor"},
                                            "frames": {"max_keyframes": 12}})
    scan = Scan.read(out)
    info = scan.stages["poses"].info
    assert info["registered_fraction"] >= 0.9 and info["pnp_registered"] >= 1
    assert info["mean_reprojection_error_px"] < 1.0 and info["mean_track_length"] > 2
    assert info["posed_frames"] == 20
    assert (out / "sfm" / "colmap.log").stat().st_size > 0 and (out / "sfm" / "model" / "images.bin").is_file()
    assert info["scale"].startswith("metric")
    res = evaluate_scan(scan, Session.read(handheld))
    assert res["ate"]["rmse_fraction_of_length"] <= 0.01, res["ate"]
    assert 0.97 < res["ate"]["scale"] < 1.03  # metric from the sensor depth
    for name, d in res["chamfer_max_frame_m"].items():
        assert d <= 0.005, (name, d)


def test_sfm_maps_again_with_k_fixed_when_the_refined_focal_drifts(tmp_path):
    """A nearly planar scene lets BA trade focal length for depth (the handheld pour capture with tracked masks
    drifted from 266 to 137 px, 45 degrees of rotation error); a drift past ``max_focal_change`` maps again with
    K held and keeps the model with the lower reprojection error. A tiny threshold forces the refit here."""
    from hoicap.reconstruct.labels import open_labels

    s = Session.read(synthetic(scene="pour", camera_path="handheld", frames=12, width=320, height=240, seed=11))
    sel = list(range(12))
    labels = open_labels("gt", s, "cam0", sel, [f"{i:06d}" for i in sel], (320, 240))
    res = sfm_poses(s, "cam0", sel, tmp_path / "sfm", SfmConfig(max_focal_change=1e-9), FramesConfig(), labels)
    refit = res.info["focal_refit"]
    assert refit is not None and refit["given_focal_px"] == pytest.approx(s.camera("cam0").intrinsics[0, 0], abs=0.01)
    assert (tmp_path / "sfm" / "model_fixed_k").is_dir()
    kept = refit["kept"]
    fixed_wins = (refit["fixed_registered"] >= refit["refined_registered"]
                  and refit["fixed_reprojection_px"] <= refit["refined_reprojection_px"])
    assert kept == ("fixed" if fixed_wins else "refined")
    assert res.info["mean_reprojection_error_px"] == pytest.approx(refit[f"{kept}_reprojection_px"], abs=1e-3)
    if kept == "fixed":
        assert res.K[0, 0] == pytest.approx(refit["given_focal_px"], abs=0.01)
    a = ate(res.cam_from_world, s.gt.cam_from_world("cam0"))
    assert a["rotation_max_deg"] < 1.0, a
    with pytest.raises(InputError, match="max_focal_change"):
        SfmConfig(max_focal_change=0)


def test_sfm_with_one_thread_repeats_bit_for_bit(tmp_path):
    """pycolmap's multi-threaded extraction, matching and mapping differ run to run (up to 0.4 in a pose entry
    on this capture with 2 threads); ``sfm.threads = 1`` gives the same poses and intrinsics every time."""
    s = Session.read(synthetic(scene="pour", camera_path="handheld", frames=8, width=320, height=240, seed=11))
    sel = list(range(8))
    runs = [sfm_poses(s, "cam0", sel, tmp_path / f"sfm{i}", SfmConfig(threads=1), FramesConfig()) for i in range(2)]
    assert np.isfinite(runs[0].cam_from_world).all()
    assert np.array_equal(runs[0].cam_from_world, runs[1].cam_from_world) and np.array_equal(runs[0].K, runs[1].K)
    with pytest.raises(InputError, match="sfm.threads"):
        SfmConfig(threads=-1)


def test_sfm_refuses_a_static_camera(tmp_path):
    static = synthetic(scene="pour", cameras=1, frames=6, width=160, height=120, seed=4)
    with pytest.raises(PoseRefusal, match="does not move.*--poses rig"):
        run(static, tmp_path / "scan", {"poses": {"source": "sfm"}})
    assert Scan.read(tmp_path / "scan").stages["poses"].status == "failed"


def test_sfm_refuses_one_frame(tmp_path):
    one = synthetic(scene="pour", cameras=1, frames=1, width=160, height=120, seed=4)
    with pytest.raises(PoseRefusal, match="at least 2 frames"):
        run(one, tmp_path / "scan", {"poses": {"source": "sfm"}})


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.skipif(not FOX.is_dir(), reason="../shared/data/real/sfm/fox is absent")
def test_sfm_fox_against_reference_poses(tmp_path):
    root, gt = fox_session(tmp_path / "fox", step=4, long_side=480)
    res = sfm_poses(Session.read(root), "cam0", list(range(len(gt))), tmp_path / "sfm", SfmConfig(mask_dynamic=False),
                    FramesConfig())
    assert res.info["registered_fraction"] == 1.0
    a = ate(res.cam_from_world, gt)
    c = camera_centres(gt)
    radius = float(np.linalg.norm(c - c.mean(0), axis=1).max())
    assert a["rotation_max_deg"] < 1.0, a
    assert a["max_m"] < 0.01 * radius, (a["max_m"], radius)


def test_loop_candidates_find_revisits_without_a_vocabulary_file(tmp_path):
    """A camera that goes out along its arc and comes back (other frames of the same path): the clip's own
    bag of words pairs frames far apart in time that are near in space (ground-truth camera centres)."""
    import pycolmap

    from hoicap import io as hio
    from hoicap.reconstruct.poses.sfm import loop_candidates

    N = 32
    s = Session.read(synthetic(scene="pour", camera_path="handheld", frames=N, width=320, height=240, seed=11))
    order = list(range(0, N, 2)) + list(range(N - 1, 0, -2))
    for k, i in enumerate(order):
        hio.write_rgb(tmp_path / "images" / f"{k:06d}.png", s.rgb("cam0", i))
    db = tmp_path / "db.db"
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = 2000
    pycolmap.extract_features(db, tmp_path / "images", extraction_options=opts, device=pycolmap.Device.cpu)
    pairs = [(int(a[:6]), int(b[:6])) for a, b in loop_candidates(db, overlap=2, per_image=3)]
    assert len(pairs) >= len(order)  # most keyframes get candidates (each pair listed once)
    assert all(abs(a - b) > 4 for a, b in pairs)  # beyond what sequential matching covers
    c = camera_centres(s.gt.cam_from_world("cam0")[order])
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    idx = np.arange(len(order))
    far = np.abs(idx[:, None] - idx[None]) > 4
    cand = np.array([d[a, b] for a, b in pairs])
    assert np.mean(cand <= np.quantile(d[far], 0.25)) > 0.6
    assert np.median(cand) < 0.5 * np.median(d[far])
