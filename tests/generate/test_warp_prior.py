"""The warp prior: the reference moved along each instance's points, checked against hand-built motions, and
the ControlNet input it feeds (zero at the start of a fine-tune, bit for bit)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from hoicap import io as hio
from hoicap.errors import InputError
from hoicap.generate.backend import BundledBackend
from hoicap.generate.model import ControlledDiT, warp_prior
from hoicap.generate.sample import generate_frames, load_bundled
from hoicap.generate.train import TrainConfig, export_weights, train
from tests.generate.test_cli import run
from tests.generate.test_model import TINY, tiny_batch

H, W, T = 32, 48, 3


def square_points(x0: int, y0: int, size: int, label: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Points at the centres of the pixels of a size x size square at (x0, y0): uv [size^2, 2], labels."""
    ys, xs = torch.meshgrid(torch.arange(y0, y0 + size), torch.arange(x0, x0 + size), indexing="ij")
    uv = torch.stack([(xs.reshape(-1) + 0.5) / W, (ys.reshape(-1) + 0.5) / H], -1)
    return uv, torch.full((size * size,), label)


def clip_of(frames: list[list[tuple[int, int, int, int]]]) -> tuple[torch.Tensor, torch.Tensor]:
    """uv [1, T, P, 2] and labels [1, T, P] from per-frame lists of squares (x0, y0, size, label); frames padded
    with unused points (label 0)."""
    per = [[square_points(*sq) for sq in f] for f in frames]
    P = max(sum(len(u) for u, _ in f) for f in per)
    uv, lab = torch.zeros(1, len(frames), P, 2), torch.zeros(1, len(frames), P, dtype=torch.long)
    for t, f in enumerate(per):
        if f:
            u, lbl = torch.cat([u for u, _ in f]), torch.cat([v for _, v in f])
            uv[0, t, :len(u)], lab[0, t, :len(u)] = u, lbl
    return uv, lab


def test_a_translated_instance_carries_its_reference_pixels() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    # a hand square of 6 px at (10, 8), moved by (+7, +3) px in frame 1 and by (+20, -2) in frame 2
    uv, lab = clip_of([[(10, 8, 6, 2)], [(17, 11, 6, 2)], [(30, 6, 6, 2)]])
    delta, cover = warp_prior(ref, uv, lab, dilate=0)
    assert delta.shape == (1, T, 3, H, W) and cover.shape == (1, T, 1, H, W)
    assert delta[0, 0].abs().max() < 1e-5  # frame 0: the reference itself
    assert torch.equal(cover[0, 0, 0, 8:14, 10:16], torch.ones(6, 6)) and cover[0, 0].sum() == 36
    moved = ref[:, None] + delta
    for t, (dx, dy) in ((1, (7, 3)), (2, (20, -2))):
        assert cover[0, t].sum() == 36  # the footprint, moved
        assert torch.allclose(moved[0, t, :, 8 + dy:14 + dy, 10 + dx:16 + dx], ref[0, :, 8:14, 10:16], atol=1e-5)
        outside = cover[0, t, 0] == 0
        assert torch.equal(delta[0, t][:, outside], torch.zeros(3, int(outside.sum())))  # the rest stays


def test_the_dilation_grows_the_footprint() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    uv, lab = clip_of([[(10, 8, 4, 2)], [(14, 8, 4, 2)], [(14, 8, 4, 2)]])
    _, cover = warp_prior(ref, uv, lab, dilate=1)
    assert cover[0, 0].sum() == 36 and cover[0, 1].sum() == 36  # 4x4 grown by a pixel on every side
    assert cover[0, 1, 0, 7:13, 13:19].sum() == 36


def test_hands_are_pasted_over_objects_and_unseen_instances_are_not_moved() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    # an object (label 3) at (4, 4) and a hand (label 1) at (30, 20); in frame 1 both move onto (20, 10);
    # in frame 2 the hand is gone (no points), the object moves to (0, 20)
    uv, lab = clip_of([[(4, 4, 5, 3), (30, 20, 5, 1)], [(20, 10, 5, 3), (20, 10, 5, 1)], [(0, 20, 5, 3)]])
    delta, cover = warp_prior(ref, uv, lab, dilate=0)
    moved = ref[:, None] + delta
    assert torch.allclose(moved[0, 1, :, 10:15, 20:25], ref[0, :, 20:25, 30:35], atol=1e-5)  # the hand on top
    assert cover[0, 2].sum() == 25  # the object alone
    assert torch.allclose(moved[0, 2, :, 20:25, 0:5], ref[0, :, 4:9, 4:9], atol=1e-5)


def test_a_half_pixel_shift_is_bilinear() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    uv, lab = clip_of([[(10, 8, 6, 2)], [(10, 8, 6, 2)], [(10, 8, 6, 2)]])
    uv[0, 1, :, 0] += 0.5 / W  # half a pixel right
    delta, cover = warp_prior(ref, uv, lab, dilate=0)
    moved = ref[:, None] + delta
    want = (ref[0, :, 8:14, 11:16] + ref[0, :, 8:14, 10:15]) / 2  # pixel x samples x - 0.5
    assert torch.allclose(moved[0, 1, :, 8:14, 11:16], want, atol=1e-5)


def warped_tiny() -> ControlledDiT:
    torch.manual_seed(0)
    model = ControlledDiT(TINY).eval()
    with torch.no_grad():
        for p in model.parameters():  # a "trained" model: no zero projection left
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_adding_the_warp_prior_leaves_a_trained_model_exact(clip_dir: Path) -> None:
    model = warped_tiny()
    big = model.grown(warp_prior=True)
    assert big.cfg == dataclasses.replace(TINY, warp_prior=True) and not big.training
    assert big.control.warp_in.weight.abs().max() == 0
    batch = tiny_batch(clip_dir)
    be, be_big = BundledBackend(model), BundledBackend(big)
    x0, ctx, _ = be.targets(batch)
    x, t = torch.randn_like(x0), torch.tensor([0.3, 0.8])
    with torch.no_grad():
        cond = be_big.condition(batch)
        f, h, w = TINY.grid
        assert cond.shape == (2, f * h * w, be.condition(batch).shape[-1] + TINY.tpatch * TINY.patch ** 2 * 4)
        assert torch.equal(be_big.velocity(x, t, ctx, cond), be.velocity(x, t, ctx, be.condition(batch)))
    with pytest.raises(InputError, match="warp prior"):
        big.grown(warp_prior=False)
    with pytest.raises(ValueError, match="reference"):
        big.control.condition_tokens(batch["points"], batch["labels"], batch["uv"])


def test_the_warp_prior_trains_and_reads_the_reference(clip_dir: Path, tmp_path: Path) -> None:
    """One control step moves the warp prior's input linear (and nothing of the base); once it is not zero the
    generated video depends on which reference the condition is read with."""
    model = warped_tiny().grown(warp_prior=True)
    base = {k: v.clone() for k, v in model.base.state_dict().items()}
    from hoicap.generate.data import list_clips, load_clip_tensors

    clips = [load_clip_tensors(p, (TINY.width, TINY.height), TINY.frames, points=256) for p in list_clips(clip_dir)]
    train(BundledBackend(model), clips, TrainConfig(stage="control", steps=1, batch=2, points=64, lr=1e-3),
          tmp_path / "run")
    assert model.control.warp_in.weight.abs().max() > 0
    assert all(torch.equal(v, model.base.state_dict()[k]) for k, v in base.items())
    model.eval()
    be = BundledBackend(model)
    batch = tiny_batch(clip_dir)
    flipped = dict(batch, video=batch["video"].clone())
    flipped["video"][:, 0] = batch["video"][:, 0].flip(-1)  # another reference, the same condition
    x0, ctx, _ = be.targets(batch)
    x, t = torch.randn_like(x0), torch.tensor([0.3, 0.8])
    with torch.no_grad():
        cond, cond_flipped = be.condition(batch), be.condition(flipped)
        n = cond.shape[-1] - model.control.warp_dim
        assert torch.equal(cond[..., :n], cond_flipped[..., :n]) and not torch.equal(cond, cond_flipped)
        assert not torch.allclose(be.velocity(x, t, ctx, cond), be.velocity(x, t, ctx, cond_flipped), atol=1e-6)
    a = clips[0]
    out = generate_frames(model, a.video[0], a, steps=3, show_progress=False)
    export_weights(model, model.cfg, tmp_path / "w", {"data": "tiny"})
    back = load_bundled(tmp_path / "w")
    assert back.cfg.warp_prior
    assert np.array_equal(generate_frames(back, a.video[0], a, steps=3, show_progress=False), out)


@pytest.fixture()
def tiny_weights(tmp_path: Path) -> Path:
    export_weights(warped_tiny(), TINY, tmp_path / "init", {"test": True})
    return tmp_path / "init"


def test_train_cli_warp_prior(clip_dir: Path, tiny_weights: Path, tmp_path: Path) -> None:
    args = ("train", "--data", clip_dir, "-o", tmp_path / "run", "--stage", "control", "--batch", 1, "--points", 64,
            "--init", tiny_weights, "--warp-prior", "--export", tmp_path / "w")
    r = run(*args, "--steps", 1)
    assert r.exit_code == 0, r.output
    assert load_bundled(tmp_path / "w").cfg == dataclasses.replace(TINY, warp_prior=True)
    r = run(*args, "--steps", 2)  # resumes the grown run
    assert r.exit_code == 0, r.output
    assert hio.read_json(tmp_path / "run" / "control_state.json")["step"] == 2  # resumed, not restarted
    r = run("train", "--backend", "cogvideox", "--data", clip_dir, "-o", tmp_path / "c", "--warp-prior")
    assert r.exit_code != 0 and "--warp-prior" in r.output


def test_the_config_sets_the_footprint_dilation(clip_dir: Path) -> None:
    batch = tiny_batch(clip_dir)
    model = warped_tiny().grown(warp_prior=True)
    conds = {}
    for d in (0, 2):
        m = ControlledDiT(dataclasses.replace(model.cfg, warp_dilate=d))
        m.load_state_dict(model.state_dict())
        conds[d] = m.control.condition_tokens(batch["points"], batch["labels"], batch["uv"], batch["video"][:, 0])
    w = model.control.warp_dim
    cover = [c[..., -w:].reshape(*c.shape[:2], TINY.tpatch, 4, -1)[:, :, :, 3].sum() for c in conds.values()]
    assert cover[1] > cover[0]  # the grown footprints cover more pixels
