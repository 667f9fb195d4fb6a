"""learned depth plumbing with a tiny random-config Depth Anything and Depth Pro (loaded from a folder, or fetched
from a loopback hub through the real huggingface_hub code), the offline switch, Depth Pro's focal record, VGGT
confidence mapping, the backend report and the auto choice (no real weights exist here)."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.errors import InputError, MissingDependencyError
from hoicap.formats.scan import Scan
from hoicap.reconstruct import backends_status
from hoicap.reconstruct.depth import learned
from hoicap.reconstruct.pipeline import run

from .helpers import synthetic


@pytest.fixture(scope="module")
def tiny_da(tmp_path_factory):
    """A tiny random Depth Anything saved like a downloaded checkpoint."""
    return learned.save_tiny_depth_anything(tmp_path_factory.mktemp("tiny-da"))


@pytest.fixture(scope="module")
def tiny_dp(tmp_path_factory):
    """A tiny random Depth Pro (field of view 60 degrees) saved like a downloaded checkpoint."""
    return learned.save_tiny_depth_pro(tmp_path_factory.mktemp("tiny-dp"), fov_deg=60.0)


def test_depth_pro_runs_through_the_pipeline_with_a_focal_record(tmp_path, tiny_dp, caplog):
    """learned.model=depth-pro: metric depth (kind 'metric', a scale-only fit to the clues), confidence in [0, 1]
    and 0 at depth jumps, the focal length of the 60 degree field of view recorded and compared with K."""
    from hoicap.reconstruct.depth.metric_fit import depth_edges

    cap = synthetic(scene="pour", cameras=1, frames=2, width=160, height=120, depth=True, seed=1)
    cfg = {"depth": {"source": "learned", "learned": {"model": "depth-pro", "weights": str(tiny_dp)}}}
    with caplog.at_level("WARNING", logger="hoicap"):
        scan = Scan.read(run(cap, tmp_path / "scan", cfg))
    rec = scan.stages["depth"]
    assert rec.status == "done" and "Depth Pro" in rec.inputs["confidence_meaning"]
    assert rec.info["metric_fit"]["kind"] == "metric" and rec.info["metric_fit"]["model"] == "scale"
    focal = rec.info["focal"]
    f60 = 0.5 * 160 / np.tan(np.deg2rad(30))  # 138.6 px; the synthetic camera's fx is 133.1 px (4 % less)
    fx = np.asarray(scan.K)[0, 0]
    assert focal["valid_frames"] == 2 and abs(focal["fx_px_median"] - f60) < 0.01 and focal["spread_rel"] == 0
    assert abs(focal["K_fx_px"] - fx) < 0.01 and abs(focal["difference_rel"] - (f60 / fx - 1)) < 1e-4
    assert focal["agrees"] and "--intrinsics" not in caplog.text
    for k in range(2):
        d, c = scan.depth(k)
        assert d.shape == (120, 160) and np.isfinite(d).mean() > 0.5 and np.all((c >= 0) & (c <= 1))
        jumps = depth_edges(d, 0.06, 2)  # above depth.fit.edge_tol 0.05 by more than the PNG's 1 mm rounding
        assert c.max() > 0 and jumps.any() and np.all(c[jumps] == 0)  # the depth-edge rule of the fitted maps


def test_depth_pro_focal_from_the_field_of_view_and_the_fallback(tmp_path):
    """f = 0.5 W / tan(fov / 2) at the frame's width; z = f / (W p): a field of view outside (0, 180) degrees
    gives no focal and the depth uses the given fallback focal (K's), proportionally."""
    from transformers import AutoModelForDepthEstimation

    assert abs(learned.fov_to_focal(90.0, 200) - 100.0) < 1e-9 and np.isnan(learned.fov_to_focal(-5.0, 200))
    rgb = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    bad = AutoModelForDepthEstimation.from_pretrained(str(learned.save_tiny_depth_pro(tmp_path / "bad", fov_deg=-5)))
    assert learned.depth_pro_input_size(bad) == 128
    d1, f1 = learned.depth_pro_run(bad, rgb, fx_fallback=50.0)
    d2, _ = learned.depth_pro_run(bad, rgb, fx_fallback=100.0)
    assert np.isnan(f1) and d1.shape == (60, 80)
    ok = (d1 > 1e-3) & (d1 < 1e3)
    np.testing.assert_allclose(d2[ok], 2 * d1[ok], rtol=1e-5)
    good = AutoModelForDepthEstimation.from_pretrained(str(learned.save_tiny_depth_pro(tmp_path / "ok", fov_deg=90)))
    d, f = learned.depth_pro_run(good, rgb, fx_fallback=1e6)  # a valid field of view: the fallback is not used
    assert abs(f - 40.0) < 1e-3 and 0.3 < np.median(d) < 3  # inverse depth ~0.5 x W / f = 1: about 1 m


def test_focal_record_warns_naming_intrinsics_beyond_the_tolerance(caplog):
    rec = learned.focal_record([100.0, 110.0, float("nan"), 120.0], 100.0, 640, 0.15)
    assert rec["valid_frames"] == 3 and rec["fx_px_median"] == 110 and abs(rec["difference_rel"] - 0.1) < 1e-9
    assert rec["agrees"] and abs(rec["spread_rel"] - 10 / 110) < 1e-4
    with caplog.at_level("WARNING", logger="hoicap"):
        far = learned.focal_record([100.0, 110.0, 120.0], 80.0, 640, 0.15)
    assert not far["agrees"] and "--intrinsics" in caplog.text and "K is kept" in caplog.text
    none = learned.focal_record([float("nan")] * 2, 80.0, 640, 0.15)
    assert none["valid_frames"] == 0 and "K's fx" in none["why"] and "fx_px_median" not in none


def test_depth_pro_refuses_another_models_weights(tiny_da):
    with pytest.raises(InputError, match="depth_anything"):
        learned.load_depth_pro(str(tiny_da))


def test_auto_sees_depth_pro_weights_in_the_cache_only(tmp_path, monkeypatch, tiny_dp):
    """--depth auto's check (learned.present) for learned.model=depth-pro: its folder, or apple/DepthPro-hf in the
    cache; an empty cache is None (auto never fetches)."""
    import shutil

    from hoicap.reconstruct.config import LearnedConfig

    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    assert learned.present(LearnedConfig(model="depth-pro")) is None
    assert learned.present(LearnedConfig(model="depth-pro", weights=str(tiny_dp))) == tiny_dp
    snap = tmp_path / "hub" / "models--apple--DepthPro-hf" / "snapshots" / ("0" * 40)
    shutil.copytree(tiny_dp, snap)
    assert learned.present(LearnedConfig(model="depth-pro")) == snap
    assert learned.present(LearnedConfig(model="depth-anything")) is None  # another model's repositories


def test_metric_variants_are_fitted_by_scale_only(tmp_path):
    """Depth Anything V2 Metric-Indoor/Outdoor (``depth_estimation_type='metric'``) predicts metres: kind metric."""
    from transformers import AutoModelForDepthEstimation

    rel = AutoModelForDepthEstimation.from_pretrained(str(learned.save_tiny_depth_anything(tmp_path / "rel")))
    met = AutoModelForDepthEstimation.from_pretrained(str(learned.save_tiny_depth_anything(
        tmp_path / "met", depth_estimation_type="metric", max_depth=20)))
    assert learned.output_kind(rel) == "inverse-relative" and learned.output_kind(met) == "metric"
    d = learned.relative_inverse_depth(met, np.zeros((50, 70, 3), np.uint8))
    assert d.shape == (50, 70) and np.all((d >= 0) & (d <= 20))


def test_vggt_confidence_maps_to_unit_interval():
    c = learned.vggt_confidence(np.array([1.0, 2.0, 5.0, 1e9]))
    assert np.allclose(c, [0.0, 0.5, 0.8, 1.0])
    with pytest.raises(InputError):
        learned.vggt_confidence(np.array([0.5]))


def test_learned_depth_runs_a_local_checkpoint_through_the_pipeline(tmp_path, tiny_da):
    cap = synthetic(scene="pour", cameras=1, frames=2, width=160, height=120, depth=True, seed=1)
    scan = Scan.read(run(cap, tmp_path / "scan", {"depth": {"source": "learned",
                                                            "learned": {"weights": str(tiny_da)}}}))
    rec = scan.stages["depth"]
    assert rec.status == "done" and rec.inputs["source"] == "learned" and "confidence_meaning" in rec.inputs
    d, c = scan.depth(0)
    assert np.isfinite(d).mean() > 0.5 and np.all((c >= 0) & (c <= 1))
    # a random network explains the scene badly: the alignment says so through a low confidence
    assert c.max() < 0.5


def test_missing_weights_are_reported_with_the_enabling_command(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "empty-hf"))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty-hf" / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(MissingDependencyError, match="hf download depth-anything"):
        learned.load_depth_anything()
    with pytest.raises(MissingDependencyError, match="hf download apple/DepthPro-hf"):
        learned.load_depth_pro()
    status = {b["name"]: b for b in backends_status()}
    assert set(status) >= {"sfm", "rgbd-odometry", "plane-sweep", "hand-lift", "learned: Depth Anything V2",
                           "learned: Depth Pro", "learned: VGGT"}
    for b in status.values():
        assert set(b) == {"name", "used_by", "available", "where", "enable"}
        assert b["available"] or b["enable"]
    assert status["sfm"]["available"] and status["plane-sweep"]["available"]
    assert not status["learned: Depth Anything V2"]["available"] and not status["learned: Depth Pro"]["available"]
    assert "learned.model=depth-pro" in status["learned: Depth Pro"]["used_by"]


class _FakeVGGT:
    """Stands in for ``vggt.models.vggt.VGGT`` (not installable here): its forward contract, images
    [S, 3, h, w] in [0, 1] -> {"depth": [1, S, h, w, 1], "depth_conf": [1, S, h, w]}. The depth it returns
    is the ground truth resized to its input, divided by 4 (VGGT's depth is up to scale); the confidence is
    1 + exp(x) with x running from -3 to 3 across the image width."""

    def __init__(self, gt: list[np.ndarray]) -> None:
        import torch

        self.gt, self.calls, self.torch = gt, [], torch

    def parameters(self):
        yield self.torch.zeros(1)

    def __call__(self, x):
        import cv2

        S, _, h, w = x.shape
        self.calls.append(tuple(x.shape))
        assert float(x.min()) >= 0 and float(x.max()) <= 1
        gt = self.gt[:S]
        self.gt = self.gt[S:]
        d = np.stack([cv2.resize(np.nan_to_num(g, nan=9.0), (w, h), interpolation=cv2.INTER_NEAREST) for g in gt])
        xs = np.broadcast_to(np.linspace(-3, 3, w, dtype=np.float32), (S, h, w))
        return {"depth": self.torch.from_numpy(d / 4.0)[None, ..., None],
                "depth_conf": self.torch.from_numpy(1 + np.exp(xs))[None]}


def test_vggt_input_geometry_follows_its_loader():
    # load_and_preprocess_images(mode='crop'): width 518, height rounded to a multiple of 14, centre crop to 518
    assert learned.vggt_geometry(240, 320) == (392, 518, 0)
    assert learned.vggt_geometry(320, 240) == (686, 518, 84)
    x = learned.vggt_preprocess([np.zeros((320, 240, 3), np.uint8)] * 2)
    assert tuple(x.shape) == (2, 3, 518, 518)


@pytest.mark.parametrize("mode", ["map", "percentile"])
def test_vggt_runner_aligns_scale_and_maps_confidence(tmp_path, mode):
    from types import SimpleNamespace

    from hoicap.formats.session import Session
    from hoicap.reconstruct.config import LearnedConfig, MetricFitConfig

    cap = synthetic(scene="pour", cameras=1, frames=3, width=160, height=120, depth=True, seed=1)
    s = Session.read(cap)
    gt = [s.gt.depth("cam0", i) for i in range(3)]
    fake = _FakeVGGT(list(gt))
    # a scan writer's view without an SfM model: the sensor depth is the clue that gives each chunk its scale (the
    # fake returns the GT / 4; the simulated sensor reads ~0.7 % nearer than the GT)
    writer = SimpleNamespace(root=tmp_path, cam_from_world=np.tile(np.eye(4), (3, 1, 1)), doc=SimpleNamespace(
        image_size=[160, 120], K=s.camera("cam0").intrinsics.tolist(), stages={},
        frame_names=["000000", "000001", "000002"]))
    info: dict = {}
    out = list(learned.learned_depth(s, "cam0", [0, 1, 2], LearnedConfig(model="vggt", chunk=2, confidence=mode),
                                     writer, model=fake, fit_cfg=MetricFitConfig(clues=("sensor",)), info=info))
    chunks = info["metric_fit"]["chunks"]
    assert [c["frames"] for c in chunks] == [[0, 1], [2, 2]] and all(abs(c["a"] - 4) < 0.04 for c in chunks), chunks
    assert fake.calls == [(2, 3, 392, 518), (1, 3, 392, 518)]  # chunks of 2 frames, VGGT's input size
    for (d, c), g in zip(out, gt, strict=True):
        ok = np.isfinite(g)
        rel = np.abs(d[ok] - g[ok]) / g[ok]
        assert np.median(rel) < 0.005 and np.mean(rel < 0.02) > 0.95  # scale x4 recovered, pixels in place
        assert np.all((c >= 0) & (c <= 1))
        if mode == "map":  # 1 - 1 / (1 + exp(x)) = sigmoid(x), x = -3 .. 3 over the width
            assert abs(c[60, 0] - 1 / (1 + np.exp(3))) < 0.01 and abs(c[60, -1] - 1 / (1 + np.exp(-3))) < 0.01
            assert abs(c[60, 80] - 0.5) < 0.05
        else:
            assert abs(np.mean(c >= 0.5) - 0.5) < 0.02


def test_vggt_unavailable_is_reported_with_the_enabling_command(tmp_path):
    import importlib.util

    if importlib.util.find_spec("vggt") is not None:
        pytest.skip("vggt is installed here")
    cap = synthetic(scene="pour", cameras=1, frames=2, width=160, height=120, depth=True, seed=1)
    with pytest.raises(MissingDependencyError, match="pip install git\\+https://github.com/facebookresearch/vggt"):
        run(cap, tmp_path / "scan", {"depth": {"source": "learned", "learned": {"model": "vggt"}}})
    b = {b["name"]: b for b in backends_status()}["learned: VGGT"]
    assert not b["available"] and "facebookresearch/vggt" in b["enable"]


def _hub_env(monkeypatch, tmp_path, endpoint: str) -> None:
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    monkeypatch.setenv("HF_ENDPOINT", endpoint)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)


#: per transformers model: (fixture, hub repository, ``hoicap env`` entry, how its output is compared)
HF_CASES = {"depth-anything": ("tiny_da", learned.DA_REPOS[0], "learned: Depth Anything V2"),
            "depth-pro": ("tiny_dp", learned.DEPTH_PRO_REPO, "learned: Depth Pro")}


def _predict(model, rgb):
    if model.config.model_type == "depth_pro":
        return learned.depth_pro_run(model, rgb)[0]
    return learned.relative_inverse_depth(model, rgb)


@pytest.mark.parametrize("name", list(HF_CASES))
def test_weights_are_fetched_on_first_use_then_read_from_the_cache(tmp_path, monkeypatch, request, name):
    from .hub import loopback_hub

    fixture, repo, entry_name = HF_CASES[name]
    with loopback_hub({repo: request.getfixturevalue(fixture)}) as (url, requests):
        _hub_env(monkeypatch, tmp_path, url)
        assert "fetchable" in {e["name"]: e for e in learned.model_entries()}[entry_name]["where"]
        model = learned.load_depth_anything(model=name)  # the model's default repository
        assert any("/resolve/" in r for r in requests)
        snap = tmp_path / "hf" / "hub" / f"models--{repo.replace('/', '--')}" / "snapshots"
        assert (next(snap.iterdir()) / "model.safetensors").is_file()  # the cache as usual
        n = len(requests)
        again = learned.load_depth_anything(offline=True, model=name)  # from the cache: the hub is not asked again
        assert len(requests) == n
    rgb = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    first = _predict(model, rgb)
    assert first.shape == (60, 80)
    np.testing.assert_allclose(first, _predict(again, rgb))
    entry = {e["name"]: e for e in learned.model_entries()}[entry_name]
    assert entry["available"] and entry["where"].startswith("present: ") and not entry["enable"]


@pytest.mark.parametrize("name", list(HF_CASES))
@pytest.mark.parametrize("how", ["env", "flag"])
def test_offline_never_tries_the_hub(tmp_path, monkeypatch, request, how, name):
    from .hub import loopback_hub

    fixture, repo, entry_name = HF_CASES[name]
    with loopback_hub({repo: request.getfixturevalue(fixture)}) as (url, requests):
        _hub_env(monkeypatch, tmp_path, url)
        if how == "env":
            monkeypatch.setenv("HF_HUB_OFFLINE", "1")
        with pytest.raises(MissingDependencyError) as e:
            learned.load_depth_anything(offline=how == "flag", model=name)
        assert requests == []
    msg = str(e.value)
    assert "\n" not in msg and "offline" in msg and f"hf download {repo}" in msg
    if how == "env":
        entry = {e["name"]: e for e in learned.model_entries()}[entry_name]
        assert not entry["available"] and "never fetched" in entry["where"]


def test_an_unreachable_hub_is_one_line_naming_the_command(tmp_path, monkeypatch):
    import socket

    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    _hub_env(monkeypatch, tmp_path, f"http://127.0.0.1:{port}")
    with pytest.raises(MissingDependencyError) as e:
        learned.load_depth_anything()
    msg = str(e.value)
    assert "fetching failed" in msg and "hf download" in msg and "\n" not in msg


@pytest.mark.slow
def test_scan_auto_picks_a_fetched_model_and_fits_it_per_clip(tmp_path, monkeypatch, tiny_da):
    """`hoicap reconstruct CAPTURE --masks M` (--depth auto) on a static RGB capture once a tiny random Depth
    Anything was fetched into the cache: auto says it uses learned depth and which weights; one map per clip
    fitted to the hand-lift clue, each frame registered to the still camera's background first; depth shapes,
    confidence in [0, 1], timing per frame recorded."""
    import subprocess
    import sys

    from hoicap.formats.session import Session

    from .helpers import gt_masks_folder
    from .hub import loopback_hub

    with loopback_hub({learned.DA_REPOS[0]: tiny_da}) as (url, _):
        _hub_env(monkeypatch, tmp_path, url)
        learned.load_depth_anything()  # fetched into the test's cache
    cap = synthetic(scene="pour", cameras=1, frames=6, width=320, height=240, seed=24)
    masks = gt_masks_folder(Session.read(cap), tmp_path / "masks")
    import os

    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(cap), "-o",
                           str(tmp_path / "scan"), "--masks", str(masks)], capture_output=True, text=True,
                          timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr
    scan = Scan.read(tmp_path / "scan")
    rec = scan.stages["depth"]
    assert rec.inputs["source"] == "learned" and "weights are here" in rec.inputs["why"]
    assert rec.info["metric_fit"]["model"] == "scale-shift" and "hand-lift" in rec.info["metric_fit"]["clues"]
    reg = rec.info["metric_fit"]["align_frames"]  # a still camera: each frame registered to the background
    assert reg["frames"] == 6 and len(reg["scale"]) == 6, reg
    assert rec.info["seconds_per_frame"] > 0
    d, c = scan.depth(2)
    assert d.shape == (240, 320) and np.all((c >= 0) & (c <= 1))
