"""``hoicap train generator`` / ``hoicap generate`` with ``--backend cogvideox`` on a tiny random diffusers folder
(transformer, VAE, T5 and tokenizer saved the way CogVideoX-5b-I2V is laid out; no weights, no GPU)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

from hoicap.errors import FormatError, InputError  # noqa: E402
from hoicap.generate.cli import generate_command, train_generator_command  # noqa: E402
from hoicap.video import read_video  # noqa: E402

from .conftest import make_clip  # noqa: E402
from .test_cogvideox import FRAMES, LAT_HW, C, tiny_base  # noqa: E402

app = typer.Typer(pretty_exceptions_enable=False)
app.command("generate")(generate_command)
app.command("train")(train_generator_command)
runner = CliRunner()
W, H = LAT_HW[1] * 8, LAT_HW[0] * 8  # 96x64: the tiny VAE compresses 8x in space, 4x in time


def tiny_folder(d: Path) -> Path:
    """A CogVideoX-style diffusers folder: transformer/, vae/, tokenizer/, text_encoder/, scheduler/."""
    from diffusers import AutoencoderKLCogVideoX, CogVideoXDDIMScheduler
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, T5Config, T5EncoderModel

    tiny_base().save_pretrained(d / "transformer")
    torch.manual_seed(1)
    AutoencoderKLCogVideoX(in_channels=3, out_channels=3, latent_channels=C, block_out_channels=(32,) * 4,
                           layers_per_block=1, norm_num_groups=8, temporal_compression_ratio=4, sample_height=H,
                           sample_width=W).save_pretrained(d / "vae")
    words = ["<pad>", "</s>", "<unk>", "move", "the", "hand", "hands", "a", "mug"]
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>"
                            ).save_pretrained(d / "tokenizer")
    torch.manual_seed(2)
    T5EncoderModel(T5Config(vocab_size=len(words), d_model=12, d_kv=4, d_ff=16, num_layers=1, num_heads=2,
                            pad_token_id=0, eos_token_id=1)).save_pretrained(d / "text_encoder")
    CogVideoXDDIMScheduler(rescale_betas_zero_snr=True, prediction_type="v_prediction",
                           timestep_spacing="trailing").save_config(d / "scheduler")
    return d


@pytest.fixture(scope="module")
def cog(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cog")
    folder = tiny_folder(d / "CogVideoX-tiny")
    clip = make_clip(d / "clips" / "a_000.npz", frames=FRAMES, size=(W, H), seed=0)
    run = d / "run"
    r = runner.invoke(app, ["train", "--backend", "cogvideox", "--cogvideox", str(folder), "--data",
                            str(d / "clips"), "-o", str(run), "--steps", "3", "--blocks", "2", "--lr", "1e-2",
                            "--points", "64", "--device", "cpu", "--export", str(d / "controlnet")])
    assert r.exit_code == 0, r.output
    return {"folder": folder, "clip": clip, "run": run, "controlnet": d / "controlnet", "dir": d}


def test_train_generator_cogvideox_trains_and_exports_the_controlnet(cog: dict[str, Path]) -> None:
    from safetensors.torch import load_file

    state = json.loads((cog["run"] / "control_state.json").read_text())
    assert state["step"] == 3 and all(np.isfinite(state["losses"]))
    saved = load_file(str(cog["run"] / "control.safetensors"))
    assert saved and all(k.startswith("control.") for k in saved)  # the base is not rewritten
    meta = json.loads((cog["controlnet"] / "controlnet.json").read_text())
    assert meta["config"]["num_blocks"] == 2 and meta["config"]["frames"] == FRAMES
    assert meta["latent_hw"] == list(LAT_HW)
    exported = load_file(str(cog["controlnet"] / "controlnet.safetensors"))
    assert all(torch.equal(exported[k], saved["control." + k]) for k in exported)
    assert any(float(exported[k].abs().max()) > 0 for k in exported if k.startswith("outs."))  # trained off zero
    assert len(list((cog["run"] / "latents").glob("*.safetensors"))) == 1  # the default: the latent cache


def test_generate_cogvideox_follows_the_trained_controlnet(cog: dict[str, Path]) -> None:
    d = cog["dir"]
    args = ["generate", "--backend", "cogvideox", "--cogvideox", str(cog["folder"]), "--ref",
            str(cog["clip"].with_suffix(".png")), "--steps", "2", "--device", "cpu"]
    r = runner.invoke(app, [*args, "--controlnet", str(cog["controlnet"]), "-o", str(d / "cond.mp4")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*args, "--no-condition", "-o", str(d / "base.mp4")])
    assert r.exit_code == 0, r.output
    cond, base = read_video(d / "cond.mp4"), read_video(d / "base.mp4")
    assert cond.shape == base.shape == (FRAMES, H, W, 3)
    assert np.abs(cond.astype(int) - base.astype(int)).mean() > 0.5  # the trained ControlNet changes the video
    from hoicap.generate.cogvideox import build_backend
    from hoicap.generate.pipeline import generate_frames_cogvideox, prepare_inputs

    be, geo = build_backend(cog["folder"], cog["controlnet"])
    prep = prepare_inputs(cog["clip"].with_suffix(".png"), None, geo)
    a, b = (generate_frames_cogvideox(be, prep.ref, prep.clip, "move the hand", steps=2, seed=3) for _ in range(2))
    assert np.array_equal(a, b)  # same seed, same frames
    assert np.abs(a.astype(int) - cond).mean() > 0.5  # another seed, another video


def test_generate_cogvideox_in_bfloat16_stays_close_to_float32(cog: dict[str, Path]) -> None:
    """bfloat16 (base, VAE, T5 and the copied blocks; the new layers and the flow in float32) runs end to end and
    lands far closer to the float32 video of its seed than another seed does."""
    from hoicap.generate.cogvideox import build_backend
    from hoicap.generate.pipeline import generate_frames_cogvideox, prepare_inputs

    out = {}
    for name, dtype, seed in [("f32", torch.float32, 0), ("bf16", torch.bfloat16, 0), ("f32_seed1", torch.float32, 1)]:
        be, geo = build_backend(cog["folder"], cog["controlnet"], dtype=dtype)
        assert be.control.cond_in.weight.dtype == torch.float32
        assert next(be.control.blocks.parameters()).dtype == next(be.base.parameters()).dtype == dtype
        prep = prepare_inputs(cog["clip"].with_suffix(".png"), None, geo)
        out[name] = generate_frames_cogvideox(be, prep.ref, prep.clip, "move the hand", steps=2, seed=seed
                                              ).astype(int)
    err = np.abs(out["bf16"] - out["f32"]).mean()
    assert err < 0.5 * np.abs(out["f32_seed1"] - out["f32"]).mean(), err


def test_cogvideox_backend_errors_are_clear(cog: dict[str, Path], tmp_path: Path) -> None:
    ref = str(cog["clip"].with_suffix(".png"))
    base = ["generate", "--backend", "cogvideox", "--cogvideox", str(cog["folder"]), "--ref", ref, "-o",
            str(tmp_path / "x.mp4"), "--device", "cpu"]
    r = runner.invoke(app, base)
    assert isinstance(r.exception, InputError) and "--controlnet" in str(r.exception)
    r = runner.invoke(app, ["generate", "--ref", ref, "-o", str(tmp_path / "x.mp4"), "--controlnet",
                            str(cog["controlnet"])])
    assert isinstance(r.exception, InputError) and "--backend cogvideox" in str(r.exception)
    r = runner.invoke(app, ["generate", "--ref", ref, "-o", str(tmp_path / "x.mp4"), "--prompt", "a mug"])
    assert isinstance(r.exception, InputError) and "--prompt" in str(r.exception)
    r = runner.invoke(app, ["train", "--backend", "cogvideox", "--cogvideox", str(cog["folder"]), "--data",
                            str(cog["clip"].parent), "-o", str(tmp_path / "r"), "--stage", "base"])
    assert isinstance(r.exception, InputError) and "frozen" in str(r.exception)
    r = runner.invoke(app, ["train", "--backend", "nope", "--data", str(cog["clip"].parent), "-o",
                            str(tmp_path / "r")])
    assert r.exit_code == 2 and "--backend" in r.output
    bad = tmp_path / "controlnet"  # a ControlNet made for another latent grid
    bad.mkdir()
    meta = json.loads((cog["controlnet"] / "controlnet.json").read_text())
    (bad / "controlnet.json").write_text(json.dumps(dict(meta, latent_hw=[16, 24])))
    (bad / "controlnet.safetensors").write_bytes((cog["controlnet"] / "controlnet.safetensors").read_bytes())
    r = runner.invoke(app, [*base, "--controlnet", str(bad)])
    assert isinstance(r.exception, FormatError)


def test_loading_without_accelerate_warns_nothing(cog: dict[str, Path]) -> None:
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("accelerate") is not None:
        pytest.skip("accelerate is installed: diffusers loads with low_cpu_mem_usage and has nothing to warn")
    code = ("import sys, torch; from hoicap.generate.cogvideox import load_cogvideox; "
            "parts = load_cogvideox(sys.argv[1], dtype=torch.float32); print(sorted(parts))")
    r = subprocess.run([sys.executable, "-c", code, str(cog["folder"])], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "text_encoder" in r.stdout and "transformer" in r.stdout
    assert "accelerate" not in r.stderr, r.stderr  # a fresh process: diffusers warns once per process


def test_latent_cache_is_the_encoding_the_uncached_path_makes_and_is_reused(cog: dict[str, Path],
                                                                            tmp_path: Path) -> None:
    """The cached latents are the VAE's encoding of the clip's video (same posterior sample for the same seed), the
    loss targets and weights from the cached clip equal those from the full clip, and a second load reads the
    cache back until the clip changes."""
    import os

    from hoicap.generate.backend import collate
    from hoicap.generate.cogvideox import build_backend, load_clips_latent_cached
    from hoicap.generate.data import load_clip_tensors

    be, geo = build_backend(cog["folder"], None, num_blocks=1)
    cache = tmp_path / "latents"
    [c] = load_clips_latent_cached(be, [cog["clip"]], geo, cache, points=64, seed=5)
    [f] = list(cache.glob("*.safetensors"))
    full = load_clip_tensors(cog["clip"], (geo.width, geo.height), geo.frames, points=64, seed=0)
    assert c.video.shape == (geo.frames, 1, 1, 3) and c.mask.shape == (geo.frames, *geo.latent_hw)
    video = torch.from_numpy(full.video).permute(0, 3, 1, 2).float()[None] / 127.5 - 1.0
    import hashlib

    tag = hashlib.sha1(str(cog["clip"].resolve()).encode()).hexdigest()[:12]
    assert f.name == f"{cog['clip'].stem}_{tag}.safetensors"
    lat, img = be._encode(video, generator=torch.Generator().manual_seed(5 + int(tag[:7], 16)))
    assert torch.equal(c.latents[0], lat[0]) and torch.equal(c.latents[1], img[0])
    x_full, ctx_full, w_full = be.targets(be.extend_batch(dict(collate([full]), latents=lat, image_latents=img),
                                                          [full]))
    x_c, ctx_c, w_c = be.targets(be.extend_batch(collate([c]), [c]))
    assert torch.equal(x_c, x_full) and torch.equal(ctx_c["image_latents"], ctx_full["image_latents"])
    assert torch.equal(w_c, w_full) and w_c.max() == 2  # the pooled mask weighs the same latents
    mtime = f.stat().st_mtime_ns
    [again] = load_clips_latent_cached(be, [cog["clip"]], geo, cache, points=64, seed=5)
    assert f.stat().st_mtime_ns == mtime and torch.equal(again.latents[0], c.latents[0])  # read back
    st = cog["clip"].stat()
    os.utime(cog["clip"], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the clip changed: encoded again
    try:
        load_clips_latent_cached(be, [cog["clip"]], geo, cache, points=64, seed=5)
        assert f.stat().st_mtime_ns != mtime
    finally:
        os.utime(cog["clip"], ns=(st.st_atime_ns, st.st_mtime_ns))


def test_latent_cache_refuses_time_warps_and_is_an_option_of_cogvideox_only(cog: dict[str, Path],
                                                                          tmp_path: Path) -> None:
    args = ["train", "--backend", "cogvideox", "--cogvideox", str(cog["folder"]), "--data", str(cog["clip"].parent),
            "--steps", "1", "--blocks", "1", "--points", "64", "--device", "cpu", "--time-warp", "0.5"]
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "a")])
    assert isinstance(r.exception, InputError) and "--no-cache-latents" in str(r.exception)
    r = runner.invoke(app, [*args, "-o", str(tmp_path / "b"), "--no-cache-latents"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "b" / "control_state.json").read_text())["step"] == 1
    assert not (tmp_path / "b" / "latents").exists()
    r = runner.invoke(app, ["train", "--data", str(cog["clip"].parent), "-o", str(tmp_path / "c"),
                            "--no-cache-latents"])
    assert isinstance(r.exception, typer.BadParameter) or r.exit_code == 2
