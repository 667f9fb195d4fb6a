"""Typed configs: nested from_dict, unknown keys rejected with the known ones, dotted replace."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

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
