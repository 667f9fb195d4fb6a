"""``scan_item``: one input of a batch -> its summary and per-stage seconds, or its error as one line."""

from __future__ import annotations

import pytest

from hoicap.condition.config import ConditionConfig
from hoicap.formats.condition import ConditionClip
from hoicap.pipeline.options import ScanOptions
from hoicap.pipeline.scan import scan_item
from tests.condition.test_scan_cli import FIXTURES, PROMPTS

SMALL = ConditionConfig(frames=8, stride=4, width=96, height=64, maps=False)


@pytest.mark.slow
def test_a_good_item_gives_its_summary_and_the_seconds_of_every_stage(tmp_path):
    opts = ScanOptions(prompts=tuple(PROMPTS), objects="prompt", hands="prompt", report=False)
    res = scan_item(FIXTURES / "pour_rgbd_1cam", tmp_path / "scan", condition=SMALL, options=opts)
    assert res.ok and res.error == "", res.error
    assert [p.name for p in res.summary.clips] == ["clip_000.npz", "clip_001.npz"]
    assert res.summary.frames == 12 and res.summary.posed == 12
    assert list(res.seconds) == ["input", "masks", "reconstruct", "condition"]
    assert all(v >= 0 for v in res.seconds.values())
    assert ConditionClip.read(res.summary.clips[0]).points.shape == (8, 8192, 3)


def test_a_bad_item_is_its_error_in_one_line_not_an_exception(tmp_path):
    res = scan_item(tmp_path / "missing.mp4", tmp_path / "scan")
    assert not res.ok and res.summary is None
    assert "missing.mp4" in res.error and "\n" not in res.error
    assert res.seconds == {} and res.out == tmp_path / "scan"


def test_a_failed_stage_keeps_the_seconds_of_those_before(tmp_path):
    """The masks fail (no hand, no object prompted: empty masks): the input stage's time is still reported."""
    opts = ScanOptions(masks="none", report=False)
    res = scan_item(FIXTURES / "pour_rgbd_1cam", tmp_path / "scan", condition=SMALL, options=opts,
                    reconstruct={"frames.max_frames": 4})
    assert not res.ok and "masks are empty" in res.error and "\n" not in res.error
    assert "input" in res.seconds and "condition" not in res.seconds
