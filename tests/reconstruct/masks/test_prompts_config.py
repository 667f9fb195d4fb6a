"""Prompt parsing and checks, typed configs that reject unknown keys."""

from __future__ import annotations

import pytest

from hoicap.errors import InputError
from hoicap.reconstruct.masks import MaskConfig, parse_prompt


def test_parse_box_and_points() -> None:
    p = parse_prompt("mug:10,20,110,220@3")
    assert (p.name, p.frame, p.box) == ("mug", 3, (10.0, 20.0, 110.0, 220.0))
    assert p.region() == (10, 20, 110, 220)
    q = parse_prompt("left_hand:5,6;7,8")
    assert q.frame == 0 and q.points == ((5.0, 6.0), (7.0, 8.0)) and q.is_hand
    assert q.region() == (5, 6, 8, 9)


@pytest.mark.parametrize("text", ["mug", "mug:1,2,3@x", "mug:1,2,3", "m ug:1,2,3,4", "mug:a,b,c,d"])
def test_bad_prompt_syntax(text: str) -> None:
    with pytest.raises(InputError, match="name:x0,y0,x1,y1@F"):
        parse_prompt(text)


def test_prompt_outside_frame_and_past_end() -> None:
    with pytest.raises(InputError, match="outside the 320x240 frame"):
        parse_prompt("mug:10,10,400,100@0").check(320, 240, 10)
    with pytest.raises(InputError, match="clip has 10 frames"):
        parse_prompt("mug:10,10,40,100@10").check(320, 240, 10)
    with pytest.raises(InputError, match="empty"):
        parse_prompt("mug:10,10,10,100@0").check(320, 240, 10)
    parse_prompt("mug:0,0,320,240@9").check(320, 240, 10)


def test_config_rejects_unknown_keys() -> None:
    with pytest.raises(InputError, match="unknown option hands.detectr; known: hands.detector"):
        MaskConfig.from_dict({"hands": {"detectr": "off"}})
    with pytest.raises(InputError, match="unknown option bakend"):
        MaskConfig.from_dict({"bakend": "sam2"})
    with pytest.raises(InputError, match="hands.detector must be"):
        MaskConfig.from_dict({"hands": {"detector": "yolo"}})
    cfg = MaskConfig.from_dict({"work_size": 320, "objects": {"mode": "prompt"}})
    assert cfg.work_size == 320 and cfg.objects.mode == "prompt" and cfg.hands.detector == "mediapipe"


def test_backend_by_name() -> None:
    from hoicap.reconstruct.masks.backends import get_backend

    assert {get_backend(n).name for n in ("classical", "sam2", "import")} == {"classical", "sam2", "import"}
    with pytest.raises(InputError, match="unknown mask backend 'foo'"):
        get_backend("foo")
    with pytest.raises(InputError, match="unknown option"):
        get_backend("import")(MaskConfig.from_dict({"backend": "import", "options": {"pth": "x"}}))
