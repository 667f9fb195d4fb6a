"""``hoicap scan`` and ``hoicap condition`` (mounted by hoicap/cli/main.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from hoicap.reconstruct.config import DEPTH_MAX_SIZE

Size = Annotated[str, typer.Option("--size", help="Clip image size WxH in pixels (HVG-3D: 720x480).")]


def _size(text: str) -> tuple[int, int]:
    from hoicap.errors import InputError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must be WxH in pixels (e.g. 720x480), got {text!r}") from None
    return w, h


def _condition_config(clip_fps: float, clip_frames: int, stride: int | None, size: str, resize: str,
                      min_confidence: float, confidence_mode: str, percentile: float, max_points: int, seed: int,
                      maps: bool, prompt: str | None, labels: str, config: Path | None, ctx: Any = None,
                      orientation: str = "auto") -> Any:
    import json

    from hoicap.condition.build import ConditionConfig
    from hoicap.config import cli_overrides, replace
    from hoicap.errors import InputError

    cfg = ConditionConfig()
    if config:
        try:
            cfg = ConditionConfig.from_dict(json.loads(config.read_text()))
        except (InputError, json.JSONDecodeError) as e:
            raise InputError(f"{config}: {e}") from None
    w, h = _size(size)
    changes = cli_overrides({
        "clip_fps": ("fps", clip_fps), "clip_frames": ("frames", clip_frames), "size": ("width", w),
        "resize": ("resize", resize), "min_confidence": ("min_confidence", min_confidence),
        "confidence_mode": ("confidence_mode", confidence_mode), "percentile": ("confidence_percentile", percentile),
        "max_points": ("max_points", max_points), "seed": ("seed", seed), "maps": ("maps", maps),
        "labels": ("labels", labels), "orientation": ("orientation", orientation)}, ctx, from_file=config is not None)
    if "width" in changes:
        changes["height"] = h
    if prompt is not None:
        changes["prompt"] = prompt
    if stride is not None:
        changes["stride"] = stride
    elif config is None or "frames" in changes:
        changes["stride"] = changes.get("frames", cfg.frames)  # default: no overlap
    return replace(cfg, **changes)


# options shared by both commands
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


def scan_command(
    ctx: typer.Context,
    input: Annotated[Path, typer.Argument(help="A video file, an image folder, an RGB-D folder (TUM, 7-Scenes, "
                                               "TACO egocentric) or a session folder.")],
    output: Annotated[Path | None, typer.Option("--output", "-o", help="Scan folder (default ./<input name>_scan); "
                                                "a rerun resumes it.")] = None,
    depth: Annotated[str, typer.Option(help="Depth source: auto, sensor, rig-mvs, video-mvs, hand-lift, learned, "
                                            "import.")] = "auto",
    poses: Annotated[str, typer.Option(help="Pose source: auto, sfm, rgbd-odometry, rig, session.")] = "auto",
    masks: Annotated[str, typer.Option(help="Masks: auto (= classical), classical, sam2, none, a folder of "
                                            "<frame>.png label maps, or gt (a synthetic session's ground truth; "
                                            "evaluation only).")] = "auto",
    object: Annotated[list[str] | None, typer.Option(
        "--object", help="Prompt (repeatable): name:x0,y0,x1,y1@F (a box on scan frame F) or name:x,y;x,y@F. "
        "left_hand / right_hand prompt a hand.")] = None,
    objects: Annotated[str, typer.Option(help="Objects: auto (prompts plus automatic discovery), prompt (only "
                                              "--object), none (hands only).")] = "auto",
    hands: Annotated[str, typer.Option(help="Hands: mediapipe (the hand landmarker), prompt (only --object "
                                            "left_hand/right_hand), off.")] = "mediapipe",
    mirrored: Annotated[bool, typer.Option(help="Mirrored (selfie) video, for MediaPipe's handedness.")] = False,
    fps: Annotated[float | None, typer.Option(help="Resample the scan's frames to this rate (Hz); default: the "
                                                   "clip fps when the input is faster, else every frame.")] = None,
    max_frames: Annotated[int | None, typer.Option("--max-frames", help="At most this many scan frames.")] = None,
    camera: Annotated[str | None, typer.Option(help="Camera of a rig (default: the first, the reference).")] = None,
    intrinsics: Annotated[str | None, typer.Option(help="For a bare video / image folder: 'fx,fy,cx,cy' (pixels) "
                                                        "or a file holding K.")] = None,
    input_fps: Annotated[float | None, typer.Option("--input-fps", help="Frame rate of an image folder without "
                                                                         "timestamps (Hz); without it the folder "
                                                                         "is a photo collection (name order).")
                         ] = None,
    device: Annotated[str, typer.Option(help="Plane-sweep device: auto, cpu, cuda.")] = "auto",
    depth_from: Annotated[str | None, typer.Option("--depth-from", help="--depth import: a folder of per-frame "
                                                                        "depth from any model (.png mm, .npy, "
                                                                        ".npz); implies --depth import.")] = None,
    depth_kind: Annotated[str | None, typer.Option("--depth-kind", help="What --depth-from holds: metric, relative "
                                                                        "or inverse-relative (default metric).")
                          ] = None,
    offline: Annotated[bool, typer.Option("--offline", help="Never try the model hub for learned depth weights "
                                                           "(as HF_HUB_OFFLINE=1).")] = False,
    depth_size: Annotated[int, typer.Option("--depth-size", help="rig-mvs / video-mvs on the images resized to "
                                                                  "this long side (pixels); 0 = dense at full "
                                                                  "resolution (slow on a CPU).")] = DEPTH_MAX_SIZE,
    clip_fps: ClipFps = 20.0,
    clip_frames: ClipFrames = 49,
    stride: Stride = None,
    size: Size = "720x480",
    resize: Resize = "crop",
    orientation: Orientation = "auto",
    min_confidence: MinConf = 0.5,
    confidence_mode: ConfMode = "absolute",
    percentile: Percentile = 50.0,
    max_points: MaxPoints = 50_000,
    seed: Seed = 0,
    maps: Maps = True,
    prompt: Prompt = None,
    labels: Labels = "all",
    config: Config = None,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write SCAN/report.html.")] = True,
    sam2_checkpoint: Annotated[Path | None, typer.Option(help="--masks sam2: the checkpoint (.pt).")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Redo every stage (and re-record the session of "
                                                                 "a bare video); only a scan folder is replaced.")
                         ] = False,
    wait: Wait = False,
) -> None:
    """Input -> masks -> poses, depth, points -> HVG-3D condition clips (+ report.html), resumable.

    Writes SCAN/session (for a bare video or folder), masks/, manifest.json, points/, depth/, sfm/,
    conditions/clip_NNN.{npz,png,mp4} with the 2D condition maps, and report.html. Prints a summary.
    """
    from hoicap.capture.sources.files import parse_intrinsics
    from hoicap.condition.scan import ScanOptions, reconstruct_overrides, run_scan

    ccfg = _condition_config(clip_fps, clip_frames, stride, size, resize, min_confidence, confidence_mode,
                             percentile, max_points, seed, maps, prompt, labels, config, ctx, orientation)
    # the points stage keeps what the condition stage may want: in percentile mode it must not cut at 0.5
    rmin = 0.0 if confidence_mode == "percentile" else min_confidence
    overrides = reconstruct_overrides(depth=depth, poses=poses, fps=fps, max_frames=max_frames, camera=camera,
                                      min_confidence=rmin, max_points=max_points, device=device,
                                      depth_size=depth_size, depth_from=depth_from, depth_kind=depth_kind,
                                      offline=offline or None)
    opts = ScanOptions(masks=masks, prompts=tuple(object or ()), objects=objects, hands=hands, mirrored=mirrored,
                       sam2_checkpoint=str(sam2_checkpoint) if sam2_checkpoint else None, report=report)
    summary = run_scan(input, output, reconstruct=overrides, condition=ccfg, options=opts,
                       intrinsics=parse_intrinsics(intrinsics), input_fps=input_fps, overwrite=overwrite,
                       wait=wait)
    typer.echo("\n".join(summary.lines()))


def condition_command(
    ctx: typer.Context,
    scan: Annotated[Path, typer.Argument(help="A scan folder whose points stage finished (hoicap reconstruct).")],
    clip_fps: ClipFps = 20.0,
    clip_frames: ClipFrames = 49,
    stride: Stride = None,
    size: Size = "720x480",
    resize: Resize = "crop",
    orientation: Orientation = "auto",
    min_confidence: MinConf = 0.5,
    confidence_mode: ConfMode = "absolute",
    percentile: Percentile = 50.0,
    max_points: MaxPoints = 50_000,
    seed: Seed = 0,
    maps: Maps = True,
    prompt: Prompt = None,
    labels: Labels = "all",
    config: Config = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Redo every clip.")] = False,
    wait: Wait = False,
) -> None:
    """The condition stage alone: a scan's points -> SCAN/conditions/clip_NNN.npz (+ reference, video, maps)."""
    from hoicap.condition.build import build_clips

    ccfg = _condition_config(clip_fps, clip_frames, stride, size, resize, min_confidence, confidence_mode,
                             percentile, max_points, seed, maps, prompt, labels, config, ctx, orientation)
    for p in build_clips(scan, ccfg, overwrite=overwrite, wait=wait):
        typer.echo(str(p))
