"""``hoicap generate`` and ``hoicap train generator`` (the lead mounts ``generate_command`` and
``train_generator_command``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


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
    device: Annotated[str, typer.Option(help="auto (a CUDA GPU when torch sees one), cpu, cuda or cuda:N; the "
                                             "noise is drawn on the CPU, so a seed gives the same start "
                                             "anywhere.")] = "auto",
    backend: Annotated[str, typer.Option(help="bundled (the model shipped in hoicap, 96x64) or cogvideox "
                                              "(CogVideoX-5B-I2V + a ControlNet trained with `hoicap train "
                                              "generator --backend cogvideox`, 720x480; a GPU).")] = "bundled",
    cogvideox: Annotated[Path | None, typer.Option(help="--backend cogvideox: the CogVideoX-5b-I2V diffusers "
                                                        "folder (default: $HOICAP_COGVIDEOX, else the Hugging "
                                                        "Face cache).")] = None,
    controlnet: Annotated[Path | None, typer.Option(help="--backend cogvideox: the ControlNet folder "
                                                         "(controlnet.safetensors + controlnet.json).")] = None,
    dtype: Annotated[str, typer.Option(help="--backend cogvideox: auto (bfloat16 on a GPU, float32 on the "
                                            "CPU), float32 or bfloat16.")] = "auto",
    prompt: Annotated[str | None, typer.Option(help="--backend cogvideox: the text prompt (default: the "
                                                    "condition clip's; the bundled model has none).")] = None,
) -> None:
    """Generate a 49-frame video from a reference frame and a point-cloud condition clip.

    The bundled model works at 96x64 (3:2) and the video is resized to the reference's size on save. A
    reference whose aspect is not 3:2 is centre-cropped to 3:2 before generation and the video has the crop's
    size; the condition's projections follow the same crop (see docs/generate.md).
    """
    from hoicap.generate.sample import generate_video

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
    minutes: Annotated[float, typer.Option(help="Wall-clock budget of this run in minutes.")] = 30.0,
    steps: Annotated[int, typer.Option(help="Optimiser steps at most (per stage, counted across "
                                            "resumes).")] = 100_000,
    batch: Annotated[int | None, typer.Option(help="Clips per step (default 4; 1 with --backend "
                                                   "cogvideox).")] = None,
    lr: Annotated[float | None, typer.Option(help="AdamW learning rate (default 3e-4; 1e-5 with --backend "
                                                  "cogvideox).")] = None,
    points: Annotated[int, typer.Option(help="Points per frame per step (random subset).")] = 1024,
    threads: Annotated[int, typer.Option(help="Torch CPU threads (1 is fastest on a shared 2-core machine), "
                                              "0 = torch's default.")] = 1,
    seed: Annotated[int, typer.Option(help="Seed of batches and noise.")] = 0,
    t_uniform: Annotated[float, typer.Option("--t-uniform", help="Fraction of each batch with the flow time "
                                                                 "uniform on [0, 1] (the rest logit-normal); "
                                                                 "the shipped control stage used 0.5.")] = 0.0,
    ref_shift: Annotated[float, typer.Option("--ref-shift", help="Stage control: fraction of each batch whose "
                                                                 "reference is a random later frame of the clip "
                                                                 "(teaches following a condition that disagrees "
                                                                 "with the reference).")] = 0.0,
    time_warp: Annotated[float, typer.Option("--time-warp", help="Stage control: fraction of each batch "
                                                                 "replayed on a random time line (holds, faster, "
                                                                 "backwards), video and condition alike: only "
                                                                 "the condition tells the motion.")] = 0.0,
    device: Annotated[str, typer.Option(help="auto (a CUDA GPU when torch sees one), cpu, cuda or cuda:N; "
                                             "batches and noise are drawn on the CPU from --seed.")] = "auto",
    max_clips: Annotated[int | None, typer.Option("--max-clips", help="Use at most this many clips.")] = None,
    export: Annotated[Path | None, typer.Option(help="After the control stage, write model.safetensors + "
                                                     "config.json here (generate/weights ships them); with "
                                                     "--backend cogvideox controlnet.safetensors + "
                                                     "controlnet.json.")] = None,
    init: Annotated[Path | None, typer.Option(help="Start from these weights (model.safetensors + config.json, "
                                                   "e.g. generate/weights) when -o holds no checkpoint yet: "
                                                   "a fine-tune (--stage base: of their base; control: of "
                                                   "their ControlNet, on -o's trained base if it holds one).")] = None,
    control_blocks: Annotated[int | None, typer.Option("--control-blocks", help="Bundled model: base blocks the "
                                                       "ControlNet copies (default 2); with --init its trained "
                                                       "ControlNet grows to this many, the new blocks copied "
                                                       "from the base with zero projections.")] = None,
    warp_prior: Annotated[bool | None, typer.Option("--warp-prior/--no-warp-prior", help="Bundled model: the "
                                                    "ControlNet also reads the reference moved along each "
                                                    "instance's points (default: as --init's weights, else "
                                                    "off); with --init its input linear starts at zero.")
                          ] = None,
    backend: Annotated[str, typer.Option(help="bundled, or cogvideox: a ControlNet around the frozen "
                                              "CogVideoX-5B-I2V (stage control only; a GPU).")] = "bundled",
    cogvideox: Annotated[Path | None, typer.Option(help="--backend cogvideox: the CogVideoX-5b-I2V diffusers "
                                                        "folder (default: $HOICAP_COGVIDEOX, else the Hugging "
                                                        "Face cache).")] = None,
    blocks: Annotated[int, typer.Option(help="--backend cogvideox: base blocks the ControlNet copies (18 as "
                                             "DaS; 0 = all).")] = 18,
    dtype: Annotated[str, typer.Option(help="--backend cogvideox: auto (bfloat16 on a GPU, float32 on the "
                                            "CPU), float32 or bfloat16 (the new layers stay float32).")] = "auto",
    cache_latents: Annotated[bool | None, typer.Option("--cache-latents/--no-cache-latents",
                                                       help="--backend cogvideox: encode each clip's video once "
                                                            "into -o/latents/ and keep only its latents in memory "
                                                            "(default on; off for --time-warp / --ref-shift).")
                             ] = None,
) -> None:
    """Train the bundled generator; `hoicap train generator --help` shows the recipe of the shipped weights."""
    from hoicap.generate.sample import BACKENDS, train_bundled, train_cogvideox

    if backend not in BACKENDS:
        raise typer.BadParameter(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    common = dict(minutes=minutes, steps=steps, points=points, threads=threads, seed=seed, max_clips=max_clips,
                  export=export, t_uniform=t_uniform, ref_shift=ref_shift, time_warp=time_warp, device=device)
    if backend == "cogvideox":
        if init is not None or control_blocks is not None or warp_prior is not None:
            raise typer.BadParameter("--init, --control-blocks and --warp-prior are bundled-model options "
                                     "(CogVideoX: --blocks; a run resumes from -o)")
        state = train_cogvideox(data, output, cogvideox=cogvideox, blocks=blocks or None, stage=stage,
                                batch=1 if batch is None else batch, lr=1e-5 if lr is None else lr, dtype=dtype,
                                cache_latents=cache_latents is not False, **common)  # type: ignore[arg-type]
    else:
        if cogvideox is not None or dtype != "auto" or blocks != 18 or cache_latents is not None:
            raise typer.BadParameter("--cogvideox, --blocks, --dtype and --cache-latents are options of "
                                     "--backend cogvideox")
        state = train_bundled(data, output, stage=stage, batch=4 if batch is None else batch,
                              lr=3e-4 if lr is None else lr, init=init, control_blocks=control_blocks,
                              warp_prior=warp_prior, **common)  # type: ignore[arg-type]
    typer.echo(str(state))
