"""The CLI spine: help, env, inspect, and the one-line error contract (run as a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from .factories import make_clip, make_scan, make_session


def run(*args, check_rc=None):
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", *args], capture_output=True, text=True,
                          timeout=120)
    if check_rc is not None:
        assert proc.returncode == check_rc, proc.stdout + proc.stderr
    return proc


def test_help_lists_commands():
    out = run("--help", check_rc=0).stdout
    assert "inspect" in out and "env" in out


def test_version():
    from hoicap import __version__

    assert run("--version", check_rc=0).stdout.strip() == f"hoicap {__version__}"


def test_env_json_reports_packages_and_backends():
    rep = json.loads(run("env", "--json", check_rc=0).stdout)
    for name in ("torch", "pycolmap", "open3d", "opencv-contrib-python-headless", "kornia", "depthai"):
        assert rep["packages"][name]["version"], name
        assert rep["packages"][name]["imports"], (name, rep["packages"][name])
    assert isinstance(rep["devices"]["torch_cuda"], bool)
    names = [b["name"] for b in rep["backends"]]
    assert any("MediaPipe" in n for n in names) and any("SAM2" in n for n in names)
    assert any("generator" in n for n in names) and any("CogVideoX" in n for n in names)
    for b in rep["backends"]:
        assert b["available"] or b["enable"], f"{b['name']} is missing but says nothing about how to enable it"


@pytest.mark.parametrize("maker", ["session", "scan", "condition"])
def test_inspect_valid(tmp_path, maker):
    if maker == "session":
        path = make_session(tmp_path / "s")
    elif maker == "scan":
        make_scan(tmp_path / "scan")
        path = tmp_path / "scan"
    else:
        path = make_clip().write(tmp_path / "clip.npz")
    rep = json.loads(run("inspect", str(path), "--json", check_rc=0).stdout)
    assert rep["valid"] is True and rep["kind"] == maker
    human = run("inspect", str(path), check_rc=0).stdout
    assert f"kind: {maker}" in human


def test_inspect_invalid_exits_nonzero_with_one_line(tmp_path):
    path = make_clip().write(tmp_path / "clip.npz")
    path.write_bytes(path.read_bytes()[:500])
    proc = run("inspect", str(path), check_rc=1)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hoicap: error: ") and "truncated" in lines[0]
    assert proc.stdout == ""


def test_verbose_adds_traceback(tmp_path):
    proc = run("--verbose", "inspect", str(tmp_path / "nothing"), check_rc=1)
    assert "Traceback" in proc.stderr and proc.stderr.strip().splitlines()[-1].startswith("hoicap: error: path not")


def test_usage_error_exit_code():
    proc = run("inspect", check_rc=2)
    assert "Missing argument" in proc.stderr


def test_disk_full_is_one_line_that_says_what_to_do():
    import errno

    from hoicap.errors import one_line

    msg = one_line(OSError(errno.ENOSPC, "No space left on device", "/data/scan/points/000012.npz"))
    assert "disk is full writing /data/scan/points/000012.npz" in msg and "rerun" in msg
    assert "\n" not in msg
    assert one_line(OSError(errno.EACCES, "Permission denied")).startswith("PermissionError")
