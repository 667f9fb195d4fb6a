"""The wheel holds every stage as ``hoicap.<stage>`` (the package-dir mapping of setup.py)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STAGES = ("capture", "reconstruct", "condition", "generate", "evaluate", "pipeline", "batch")  # mapped alike


@pytest.mark.slow
def test_wheel_maps_stage_folders_to_subpackages(tmp_path):
    src = tmp_path / "src"  # build from a copy: setuptools writes build/ into the source tree
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "fixtures", "tests", ".cache",
                                                             "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(src)], check=True, capture_output=True, timeout=300)
    wheel = next(tmp_path.glob("hoicap-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "hoicap/__init__.py" in names and "hoicap/formats/session.py" in names
    for stage in STAGES:
        assert f"hoicap/{stage}/__init__.py" in names, stage
        for sub in (ROOT / stage).rglob("__init__.py"):  # every subpackage travels too
            rel = sub.relative_to(ROOT).as_posix()
            assert f"hoicap/{rel}" in names, rel
    assert not any(n.startswith(("capture/", "tests/", "fixtures/")) for n in names)
    for name in ("report.html", "report.css", "report.js"):  # package data: the scan report's page templates
        assert f"hoicap/condition/report/templates/{name}" in names, name
