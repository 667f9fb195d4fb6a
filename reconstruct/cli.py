"""``hoicap reconstruct INPUT -o SCAN``: the reconstruct stage alone (mounted by hoicap/cli/main.py).

Option defaults are read from :class:`~hoicap.reconstruct.config.ReconstructConfig` by name; :data:`RECONSTRUCT`
says which option sets which field (``tests/spine/test_cli_defaults.py`` checks they agree).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.cli.options import ConfigOptions, config_file, config_options
from hoicap.reconstruct.config import ReconstructConfig, SfmConfig

_R = ReconstructConfig()
RECONSTRUCT = ConfigOptions(ReconstructConfig, {
    "depth": "depth.source", "poses": "poses.source", "masks": "masks", "fps": "frames.fps",
    "max_frames": "frames.max_frames", "camera": "camera", "min_confidence": "points.min_confidence",
    "max_points": "points.max_points", "device": "depth.sweep.device", "depth_size": "depth.max_size",
    "matching": "poses.sfm.matching", "depth_from": "depth.imported.folder", "depth_kind": "depth.imported.kind",
    "offline": "depth.learned.offline"})


@config_options(RECONSTRUCT)
def reconstruct_command(  # a long signature (every option documented), a short body
    ctx: typer.Context,
    input: Annotated[Path, typer.Argument(help="A session folder, a video, an image folder, or an RGB-D folder "
                                               "(TUM, 7-Scenes, TACO egocentric). Non-sessions are recorded into "
                                               "SCAN/session first.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Scan folder to write (created; resumed when it "
                                                                 "holds a scan of the same frames).")],
    depth: Annotated[str, typer.Option(help="Depth source: auto, sensor, rig-mvs, video-mvs, hand-lift, learned, "
                                            "import (--depth-from), none (poses only). auto picks per input and "
                                            "records why in the manifest.")] = _R.depth.source,
    depth_from: Annotated[str, typer.Option("--depth-from", help="--depth import: a folder of per-frame depth from "
                                                                 "any model (<frame>.png uint16 mm, .npy m or model "
                                                                 "values, .npz; optional confidence/); implies "
                                                                 "--depth import under auto.")
                          ] = _R.depth.imported.folder,
    depth_kind: Annotated[str, typer.Option("--depth-kind", help="What --depth-from holds: metric (m), relative "
                                                                 "(depth up to scale) or inverse-relative (affine-"
                                                                 "invariant inverse depth, e.g. Depth Anything V2); "
                                                                 "one scale (+ shift) per clip is fitted to the "
                                                                 "scan's metric clues.")] = _R.depth.imported.kind,
    offline: Annotated[bool, typer.Option("--offline", help="Never try the model hub for learned depth weights "
                                                           "(as HF_HUB_OFFLINE=1); by default a missing model is "
                                                           "fetched into the Hugging Face cache on first use.")
                       ] = _R.depth.learned.offline,
    depth_size: Annotated[int, typer.Option("--depth-size", help="rig-mvs / video-mvs run on the images resized "
                                                                  "to this long side (pixels), the depth brought "
                                                                  "back to the frame size; 0 = dense at full "
                                                                  "resolution (slow on a CPU: minutes per 1080p "
                                                                  "frame).")] = _R.depth.max_size,
    poses: Annotated[str, typer.Option(help="Pose source: auto (one RGB camera: static or moving, decided from "
                                            "the frames before SfM; SfM, else the camera frame as the world), sfm "
                                            "(pycolmap), rgbd-odometry (Open3D), rig (static cameras: world = rig "
                                            "frame, or the camera frame of one uncalibrated camera), session (the "
                                            "input's own poses).")] = _R.poses.source,
    masks: Annotated[str, typer.Option(help="Label maps for the points: 'none', a folder of <frame>.png label maps "
                                            "(or a scan whose mask stage ran), or 'gt' = a synthetic session's "
                                            "GROUND-TRUTH masks, for evaluation only.")] = _R.masks,
    fps: Annotated[float | None, typer.Option(help="Resample the frames to this rate (Hz) by timestamps; default: "
                                                   "every frame.")] = _R.frames.fps,
    max_frames: Annotated[int | None, typer.Option("--max-frames", help="At most this many frames (after "
                                                                         "resampling).")] = _R.frames.max_frames,
    matching: Annotated[str, typer.Option(help=f"SfM feature matching: auto (exhaustive up to "
                                               f"{SfmConfig.exhaustive_max} images; above, sequential for a video, "
                                               "retrieval for a photo collection), sequential, exhaustive (every "
                                               "pair), retrieval (unordered photos: each with its "
                                               f"{SfmConfig.retrieval_pairs} most similar).")] = _R.poses.sfm.matching,
    camera: Annotated[str | None, typer.Option(help="Camera whose frames the scan holds (default: the first, the "
                                                    "rig's reference).")] = _R.camera,
    intrinsics: Annotated[str | None, typer.Option(help="For a bare video / image folder: 'fx,fy,cx,cy' in pixels "
                                                        "or a file holding K.")] = None,
    input_fps: Annotated[float | None, typer.Option("--input-fps", help="Frame rate of an image folder whose names "
                                                                         "carry no timestamps (Hz): the frames of a "
                                                                         "video. Without it such a folder is a photo "
                                                                         "collection (no time, name order, sizes may "
                                                                         "differ).")] = None,
    min_confidence: Annotated[float, typer.Option("--min-confidence", help="Keep points with confidence >= this "
                                                                             "(every source's confidence is in "
                                                                             "[0, 1]).")] = _R.points.min_confidence,
    max_points: Annotated[int, typer.Option("--max-points", help="Points per frame at most (labelled first).")
                          ] = _R.points.max_points,
    object_size: Annotated[list[str] | None, typer.Option(
        "--object-size", help="A known object height (repeatable): NAME=METRES, the object standing on the table, "
        "from the table to its highest point, e.g. mug=0.095; a clue for imported / learned depth's metric fit. "
        "NAME: an object of the --masks folder.")] = None,
    device: Annotated[str, typer.Option(help="Plane-sweep device: auto (CUDA when present), cpu, cuda.")
                      ] = _R.depth.sweep.device,
    config: Annotated[Path | None, typer.Option(help="A JSON file with a full ReconstructConfig (nested keys; "
                                                     "unknown keys are an error); options typed on the command "
                                                     "line override it.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Rerun every sub-stage (and re-record the "
                                                                 "session of a bare video); only a scan folder "
                                                                 "is replaced.")] = False,
    wait: Annotated[bool, typer.Option("--wait", help="When another hoicap run is writing the same output folder, "
                                                      "wait for it to finish instead of refusing.")] = False,
) -> None:
    """Camera poses and depth into per-frame world points with confidence (a Scan).

    Writes SCAN/manifest.json (every sub-stage's config, inputs, what auto chose and why, measurements),
    frames.npz (cam_from_world per frame, NaN = not posed), depth/ and confidence/ (uint16 mm, uint8),
    masks/ (with --masks), points/<frame>.npz, and sfm/ (COLMAP model and pycolmap's log) when SfM ran.
    """
    from hoicap.capture.sources.files import parse_intrinsics
    from hoicap.reconstruct.config import replace
    from hoicap.reconstruct.pipeline import run

    cfg = replace(config_file(ReconstructConfig, config), **RECONSTRUCT.overrides(locals(), ctx,
                                                                                  from_file=config is not None))
    if object_size:
        cfg = replace(cfg, **{"depth.fit.object_sizes": _object_sizes(object_size, cfg.masks)})
    out = run(input, output, cfg, overwrite=overwrite, intrinsics=parse_intrinsics(intrinsics), input_fps=input_fps,
              wait=wait)
    typer.echo(str(out))


def _object_sizes(items: list[str], masks: str) -> tuple[str, ...]:
    """``--object-size`` items, checked before anything runs: NAME=METRES each, and masks to name the objects
    (the names themselves are checked against the scan's objects when the depth is fitted)."""
    from hoicap.errors import InputError
    from hoicap.reconstruct.config import parse_object_sizes

    parse_object_sizes(items)
    if masks == "none":
        raise InputError("--object-size needs the objects' masks: give --masks FOLDER (label maps with names) or "
                         "use `hoicap scan`, which tracks them")
    return tuple(items)
