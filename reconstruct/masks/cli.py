"""``hoicap masks``: hand and object label maps of a session or a video (mounted by hoicap/cli/main.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.cli.options import ConfigOptions, config_options
from hoicap.reconstruct.masks.config import MaskConfig

_M = MaskConfig()
#: the options that set MaskConfig fields (defaults read from it; --auto-objects sets objects.mode both/prompt)
MASKS = ConfigOptions(MaskConfig, {"backend": "backend", "hands": "hands.detector", "mirrored": "hands.mirrored",
                                   "work_size": "work_size"})


@config_options(MASKS)
def masks_command(
    input: Annotated[Path, typer.Argument(help="Session folder (or a video file) whose frames to segment.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Folder to write: <frame>.png label maps "
                                         "(0 background, 1 left hand, 2 right hand, 3.. objects), landmarks.npz, "
                                         "quality.json.")],
    backend: Annotated[str, typer.Option(help="classical (offline default: optical flow + GrabCut + MediaPipe "
                                         "hands), sam2 (the sam2 video predictor, needs a checkpoint), import "
                                         "(masks from another tool, see --masks-from).")] = _M.backend,
    object: Annotated[list[str] | None, typer.Option(
        "--object", help="Prompt an object (repeatable): name:x0,y0,x1,y1@F (a box in pixels on frame F) or "
        "name:x,y;x,y@F (points). The names left_hand / right_hand prompt a hand.")] = None,
    camera: Annotated[str | None, typer.Option(help="Camera of the session (default: the first).")] = None,
    preview: Annotated[Path | None, typer.Option(help="Write a contact sheet PNG of the masks over frames.")] = None,
    auto_objects: Annotated[bool, typer.Option(
        "--auto-objects/--no-auto-objects", help="Also find objects automatically: regions in contact with a "
        "hand that move with it (optical flow), or stand on the table next to it (depth + RANSAC plane).")] = True,
    hands: Annotated[str, typer.Option(help="Hand source: mediapipe (the hand landmarker, when installed), "
                                       "prompt (only hands given with --object left_hand:...), off.")
                     ] = _M.hands.detector,
    mirrored: Annotated[bool, typer.Option(help="The video is mirrored (selfie camera); MediaPipe's handedness "
                                           "assumes so.")] = _M.hands.mirrored,
    work_size: Annotated[int, typer.Option(help="Long image side (px) the tracker works at; masks are written "
                                           "at full size.")] = _M.work_size,
    masks_from: Annotated[Path | None, typer.Option(
        help="--backend import: a folder of <frame>.png label maps, or one folder of binary <frame>.png masks "
        "per object (SAMURAI style).")] = None,
    sam2_checkpoint: Annotated[Path | None, typer.Option(help="--backend sam2: the checkpoint (.pt); default: "
                                                         "the first sam2*.pt in ~/.cache/hoicap/weights.")] = None,
    max_frames: Annotated[int | None, typer.Option(help="Only the first N frames (video input).")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing mask folder.")] = False,
) -> None:
    """Track left and right hands and objects through the frames; write label maps, landmarks and quality."""
    import hoicap
    from hoicap.errors import InputError
    from hoicap.log import get_logger
    from hoicap.reconstruct.masks.api import clip_from_session, clip_from_video, track_clip
    from hoicap.reconstruct.masks.preview import write_preview

    log = get_logger("masks")
    from hoicap.outdir import OutputLock, check_output

    check_output(output, "masks", [input], overwrite=overwrite)  # absent, empty, or masks (with --overwrite)
    options: dict[str, object] = {}
    if backend == "import":
        if masks_from is None:
            raise InputError("--backend import needs --masks-from DIR (label maps or per-object mask folders)")
        options["path"] = str(masks_from)
    elif masks_from is not None:
        raise InputError("--masks-from is only used with --backend import")
    if backend == "sam2" and sam2_checkpoint is not None:
        options["checkpoint"] = str(sam2_checkpoint)
    cfg = MaskConfig.from_dict({"backend": backend, "work_size": work_size, "options": options,
                                "hands": {"detector": hands, "mirrored": mirrored},
                                "objects": {"mode": "both" if auto_objects else "prompt"}})
    if not input.exists():
        from hoicap.errors import NotFoundError

        raise NotFoundError(input, "input")
    if input.is_file() and input.suffix.lower() in (".mp4", ".mov", ".avi", ".mkv", ".webm"):
        clip = clip_from_video(input, max_frames)
    else:
        session = hoicap.load(input)
        if not hasattr(session, "rgb"):
            raise InputError(f"{input} is not a session; give a session folder or a video file")
        clip = clip_from_session(session, camera)
    with OutputLock(output):  # one writer: a second `hoicap masks -o` the same folder refuses
        result = track_clip(clip, cfg, object or [])
        result.save(output)
    log.info("wrote %d label maps to %s (%s)", len(result), output, result.summary())
    if preview is not None:
        write_preview(result, clip, preview)
        log.info("contact sheet: %s", preview)
