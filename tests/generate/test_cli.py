"""`hoicap generate` and `hoicap train generator` through a local typer app (tiny weights, no GPU)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from hoicap import io as hio
from hoicap.errors import InputError, NotFoundError
from hoicap.generate.checkpoint import export_weights, load_bundled
from hoicap.generate.cli import generate_command, train_generator_command
from hoicap.generate.model import ControlledDiT
from hoicap.generate.pipeline import crop_box, generator_status
from hoicap.video import read_video

from .conftest import make_clip
from .test_model import TINY

app = typer.Typer(pretty_exceptions_enable=False)
app.command("generate")(generate_command)
app.command("train")(train_generator_command)
runner = CliRunner()


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    model = ControlledDiT(TINY)
    with torch.no_grad():  # non-zero projections, so the condition changes the output
        for p in [model.base.out.weight, model.control.cond_in.weight, *[o.weight for o in model.control.outs]]:
            p.normal_(std=0.05)
    d = tmp_path_factory.mktemp("weights")
    export_weights(model, TINY, d, {"test": True})
    return d


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=True)


def test_weights_round_trip_bit_exactly(tiny_weights: Path, tmp_path: Path) -> None:
    a = load_bundled(tiny_weights)
    export_weights(a, a.cfg, tmp_path, {})
    b = load_bundled(tmp_path)
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_generate_conditioned_unconditioned_and_beside(clip_dir: Path, tiny_weights: Path, tmp_path: Path) -> None:
    ref = clip_dir / "a_000.png"
    out1, out2, out3 = tmp_path / "c.mp4", tmp_path / "n.mp4", tmp_path / "beside.mp4"
    r = run("generate", "--ref", ref, "--condition", clip_dir / "a_000.npz", "-o", out1, "--steps", 2,
            "--weights", tiny_weights)
    assert r.exit_code == 0, r.output
    v1 = read_video(out1)
    assert v1.shape == (TINY.frames, 96, 144, 3)  # the reference's size, not the model's 48x32
    r = run("generate", "--ref", ref, "--no-condition", "-o", out2, "--steps", 2, "--weights", tiny_weights)
    assert r.exit_code == 0, r.output
    r = run("generate", "--ref", ref, "-o", out3, "--steps", 2, "--weights", tiny_weights)  # finds a_000.npz
    assert r.exit_code == 0, r.output
    v2, v3 = read_video(out2), read_video(out3)
    assert np.abs(v1.astype(int) - v2).mean() > 0.5  # the condition matters
    assert np.array_equal(v1, v3)  # same clip, same seed, same video


def test_guidance_and_seed(clip_dir: Path, tiny_weights: Path, tmp_path: Path) -> None:
    from hoicap.generate.pipeline import generate_video

    model = load_bundled(tiny_weights)
    ref, cond = clip_dir / "a_000.png", clip_dir / "a_000.npz"
    a = read_video(generate_video(ref, tmp_path / "a.mp4", cond, steps=2, seed=1, model=model))
    b = read_video(generate_video(ref, tmp_path / "b.mp4", cond, steps=2, seed=2, model=model))
    g = read_video(generate_video(ref, tmp_path / "g.mp4", cond, steps=2, seed=1, guidance=3.0, model=model))
    assert not np.array_equal(a, b) and not np.array_equal(a, g)


def test_size_policy(clip_dir: Path, tiny_weights: Path, tmp_path: Path) -> None:
    assert crop_box((720, 480), 1.5) == (0, 0, 720, 480)
    assert crop_box((120, 90), 1.5) == (0, 5, 120, 80)
    assert crop_box((200, 100), 1.5) == (25, 0, 150, 100)
    # a 4:3 reference with its own 4:3 condition: centre-cropped to 3:2, the video has the crop's size
    d = tmp_path / "four3"
    d.mkdir()
    make_clip(d / "c.npz", size=(120, 90))
    r = run("generate", "--ref", d / "c.png", "-o", tmp_path / "c.mp4", "--steps", 1, "--weights", tiny_weights)
    assert r.exit_code == 0, r.output
    assert read_video(tmp_path / "c.mp4").shape[1:3] == (80, 120)
    # a reference of another aspect than its condition is refused, with the sizes
    other = tmp_path / "wide.png"
    hio.write_rgb(other, np.zeros((90, 200, 3), np.uint8))
    r = run("generate", "--ref", other, "--condition", clip_dir / "a_000.npz", "-o", tmp_path / "x.mp4",
            "--weights", tiny_weights)
    assert isinstance(r.exception, InputError) and "200x90" in str(r.exception) and "144x96" in str(r.exception)


def test_generate_errors(clip_dir: Path, tiny_weights: Path, tmp_path: Path) -> None:
    lone = tmp_path / "lone.png"
    shutil.copy(clip_dir / "a_000.png", lone)
    r = run("generate", "--ref", lone, "-o", tmp_path / "o.mp4", "--weights", tiny_weights)
    assert isinstance(r.exception, InputError) and "--no-condition" in str(r.exception)
    r = run("generate", "--ref", tmp_path / "missing.png", "-o", tmp_path / "o.mp4", "--weights", tiny_weights)
    assert isinstance(r.exception, NotFoundError)
    r = run("generate", "--ref", lone, "--no-condition", "-o", tmp_path / "o.mp4", "--weights", tmp_path)
    assert isinstance(r.exception, NotFoundError) and "train generator" in str(r.exception)
    r = run("generate", "--ref", lone, "--no-condition", "-o", tmp_path / "o.avi", "--weights", tiny_weights)
    assert isinstance(r.exception, InputError)


def test_train_cli_resumes_and_exports(clip_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hoicap.generate.train as train

    real = train.train_bundled
    monkeypatch.setattr(train, "train_bundled", lambda *a, **k: real(*a, model_cfg=TINY, **k))
    out = tmp_path / "run"
    r = run("train", "--data", clip_dir, "-o", out, "--stage", "both", "--steps", 2, "--batch", 1, "--points", 64)
    assert r.exit_code == 0, r.output
    for f in ("base.safetensors", "control.safetensors", "base_optim.pt", "loss_base.png", "loss_control.png"):
        assert (out / f).is_file(), f
    assert hio.read_json(out / "base_state.json")["step"] == 2
    r = run("train", "--data", clip_dir, "-o", out, "--stage", "control", "--steps", 3, "--batch", 1,
            "--points", 64, "--export", tmp_path / "w")
    assert r.exit_code == 0, r.output
    assert hio.read_json(out / "control_state.json")["step"] == 3
    model = load_bundled(tmp_path / "w")
    assert model.cfg == TINY
    r = run("train", "--data", tmp_path / "nothing", "-o", out)
    assert isinstance(r.exception, NotFoundError)


def test_train_cli_init_fine_tunes_given_weights(clip_dir: Path, tiny_weights: Path, tmp_path: Path) -> None:
    """--init starts the control stage from a weights folder (its config too): the frozen base comes out bit for
    bit as it went in, the ControlNet moves off the init's by a step of the learning rate."""
    from safetensors.torch import load_file

    r = run("train", "--data", clip_dir, "-o", tmp_path / "run", "--stage", "control", "--steps", 1, "--batch", 1,
            "--points", 64, "--lr", "1e-6", "--init", tiny_weights, "--export", tmp_path / "w")
    assert r.exit_code == 0, r.output
    before, after = load_file(str(tiny_weights / "model.safetensors")), load_file(str(tmp_path / "w" /
                                                                                    "model.safetensors"))
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before if k.startswith("base."))
    control = [k for k in before if k.startswith("control.")]
    assert max(float((before[k] - after[k]).abs().max()) for k in control) < 1e-5  # one AdamW step of 1e-6
    assert any(not torch.equal(before[k], after[k]) for k in control)
    assert load_bundled(tmp_path / "w").cfg == TINY
    assert hio.read_json(tmp_path / "w" / "config.json")["training"]["init"] == str(tiny_weights)
    for opt in ("--batch", "--lr"):  # an explicit 0 is an error, not the default
        r = run("train", "--data", clip_dir, "-o", tmp_path / "run3", "--stage", "control", "--init", tiny_weights,
                opt, 0)
        assert isinstance(r.exception, InputError) and "positive" in str(r.exception)


def test_train_cli_init_fine_tunes_the_base_then_its_controlnet(clip_dir: Path, tiny_weights: Path,
                                                                 tmp_path: Path) -> None:
    """--init with --stage base fine-tunes the init's base (its ControlNet untouched); a later --stage control
    --init in that folder trains the init's ControlNet (not a re-copy: its projections stay non-zero) on that
    fine-tuned base, bit for bit; --stage both does the two in one run."""
    from safetensors.torch import load_file

    init = load_file(str(tiny_weights / "model.safetensors"))
    common = ("--data", clip_dir, "-o", tmp_path / "run", "--batch", 1, "--points", 64, "--lr", "1e-6",
              "--init", tiny_weights)
    r = run("train", *common, "--stage", "base", "--steps", 2)
    assert r.exit_code == 0, r.output
    base = load_file(str(tmp_path / "run" / "base.safetensors"))
    assert any(not torch.equal(init[k], base[k]) for k in init if k.startswith("base."))
    assert all(torch.equal(init[k], base[k]) for k in init if k.startswith("control."))
    r = run("train", *common, "--stage", "control", "--steps", 1, "--export", tmp_path / "w")
    assert r.exit_code == 0, r.output
    out = load_file(str(tmp_path / "w" / "model.safetensors"))
    assert all(torch.equal(base[k], out[k]) for k in base if k.startswith("base."))  # the fine-tuned base, frozen
    outs = [k for k in init if k.startswith("control.outs.") and k.endswith(".weight")]
    assert outs and max(float((init[k] - out[k]).abs().max()) for k in outs) < 1e-5  # one step off the init's
    assert min(float(out[k].abs().max()) for k in outs) > 0.01  # a re-copied ControlNet would have zeros here
    r = run("train", *common[:3], tmp_path / "both", *common[4:], "--stage", "both", "--steps", 1,
            "--export", tmp_path / "w2")
    assert r.exit_code == 0, r.output
    both = load_file(str(tmp_path / "w2" / "model.safetensors"))
    assert any(not torch.equal(init[k], both[k]) for k in init if k.startswith("base."))
    assert max(float((init[k] - both[k]).abs().max()) for k in outs) < 1e-5


def test_train_help_shows_the_recipe_options_with_the_configs_defaults() -> None:
    """`train generator --help` lists what the shipped recipe and a user need, with TrainConfig's defaults; the
    dropped experiments (--ref-shift, --warp-prior, --control-blocks: research/generate/) are gone and refused."""
    from hoicap.generate.config import TrainConfig

    r = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0
    for opt in ("--data", "--output", "--stage", "--minutes", "--steps", "--batch", "--lr", "--points", "--threads",
                "--seed", "--t-uniform", "--time-warp", "--device", "--max-clips", "--export", "--init",
                "--backend", "--cogvideox", "--blocks", "--dtype", "--cache-latents"):
        assert opt in r.output, opt
    for gone in ("--ref-shift", "--warp-prior", "--control-blocks"):
        assert gone not in r.output, gone
        r2 = run("train", "--data", ".", "-o", "x", gone, *(["1"] if gone != "--warp-prior" else []))
        assert r2.exit_code == 2 and "No such option" in r2.output, gone
    tc = TrainConfig()
    params = {p.name: p.default for p in typer.main.get_command(app).commands["train"].params}
    for name in ("steps", "minutes", "points", "seed", "t_uniform", "time_warp"):
        assert params[name] == getattr(tc, name), name
    assert "default 4;" in r.output and "default 0.0003;" in r.output  # TrainConfig's batch and lr


def test_weights_of_a_dropped_experiment_are_refused_in_one_line(tiny_weights: Path, tmp_path: Path) -> None:
    """A config.json written while the warp prior existed: warp_prior false (and its warp_dilate) loads as
    before, warp_prior true is one FormatError naming research/."""
    from hoicap.errors import FormatError

    doc = hio.read_json(tiny_weights / "config.json")
    for flag in (False, True):
        d = tmp_path / str(flag)
        d.mkdir()
        shutil.copy(tiny_weights / "model.safetensors", d / "model.safetensors")
        hio.atomic_write_json(d / "config.json", dict(doc, model=dict(doc["model"], warp_prior=flag, warp_dilate=1)))
        if flag:
            with pytest.raises(FormatError, match="research/generate"):
                load_bundled(d)
        else:
            assert load_bundled(d).cfg == TINY


def test_the_shipped_config_loads_and_records_no_machine_path() -> None:
    from hoicap.generate.checkpoint import WEIGHTS_DIR

    doc = hio.read_json(WEIGHTS_DIR / "config.json")
    assert "/tmp" not in str(doc) and doc["training"]["stages"]["control"]["steps"] == 16028
    assert load_bundled().cfg.control_blocks == 2


def test_generator_status() -> None:
    s = generator_status()
    assert set(s) == {"bundled", "cogvideox"}
    assert isinstance(s["bundled"]["available"], bool) and isinstance(s["cogvideox"]["diffusers"], bool)
    if not s["cogvideox"]["available"]:
        assert s["cogvideox"]["enable"]
