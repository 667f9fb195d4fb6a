"""Inputs and bad input: videos and image folders become sessions; bad input is one clear error."""

from __future__ import annotations

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from hoicap import io as hio
from hoicap.errors import FormatError, InputError
from hoicap.formats.scan import Scan
from hoicap.reconstruct.cli import reconstruct_command
from hoicap.reconstruct.pipeline import run

from .helpers import write_session

K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])


def _texture(i: int, w: int = 64, h: int = 48) -> np.ndarray:
    rng = np.random.default_rng(i)
    return rng.integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_session_without_intrinsics(tmp_path):
    s = write_session(tmp_path / "s", [_texture(0), _texture(1)], K=None, depth=True)
    with pytest.raises(InputError, match="no intrinsics; pass --intrinsics"):
        run(s, tmp_path / "scan")


def test_black_frames(tmp_path):
    s = write_session(tmp_path / "s", [np.zeros((48, 64, 3), np.uint8)] * 3, K=K, depth=True)
    with pytest.raises(InputError, match="every frame of camera 'cam0' is black"):
        run(s, tmp_path / "scan")


def test_frames_of_different_sizes(tmp_path):
    folder = tmp_path / "imgs"
    hio.write_rgb(folder / "000000.png", _texture(0))
    hio.write_rgb(folder / "000001.png", _texture(1, 80, 60))
    with pytest.raises(FormatError, match="all frames of a camera must have one size"):
        run(folder, tmp_path / "scan", input_fps=10.0, intrinsics=K)


def test_image_folder_becomes_a_session_in_the_scan(tmp_path):
    folder = tmp_path / "imgs"
    for i in range(3):
        hio.write_rgb(folder / f"{i:06d}.png", _texture(i))
    with pytest.raises(InputError, match="has no depth stream"):
        run(folder, tmp_path / "scan", {"poses": {"source": "rig"}, "depth": {"source": "sensor"}},
            input_fps=10.0, intrinsics=K)
    assert (tmp_path / "scan" / "session" / "session.json").is_file()
    assert Scan.read(tmp_path / "scan").stages["depth"].status == "failed"


def test_other_scan_in_output_refused(tmp_path):
    a = write_session(tmp_path / "a", [_texture(0), _texture(1)], K=K, depth=True)
    b = write_session(tmp_path / "b", [_texture(0), _texture(1), _texture(2)], K=K, depth=True)
    run(a, tmp_path / "scan", {"poses": {"source": "rig"}})
    with pytest.raises(InputError, match=r"holds a scan of 2 frames \(000000\.\.000001\) where this run takes "
                       r"3 frames \(000000\.\.000002\) \(another --fps, --max-frames"):
        run(b, tmp_path / "scan", {"poses": {"source": "rig"}})


def test_cli_command(tmp_path):
    s = write_session(tmp_path / "s", [_texture(0), _texture(1)], K=K, depth=True)
    app = typer.Typer()
    app.command()(reconstruct_command)
    r = CliRunner().invoke(app, [str(s), "-o", str(tmp_path / "scan"), "--poses", "rig", "--min-confidence",
                                 "0.6", "--max-points", "500"])
    assert r.exit_code == 0, r.output
    scan = Scan.read(tmp_path / "scan")
    assert scan.stages["points"].config["min_confidence"] == 0.6
    assert len(scan.points(1)) == 500
    # the flat depth at 0.8 m comes back: every point's camera z is 0.8 m (1 mm PNG steps)
    assert np.allclose(scan.points(1).xyz[:, 2], 0.8, atol=1e-3)
    r = CliRunner().invoke(app, [str(s), "-o", str(tmp_path / "scan2"), "--depth", "lidar"])
    assert isinstance(r.exception, InputError) and "--depth must be one of" in str(r.exception)
