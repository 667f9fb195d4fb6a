"""``hoicap condition`` (mounted by hoicap/cli/main.py) and the condition stage's options, which ``hoicap scan``
(:mod:`hoicap.pipeline.cli`) shares: :func:`condition_options` writes them once, defaults read from
:class:`~hoicap.condition.build.ConditionConfig`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.cli.options import EXPANDED, ConfigOptions, config_file, config_options, expand
from hoicap.condition.config import ConditionConfig
from hoicap.config import format_size, replace

_C = ConditionConfig()
#: which option sets which ConditionConfig field (stride and prompt have CLI-only defaults: None = derived)
CONDITION = ConfigOptions(ConditionConfig, {
    "clip_fps": "fps", "clip_frames": "frames", "size": ("width", "height"), "resize": "resize",
    "orientation": "orientation", "min_confidence": "min_confidence", "confidence_mode": "confidence_mode",
    "percentile": "confidence_percentile", "max_points": "max_points", "seed": "seed", "maps": "maps",
    "labels": "labels"})

Size = Annotated[str, typer.Option("--size", help="Clip image size WxH in pixels (HVG-3D: 720x480).")]
ClipFps = Annotated[float, typer.Option("--clip-fps", help="Clip frame rate (Hz); frames are resampled by "
                                        "timestamps.")]
ClipFrames = Annotated[int, typer.Option("--clip-frames", help="Frames per clip (the first is the reference).")]
Stride = Annotated[int | None, typer.Option(help="Sliding-window stride in clip frames (default: --clip-frames, "
                                            "i.e. no overlap).")]
Resize = Annotated[str, typer.Option(help="Another aspect than --size: crop (centre) or pad (black borders); "
                                     "never stretched. The clip's K follows.")]
Orientation = Annotated[str, typer.Option(help="auto: a portrait video gets portrait clips (--size turned, e.g. "
                                          "480x720), a landscape one landscape; keep: exactly --size.")]
MinConf = Annotated[float, typer.Option("--min-confidence", help="Keep points with confidence >= this (every "
                                        "depth source's confidence is in [0, 1]).")]
ConfMode = Annotated[str, typer.Option("--confidence-mode", help="absolute (--min-confidence) or percentile "
                                       "(--percentile of the clip's hand/object point confidences).")]
Percentile = Annotated[float, typer.Option(help="Percentile for --confidence-mode percentile.")]
MaxPoints = Annotated[int, typer.Option("--max-points", help="Points per frame at most before sampling.")]
Seed = Annotated[int, typer.Option(help="Seed of the subsampling and farthest point sampling.")]
Maps = Annotated[bool, typer.Option("--maps/--no-maps", help="Write the 2D condition maps (normals, "
                                    "segmentation, skeleton) and the tracking video beside each clip.")]
Prompt = Annotated[str | None, typer.Option(help="Text prompt of the clips (default: the session's task).")]
Labels = Annotated[str, typer.Option(help="Which points: all (hands and objects), hands, objects.")]
Config = Annotated[Path | None, typer.Option(help="JSON file with a ConditionConfig (unknown keys are an "
                                             "error); options typed on the command line override it.")]
Wait = Annotated[bool, typer.Option("--wait", help="When another hoicap run is writing the same output folder, "
                                    "wait for it to finish instead of refusing.")]


@config_options(CONDITION)
def condition_options(
    ctx: typer.Context,
    clip_fps: ClipFps = _C.fps,
    clip_frames: ClipFrames = _C.frames,
    stride: Stride = None,
    size: Size = format_size(_C.width, _C.height),
    resize: Resize = _C.resize,
    orientation: Orientation = _C.orientation,
    min_confidence: MinConf = _C.min_confidence,
    confidence_mode: ConfMode = _C.confidence_mode,
    percentile: Percentile = _C.confidence_percentile,
    max_points: MaxPoints = _C.max_points,
    seed: Seed = _C.seed,
    maps: Maps = _C.maps,
    prompt: Prompt = None,
    labels: Labels = _C.labels,
    config: Config = None,
) -> ConditionConfig:
    """The condition stage's options -> its config: ``--config``'s file (or the defaults), then the options
    (with a file, only those typed on the command line)."""
    cfg = config_file(ConditionConfig, config)
    values = {k: v for k, v in locals().items() if k in CONDITION.keys}
    changes = CONDITION.overrides(values, ctx, from_file=config is not None)
    if prompt is not None:
        changes["prompt"] = prompt
    if stride is not None:
        changes["stride"] = stride
    elif config is None or "frames" in changes:
        changes["stride"] = changes.get("frames", cfg.frames)  # default: no overlap
    return replace(cfg, **changes)


@expand("condition", condition_options)
def condition_command(
    ctx: typer.Context,
    scan: Annotated[Path, typer.Argument(help="A scan folder whose points stage finished (hoicap reconstruct).")],
    condition: ConditionConfig = EXPANDED,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Redo every clip.")] = False,
    wait: Wait = False,
) -> None:
    """The condition stage alone: a scan's points -> SCAN/conditions/clip_NNN.npz (+ reference, video, maps)."""
    from hoicap.condition.build import build_clips

    for p in build_clips(scan, condition, overwrite=overwrite, wait=wait):
        typer.echo(str(p))
