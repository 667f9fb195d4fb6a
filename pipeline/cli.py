"""``hoicap scan`` (mounted by hoicap/cli/main.py): input -> masks -> poses, depth, points -> condition clips.

Its reconstruct options take their defaults from :class:`~hoicap.reconstruct.config.ReconstructConfig`, its
mask options from :class:`~hoicap.pipeline.scan.ScanOptions`, and the condition options are the condition
stage's own (:func:`hoicap.condition.cli.condition_options`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.cli.options import EXPANDED, ConfigOptions, config_options, expand
from hoicap.condition.cli import Wait, condition_options
from hoicap.condition.config import ConditionConfig
from hoicap.pipeline.options import ScanOptions, check_object_sizes
from hoicap.reconstruct.config import ReconstructConfig

_R = ReconstructConfig()
_S = ScanOptions()
#: the scan's options that set ReconstructConfig fields (--min-confidence and --max-points: the condition stage's)
RECONSTRUCT = ConfigOptions(ReconstructConfig, {
    "depth": "depth.source", "poses": "poses.source", "fps": "frames.fps", "max_frames": "frames.max_frames",
    "camera": "camera", "device": "depth.sweep.device", "depth_size": "depth.max_size",
    "depth_from": "depth.imported.folder", "depth_kind": "depth.imported.kind", "offline": "depth.learned.offline"})
SCAN = ConfigOptions(ScanOptions, {"masks": "masks", "objects": "objects", "hands": "hands", "mirrored": "mirrored",
                                   "report": "report"})


@config_options(RECONSTRUCT, SCAN)
@expand("condition", condition_options)
def scan_command(
    ctx: typer.Context,
    input: Annotated[Path, typer.Argument(help="A video file, an image folder, an RGB-D folder (TUM, 7-Scenes, "
                                               "TACO egocentric) or a session folder.")],
    output: Annotated[Path | None, typer.Option("--output", "-o", help="Scan folder (default ./<input name>_scan); "
                                                "a rerun resumes it.")] = None,
    depth: Annotated[str, typer.Option(help="Depth source: auto, sensor, rig-mvs, video-mvs, hand-lift, learned, "
                                            "import.")] = _R.depth.source,
    poses: Annotated[str, typer.Option(help="Pose source: auto, sfm, rgbd-odometry, rig, session.")] = _R.poses.source,
    masks: Annotated[str, typer.Option(help="Masks: auto (= classical), classical, sam2, none, a folder of "
                                            "<frame>.png label maps, or gt (a synthetic session's ground truth; "
                                            "evaluation only).")] = _S.masks,
    object: Annotated[list[str] | None, typer.Option(
        "--object", help="Prompt (repeatable): name:x0,y0,x1,y1@F (a box on scan frame F) or name:x,y;x,y@F. "
        "left_hand / right_hand prompt a hand.")] = None,
    object_size: Annotated[list[str] | None, typer.Option(
        "--object-size", help="A known object height (repeatable): NAME=METRES, the object standing on the table, "
        "from the table to its highest point, e.g. mug=0.095; a clue for imported / learned depth's metric fit. "
        "NAME: an --object prompt's or the --masks folder's.")] = None,
    objects: Annotated[str, typer.Option(help="Objects: auto (prompts plus automatic discovery), prompt (only "
                                              "--object), none (hands only).")] = _S.objects,
    hands: Annotated[str, typer.Option(help="Hands: mediapipe (the hand landmarker), prompt (only --object "
                                            "left_hand/right_hand), off.")] = _S.hands,
    mirrored: Annotated[bool, typer.Option(help="Mirrored (selfie) video, for MediaPipe's handedness.")] = _S.mirrored,
    fps: Annotated[float | None, typer.Option(help="Resample the scan's frames to this rate (Hz); default: the "
                                                   "clip fps when the input is faster, else every frame.")
                   ] = _R.frames.fps,
    max_frames: Annotated[int | None, typer.Option("--max-frames", help="At most this many scan frames.")
                          ] = _R.frames.max_frames,
    camera: Annotated[str | None, typer.Option(help="Camera of a rig (default: the first, the reference).")
                      ] = _R.camera,
    intrinsics: Annotated[str | None, typer.Option(help="For a bare video / image folder: 'fx,fy,cx,cy' (pixels) "
                                                        "or a file holding K.")] = None,
    input_fps: Annotated[float | None, typer.Option("--input-fps", help="Frame rate of an image folder without "
                                                                         "timestamps (Hz); without it the folder "
                                                                         "is a photo collection (name order).")
                         ] = None,
    device: Annotated[str, typer.Option(help="Plane-sweep device: auto, cpu, cuda.")] = _R.depth.sweep.device,
    depth_size: Annotated[int, typer.Option("--depth-size", help="rig-mvs / video-mvs on the images resized to "
                                                                  "this long side (pixels); 0 = dense at full "
                                                                  "resolution (slow on a CPU).")] = _R.depth.max_size,
    depth_from: Annotated[str, typer.Option("--depth-from", help="--depth import: a folder of per-frame depth from "
                                                                 "any model (.png mm, .npy, .npz); implies --depth "
                                                                 "import.")] = _R.depth.imported.folder,
    depth_kind: Annotated[str, typer.Option("--depth-kind", help="What --depth-from holds: metric, relative or "
                                                                 "inverse-relative.")] = _R.depth.imported.kind,
    offline: Annotated[bool, typer.Option("--offline", help="Never try the model hub for learned depth weights "
                                                           "(as HF_HUB_OFFLINE=1).")] = _R.depth.learned.offline,
    condition: ConditionConfig = EXPANDED,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write SCAN/report.html.")] = _S.report,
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
    from hoicap.pipeline.scan import run_scan

    # the points stage keeps what the condition stage may want: in percentile mode it must not cut at 0.5
    rmin = 0.0 if condition.confidence_mode == "percentile" else condition.min_confidence
    overrides = {**RECONSTRUCT.overrides(locals()), "points.min_confidence": rmin,
                 "points.max_points": condition.max_points}
    opts = ScanOptions(**SCAN.overrides(locals()), prompts=tuple(object or ()),
                       sam2_checkpoint=str(sam2_checkpoint) if sam2_checkpoint else None)
    if object_size:
        overrides["depth.fit.object_sizes"] = check_object_sizes(tuple(object_size), opts)
    summary = run_scan(input, output, reconstruct=overrides, condition=condition, options=opts,
                       intrinsics=parse_intrinsics(intrinsics), input_fps=input_fps, overwrite=overwrite,
                       wait=wait)
    typer.echo("\n".join(summary.lines()))
