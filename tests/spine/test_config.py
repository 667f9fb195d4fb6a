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

    from hoicap.cli.options import ConfigOptions

    @dataclass(frozen=True)
    class Clip:
        fps: float = 20.0
        frames: int = 49
        width: int = 720
        height: int = 480

    opts = ConfigOptions(Clip, {"fps": "fps", "frames": "frames", "size": ("width", "height")})
    app = typer.Typer()
    seen = {}

    @app.command()
    def cmd(ctx: typer.Context, fps: float = 20.0, frames: int = 49, size: str = "720x480",
            config: bool = False) -> None:
        seen.update(opts.overrides({"fps": fps, "frames": frames, "size": size}, ctx, from_file=config))

    assert CliRunner().invoke(app, ["--fps", "10"]).exit_code == 0
    # no file: every option, defaults included; a WxH option sets its two fields
    assert seen == {"fps": 10.0, "frames": 49, "width": 720, "height": 480}
    seen.clear()
    assert CliRunner().invoke(app, ["--fps", "10", "--size", "64x48", "--config"]).exit_code == 0
    assert seen == {"fps": 10.0, "width": 64, "height": 48}  # with a file: only what was typed
    # called from Python (no command line): everything applies
    assert opts.overrides({"fps": 5.0, "frames": 3, "size": "8x8"}, from_file=True) == {
        "fps": 5.0, "frames": 3, "width": 8, "height": 8}
    assert opts.default("size") == "720x480" and opts.default("fps") == 20.0


@pytest.mark.parametrize("text, want", [("720x480", (720, 480)), (" 64 X 48 ", (64, 48))])
def test_parse_size_reads_wxh(text, want):
    from hoicap.config import format_size, parse_size

    assert parse_size(text) == want
    assert parse_size(format_size(*want)) == want


@pytest.mark.parametrize("text", ["big", "720x", "720x480x3", "-5x4", "0x480", "7.5x4"])
def test_parse_size_refuses_what_is_not_wxh_in_one_line(text):
    from hoicap.config import parse_size

    with pytest.raises(InputError, match=r"^--clip-size .*(WIDTHxHEIGHT|positive)") as e:
        parse_size(text, "--clip-size")
    assert "\n" not in str(e.value)
