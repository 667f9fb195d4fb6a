"""Typed configurations: unknown keys and bad values are one clear error."""

from __future__ import annotations

import pytest

from hoicap.errors import InputError
from hoicap.reconstruct.config import ReconstructConfig, as_dict, from_dict, replace


def test_round_trip_and_defaults():
    cfg = ReconstructConfig()
    assert from_dict(ReconstructConfig, as_dict(cfg)) == cfg
    assert cfg.points.min_confidence == 0.5 and cfg.points.max_points == 50_000


def test_unknown_key_rejected_with_known_ones():
    with pytest.raises(InputError, match=r"unknown option depth.sweep.plane; known: .*depth.sweep.planes"):
        from_dict(ReconstructConfig, {"depth": {"sweep": {"plane": 4}}})
    with pytest.raises(InputError, match="unknown option pose; known: frames, poses"):
        from_dict(ReconstructConfig, {"pose": {}})


@pytest.mark.parametrize("change", [{"depth.source": "lidar"}, {"poses.source": "gps"},
                                    {"depth.sweep.window": 4}, {"points.min_confidence": 1.5},
                                    {"frames.fps": -1.0}])
def test_bad_values(change):
    with pytest.raises(InputError):
        replace(ReconstructConfig(), **change)


def test_nested_replace():
    cfg = replace(ReconstructConfig(), **{"depth.sweep.planes": 32, "masks": "gt"})
    assert cfg.depth.sweep.planes == 32 and cfg.masks == "gt" and cfg.depth.sweep.window == 7
    with pytest.raises(InputError, match="unknown option"):
        replace(cfg, **{"dpeth.source": "sensor"})
