"""Every CLI option that sets a config field has the field's default: written once, in the dataclass."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import pytest
import typer
from typer.testing import CliRunner

from hoicap.cli.main import app
from hoicap.cli.options import EXPANDED, ConfigOptions, config_options, drifted_defaults, expand


def test_every_mapped_option_default_is_the_config_default():
    assert drifted_defaults(app) == []


def test_the_walk_sees_the_stage_commands():
    from hoicap.cli.options import _commands

    mapped = {name for name, cb in _commands(app) if getattr(cb, "config_options", ())}
    assert {"scan", "condition", "reconstruct", "masks", "evaluate", "capture synthetic", "calibrate board",
            "calibrate intrinsics", "calibrate rig"} <= mapped, mapped


@dataclass(frozen=True)
class Clip:
    fps: float = 20.0
    width: int = 720
    height: int = 480


CLIP = ConfigOptions(Clip, {"fps": "fps", "size": ("width", "height")})


def test_cli_overrides_keep_the_config_file_values_of_options_not_typed():
    toy = typer.Typer()
    seen = {}

    @toy.command()
    def cmd(ctx: typer.Context, fps: float = 20.0, size: str = "720x480", config: bool = False) -> None:
        seen.update(CLIP.overrides({"fps": fps, "size": size}, ctx, from_file=config))

    assert CliRunner().invoke(toy, ["--fps", "10"]).exit_code == 0
    # no file: every option, defaults included; a WxH option sets its two fields
    assert seen == {"fps": 10.0, "width": 720, "height": 480}
    seen.clear()
    assert CliRunner().invoke(toy, ["--size", "64x48", "--config"]).exit_code == 0
    assert seen == {"width": 64, "height": 48}  # with a file: only what was typed
    # called from Python (no command line): everything applies
    assert CLIP.overrides({"fps": 5.0, "size": "8x8"}, from_file=True) == {"fps": 5.0, "width": 8, "height": 8}
    assert CLIP.default("size") == "720x480" and CLIP.default("fps") == 20.0


def test_a_literal_that_drifts_is_caught():
    toy = typer.Typer()

    @toy.command("good")
    @config_options(CLIP)
    def good(fps: float = Clip.fps, size: str = "720x480") -> None:
        """Defaults from the config."""

    @toy.command("bad")
    @config_options(CLIP)
    def bad(fps: float = 25.0, size: str = "640x480") -> None:
        """Literals that drifted."""

    @toy.command("gone")
    @config_options(ConfigOptions(Clip, {"rate": "fps"}))
    def gone(fps: float = 20.0) -> None:
        """A mapping that names a parameter the command lacks."""

    found = drifted_defaults(toy)
    assert len(found) == 3, found
    assert any(f.startswith("bad --fps: default 25.0, Clip.fps = 20.0") for f in found)
    assert any(f.startswith("bad --size: default '640x480'") for f in found)
    assert any(f.startswith("gone: no parameter 'rate'") for f in found)


def _clip_block(ctx: typer.Context, fps: Annotated[float, typer.Option(help="Clip rate (Hz).")] = Clip.fps,
                size: Annotated[str, typer.Option(help="WxH.")] = "720x480") -> Clip:
    return Clip(**CLIP.overrides({"fps": fps, "size": size}, ctx))


_clip_block.config_options = (CLIP,)  # type: ignore[attr-defined]


def test_expand_puts_a_shared_block_in_place_and_hands_the_built_config():
    toy = typer.Typer()
    seen = []

    @toy.command("one")
    @expand("clip", _clip_block)
    def one(ctx: typer.Context, name: str, clip: Clip = EXPANDED, last: int = 1) -> None:
        seen.append((name, clip, last))

    @toy.command("two")
    def two() -> None:
        """A second command, so that typer keeps command names."""

    r = CliRunner().invoke(toy, ["one", "a", "--fps", "5", "--size", "64x48", "--last", "3"])
    assert r.exit_code == 0, r.output
    assert seen == [("a", Clip(5.0, 64, 48), 3)]
    helptext = CliRunner().invoke(toy, ["one", "--help"], env={"COLUMNS": "200"}).output
    assert helptext.index("--fps") < helptext.index("--size") < helptext.index("--last")
    assert "--clip" not in helptext
    assert drifted_defaults(toy) == []  # the block's mapping travels with the command


def test_a_function_s_keyword_defaults_can_be_the_config():
    def run(clips: str, device: str = "auto", resize: str = "none") -> None:
        """A stage entry point without a config dataclass."""

    opts = ConfigOptions(run, {"device": "device", "resize": "resize"})
    assert (opts.default("device"), opts.default("resize")) == ("auto", "none")
    named = ConfigOptions("hoicap.evaluate.runner:evaluate_dirs", {"device": "device"})
    assert named.name == "evaluate_dirs" and named.default("device") == "auto"


def test_expand_needs_a_context_parameter():
    with pytest.raises(TypeError, match="typer.Context"):
        expand("clip", _clip_block)(lambda name, clip=None: None)


def test_scan_and_condition_share_the_condition_options():
    """One block, so the two commands cannot drift apart: same options, same defaults, same help."""
    from hoicap.cli.options import click_params

    params = click_params(app)
    scan, cond = ({k: (p.default, p.help) for k, p in params[c].items()} for c in ("scan", "condition"))
    block = ("clip_fps", "clip_frames", "stride", "size", "resize", "orientation", "min_confidence",
             "confidence_mode", "percentile", "max_points", "seed", "maps", "prompt", "labels", "config")
    assert all(scan[k] == cond[k] for k in block)
    assert scan["size"][0] == "720x480" and scan["min_confidence"][0] == 0.5 and scan["max_points"][0] == 50_000


def test_condition_config_file_keeps_values_not_typed(tmp_path):
    """Through the real CLI: a --config file's values stay unless the option is typed."""
    import json

    from hoicap.condition.cli import condition_options

    seen = {}
    toy = typer.Typer()

    @toy.command("cond")
    @expand("cfg", condition_options)
    def cond(ctx: typer.Context, cfg: object = EXPANDED) -> None:
        seen["cfg"] = cfg

    @toy.command("other")
    def other() -> None:
        """Keeps command names."""

    path = tmp_path / "c.json"
    path.write_text(json.dumps({"fps": 10.0, "width": 320, "height": 240, "seed": 7}))
    r = CliRunner().invoke(toy, ["cond", "--config", str(path), "--seed", "3"])
    assert r.exit_code == 0, r.output
    cfg = seen["cfg"]
    assert (cfg.fps, cfg.width, cfg.height, cfg.seed) == (10.0, 320, 240, 3)
    r = CliRunner().invoke(toy, ["cond", "--size", "big"])
    assert r.exit_code != 0 and "--size must be WIDTHxHEIGHT" in str(r.exception)
