"""``hoicap generate`` and ``hoicap train generator`` (the lead mounts ``generate_command`` and
``train_generator_command``). Training defaults are :class:`~hoicap.generate.train.TrainConfig`'s, written once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.generate.config import BACKEND_DEFAULTS, TrainConfig, refuse_options

_TC = TrainConfig()
_COG = BACKEND_DEFAULTS["cogvideox"]

Device = Annotated[str, typer.Option(help="auto (a CUDA GPU when torch sees one), cpu, cuda or cuda:N; noise "
                                          "(and batches) are drawn on the CPU, so a seed means the same anywhere.")]
Backend = Annotated[str, typer.Option(help="bundled (the model shipped in hoicap, 96x64) or cogvideox "
                                           "(CogVideoX-5B-I2V + a point-cloud ControlNet, 720x480; a GPU).")]
CogFolder = Annotated[Path | None, typer.Option(help="--backend cogvideox: the CogVideoX-5b-I2V diffusers folder "
                                                     "(default: $HOICAP_COGVIDEOX, else the Hugging Face cache).")]
Dtype = Annotated[str, typer.Option(help="--backend cogvideox: auto (bfloat16 on a GPU, float32 on the CPU), "
                                         "float32 or bfloat16 (the ControlNet's new layers stay float32).")]


def generate_command(
    ref: Annotated[Path, typer.Option("--ref", help="Reference (first) frame, PNG/JPEG. Beside a condition clip "
                                                    "(SCAN/conditions/clip_000.png next to clip_000.npz) it "
                                                    "finds the clip itself.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Video to write (.mp4, H.264), at the "
                                                                 "reference's size.")],
    condition: Annotated[Path | None, typer.Option("--condition", help="Condition clip (.npz); default: the .npz "
                                                                       "beside --ref with the same name.")] = None,
    steps: Annotated[int, typer.Option(help="Flow-matching Euler steps.")] = 20,
    seed: Annotated[int, typer.Option(help="Noise seed (same seed, same video).")] = 0,
    guidance: Annotated[float, typer.Option(help="Condition guidance: v = v_base + G * (v_controlled - v_base); "
                                                 "1 = the ControlNet as trained (one pass per step), > 1 "
                                                 "strengthens the condition (two passes).")] = 1.0,
    no_condition: Annotated[bool, typer.Option("--no-condition", help="Run the base model alone (the baseline "
                                                                       "of every comparison).")] = False,
    weights: Annotated[Path | None, typer.Option(help="A folder with model.safetensors + config.json (default: "
                                                      "the bundled weights).")] = None,
    fps: Annotated[float | None, typer.Option(help="Frame rate of the output (default: the clip's, else "
                                                   "20).")] = None,
    threads: Annotated[int, typer.Option(help="Torch CPU threads, 0 = torch's default.")] = 0,
    device: Device = "auto",
    backend: Backend = "bundled",
    cogvideox: CogFolder = None,
    controlnet: Annotated[Path | None, typer.Option(help="--backend cogvideox: the ControlNet folder "
                                                         "(controlnet.safetensors + controlnet.json).")] = None,
    dtype: Dtype = "auto",
    prompt: Annotated[str | None, typer.Option(help="--backend cogvideox: the text prompt (default: the "
                                                    "condition clip's; the bundled model has none).")] = None,
) -> None:
    """Generate a 49-frame video from a reference frame and a point-cloud condition clip.

    The bundled model works at 96x64 (3:2) and the video is resized to the reference's size on save. A
    reference whose aspect is not 3:2 is centre-cropped to 3:2 before generation and the video has the crop's
    size; the condition's projections follow the same crop (see docs/generate.md).
    """
    from hoicap.generate.pipeline import generate_video

    out = generate_video(ref, output, condition=condition, steps=steps, seed=seed, guidance=guidance,
                         use_condition=not no_condition, weights=weights, fps=fps, threads=threads,
                         device=device, backend=backend, cogvideox=cogvideox, controlnet=controlnet, dtype=dtype,
                         prompt=prompt)
    typer.echo(str(out))


def train_generator_command(
    data: Annotated[Path, typer.Option("--data", help="Folder of condition clips (.npz with .mp4 and .png beside, "
                                                      "searched recursively), e.g. from `hoicap scan` or "
                                                      "`python -m hoicap.generate.prepare`.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Training folder: checkpoints, state, loss "
                                                                 "curves (resumed when it holds a stage).")],
    stage: Annotated[str, typer.Option(help="base (the I2V model), control (ControlNet + point encoder, base "
                                            "frozen), or both (base then control, the minutes split "
                                            "evenly).")] = "both",
    minutes: Annotated[float, typer.Option(help="Wall-clock budget of this run in minutes.")] = _TC.minutes,
    steps: Annotated[int, typer.Option(help="Optimiser steps at most (per stage, counted across "
                                            "resumes).")] = _TC.steps,
    batch: Annotated[int | None, typer.Option(help=f"Clips per step (default {_TC.batch}; {_COG['batch']} with "
                                                   "--backend cogvideox).")] = None,
    lr: Annotated[float | None, typer.Option(help=f"AdamW learning rate (default {_TC.lr:g}; {_COG['lr']:g} with "
                                                  "--backend cogvideox).")] = None,
    points: Annotated[int, typer.Option(help="Points per frame per step (random subset).")] = _TC.points,
    threads: Annotated[int, typer.Option(help="Torch CPU threads (1 is fastest on a shared 2-core machine), "
                                              "0 = torch's default.")] = 1,
    seed: Annotated[int, typer.Option(help="Seed of batches and noise.")] = _TC.seed,
    t_uniform: Annotated[float, typer.Option("--t-uniform", help="Fraction of each batch with the flow time "
                                                                 "uniform on [0, 1] (the rest logit-normal); "
                                                                 "the shipped control stage used 0.5.")
                         ] = _TC.t_uniform,
    time_warp: Annotated[float, typer.Option("--time-warp", help="Stage control: fraction of each batch "
                                                                 "replayed on a random time line (holds, faster, "
                                                                 "backwards), video and condition alike: only "
                                                                 "the condition tells the motion.")
                         ] = _TC.time_warp,
    device: Device = "auto",
    max_clips: Annotated[int | None, typer.Option("--max-clips", help="Use at most this many clips.")] = None,
    export: Annotated[Path | None, typer.Option(help="After the control stage, write model.safetensors + "
                                                     "config.json here (generate/weights ships them); with "
                                                     "--backend cogvideox controlnet.safetensors + "
                                                     "controlnet.json.")] = None,
    init: Annotated[Path | None, typer.Option(help="Bundled model: start from these weights (model.safetensors + "
                                                   "config.json, e.g. generate/weights) when -o holds no checkpoint "
                                                   "yet: a fine-tune (--stage base: of their base; control: of "
                                                   "their ControlNet, on -o's trained base if it holds one).")
                      ] = None,
    backend: Backend = "bundled",
    cogvideox: CogFolder = None,
    blocks: Annotated[int, typer.Option(help="--backend cogvideox: base blocks the ControlNet copies (18 as "
                                             "DaS; 0 = all).")] = 18,
    dtype: Dtype = "auto",
    cache_latents: Annotated[bool | None, typer.Option("--cache-latents/--no-cache-latents",
                                                       help="--backend cogvideox: encode each clip's video once "
                                                            "into -o/latents/ (default on; --time-warp needs it "
                                                            "off).")] = None,
) -> None:
    """Train the generator (docs/generate.md: the recipe of the shipped weights)."""
    from hoicap.generate.train import train_bundled, train_cogvideox

    refuse_options(backend, {"bundled": {"--init": init is not None},
                             "cogvideox": {"--cogvideox": cogvideox is not None, "--blocks": blocks != 18,
                                           "--dtype": dtype != "auto", "--cache-latents": cache_latents is not None}},
                   typer.BadParameter)
    config = TrainConfig.for_backend(backend, stage=stage, steps=steps, minutes=minutes, batch=batch, lr=lr,
                                     points=points, threads=threads, seed=seed, t_uniform=t_uniform,
                                     time_warp=time_warp, device=device)
    if backend == "cogvideox":
        summary = train_cogvideox(data, output, config, cogvideox=cogvideox, blocks=blocks or None, dtype=dtype,
                                  cache_latents=cache_latents is not False, export=export, max_clips=max_clips)
    else:
        summary = train_bundled(data, output, config, init=init, export=export, max_clips=max_clips)
    typer.echo(str(summary))
