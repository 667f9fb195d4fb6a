"""Typed configs: nested from_dict, unknown keys rejected with the known ones, dotted replace."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest
import typer

from hoicap.config import as_dict, from_dict, replace
from hoicap.errors import InputError


@dataclass(frozen=True)
class Inner:
    planes: int = 64
    window: int = 7


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner)


def test_round_trip_and_nesting():
    cfg = from_dict(Outer, {"inner": {"planes": 8}})
    assert cfg == Outer(inner=Inner(planes=8)) and from_dict(Outer, as_dict(cfg)) == cfg
    assert from_dict(Outer, None) == Outer()


def test_unknown_keys_name_the_known_ones():
    with pytest.raises(InputError, match=r"unknown option inner.plane; known: inner.planes, inner.window"):
        from_dict(Outer, {"inner": {"plane": 8}})
    with pytest.raises(InputError, match=r"unknown options inne, nme; known: name, inner"):
        from_dict(Outer, {"nme": 1, "inne": {}})


def test_dotted_replace():
    cfg = replace(Outer(), **{"inner.window": 3, "name": "y"})
    assert cfg == Outer(name="y", inner=Inner(window=3))
    with pytest.raises(InputError, match="unknown option 'iner'"):
        replace(Outer(), **{"iner.window": 3})


def test_cli_overrides_keep_the_config_file_values_of_options_not_typed():
    from typer.testing import CliRunner

    from hoicap.config import cli_overrides

    app = typer.Typer()
    seen = {}

    @app.command()
    def cmd(ctx: typer.Context, fps: float = 20.0, frames: int = 49, config: bool = False) -> None:
        seen.update(cli_overrides({"fps": ("clip.fps", fps), "frames": ("clip.frames", frames)}, ctx,
                                  from_file=config))

    assert CliRunner().invoke(app, ["--fps", "10"]).exit_code == 0
    assert seen == {"clip.fps": 10.0, "clip.frames": 49}  # no file: every option, defaults included
    seen.clear()
    assert CliRunner().invoke(app, ["--fps", "10", "--config"]).exit_code == 0
    assert seen == {"clip.fps": 10.0}  # with a file: only what was typed
    # called from Python (no command line): everything applies
    assert cli_overrides({"fps": ("clip.fps", 5.0)}, from_file=True) == {"clip.fps": 5.0}
