"""``python -m hoicap.generate {generate,train}``: the stage's commands before (or without) the hoicap CLI."""

from __future__ import annotations

import typer

from hoicap.generate.cli import generate_command, train_generator_command


def main() -> None:
    from hoicap.log import setup_logging

    setup_logging()
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command("generate")(generate_command)
    app.command("train")(train_generator_command)
    app()


if __name__ == "__main__":
    main()
