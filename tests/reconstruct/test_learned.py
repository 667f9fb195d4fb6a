"""learned depth plumbing with a tiny random-config Depth Anything, scale alignment, VGGT confidence mapping,
and the backend report (no real weights exist here)."""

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
    """A 137k-parameter random Depth Anything saved like a downloaded checkpoint (config.json + safetensors)."""
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    bb = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                      patch_size=14, image_size=56, out_features=["stage1", "stage2", "stage3", "stage4"],
                      reshape_hidden_states=False)
    cfg = DepthAnythingConfig(backbone_config=bb, reassemble_hidden_size=32, neck_hidden_sizes=[8, 16, 32, 32],
                              fusion_hidden_size=16, head_hidden_size=8)
    path = tmp_path_factory.mktemp("tiny-da")
    DepthAnythingForDepthEstimation(cfg).save_pretrained(path)
    return path


def test_alignment_recovers_an_affine_inverse_depth():
    rng = np.random.default_rng(0)
    z = rng.uniform(0.5, 1.5, (40, 60))
    pred = (1.0 / z - 0.2) / 3.0  # the model's output up to the affine map 1/z = 3 pred + 0.2
    vv, uu = np.mgrid[0:40:3, 0:60:3]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(float)
    zs = z[vv.ravel(), uu.ravel()] * (1 + rng.normal(0, 0.002, vv.size))
    zs[:5] *= 3.0  # a few outliers
    depth, err = learned.align_inverse_depth(pred.astype(np.float32), uv, zs)
    assert np.abs(depth - z).max() / z.min() < 0.01 and err < 0.005
    with pytest.raises(InputError, match="need >= 10"):
        learned.align_inverse_depth(pred, uv[:3], zs[:3])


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
    with pytest.raises(MissingDependencyError, match="huggingface-cli download depth-anything"):
        learned.load_depth_anything()
    status = {b["name"]: b for b in backends_status()}
    assert set(status) >= {"sfm", "rgbd-odometry", "plane-sweep", "hand-lift", "learned: Depth Anything V2",
                           "learned: VGGT"}
    for b in status.values():
        assert set(b) == {"name", "used_by", "available", "where", "enable"}
        assert b["available"] or b["enable"]
    assert status["sfm"]["available"] and status["plane-sweep"]["available"]
    assert not status["learned: Depth Anything V2"]["available"]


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
    from hoicap.reconstruct.config import LearnedConfig

    cap = synthetic(scene="pour", cameras=1, frames=3, width=160, height=120, depth=True, seed=1)
    s = Session.read(cap)
    gt = [s.gt.depth("cam0", i) for i in range(3)]
    fake = _FakeVGGT(list(gt))
    writer = SimpleNamespace(root=tmp_path)  # no SfM model: the sensor depth gives the scale
    out = list(learned.learned_depth(s, "cam0", [0, 1, 2], LearnedConfig(model="vggt", chunk=2, confidence=mode),
                                     writer, model=fake))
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
