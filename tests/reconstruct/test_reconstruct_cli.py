"""``hoicap reconstruct`` through the CLI (a real subprocess) on a tiny synthetic rig: masked MVS, progress
lines with a time estimate, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.reconstruct.config import SweepConfig
from hoicap.reconstruct.depth.sweep import mvs_region

from .helpers import synthetic

SMALL = {"depth": {"sweep": {"planes": 32, "pm_iterations": 1}}}


def hoicap_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hoicap.cli.main", *args], capture_output=True, text=True,
                          timeout=600)


@pytest.mark.slow
def test_reconstruct_rig_mvs_in_the_masks_with_progress(tmp_path):
    rig = synthetic(scene="pour", cameras=4, frames=2, width=160, height=120, seed=5)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(SMALL))
    proc = hoicap_cli("reconstruct", str(rig), "-o", str(tmp_path / "scan"), "--masks", "gt", "--config", str(cfg))
    assert proc.returncode == 0, proc.stderr
    # no terminal: a progress line per frame with the seconds each and the time left (the log goes to stdout)
    log = proc.stdout + proc.stderr
    assert "depth (rig-mvs): 1/2" in log and "left" in log, log
    assert "points: 2/2" in log
    scan = Scan.read(tmp_path / "scan")
    assert scan.stages["depth"].config["sweep"]["region"] == "masks"
    assert scan.stages["depth"].info["mvs_method"] == "fast"  # what 'auto' (the default) picks for rig-mvs
    s = Session.read(rig)
    gt, lab = s.gt.depth("cam0", 0), s.gt.masks("cam0", 0)
    d, c = scan.depth(0)
    region = mvs_region(lab, SweepConfig())
    ok = region & (c >= 0.5) & np.isfinite(gt)
    assert ok.sum() >= 20  # 160x120 with 32 planes and one PatchMatch round: few, but right
    assert np.median(np.abs(d[ok] - gt[ok]) / gt[ok]) < 0.01
    assert sum(int((scan.points(k).labels > 0).sum()) for k in range(len(scan))) > 0


def test_reconstruct_rejects_an_unknown_region_in_one_line(tmp_path):
    rig = synthetic(scene="pour", cameras=4, frames=2, width=160, height=120, seed=5)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"depth": {"sweep": {"region": "hands"}}}))
    proc = hoicap_cli("reconstruct", str(rig), "-o", str(tmp_path / "scan"), "--config", str(cfg))
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "sweep.region must be one of masks, all" in lines[0], proc.stderr
