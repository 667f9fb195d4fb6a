"""auto: what each input gets, and why, in the manifest; inputs nothing applies to are refused clearly."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.capture.record import record
from hoicap.capture.sources.files import FileSource
from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.reconstruct.pipeline import run

from .helpers import REAL, synthetic

SEVEN = REAL / "rgbd" / "7scenes"


def test_static_rgb_camera_without_depth_is_refused_with_alternatives(tmp_path, monkeypatch):
    from hoicap.reconstruct import backends

    real = backends.backends_status

    def no_mediapipe():
        return [dict(b, available=False, enable="pip install x") if b["name"] == "hand-lift" else b for b in real()]

    monkeypatch.setattr(backends, "backends_status", no_mediapipe)
    cap = synthetic(scene="pour", cameras=1, frames=3, width=160, height=120, seed=4)
    with pytest.raises(InputError, match="one static RGB camera without depth.*depth camera or a second"):
        run(cap, tmp_path / "scan")
    assert Scan.read(tmp_path / "scan").stages["poses"].inputs["source"] == "rig"


@pytest.mark.realdata
@pytest.mark.skipif(not SEVEN.is_dir(), reason="../shared/data/real/rgbd/7scenes is absent")
def test_a_scene_without_hands_reconstructs(tmp_path):
    """7-Scenes (no hands): auto takes the dataset's poses and the sensor depth; points land in one world."""
    record(FileSource(SEVEN), tmp_path / "session", max_frames=4, handle_signals=False)
    scan = Scan.read(run(tmp_path / "session", tmp_path / "scan"))
    assert scan.stages["poses"].inputs["source"] == "session"
    assert scan.stages["depth"].inputs["source"] == "sensor"
    assert "masks" not in scan.stages
    summary = scan.summary()
    assert summary["points_per_frame"]["min"] > 10_000 and summary["posed_frames"] == 4
    # consecutive frames see the same room: their clouds overlap within a few cm
    from scipy.spatial import cKDTree

    a, b = scan.points(0).xyz, scan.points(1).xyz
    d, _ = cKDTree(a).query(b[::20])
    assert np.median(d) < 0.02
