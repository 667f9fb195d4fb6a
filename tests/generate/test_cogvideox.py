"""The CogVideoX adapter on a tiny random CogVideoXTransformer3DModel (no weights, no GPU)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("diffusers")

from hoicap.generate.cogvideox import (  # noqa: E402
    CogControlConfig,
    CogVideoXBackend,
    CogVideoXControlNet,
    FlowToVPrediction,
    base_forward,
    ddpm_alphas_cumprod,
    load_control,
    save_control,
)
from hoicap.generate.train import flow_loss  # noqa: E402

FRAMES, LAT_HW, C = 9, (8, 12), 4  # 9 frames -> 3 latent frames; 8x12 latents -> 4x6 tokens


def tiny_base(rotary: bool = True) -> torch.nn.Module:
    from diffusers import CogVideoXTransformer3DModel

    torch.manual_seed(0)
    base = CogVideoXTransformer3DModel(
        num_attention_heads=2, attention_head_dim=16, in_channels=2 * C, out_channels=C, time_embed_dim=16,
        text_embed_dim=12, num_layers=3, sample_width=LAT_HW[1], sample_height=LAT_HW[0], sample_frames=FRAMES,
        patch_size=2, max_text_seq_length=5, use_rotary_positional_embeddings=rotary)
    return base.eval()


def tiny_batch(B: int = 2, P: int = 64) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    F = (FRAMES - 1) // 4 + 1
    return {
        "latents": torch.randn(B, F, C, *LAT_HW, generator=g),
        "image_latents": torch.cat([torch.randn(B, 1, C, *LAT_HW, generator=g), torch.zeros(B, F - 1, C, *LAT_HW)], 1),
        "text": torch.randn(B, 5, 12, generator=g),
        "points": torch.rand(B, FRAMES, P, 3, generator=g) * 2 - 1,
        "labels": torch.randint(0, 4, (B, FRAMES, P), generator=g),
        "uv": torch.rand(B, FRAMES, P, 2, generator=g),
        "mask": (torch.rand(B, FRAMES, 16, 24, generator=g) > 0.7).float(),
    }


def make(num_blocks: int | None = 2, rotary: bool = True) -> CogVideoXBackend:
    base = tiny_base(rotary)
    cfg = CogControlConfig(num_blocks=num_blocks, point_dim=16, point_queries=4, point_fourier=2, point_layers=1,
                           frames=FRAMES)
    return CogVideoXBackend(base, CogVideoXControlNet(base, cfg, LAT_HW))


@pytest.mark.parametrize("rotary", [True, False])
def test_base_forward_matches_diffusers(rotary: bool) -> None:
    be = make(rotary=rotary)
    b = tiny_batch()
    x0, ctx, _ = be.targets(b)
    inp = torch.cat([x0, ctx["image_latents"]], dim=2)
    t = torch.tensor([10.0, 500.0])
    with torch.no_grad():
        ours = base_forward(be.base, inp, b["text"], t, image_rotary_emb=ctx["rotary"])
        theirs = be.base(inp, b["text"], t, image_rotary_emb=ctx["rotary"], return_dict=False)[0]
    assert torch.equal(ours, theirs)


@pytest.mark.parametrize("num_blocks", [2, None])
def test_init_leaves_base_output_exactly_unchanged(num_blocks: int | None) -> None:
    be = make(num_blocks)
    assert len(be.control.blocks) == (3 if num_blocks is None else num_blocks)
    b = tiny_batch()
    x0, ctx, _ = be.targets(b)
    t = torch.tensor([0.3, 0.8])
    with torch.no_grad():
        cond = be.condition(b)
        # point_dim 16 + the dense layout: (4 frames + reference) x 2 x 2 sub-cells x (8 channels + occupancy)
        assert cond.shape == (2, 3 * 4 * 6, 16 + 5 * 2 * 2 * 9)
        assert cond.abs().sum() > 0  # the condition is not empty; only the zero projections hide it
        assert torch.equal(be.velocity(x0, t, ctx, cond), be.velocity(x0, t, ctx))


def test_one_step_changes_only_control_weights() -> None:
    be = make()
    before = {k: v.clone() for k, v in be.model.state_dict().items()}
    params = list(be.control_parameters())
    opt = torch.optim.AdamW(params, lr=1e-2)
    loss = flow_loss(be, tiny_batch(), "control", torch.Generator().manual_seed(0))
    loss.backward()
    assert all(p.grad is None for p in be.base_parameters())
    opt.step()
    after = be.model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed, "the step changed nothing"
    assert all(k.startswith("control.") for k in changed), sorted(k for k in changed if not k.startswith("control."))
    assert any(k.startswith("control.points.") for k in changed)
    assert any(k.startswith("control.outs.") for k in changed)
    # after the step the zero projections are no longer zero: the condition now changes the output
    b = tiny_batch()
    x0, ctx, _ = be.targets(b)
    t = torch.tensor([0.5, 0.5])
    with torch.no_grad():
        assert not torch.equal(be.velocity(x0, t, ctx, be.condition(b)), be.velocity(x0, t, ctx))


def test_save_load_round_trips_bit_exactly(tmp_path) -> None:
    be = make()
    with torch.no_grad():
        for p in be.control.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    save_control(be.control, tmp_path)
    loaded = load_control(be.base, tmp_path)
    a, b = be.control.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    be2 = CogVideoXBackend(be.base, loaded)
    batch = tiny_batch()
    x0, ctx, _ = be.targets(batch)
    t = torch.tensor([0.4, 0.6])
    with torch.no_grad():
        assert torch.equal(be.velocity(x0, t, ctx, be.condition(batch)), be2.velocity(x0, t, ctx, be2.condition(batch)))


def test_flow_mapping_matches_ddpm_state() -> None:
    ac = ddpm_alphas_cumprod()
    m = FlowToVPrediction(ac)
    s = torch.tensor([0.05, 0.3, 0.7, 0.95])
    tau = m.timestep(s)
    assert torch.all(tau[1:] > tau[:-1]) and 0 <= tau.min() and tau.max() <= 999
    # at an integer DDPM step the flow ratio recovers that step's alpha, sigma
    t = 400
    a, sg = ac[t].sqrt(), (1 - ac[t]).sqrt()
    s_t = (sg / (a + sg)).float().reshape(1)
    assert abs(float(m.timestep(s_t)) - t) < 1e-2
    _, alpha, sigma = FlowToVPrediction.coefficients(s_t.double())
    assert torch.allclose(alpha, a.reshape(1), atol=1e-6) and torch.allclose(sigma, sg.reshape(1), atol=1e-6)
    # v-prediction -> flow velocity is exact for the true v
    x0, eps = torch.randn(3, 5, dtype=torch.float64), torch.randn(3, 5, dtype=torch.float64)
    s = torch.tensor(0.37, dtype=torch.float64)
    c, alpha, sigma = FlowToVPrediction.coefficients(s)
    xd = c * ((1 - s) * x0 + s * eps)
    v = alpha * eps - sigma * x0
    assert torch.allclose((sigma * xd + alpha * v) - (alpha * xd - sigma * v), eps - x0, atol=1e-12)


def test_crop_region_matches_pipeline() -> None:
    pipe = pytest.importorskip("diffusers.pipelines.cogvideo.pipeline_cogvideox_image2video")
    from hoicap.generate.cogvideox import _crop_region

    for src in [(30, 45), (4, 6), (10, 30), (40, 20)]:
        assert _crop_region(src, 45, 30) == pipe.get_resize_crop_region_for_grid(src, 45, 30)


def test_the_trainer_trains_it_on_condition_clips_and_checkpoints_only_the_controlnet(tmp_path) -> None:
    """``generate.train.train`` on ClipTensors: the video through a (tiny, random) CogVideoX VAE, the prompts
    through ``encode_text``; the checkpoint holds the ControlNet alone and resumes."""
    from diffusers import AutoencoderKLCogVideoX

    from hoicap.errors import MissingDependencyError
    from hoicap.generate.data import load_clip_tensors
    from hoicap.generate.train import TrainConfig, train

    from .conftest import make_clip

    make_clip(tmp_path / "clips" / "a_000.npz", frames=FRAMES, size=(96, 64), seed=0)
    clips = [load_clip_tensors(tmp_path / "clips" / "a_000.npz", (96, 64), FRAMES, points=64)]
    torch.manual_seed(0)
    vae = AutoencoderKLCogVideoX(in_channels=3, out_channels=3, latent_channels=C, block_out_channels=(32,) * 4,
                                 layers_per_block=1, norm_num_groups=8, temporal_compression_ratio=4,
                                 sample_height=64, sample_width=96).eval()
    prompts: list[str] = []

    def encode_text(prompt: str) -> torch.Tensor:
        prompts.append(prompt)
        return torch.full((1, 5, 12), float(len(prompt)) / 100)

    def backend() -> CogVideoXBackend:
        be = make()
        return CogVideoXBackend(be.base, be.control, vae=vae, encode_text=encode_text)

    be = backend()
    base_before = {k: v.clone() for k, v in be.base.state_dict().items()}
    cfg = dict(stage="control", batch=1, points=32, warmup=1, lr=1e-2, save_every_s=1e9)
    state = train(be, clips, TrainConfig(steps=2, **cfg), tmp_path / "run")
    assert state["step"] == 2 and all(np.isfinite(state["losses"]))
    assert prompts == [clips[0].prompt]  # encoded once, reused
    assert all(torch.equal(base_before[k], v) for k, v in be.base.state_dict().items())
    from safetensors.torch import load_file

    saved = load_file(str(tmp_path / "run" / "control.safetensors"))
    assert saved and all(k.startswith("control.") for k in saved)
    assert all(torch.equal(saved[k], v.cpu()) for k, v in be.model.state_dict().items() if k in saved)
    be2 = backend()  # a fresh ControlNet (zero projections) takes the checkpoint's weights back
    assert train(be2, clips, TrainConfig(steps=2, **cfg), tmp_path / "run")["step"] == 2
    assert all(torch.equal(saved[k], v) for k, v in be2.model.state_dict().items() if k in saved)
    state2 = train(be2, clips, TrainConfig(steps=3, **cfg), tmp_path / "run")
    assert state2["step"] == 3 and state2["losses"][:2] == state["losses"]
    with pytest.raises(MissingDependencyError, match="encode_text"):
        CogVideoXBackend(be.base, be.control, vae=vae).extend_batch({"points": torch.zeros(1)}, clips)
