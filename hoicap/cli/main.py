"""``hoicap``: the command-line entry point.

Stage commands live with their stages and are mounted here. Library code raises
:class:`~hoicap.errors.HoicapError` (and the builtin errors it subclasses); this
module turns any error into one line on stderr and a non-zero exit code, with
the traceback under ``--verbose``.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path
from typing import Annotated, Any

import typer

from hoicap.cli.env import env_command
from hoicap.errors import HoicapError, one_line
from hoicap.log import get_logger, setup_logging

app = typer.Typer(
    name="hoicap",
    help="Hand-object-interaction capture to HVG-3D conditions: capture, reconstruct, condition, generate, evaluate.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

_state: dict[str, bool] = {"verbose": False}
EXIT_ERROR = 1
EXIT_USAGE = 2


def _version_callback(value: bool) -> None:
    if value:
        from hoicap import __version__

        typer.echo(f"hoicap {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v",
                                          help="Debug logging; errors show their traceback.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Warnings and errors only; no progress bars.")] = False,
    version: Annotated[bool, typer.Option("--version", callback=_version_callback, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Hand-object-interaction capture to HVG-3D conditions."""
    _state["verbose"] = verbose
    setup_logging(verbose=verbose, quiet=quiet)


app.command("env")(env_command)  # the environment report: hoicap/cli/env.py


@app.command("inspect")
def inspect_command(
    path: Annotated[Path, typer.Argument(help="A session folder, a scan folder or a condition clip (.npz).")],
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    preview: Annotated[Path | None, typer.Option(
        "--preview", help="Also write a contact-sheet PNG (sessions: RGB, depth, confidence, masks).")] = None,
) -> None:
    """Validate PATH and print what it holds; exit code 0 when valid, 1 (with the reason) when not."""
    from hoicap.formats.load import load

    obj = load(path)
    _check_session_frames(obj)
    summary = obj.summary()
    if preview is not None:
        summary["preview"] = str(_write_preview(obj, preview))
    problems = summary.get("problems") or []
    if as_json:
        typer.echo(json.dumps({"valid": not problems, **summary}, indent=2, default=str))
    else:
        _print_summary(summary)
    if problems:  # readable, but not a valid result (a scan whose stage failed): the reason, and exit 1
        from hoicap.errors import FormatError

        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise FormatError(path, f"{problems[0]}{more}; rerun the command that made it")


def _check_session_frames(obj: Any) -> None:
    """A session is valid for ``inspect`` only when ``hoicap session check`` finds nothing: every indexed frame
    present and decodable, no cut-off row, no unindexed or temporary file."""
    from hoicap.errors import FormatError
    from hoicap.formats.session import SESSION_FILE, Session

    if not isinstance(obj, Session):
        return
    from hoicap.capture.session_ops import check

    rep = check(obj.root)
    if not rep.valid:
        more = f" (and {len(rep.problems) - 1} more)" if len(rep.problems) > 1 else ""
        raise FormatError(obj.root / SESSION_FILE, f"{rep.problems[0]}{more}; `hoicap session check {obj.root}` "
                          f"lists them, `hoicap session repair {obj.root}` keeps the complete frames")


def _mount_stages() -> None:
    """Mount the stage commands (each stage module imports its heavy dependencies only when a command runs)."""
    from hoicap.batch.cli import app as batch_app
    from hoicap.capture.cli import app as capture_app
    from hoicap.capture.cli_sources import calibrate_app, register, session_app
    from hoicap.condition.cli import condition_command
    from hoicap.condition.export_cli import export_command
    from hoicap.evaluate.cli import evaluate_command
    from hoicap.generate.cli import generate_command, train_generator_command
    from hoicap.pipeline.cli import scan_command
    from hoicap.reconstruct.cli import reconstruct_command
    from hoicap.reconstruct.masks.cli import masks_command

    register(capture_app)
    app.add_typer(capture_app, name="capture")
    app.add_typer(session_app, name="session")
    app.add_typer(calibrate_app, name="calibrate")
    app.command("reconstruct")(reconstruct_command)
    app.command("masks")(masks_command)
    app.command("scan")(scan_command)
    app.command("condition")(condition_command)
    app.command("export")(export_command)
    app.command("generate")(generate_command)
    train_app = typer.Typer(help="Train hoicap's models (the bundled generator).", no_args_is_help=True)
    train_app.command("generator")(train_generator_command)
    app.add_typer(train_app, name="train")
    app.command("evaluate")(evaluate_command)
    app.add_typer(batch_app, name="batch")


_mount_stages()


def _write_preview(obj: Any, out: Path) -> Path:
    from hoicap.formats.session import Session

    if not isinstance(obj, Session):
        raise HoicapError("--preview is available for sessions only")
    try:
        from hoicap.preview import session_contact_sheet
    except ImportError as e:
        raise HoicapError(f"preview is unavailable: {e}") from None
    return session_contact_sheet(obj, out)


def _print_summary(summary: dict[str, Any], indent: int = 0) -> None:
    pad = "  " * indent
    for key, value in summary.items():
        if isinstance(value, dict) and value and len(json.dumps(value, default=str)) > 100:
            typer.echo(f"{pad}{key}:")
            _print_summary(value, indent + 1)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            typer.echo(f"{pad}{key}:")
            for item in value:
                typer.echo(f"{pad}  -")
                _print_summary(item, indent + 2)
        else:
            typer.echo(f"{pad}{key}: {json.dumps(value, default=str) if not isinstance(value, str) else value}")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 error, 2 usage error, 130 interrupted)."""
    try:
        rv = app(args=argv, prog_name="hoicap", standalone_mode=False)
        return rv if isinstance(rv, int) else 0  # click returns typer.Exit's code in this mode
    except typer.Exit as e:
        return int(e.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("hoicap: interrupted", err=True)
        return 130
    except Exception as e:  # noqa: BLE001 - every error ends as one line and a non-zero exit
        if hasattr(e, "show") and isinstance(getattr(e, "exit_code", None), int):  # click/typer usage errors
            e.show()
            return int(e.exit_code)
        _report(e, internal=not isinstance(e, (HoicapError, OSError, ValueError)))
        return EXIT_ERROR


def _report(e: BaseException, internal: bool) -> None:
    log = get_logger()
    if _state["verbose"]:
        traceback.print_exception(type(e), e, e.__traceback__, file=sys.stderr)
    msg = one_line(e)
    if internal:
        msg += "  (unexpected: rerun with --verbose for the traceback, and please report it)"
    if log.handlers:
        log.debug("error", exc_info=False)
    typer.echo(f"hoicap: error: {msg}", err=True)


def console_main() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    console_main()
