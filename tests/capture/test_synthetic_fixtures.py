"""The committed fixtures read back as valid sessions with ground truth, as fixtures/README.md describes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hoicap

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"


@pytest.mark.parametrize(("name", "cameras", "frames", "size"), [
    ("demo", 1, 49, (256, 192)), ("pour_rgbd_1cam", 1, 12, (160, 120)), ("lift_rig2", 2, 8, (160, 120))])
def test_fixture_sessions_load_with_ground_truth(name, cameras, frames, size):
    s = hoicap.load(FIXTURES / name)
    assert len(s.cameras) == cameras and s.doc.has_gt and s.doc.source["kind"] == "synthetic"
    for cam in s.cameras:
        assert (cam.width, cam.height) == size and cam.has_depth and s.num_frames(cam.name) == frames
    gt = s.gt
    assert gt.num_frames == frames
    d = s.depth(s.camera_names[-1], frames - 1)
    assert np.isfinite(d).mean() > 0.5
    xyz, labels = gt.points(frames - 1)
    assert len(xyz) == len(labels) > 0


def test_fixtures_stay_small():
    total = sum(p.stat().st_size for p in FIXTURES.rglob("*") if p.is_file())
    assert total < 8 * 2**20
