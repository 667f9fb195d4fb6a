"""``hoicap capture file | v4l2 | oak``, ``hoicap session ...`` and ``hoicap calibrate ...`` commands."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from hoicap.cli.options import ConfigOptions, config_options
from hoicap.config import parse_size

Output = Annotated[Path, typer.Option("--output", "-o", help="Session folder to write (created).")]
Duration = Annotated[float | None, typer.Option(
    help="Stop after this many seconds (wall clock for devices, timestamps for files).")]
Fps = Annotated[float | None, typer.Option(
    help="Keep at most this frame rate per camera, choosing frames by timestamp.")]
MaxFrames = Annotated[int | None, typer.Option("--frames", help="Stop after this many frames per camera.")]
Task = Annotated[str, typer.Option(help="The take's task in words; becomes the generator's prompt, e.g. "
                                        "'pour water from the kettle into the mug'.")]
Objects = Annotated[str, typer.Option(help="Comma-separated object names, e.g. 'kettle,mug'.")]
Operator = Annotated[str, typer.Option(help="Who performed the take.")]
TakeNo = Annotated[int | None, typer.Option("--take", help="Take number.")]
Notes = Annotated[str, typer.Option(help="Free notes stored with the take.")]
Preview = Annotated[bool, typer.Option("--preview", help="Also write OUTPUT/preview.png (a contact sheet).")]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace a session already in OUTPUT.")]
RgbFormat = Annotated[str, typer.Option("--rgb-format", help="RGB files: png (lossless) or jpg (smaller).")]
Intrinsics = Annotated[str | None, typer.Option(
    "--intrinsics", help="'fx,fy,cx,cy' in pixels, or a file holding K (3x3 text, or JSON with K).")]


def _take(task: str, objects: str, operator: str, take: int | None, notes: str) -> Any:
    from hoicap.formats.session import Take

    return Take(task=task, objects=[o.strip() for o in objects.split(",") if o.strip()], operator=operator,
                take=take, notes=notes)


def _finish(result: Any, preview: bool) -> None:
    if preview:
        from hoicap.formats.session import Session
        from hoicap.preview import session_contact_sheet

        session_contact_sheet(Session.read(result.path), result.path / "preview.png")
    frames = ", ".join(f"{k}: {v}" for k, v in result.frames.items())
    typer.echo(f"{result.path}  ({frames} frames, {result.duration_s:.2f} s, stopped by {result.stopped_by})")


def file_command(
    input: Annotated[Path, typer.Argument(help="A video file, an image folder, or an RGB-D / rig folder.")],
    output: Output,
    layout: Annotated[str, typer.Option(help="auto, video, images, tum, 7scenes, taco-ego or rig.")] = "auto",
    intrinsics: Intrinsics = None,
    depth_scale: Annotated[float | None, typer.Option(
        help="Depth PNG/video values per metre (defaults: TUM 5000, 7-Scenes 1000, TACO 4000).")] = None,
    calibration: Annotated[Path | None, typer.Option(
        help="Rig calibration JSON {camera: {K, R, T[, dist]}} (x_cam = R x_world + T).")] = None,
    calibration_units: Annotated[str, typer.Option(help="Units of T in the calibration: m, cm or mm.")] = "m",
    realtime: Annotated[bool, typer.Option(
        "--realtime", help="Replay at the speed of the timestamps, like a live camera.")] = False,
    duration: Duration = None, fps: Fps = None, frames: MaxFrames = None,
    task: Task = "", objects: Objects = "", operator: Operator = "", take: TakeNo = None, notes: Notes = "",
    rgb_format: RgbFormat = "png", preview: Preview = False, overwrite: Overwrite = False,
) -> None:
    """Record a session from files: a video (container timestamps, variable frame rate kept), an image folder,
    TUM / 7-Scenes / TACO RGB-D folders, or a calibrated multi-camera rig."""
    from hoicap.capture.record import record
    from hoicap.capture.sources.files import FileSource, parse_intrinsics

    src = FileSource(input, layout=layout, K=parse_intrinsics(intrinsics), fps=None if layout == "video" else fps,
                     depth_scale=depth_scale, calibration=calibration, calibration_units=calibration_units,
                     realtime=realtime)
    result = record(src, output, duration_s=duration, max_frames=frames, fps=fps,
                    take=_take(task, objects, operator, take, notes), overwrite=overwrite, rgb_format=rgb_format)
    _finish(result, preview)


def v4l2_command(
    output: Output,
    device: Annotated[str, typer.Option(help="Device path or index, e.g. /dev/video0 or 0.")] = "/dev/video0",
    size: Annotated[str | None, typer.Option(help="WIDTHxHEIGHT to ask the device for.")] = None,
    pixel_format: Annotated[str, typer.Option("--pixel-format", help="MJPG or YUYV.")] = "MJPG",
    exposure: Annotated[float | None, typer.Option(
        help="Lock exposure at this value (device units); default: auto.")] = None,
    white_balance: Annotated[float | None, typer.Option(
        "--white-balance", help="Lock white balance at this temperature (K); default: auto.")] = None,
    intrinsics: Intrinsics = None,
    duration: Duration = None, fps: Fps = None, frames: MaxFrames = None,
    task: Task = "", objects: Objects = "", operator: Operator = "", take: TakeNo = None, notes: Notes = "",
    rgb_format: RgbFormat = "jpg", preview: Preview = False, overwrite: Overwrite = False,
) -> None:
    """Record from a V4L2 webcam (OpenCV CAP_V4L2, host timestamps). Ctrl-C stops and finalises the session."""
    from hoicap.capture.record import record
    from hoicap.capture.sources.files import parse_intrinsics
    from hoicap.capture.sources.v4l2 import V4L2Source

    w = h = None
    if size:
        w, h = parse_size(size)
    src = V4L2Source(device, width=w, height=h, fps=fps, pixel_format=pixel_format, exposure=exposure,
                     white_balance=white_balance, K=parse_intrinsics(intrinsics))
    result = record(src, output, duration_s=duration, max_frames=frames, fps=fps,
                    take=_take(task, objects, operator, take, notes), overwrite=overwrite, rgb_format=rgb_format)
    _finish(result, preview)


def oak_command(
    output: Output,
    serial: Annotated[list[str] | None, typer.Option(
        help="Device serial (MxId); repeat for a rig of several devices. Default: the first device.")] = None,
    size: Annotated[str, typer.Option(help="RGB size WIDTHxHEIGHT (depth is aligned to it).")] = "1280x720",
    depth: Annotated[bool, typer.Option("--depth/--no-depth", help="Record aligned stereo depth.")] = True,
    imu: Annotated[bool, typer.Option("--imu/--no-imu", help="Record IMU samples.")] = True,
    duration: Duration = None, fps: Annotated[float, typer.Option(help="Camera frame rate.")] = 30.0,
    frames: MaxFrames = None,
    task: Task = "", objects: Objects = "", operator: Operator = "", take: TakeNo = None, notes: Notes = "",
    rgb_format: RgbFormat = "jpg", preview: Preview = False, overwrite: Overwrite = False,
) -> None:
    """Record from DepthAI OAK devices: RGB, stereo depth aligned to RGB, confidence in [0, 1], IMU, the
    device calibration. Several --serial options record a rig; Ctrl-C stops and finalises the session."""
    from hoicap.capture.record import record
    from hoicap.capture.sources.oak import OakSource, find_devices

    w, h = parse_size(size)
    infos = find_devices(serial or None)
    sources = [OakSource(device_info=i, width=w, height=h, fps=fps, depth=depth, imu=imu) for i in infos]
    result = record(sources, output, duration_s=duration, max_frames=frames,
                    take=_take(task, objects, operator, take, notes), overwrite=overwrite, rgb_format=rgb_format)
    _finish(result, preview)


def register(app: typer.Typer) -> None:
    """Add the file, v4l2 and oak commands to the ``hoicap capture`` app."""
    app.command("file")(file_command)
    app.command("v4l2")(v4l2_command)
    app.command("oak")(oak_command)


# -- hoicap session ------------------------------------------------------------------------------------
session_app = typer.Typer(help="List, check and repair recorded sessions.", no_args_is_help=True)


@session_app.command("list")
def session_list(
    workspace: Annotated[Path, typer.Argument(help="Folder holding takes (session folders).")] = Path("."),
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """List the takes in a workspace: status, duration, cameras, frames, task."""
    from hoicap.capture.session_ops import list_sessions

    rows = list_sessions(workspace)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    if not rows:
        typer.echo(f"no sessions under {workspace}")
        return
    typer.echo(f"{'take':30s} {'status':11s} {'cams':>4s} {'frames':>7s} {'dur s':>7s}  task")
    for r in rows:
        typer.echo(f"{r['path'][:30]:30s} {r['status']:11s} {r.get('cameras', '-')!s:>4s} "
                   f"{r.get('frames', '-')!s:>7s} {r.get('duration_s', '-')!s:>7s}  {r.get('task', '')}")


@session_app.command("check")
def session_check(
    session: Annotated[Path, typer.Argument(help="Session folder.")],
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Report precisely what is wrong with a session; exit code 0 when valid, 1 when not."""
    from hoicap.capture.session_ops import check

    rep = check(session)
    if as_json:
        typer.echo(json.dumps(rep.as_dict(), indent=2))
    else:
        typer.echo(f"{rep.path}: {'valid' if rep.valid else 'INVALID'} (status {rep.status})")
        for c in rep.cameras:
            typer.echo(f"  {c.name}: {c.good_frames} complete frames of {c.indexed_rows} indexed")
        for p in rep.problems:
            typer.echo(f"  - {p}")
        if not rep.valid:
            typer.echo(f"  fix: hoicap session repair {rep.path}")
    if not rep.valid:
        raise typer.Exit(1)


@session_app.command("repair")
def session_repair(session: Annotated[Path, typer.Argument(help="Session folder.")]) -> None:
    """Make an interrupted session valid, keeping every fully written frame (stray files go to .orphans/)."""
    from hoicap.capture.session_ops import check, repair

    before = repair(session)
    if before.valid:
        typer.echo(f"{session}: already valid, nothing to do")
        return
    after = check(session)
    kept = ", ".join(f"{c.name}: {c.good_frames}" for c in after.cameras)
    typer.echo(f"{session}: repaired ({len(before.problems)} problems); frames kept: {kept}")


# -- hoicap calibrate ----------------------------------------------------------------------------------
calibrate_app = typer.Typer(help="ChArUco boards, camera intrinsics and rig extrinsics.", no_args_is_help=True)
Squares = Annotated[str, typer.Option(help="Board squares COLUMNSxROWS.")]
SquareMm = Annotated[float, typer.Option("--square-mm", help="Square side in millimetres (as printed).")]
MarkerMm = Annotated[float, typer.Option("--marker-mm", help="ArUco marker side in millimetres (as printed).")]
Dictionary = Annotated[str, typer.Option(help="ArUco dictionary, e.g. DICT_5X5_100.")]


#: the board options that set BoardSpec fields (named: the calibration module is heavy to import, so the defaults
#: are literals that tests/spine/test_cli_defaults.py checks against the dataclass)
BOARD = ConfigOptions("hoicap.capture.calibration:BoardSpec", {
    "squares": ("squares_x", "squares_y"), "square_mm": "square_mm", "marker_mm": "marker_mm",
    "dictionary": "dictionary"})


def _spec(squares: str, square_mm: float, marker_mm: float, dictionary: str) -> Any:
    from hoicap.capture.calibration import BoardSpec

    return BoardSpec(**BOARD.overrides(locals()))


@calibrate_app.command("board")
@config_options(BOARD)
def calibrate_board(
    output: Annotated[Path, typer.Option("--output", "-o", help="board.png or board.pdf to write.")],
    squares: Squares = "7x5", square_mm: SquareMm = 50.0, marker_mm: MarkerMm = 37.0,
    dictionary: Dictionary = "DICT_5X5_100",
    dpi: Annotated[float, typer.Option(help="Print resolution (dots per inch).")] = 300.0,
) -> None:
    """Write a printable ChArUco board at scale, with a 100 mm ruler to check the print."""
    from hoicap.capture.calibration import write_board

    typer.echo(str(write_board(_spec(squares, square_mm, marker_mm, dictionary), output, dpi)))


@calibrate_app.command("intrinsics")
@config_options(BOARD)
def calibrate_intrinsics_cmd(
    session: Annotated[Path, typer.Argument(help="Session with the board moved through each camera's view.")],
    camera: Annotated[list[str] | None, typer.Option(help="Camera(s) to calibrate; default: all.")] = None,
    squares: Squares = "7x5", square_mm: SquareMm = 50.0, marker_mm: MarkerMm = 37.0,
    dictionary: Dictionary = "DICT_5X5_100",
    max_views: Annotated[int, typer.Option("--max-views", help="Board views used per camera.")] = 40,
) -> None:
    """Calibrate intrinsics and distortion per camera; writes them into session.json and reports the RMS
    reprojection error."""
    from hoicap.capture.calibration import calibrate_intrinsics

    for r in calibrate_intrinsics(session, _spec(squares, square_mm, marker_mm, dictionary), camera or None,
                                  max_views=max_views):
        K = r.K
        typer.echo(f"{r.camera}: fx={K[0][0]:.2f} fy={K[1][1]:.2f} cx={K[0][2]:.2f} cy={K[1][2]:.2f} "
                   f"dist={[round(d, 5) for d in r.dist]} rms={r.rms_px:.3f} px ({r.views} views)")


@calibrate_app.command("rig")
@config_options(BOARD)
def calibrate_rig_cmd(
    session: Annotated[Path, typer.Argument(help="Session of a synchronised rig with the board in view.")],
    squares: Squares = "7x5", square_mm: SquareMm = 50.0, marker_mm: MarkerMm = 37.0,
    dictionary: Dictionary = "DICT_5X5_100",
    max_views: Annotated[int, typer.Option("--max-views", help="Frame sets used per camera pair.")] = 40,
    tolerance_ms: Annotated[float | None, typer.Option(
        "--tolerance-ms", help="Frames within this many ms count as simultaneous (default: half a frame).")] = None,
) -> None:
    """Calibrate rig extrinsics (cam_from_rig per camera, the first camera is the reference) with the
    intrinsics fixed; writes them into session.json."""
    from hoicap.capture.calibration import calibrate_rig

    for r in calibrate_rig(session, _spec(squares, square_mm, marker_mm, dictionary), max_views=max_views,
                           tolerance_ms=tolerance_ms):
        t = [row[3] for row in r.cam_from_rig[:3]]
        typer.echo(f"{r.camera}: t = [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m, rms={r.rms_px:.3f} px "
                   f"({r.views} views)")
