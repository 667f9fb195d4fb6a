"""Bad fields and bad frame files that used to pass silently: each is one error line naming the file and the field
(through ``hoicap inspect`` and ``hoicap capture file``), or a warning recorded in the session."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hoicap import io as hio
from hoicap.errors import FormatError, InputError

from .factories import make_session

ROOT = Path(__file__).resolve().parents[2]


def run(*args, check_rc=None):
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", *map(str, args)], capture_output=True,
                          text=True, timeout=120)
    if check_rc is not None:
        assert proc.returncode == check_rc, proc.stdout + proc.stderr
    return proc


def _edit_session_json(root: Path, edit) -> None:
    doc = json.loads((root / "session.json").read_text())
    edit(doc["cameras"][0])
    (root / "session.json").write_text(json.dumps(doc))  # json.dumps writes NaN / Infinity literals


def _one_error_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hoicap: error: "), proc.stderr
    return lines[0]


@pytest.mark.parametrize(("field", "value", "words"), [
    ("K", [[float("nan"), 0, 16], [0, 40, 12], [0, 0, 1]], "NaN or infinite"),
    ("K", [[40, 0, float("inf")], [0, 40, 12], [0, 0, 1]], "NaN or infinite"),
    ("K", [[40, 0, 1600], [0, 40, 12], [0, 0, 1]], "principal point (1600, 12) lies far outside the 32x24"),
    ("cam_from_rig", [[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "NaN or infinite"),
])
def test_inspect_refuses_non_finite_calibration_and_far_principal_point(tmp_path, field, value, words):
    root = make_session(tmp_path / "s")
    _edit_session_json(root, lambda cam: cam.__setitem__(field, value))
    line = _one_error_line(run("inspect", root, check_rc=1))
    assert str(root / "session.json") in line and "cameras.0" in line and words in line


@pytest.mark.parametrize("scale", [0, -1000, float("nan")])
def test_depth_scale_zero_negative_or_nan_is_refused(tmp_path, scale):
    root = make_session(tmp_path / "s")
    _edit_session_json(root, lambda cam: cam["streams"]["depth"].__setitem__("scale", scale))
    line = _one_error_line(run("inspect", root, check_rc=1))
    assert "cameras.0.streams.depth.scale" in line and "depth scale must be" in line and "> 0" in line


def _replace_depth(root: Path, image: np.ndarray) -> Path:
    path = root / "cam0" / "depth" / "000001.png"
    hio.write_gray(path, image)
    return path


@pytest.mark.parametrize(("image", "words"), [
    (np.full((24, 32), 70, np.uint8), "8-bit"),  # an 8-bit PNG would read as 70 mm
    (np.full((12, 16), 700, np.uint16), "16x12 but the camera is 32x24"),
])
def test_depth_of_8_bits_or_another_size_is_refused(tmp_path, image, words):
    from hoicap.formats.session import Session

    root = make_session(tmp_path / "s")
    path = _replace_depth(root, image)
    s = Session.read(root)
    assert np.allclose(s.depth(None, 0), 0.7)
    with pytest.raises(FormatError, match=words) as e:
        s.depth(None, 1)
    assert str(path) in str(e.value) and "streams.depth" in str(e.value)
    line = _one_error_line(run("inspect", root, check_rc=1))  # inspect runs session check's frame checks
    assert "depth file 000001.png" in line and "session repair" in line


def _jpeg_session(root: Path) -> Path:
    from hoicap.formats.session import SessionWriter

    cam = SessionWriter.camera("cam0", 64, 48, np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]),
                               rgb_encoding="jpeg")
    rng = np.random.default_rng(0)
    with SessionWriter(root, [cam], source={"kind": "test"}, rgb_format="jpg") as w:
        for i in range(3):
            w.add_frame("cam0", i * 50_000_000, rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return root


def test_truncated_jpeg_frame_is_an_error_not_garbage_rows(tmp_path):
    from hoicap.formats.session import Session

    root = _jpeg_session(tmp_path / "s")
    frame = root / "cam0" / "rgb" / "000001.jpg"
    assert hio.read_rgb(frame).shape == (48, 64, 3)
    data = frame.read_bytes()
    frame.write_bytes(data[:len(data) * 2 // 3])
    with pytest.raises(FormatError, match="JPEG is truncated") as e:
        Session.read(root).rgb(None, 1)
    assert str(frame) in str(e.value)
    line = _one_error_line(run("inspect", root, check_rc=1))
    assert "rgb file 000001.jpg" in line
    assert run("session", "check", root, check_rc=1).returncode == 1


def test_progressive_and_exif_jpegs_still_read(tmp_path):
    from PIL import Image

    rgb = np.random.default_rng(1).integers(0, 255, (40, 56, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "p.jpg", progressive=True, quality=95)
    thumb = Image.fromarray(rgb[:8, :8])
    exif = Image.Exif()
    exif[0x010E] = "thumbnail follows"
    Image.fromarray(rgb).save(tmp_path / "e.jpg", exif=exif, quality=95)
    thumb.save(tmp_path / "t.jpg")
    for name in ("p.jpg", "e.jpg", "t.jpg"):
        assert hio.read_rgb(tmp_path / name).shape[2] == 3


@pytest.mark.parametrize("what", ["deleted", "truncated"])
def test_inspect_runs_the_session_check_on_frames(tmp_path, what):
    root = make_session(tmp_path / "s")
    frame = root / "cam0" / "rgb" / "000002.png"
    if what == "deleted":
        frame.unlink()
    else:
        frame.write_bytes(frame.read_bytes()[:60])
    assert run("session", "check", root).returncode == 1
    line = _one_error_line(run("inspect", root, check_rc=1))
    assert "rgb file 000002.png is missing" in line and f"hoicap session check {root}" in line


def test_capture_file_refuses_a_zero_depth_scale_and_8_bit_depth(tmp_path):
    tum = tmp_path / "tum"
    (tum / "rgb").mkdir(parents=True)
    (tum / "depth").mkdir()
    rgb_rows, depth_rows = [], []
    for i in range(3):
        t = 1305031102.0 + i / 30
        hio.write_rgb(tum / "rgb" / f"{t:.6f}.png", np.full((24, 32, 3), 40 * i, np.uint8))
        hio.write_gray(tum / "depth" / f"{t:.6f}.png", np.full((24, 32), 120, np.uint8))  # 8-bit: no depth map
        rgb_rows.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_rows.append(f"{t:.6f} depth/{t:.6f}.png")
    (tum / "rgb.txt").write_text("\n".join(rgb_rows) + "\n")
    (tum / "depth.txt").write_text("\n".join(depth_rows) + "\n")
    k = ("--intrinsics", "30,30,16,12")
    line = _one_error_line(run("capture", "file", tum, *k, "-o", tmp_path / "a", "--depth-scale", "0", check_rc=1))
    assert "--depth-scale 0" in line and "> 0" in line
    assert not (tmp_path / "a").exists()
    line = _one_error_line(run("capture", "file", tum, *k, "-o", tmp_path / "b", check_rc=1))
    assert "depth PNG is 8-bit" in line and "depth/1305031102.000000.png" in line


def test_truncated_mp4_is_recorded_with_a_warning_in_the_session(tmp_path):
    import av

    from hoicap.video import write_video

    frames = np.stack([np.full((48, 64, 3), 4 * t, np.uint8) for t in range(40)])
    write_video(tmp_path / "v.mp4", frames, 20)
    fast = tmp_path / "fast.mp4"  # moov atom first (as cameras and web uploads write), so a cut file still opens
    with av.open(str(tmp_path / "v.mp4")) as src, av.open(str(fast), "w", options={"movflags": "faststart"}) as dst:
        out = dst.add_stream_from_template(src.streams.video[0])
        for packet in src.demux(src.streams.video[0]):
            if packet.dts is not None:
                packet.stream = out
                dst.mux(packet)
    with av.open(str(fast)) as c:  # cut at a packet boundary: what a copy or download stopped early leaves
        cut = [pk.pos for pk in c.demux(c.streams.video[0]) if pk.pos is not None][25]
    fast.write_bytes(fast.read_bytes()[:cut])
    proc = run("capture", "file", fast, "-o", tmp_path / "s", check_rc=0)
    doc = json.loads((tmp_path / "s" / "session.json").read_text())
    warnings = doc["source"]["warnings"]
    assert len(warnings) == 1 and "declares 40 frames but only" in warnings[0] and "truncated" in warnings[0]
    assert "truncated" in proc.stdout + proc.stderr
    full = run("capture", "file", tmp_path / "v.mp4", "-o", tmp_path / "full", check_rc=0)
    assert "warnings" not in json.loads((tmp_path / "full" / "session.json").read_text())["source"], full.stderr
    from hoicap.reconstruct.inputs import open_input

    _, rec = open_input(fast, tmp_path / "scan")  # a scan keeps the recording's warning in its input record
    assert rec["warnings"] == warnings
    assert "warnings" not in open_input(tmp_path / "v.mp4", tmp_path / "scan2")[1]


def test_every_torch_load_refuses_pickled_code():
    """Every ``torch.load`` in the project passes ``weights_only=True`` (a weight file may come from anywhere)."""
    calls = []
    for path in ROOT.rglob("*.py"):
        if any(part in (".venv", "tests", "build") or part.startswith(".") for part in path.relative_to(ROOT).parts):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "load"
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "torch"):
                ok = any(k.arg == "weights_only" and isinstance(k.value, ast.Constant) and k.value.value is True
                         for k in node.keywords)
                calls.append((f"{path.relative_to(ROOT)}:{node.lineno}", ok))
    assert len(calls) >= 3, calls  # the LPIPS weights, the optimiser state, VGGT's state dict
    assert [c for c, ok in calls if not ok] == []


def test_input_error_for_depth_scale_in_the_api():
    from hoicap.capture.sources.files import FileSource

    with pytest.raises(InputError, match="depth-scale -5"):
        FileSource(ROOT, depth_scale=-5)


def test_capture_file_refuses_bad_intrinsics_in_one_line(tmp_path):
    from hoicap.video import write_video

    write_video(tmp_path / "v.mp4", np.zeros((3, 48, 64, 3), np.uint8), 20)
    line = _one_error_line(run("capture", "file", tmp_path / "v.mp4", "--intrinsics", "50,50,900,900",
                               "-o", tmp_path / "a", check_rc=1))
    assert "camera 'cam0' (64x48)" in line and "principal point (900, 900)" in line
    (tmp_path / "k.json").write_text('{"K": [[NaN, 0, 32], [0, 50, 24], [0, 0, 1]]}')
    line = _one_error_line(run("capture", "file", tmp_path / "v.mp4", "--intrinsics", tmp_path / "k.json",
                               "-o", tmp_path / "b", check_rc=1))
    assert "k.json: field 'K'" in line and "NaN or infinite" in line
