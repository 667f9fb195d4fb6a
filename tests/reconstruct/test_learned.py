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
