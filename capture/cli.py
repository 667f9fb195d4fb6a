"""``hoicap capture``: record a session from a source (synthetic now; oak, v4l2 and file later)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.cli.options import ConfigOptions, config_options

app = typer.Typer(help="Record a session: synthetic renders with ground truth, files, V4L2 webcams, DepthAI OAK.",
                  no_args_is_help=True)


@app.callback()
def _capture() -> None:
    """Record a session from a source."""


_SCENES = "lift, pour, slide, handover, bimanual, charuco"
#: the synthetic options that set SyntheticConfig fields (named: the synthetic package is heavy to import, so
#: the defaults below are literals that tests/spine/test_cli_defaults.py checks against the dataclass)
SYNTHETIC = ConfigOptions("hoicap.capture.synthetic.config:SyntheticConfig", {
    "scene": "scene", "cameras": "cameras", "camera_path": "camera_path", "frames": "frames", "fps": "fps",
    "size": ("width", "height"), "depth": "depth", "fov": "hfov_deg", "shadows": "shadows", "seed": "seed",
    "motion": "motion", "follow": "follow", "gt_points": "gt_points", "rgb_format": "rgb_format"})


@app.command("synthetic")
@config_options(SYNTHETIC)
def synthetic(
    output: Annotated[Path, typer.Option("--output", "-o", help="Session folder to write (created).")],
    scene: Annotated[str, typer.Option(help=f"Scripted interaction preset: {_SCENES}.")] = "pour",
    cameras: Annotated[int, typer.Option(help="Cameras of the static, synchronised, calibrated rig (>= 1).")] = 1,
    camera_path: Annotated[str, typer.Option(
        "--camera-path",
        help="'static' (the rig) or 'handheld' (one moving camera with parallax for SfM).")] = "static",
    frames: Annotated[int, typer.Option(help="Frames per camera.")] = 49,
    fps: Annotated[float, typer.Option(help="Frame rate (Hz); timestamps are round(i * 1e9 / fps) ns.")] = 20.0,
    size: Annotated[str, typer.Option(help="Image size WIDTHxHEIGHT in pixels.")] = "320x240",
    depth: Annotated[bool, typer.Option(
        "--depth/--no-depth", help="Also record sensor-like depth (uint16 mm) and confidence in [0, 1].")] = False,
    distortion: Annotated[str, typer.Option(
        help="Lens distortion: none, mild, strong, or OpenCV k1,k2,p1,p2[,k3].")] = "none",
    fov: Annotated[float, typer.Option(help="Horizontal field of view (degrees).")] = 62.0,
    shadows: Annotated[bool, typer.Option("--shadows/--no-shadows", help="Cast shadows from the point light.")] = True,
    seed: Annotated[int, typer.Option(help="Seed of every random choice; the same seed gives byte-identical "
                                           "output.")] = 0,
    motion: Annotated[int, typer.Option(
        help="Motion variant: 0 = the preset's own motion; k >= 1 keeps the scene and frame 0: odd k redraws "
             "where the held object goes, even k grasps nothing and moves the hands over the table.")] = 0,
    follow: Annotated[str, typer.Option(
        help="SCENE:SEED: the hands move as that capture's hands do, at the same image positions from camera 0, "
             "with its grasps; the objects stay where they are (e.g. --follow lift:9001).")] = "",
    gt_points: Annotated[int, typer.Option(
        "--gt-points", help="Ground-truth surface samples per labelled instance and frame.")] = 2000,
    rgb_format: Annotated[str, typer.Option("--rgb-format", help="RGB image files: png (lossless) or jpg.")] = "png",
    preview: Annotated[bool, typer.Option(
        "--preview", help="Also write OUTPUT/preview.png, a contact sheet of RGB, depth, confidence, masks.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a session already in OUTPUT.")] = False,
    workers: Annotated[int | None, typer.Option(
        help="Render processes besides the writing one (0: none; default: by capture size and CPUs). "
             "The output does not depend on it.")] = None,
) -> None:
    """Render a synthetic hand-object capture: a Session like a real capture's, plus ground truth in gt/.

    World frame: origin at the table-top centre, z up, metres. Ground truth: intrinsics, per-frame
    cam_from_world, 21 hand joints (3D and 2D), object poses, labelled surface points, masks and
    noise-free depth (see docs/capture-synthetic.md).
    """
    from hoicap.capture.synthetic import SyntheticConfig, parse_distortion, record

    cfg = SyntheticConfig(**SYNTHETIC.overrides(locals()), distortion=parse_distortion(distortion))
    out = record(cfg, output, overwrite=overwrite, preview=preview, workers=workers)
    typer.echo(str(out))
