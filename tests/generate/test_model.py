"""The bundled model on a tiny config: layout, zero-init ControlNet, what trains, weights round-trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hoicap.errors import InputError
from hoicap.generate.backend import BundledBackend, collate
from hoicap.generate.data import load_clip_tensors
from hoicap.generate.model import (
    ControlledDiT,
    ModelConfig,
    dense_layout,
    patchify,
    patchify_ref,
    splat_to_grid,
    tubelet_frames,
    unpatchify,
)
from hoicap.generate.train import (
    WARP_SPEEDS,
    TrainConfig,
    flow_loss,
    random_time_warp,
    time_warp,
    train,
)

TINY = ModelConfig(width=48, height=32, frames=9, patch=8, tpatch=4, dim=32, depth=2, heads=2, control_blocks=1,
                   point_dim=16, point_queries=4, point_fourier=2)


def tiny_batch(clip_dir, cfg: ModelConfig = TINY, points: int = 256) -> dict[str, torch.Tensor]:
    clips = [load_clip_tensors(p, (cfg.width, cfg.height), cfg.frames, points=points)
             for p in sorted(clip_dir.glob("*.npz"))]
    return collate(clips)


def test_patchify_round_trip_and_layout() -> None:
    v = torch.randn(2, TINY.frames, 3, TINY.height, TINY.width)
    tok = patchify(v, TINY)
    f, h, w = TINY.grid
    assert tok.shape == (2, f * h * w, TINY.token_dim)
    assert torch.equal(unpatchify(tok, TINY), v[:, 1:])
    # token (frame 1, row 0, col 2) holds frames 5..8, pixels rows 0..7, cols 16..23
    assert torch.equal(tok[0, (1 * h + 0) * w + 2].reshape(4, 3, 8, 8), v[0, 5:9, :, 0:8, 16:24])
    assert patchify_ref(v[:, 0], TINY).shape == (2, h * w, TINY.ref_dim)


def test_tubelet_frames() -> None:
    assert tubelet_frames(9, 4, False).tolist() == [[1, 2, 3, 4], [5, 6, 7, 8]]
    assert tubelet_frames(9, 4, True).tolist() == [[0, 0, 0, 0], [1, 2, 3, 4], [5, 6, 7, 8]]


def test_splat_to_grid_hand_computed() -> None:
    grid = (1, 2, 2)  # one latent frame of 2x2 cells, fed by frames 0 and 1
    idx = torch.tensor([[0, 1]])
    values = torch.tensor([[[[1.0], [3.0]], [[5.0], [7.0]], [[100.0], [100.0]]]])  # [1, T=3, P=2, 1]
    uv = torch.tensor([[[[0.1, 0.1], [0.9, 0.9]], [[0.2, 0.2], [1.5, 0.5]], [[0.1, 0.1], [0.1, 0.1]]]])
    valid = torch.ones(1, 3, 2, dtype=torch.bool)
    mean, counts = splat_to_grid(values, uv, valid, grid, idx)
    # cell (0, 0): values 1 (frame 0) and 5 (frame 1); cell (1, 1): 3; the off-image point and frame 2 nowhere
    assert counts[0].tolist() == [2, 0, 0, 1]
    assert mean[0, :, 0].tolist() == [3.0, 0.0, 0.0, 3.0]


def test_dense_layout_hand_computed() -> None:
    grid = (1, 1, 2)  # one latent frame of 1x2 cells, fed by frames 1 and 2; frame 0 is the reference
    idx = torch.tensor([[1, 2]])
    values = torch.tensor([[[[1.0], [9.0]], [[2.0], [4.0]], [[6.0], [8.0]]]])  # [1, T=3, P=2, C=1]
    uv = torch.tensor([[[[0.1, 0.2], [0.9, 0.9]],     # frame 0: cell 0 sub (0, 0); cell 1 sub (1, 1)
                        [[0.1, 0.1], [0.2, 0.1]],     # frame 1: both in cell 0 sub (0, 0): mean 3
                        [[0.3, 0.8], [0.9, -0.1]]]])  # frame 2: cell 0 sub (1, 1); the other off-image
    valid = torch.ones(1, 3, 2, dtype=torch.bool)
    out = dense_layout(values, uv, valid, grid, idx, sub=2)
    assert out.shape == (1, 2, 3 * 2 * 2 * 2)
    x = out.reshape(2, 3, 2, 2, 2)  # [cell, frame (1, 2, reference), sub-row, sub-col, (mean, occupied)]
    assert x[0, 0, 0, 0].tolist() == [3.0, 1.0] and x[0, 0].sum() == 4.0
    assert x[0, 1, 1, 1].tolist() == [6.0, 1.0] and x[0, 1].sum() == 7.0
    assert x[0, 2, 0, 0].tolist() == [1.0, 1.0] and x[0, 2].sum() == 2.0
    assert x[1, 2, 1, 1].tolist() == [9.0, 1.0] and x[1, 2].sum() == 10.0
    assert x[1, :2].abs().sum() == 0
    valid[0, 1, 0] = False  # a label-0 point counts nowhere
    x = dense_layout(values, uv, valid, grid, idx, sub=2).reshape(2, 3, 2, 2, 2)
    assert x[0, 0, 0, 0].tolist() == [4.0, 1.0]


def test_config_checks() -> None:
    with pytest.raises(InputError, match="divide"):
        ModelConfig(frames=10)


def test_control_at_init_is_exactly_the_base(clip_dir) -> None:
    torch.manual_seed(0)
    model = ControlledDiT(TINY).eval()
    be = BundledBackend(model)
    batch = tiny_batch(clip_dir)
    x0, ctx, weight = be.targets(batch)
    assert weight.min() == 1 and weight.max() == 2  # 1 + mask
    x = torch.randn_like(x0)
    t = torch.tensor([0.3, 0.9])
    with torch.no_grad():
        cond = be.condition(batch)
        assert cond.abs().sum() > 0
        assert torch.equal(be.velocity(x, t, ctx, cond), be.velocity(x, t, ctx))
        # x-prediction: at init the base predicts x0 = 0, the reference itself
        assert torch.equal(be.velocity(x, t, ctx), x / t.reshape(-1, 1, 1))
        frames = be.decode(torch.zeros_like(x0), ctx)
    assert torch.allclose(frames, batch["video"][:, :1].expand_as(frames).clamp(-1, 1), atol=1e-6)


def test_control_step_changes_only_control(clip_dir, tmp_path) -> None:
    torch.manual_seed(0)
    model = ControlledDiT(TINY)
    with torch.no_grad():  # a 'trained' base: its zero-initialised output layer would pass no gradient back
        model.base.out.weight.normal_(std=0.1)
    model.reset_control()
    be = BundledBackend(model)
    base_before = {k: v.clone() for k, v in model.base.state_dict().items()}
    ctrl_before = {k: v.clone() for k, v in model.control.state_dict().items()}
    clips = [load_clip_tensors(p, (TINY.width, TINY.height), TINY.frames, points=256)
             for p in sorted(clip_dir.glob("*.npz"))]
    # zero-init chain: step 1 moves the output projections, step 2 the input projection, step 3 the encoder
    state = train(be, clips, TrainConfig(stage="control", steps=3, batch=2, points=128, warmup=1, lr=1e-2),
                  tmp_path)
    assert state["step"] == 3 and len(state["losses"]) == 3
    assert all(torch.equal(base_before[k], v) for k, v in model.base.state_dict().items())
    changed = [k for k, v in model.control.state_dict().items() if not torch.equal(ctrl_before[k], v)]
    assert any(k.startswith("points.") for k in changed) and any(k.startswith("outs.") for k in changed)
    assert (tmp_path / "loss_control.png").stat().st_size > 1000
    # resume: the step count continues, the weights are the checkpoint's
    model2 = ControlledDiT(TINY)
    state2 = train(BundledBackend(model2), clips, TrainConfig(stage="control", steps=4, batch=2, points=128,
                                                              warmup=1, lr=1e-2), tmp_path)
    assert state2["step"] == 4 and state2["losses"][:3] == state["losses"]


def test_base_loss_ignores_mask_control_loss_weights_it(clip_dir) -> None:
    torch.manual_seed(0)
    be = BundledBackend(ControlledDiT(TINY))
    batch = tiny_batch(clip_dir)
    zero = dict(batch, mask=torch.zeros_like(batch["mask"]))
    with torch.no_grad():
        a = flow_loss(be, batch, "base", torch.Generator().manual_seed(3))
        b = flow_loss(be, zero, "base", torch.Generator().manual_seed(3))
        c = flow_loss(be, batch, "control", torch.Generator().manual_seed(3))
    assert float(a) == float(b)
    assert float(c) != float(a)
    assert np.isfinite(float(c))


def test_dense_layout_changes_the_condition_and_is_off_at_zero(clip_dir) -> None:
    torch.manual_seed(0)
    batch = tiny_batch(clip_dir)
    model = ControlledDiT(TINY)
    cond = model.control.condition_tokens(batch["points"], batch["labels"], batch["uv"])
    dense = cond[..., TINY.point_dim:]
    assert dense.shape[-1] == model.control.dense.out_dim == (TINY.tpatch + 1) * 4 * 4 * (TINY.dense_dim + 1)
    occupied = dense.reshape(*dense.shape[:2], -1, TINY.dense_dim + 1)[..., -1]
    assert 0 < float(occupied.detach().mean()) < 1  # some sub-cells hold condition points, most do not
    moved = dict(batch, uv=batch["uv"] + torch.tensor([0.25, 0.0]))  # the same points, a quarter image right
    cond2 = model.control.condition_tokens(moved["points"], moved["labels"], moved["uv"])
    assert not torch.equal(cond2[..., TINY.point_dim:], dense)
    off = ControlledDiT(ModelConfig(**{**TINY.__dict__, "dense_sub": 0}))
    assert off.control.condition_tokens(batch["points"], batch["labels"], batch["uv"]).shape[-1] == TINY.point_dim


def test_flow_time_mixture_and_its_checks(clip_dir) -> None:
    torch.manual_seed(0)
    model = ControlledDiT(TINY)
    with torch.no_grad():  # at initialisation x0 = 0 and the x0-space loss does not depend on t at all
        model.base.out.weight.normal_(std=0.1)
    be = BundledBackend(model)
    batch = tiny_batch(clip_dir)
    with torch.no_grad():
        a = flow_loss(be, batch, "base", torch.Generator().manual_seed(3), 0.0)
        b = flow_loss(be, batch, "base", torch.Generator().manual_seed(3), 1.0)
    assert float(a) != float(b) and np.isfinite(float(b))
    with pytest.raises(InputError, match="t-uniform"):
        TrainConfig(t_uniform=1.5)


def test_random_time_warps_start_at_the_reference_and_play_at_the_listed_speeds() -> None:
    rng = np.random.default_rng(0)
    seen: set[int] = set()
    for _ in range(300):
        w = random_time_warp(49, rng)
        assert w.shape == (49,) and w.dtype == np.int64 and w[0] == 0 and w.min() >= 0 and w.max() <= 48
        seen |= set(np.diff(w).tolist())
    # holds, slow and fast forward (1.5 and 0.5 alternate 1/2 and 0/1 frames) and backwards all occur
    assert seen == {-1, 0, 1, 2}
    # one segment: one speed s for the whole clip, frame i shows floor(clip(i * s, 0, 8))
    speeds = set()
    for seed in range(40):
        s = float(np.random.default_rng(seed).choice(WARP_SPEEDS, size=1)[0])
        speeds.add(s)
        expected = np.floor(np.clip(np.arange(9) * s, 0, 8) + 1e-9)
        assert np.array_equal(random_time_warp(9, np.random.default_rng(seed), segments=1), expected), s
    assert speeds == set(WARP_SPEEDS)


def test_time_warp_replays_video_and_condition_on_one_time_line(clip_dir) -> None:
    batch = tiny_batch(clip_dir)
    before = {k: v.clone() for k, v in batch.items()}
    assert time_warp(batch, 0.0, np.random.default_rng(0)) is batch
    warp = np.array([0, 0, 0, 2, 4, 6, 8, 7, 6])
    out = time_warp(batch, 1.0, np.random.default_rng(0), warps=[warp, None])
    assert all(torch.equal(batch[k], before[k]) for k in batch)  # the input batch is not changed
    for k in ("video", "points", "labels", "uv", "mask"):
        assert torch.equal(out[k][0], before[k][0][torch.as_tensor(warp)])  # clip 0: every tensor alike
        assert torch.equal(out[k][1], before[k][1])  # clip 1 (no warp) untouched
    assert torch.equal(out["video"][:, 0], before["video"][:, 0])  # the reference stays
    drawn = time_warp(batch, 1.0, np.random.default_rng(3))
    assert torch.equal(drawn["video"][:, 0], before["video"][:, 0]) and not torch.equal(drawn["video"], before["video"])
    with pytest.raises(ValueError, match="starting at 0"):
        time_warp(batch, 1.0, np.random.default_rng(0), warps=[np.arange(1, 10) % 9, None])
    with pytest.raises(InputError, match="time-warp"):
        TrainConfig(time_warp=1.5)


def test_training_applies_the_time_warp(clip_dir, tmp_path) -> None:
    clips = [load_clip_tensors(p, (TINY.width, TINY.height), TINY.frames, points=256)
             for p in sorted(clip_dir.glob("*.npz"))]
    losses = []
    for i, frac in enumerate((0.0, 1.0)):
        torch.manual_seed(0)
        model = ControlledDiT(TINY)
        with torch.no_grad():
            model.base.out.weight.normal_(std=0.1)
        model.reset_control()
        st = train(BundledBackend(model), clips, TrainConfig(stage="control", steps=1, batch=2, points=128,
                                                             warmup=1, time_warp=frac), tmp_path / str(i))
        losses.append(st["losses"][0])
    assert losses[0] != losses[1]  # same model, batch picks and noise: only the warped clips differ


def test_trained_base_loads_into_a_controlnet_of_another_shape(clip_dir, tmp_path) -> None:
    from hoicap.errors import FormatError
    from hoicap.generate.checkpoint import load_weights
    from hoicap.generate.train import save_checkpoint

    torch.manual_seed(0)
    old_cfg = ModelConfig(**{**TINY.__dict__, "dense_sub": 0})
    old = ControlledDiT(old_cfg)
    with torch.no_grad():
        old.base.out.weight.normal_(std=0.1)
    opt = torch.optim.AdamW(old.parameters())
    save_checkpoint(tmp_path, "base", BundledBackend(old), opt, {"step": 1, "losses": [1.0]})
    new = ControlledDiT(TINY)
    with pytest.raises(FormatError):
        load_weights(new, tmp_path / "base.safetensors")  # the ControlNet's input layer has another shape
    load_weights(new, tmp_path / "base.safetensors", prefix="base.")
    assert all(torch.equal(a, b) for a, b in zip(old.base.state_dict().values(), new.base.state_dict().values(),
                                                  strict=True))


def test_device_names_resolve_or_fail_with_one_line() -> None:
    from hoicap.generate.backend import resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(InputError, match="--device must be"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA GPU"):
            resolve_device("cuda")
    from hoicap.generate.train import train_bundled

    with pytest.raises(InputError, match="--device"):  # before any clip is read
        train_bundled("/nonexistent", "/nonexistent-out", TrainConfig(device="tpu"))


def test_every_tensor_of_a_training_step_follows_the_model_device(clip_dir) -> None:
    """The model on the meta device (no memory, no compute): any tensor made on the CPU inside the forward,
    the condition or the loss would meet a meta tensor and raise, as it would meet a CUDA one."""
    from hoicap.generate.backend import to_device

    torch.manual_seed(0)
    be = BundledBackend(ControlledDiT(TINY).to("meta"))
    batch = to_device(tiny_batch(clip_dir), torch.device("meta"))
    loss = flow_loss(be, batch, "control", torch.Generator().manual_seed(0), 0.5)
    assert loss.device.type == "meta" and loss.dim() == 0
    x0, ctx, _ = be.targets(batch)
    from hoicap.generate.scheduler import sample

    out = sample(be, ctx, tuple(x0.shape), be.condition(batch), steps=2, guidance=2.0, show_progress=False)
    assert out.device.type == "meta" and out.shape == x0.shape


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU")
def test_cuda_step_and_sample_match_the_cpu(clip_dir, tmp_path) -> None:
    from hoicap.generate.pipeline import generate_frames

    torch.manual_seed(0)
    model = ControlledDiT(TINY)
    with torch.no_grad():
        model.base.out.weight.normal_(std=0.1)
    batch = tiny_batch(clip_dir)
    cpu = float(flow_loss(BundledBackend(model), batch, "control", torch.Generator().manual_seed(1), 0.5))
    from hoicap.generate.backend import to_device

    gpu_model = ControlledDiT(TINY)
    gpu_model.load_state_dict(model.state_dict())
    gpu_model.cuda()
    gpu = float(flow_loss(BundledBackend(gpu_model), to_device(batch, torch.device("cuda")), "control",
                          torch.Generator().manual_seed(1), 0.5))
    assert abs(cpu - gpu) < 1e-3 * max(1.0, abs(cpu))
    clip = load_clip_tensors(sorted(clip_dir.glob("*.npz"))[0], (TINY.width, TINY.height), TINY.frames, points=256)
    a = generate_frames(model.eval(), clip.video[0], clip, steps=3, show_progress=False)
    b = generate_frames(gpu_model.eval(), clip.video[0], clip, steps=3, show_progress=False)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 2
    state = train(BundledBackend(gpu_model), [clip], TrainConfig(stage="control", steps=2, batch=1, points=64,
                                                                  device="cuda"), tmp_path)
    assert state["step"] == 2 and (tmp_path / "control.safetensors").is_file()


class _KnownFlow:
    """A backend whose flow is exact for one clean signal ``x0``: velocity = (x - x0) / max(t, t_min)."""

    t_min = 0.05

    def __init__(self, x0: torch.Tensor) -> None:
        self.x0 = x0
        self.model = torch.nn.Linear(1, 1)  # the sampler reads the device from it

    def velocity(self, x, t, ctx, cond=None, control_scale=1.0):
        return (x - self.x0) / t.clamp(min=self.t_min).reshape(-1, 1, 1)


@pytest.mark.parametrize("steps", [5, 20, 40])  # 40: the last steps run below t_min
@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
def test_sampler_lands_on_the_clean_signal_of_an_exact_flow(steps: int, eta: float) -> None:
    from hoicap.generate.scheduler import sample

    x0 = torch.randn(2, 6, 5, generator=torch.Generator().manual_seed(3))
    out = sample(_KnownFlow(x0), None, tuple(x0.shape), steps=steps, eta=eta, seed=1, show_progress=False)
    assert torch.allclose(out, x0, atol=1e-5)


def test_stochastic_sampling_is_seeded_and_differs_from_euler(clip_dir) -> None:
    from hoicap.generate.scheduler import sample

    torch.manual_seed(0)
    model = ControlledDiT(TINY).eval()
    with torch.no_grad():
        for p in model.base.parameters():  # a base that predicts something other than x0 = 0
            p.add_(0.05 * torch.randn_like(p))
    be = BundledBackend(model)
    x0, ctx, _ = be.targets(tiny_batch(clip_dir))
    run = {e: sample(be, ctx, tuple(x0.shape), steps=4, eta=e, seed=2, show_progress=False) for e in (0.0, 0.7)}
    again = sample(be, ctx, tuple(x0.shape), steps=4, eta=0.7, seed=2, show_progress=False)
    assert torch.equal(run[0.7], again)
    assert not torch.allclose(run[0.7], run[0.0], atol=1e-3)
    with pytest.raises(InputError, match="eta"):
        sample(be, ctx, tuple(x0.shape), steps=4, eta=1.5, show_progress=False)


def test_control_scale_zero_is_the_base_and_scales_the_injection(clip_dir) -> None:
    torch.manual_seed(0)
    model = ControlledDiT(TINY).eval()
    with torch.no_grad():
        for p in model.parameters():  # leave the zero initialisations (the base's output layer too)
            p.add_(0.05 * torch.randn_like(p))
    be = BundledBackend(model)
    batch = tiny_batch(clip_dir)
    x0, ctx, _ = be.targets(batch)
    x, t = torch.randn_like(x0), torch.tensor([0.4, 0.8])
    with torch.no_grad():
        cond = be.condition(batch)
        base = be.velocity(x, t, ctx)
        assert torch.equal(be.velocity(x, t, ctx, cond, 0.0), base)
        assert not torch.allclose(be.velocity(x, t, ctx, cond, 1.0), base, atol=1e-4)
        assert not torch.allclose(be.velocity(x, t, ctx, cond, 2.0), be.velocity(x, t, ctx, cond, 1.0), atol=1e-4)
