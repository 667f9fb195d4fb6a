"""Paths read from a session, scan, clip or mask folder stay inside its folder; sizes are checked from headers
before anything is decoded (issue 24)."""

from __future__ import annotations

import io
import json
import struct
import subprocess
import sys
import tracemalloc
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap import io as hio
from hoicap.capture import session_ops
from hoicap.errors import FormatError
from hoicap.formats.condition import ConditionClip
from hoicap.formats.session import Session

from .factories import make_clip, make_scan, make_session


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hoicap.cli.main", *args], capture_output=True, text=True,
                          timeout=120)


def _outside(tmp_path: Path) -> Path:
    """A folder beside the input with a file the readers must never touch."""
    out = tmp_path / "outside"
    out.mkdir()
    (out / "secret.png").write_bytes(b"not yours")
    hio.write_rgb(out / "real.png", np.zeros((24, 32, 3), np.uint8))
    return out


def _edit_session(root: Path, edit) -> None:
    doc = json.loads((root / "session.json").read_text())
    edit(doc)
    (root / "session.json").write_text(json.dumps(doc))


# -- the helper ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("rel", ["..", "../x", "a/../..", "/etc/passwd", ".", "a\x00b", ""])
def test_inside_refuses_paths_that_leave_the_folder(tmp_path, rel):
    for resolve in (True, False):
        with pytest.raises(FormatError, match=r"f.json: field 'streams.rgb'"):
            hio.inside(tmp_path, rel, "streams.rgb", tmp_path / "f.json", resolve=resolve)


def test_inside_follows_symlinks(tmp_path):
    out = _outside(tmp_path)
    root = tmp_path / "s"
    (root / "sub").mkdir(parents=True)
    (root / "link").symlink_to(out)
    (root / "ok").symlink_to(root / "sub")
    assert hio.inside(root, "sub/../sub/x.png", "f") == root / "sub/../sub/x.png"
    assert hio.inside(root, "ok/x.png", "f") == root / "ok/x.png"
    with pytest.raises(FormatError, match="not inside"):
        hio.inside(root, "link/secret.png", "f")
    hio.inside(root, "link/secret.png", "f", resolve=False)  # the text alone stays inside


# -- sessions -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", ["..", "../../x", "../outside"])
def test_repair_moves_nothing_from_outside_the_session(tmp_path, path):
    out = _outside(tmp_path)
    root = make_session(tmp_path / "s", frames=2)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.png").write_bytes(b"x")

    def edit(doc):
        doc["status"] = "recording"
        doc["cameras"][0]["streams"]["confidence"]["path"] = path

    _edit_session(root, edit)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(FormatError, match=r"session.json: field 'cam0.streams.confidence.path': .*not inside"):
        session_ops.repair(root)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert (out / "secret.png").read_bytes() == b"not yours"
    proc = cli("session", "repair", str(root))
    assert proc.returncode != 0 and "cam0.streams.confidence.path" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_repair_drops_rows_naming_files_outside(tmp_path):
    out = _outside(tmp_path)
    root = make_session(tmp_path / "s", frames=3, depth=False)
    index = root / "cam0" / "frames.csv"
    rows = index.read_text().splitlines()
    rows[2] = rows[2].replace("000001.png", "../../../outside/real.png")  # decodes, but is not the session's
    index.write_text("\n".join(rows) + "\n")
    _edit_session(root, lambda doc: doc.update(status="recording"))
    rep = session_ops.check(root)
    assert any("line 3" in p and "not inside" in p for p in rep.problems)
    session_ops.repair(root)
    s = Session.read(root)
    assert s.num_frames() == 2 and s.frames().rgb == ["000000.png", "000002.png"]
    assert (out / "real.png").is_file() and not (root / ".orphans" / "outside").exists()


@pytest.mark.parametrize("entry", ["../../../outside/real.png", "/etc/hostname"])
def test_frame_index_entries_outside_the_stream_folder_are_refused(tmp_path, entry):
    _outside(tmp_path)
    root = make_session(tmp_path / "s", frames=2, depth=False)
    index = root / "cam0" / "frames.csv"
    index.write_text(index.read_text().replace("000001.png", entry))
    with pytest.raises(FormatError, match=r"frames.csv: field 'rgb': path .* (not inside|absolute)"):
        Session.read(root)


def test_a_frame_file_linking_out_is_refused_when_read(tmp_path):
    out = _outside(tmp_path)
    root = make_session(tmp_path / "s", frames=2, depth=False)
    frame = root / "cam0" / "rgb" / "000001.png"
    frame.unlink()
    frame.symlink_to(out / "real.png")
    s = Session.read(root)
    s.rgb("cam0", 0)
    with pytest.raises(FormatError, match="field 'rgb': path '000001.png' leads to .*real.png, not inside"):
        s.rgb("cam0", 1)


@pytest.mark.parametrize("path", ["/etc", "../outside", "cam0/../../outside"])
def test_stream_paths_outside_the_session_are_refused(tmp_path, path):
    _outside(tmp_path)
    root = make_session(tmp_path / "s", frames=2)
    _edit_session(root, lambda doc: doc["cameras"][0]["streams"]["depth"].update(path=path))
    with pytest.raises(FormatError, match="field 'cam0.streams.depth.path'"):
        Session.read(root)
    proc = cli("inspect", str(root))
    assert proc.returncode == 1 and "cam0.streams.depth.path" in proc.stderr + proc.stdout


# -- clips and the DaS export ---------------------------------------------------------------------------
def _scan_with_clip(tmp_path: Path, reference: str) -> Path:
    w = make_scan(tmp_path / "scan")
    clip = make_clip()
    clip.reference_name = reference
    clip.write(w.root / "conditions" / "clip_000.npz")
    hio.atomic_write_json(w.root / "conditions" / "index.json", {
        "format": "hoicap.condition-index", "schema_version": 1, "params": {},
        "clips": [{"name": "clip_000", "file": "clip_000.npz", "scan_frames": [0, 1], "flags": {}}]})
    return w.root


@pytest.mark.parametrize("reference", ["ABS", "../../outside/secret.png", "link.png"])
def test_das_export_copies_nothing_from_outside_the_clip_folder(tmp_path, reference):
    out = _outside(tmp_path)
    scan = _scan_with_clip(tmp_path, str(out / "secret.png") if reference == "ABS" else reference)
    (scan / "conditions" / "link.png").symlink_to(out / "secret.png")
    with pytest.raises(FormatError, match="field 'meta.reference'"):
        ConditionClip.read(scan / "conditions" / "clip_000.npz")
    proc = cli("export", str(scan), "--to", "das", "-o", str(tmp_path / "das"))
    assert proc.returncode != 0 and "meta.reference" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "das").exists()
    assert not [p for p in tmp_path.rglob("*.png") if p.parent != out and not p.is_symlink()
                and p.read_bytes() == b"not yours"]


def test_das_export_copies_the_reference_inside_the_clip_folder(tmp_path):
    scan = _scan_with_clip(tmp_path, "clip_000.png")
    hio.write_rgb(scan / "conditions" / "clip_000.png", np.full((24, 32, 3), 7, np.uint8))
    proc = cli("export", str(scan), "--to", "das", "-o", str(tmp_path / "das"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "das" / "clip_000.png").read_bytes() == (scan / "conditions" / "clip_000.png").read_bytes()


@pytest.mark.parametrize("field,value", [("file", "../../x.npz"), ("file", "/tmp/x.npz"), ("name", "../../x"),
                                         ("name", "a/b")])
def test_condition_index_entries_stay_in_the_conditions_folder(tmp_path, field, value):
    from hoicap.condition.export import read_condition_index

    scan = _scan_with_clip(tmp_path, "clip_000.png")
    doc = json.loads((scan / "conditions" / "index.json").read_text())
    doc["clips"][0][field] = value
    (scan / "conditions" / "index.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=f"field 'clips.0.{field}'"):
        read_condition_index(scan)


# -- mask folders ----------------------------------------------------------------------------------------
def _mask_folder(tmp_path: Path) -> Path:
    from hoicap.reconstruct.masks.result import MaskTrack, empty_landmarks

    maps = np.zeros((2, 24, 32), np.uint8)
    return MaskTrack(maps, {1: "left_hand"}, ["000000", "000001"], *empty_landmarks(2),
                     quality=[{1: {"area": 0, "iou_prev": 1.0, "flags": []}}] * 2).save(tmp_path / "m")


@pytest.mark.parametrize("name", ["../../outside/real", "/tmp/x", 7])
def test_mask_track_frame_names_stay_in_the_folder(tmp_path, name):
    from hoicap.reconstruct.masks.result import MaskTrack

    _outside(tmp_path)
    root = _mask_folder(tmp_path)
    doc = json.loads((root / "quality.json").read_text())
    doc["frame_names"][1] = name
    (root / "quality.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="field 'frame_names.1'"):
        MaskTrack.load(root)


@pytest.mark.parametrize("field,value", [("quality", [{"1": 5}, {}]), ("quality", [{"x": {}}]), ("image_size", [0, 24]),
                                         ("image_size", 7), ("info", "x"), ("label_names", {"1": 2})])
def test_mask_track_malformed_quality_json_is_one_error(tmp_path, field, value):
    """Found by the fuzzer: each was a raw TypeError / AttributeError / ValueError."""
    from hoicap.reconstruct.masks.result import MaskTrack

    root = _mask_folder(tmp_path)
    doc = json.loads((root / "quality.json").read_text())
    doc[field] = value
    (root / "quality.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=f"field '{field}'"):
        MaskTrack.load(root).summary()


def test_labels_json_of_a_mask_folder_is_checked(tmp_path):
    from hoicap.reconstruct.labels import FolderLabels

    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "labels.json").write_text('{"x": "mug"}')
    with pytest.raises(FormatError, match="labels.json: field 'labels': label 'x' is not an integer"):
        FolderLabels(tmp_path / "m", ["000000"], (32, 24))


# -- sizes from headers ------------------------------------------------------------------------------------
def _declare(npz: Path, shapes: dict[str, tuple[int, ...]], sizes: bool = True) -> None:
    """Rewrite members of ``npz`` with .npy headers declaring ``shapes`` over their old bytes; with ``sizes`` the
    zip's sizes are made to agree (a small file declaring huge arrays, as a zip bomb would)."""
    with zipfile.ZipFile(npz) as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    declared = {}
    for member, shape in shapes.items():
        raw = members[f"{member}.npy"]
        f = io.BytesIO(raw)
        version = np.lib.format.read_magic(f)
        _, fortran, dtype = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                             else np.lib.format.read_array_header_2_0)(f)
        body = raw[f.tell():]
        header = io.BytesIO()
        d = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": fortran, "shape": shape}
        (np.lib.format.write_array_header_1_0 if version == (1, 0) else np.lib.format.write_array_header_2_0)(header, d)
        members[f"{member}.npy"] = header.getvalue() + body
        declared[f"{member}.npy".encode()] = len(header.getvalue()) + int(np.prod(shape)) * dtype.itemsize
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    blob = bytearray(buf.getvalue())
    for sig, at, name_at in ((b"PK\x01\x02", 24, 46), (b"PK\x03\x04", 22, 30)):
        pos = blob.find(sig)
        while pos >= 0:
            for name, size in declared.items():
                if sizes and blob[pos + name_at:pos + name_at + len(name)] == name:
                    blob[pos + at:pos + at + 4] = struct.pack("<I", size)
            pos = blob.find(sig, pos + 4)
    npz.write_bytes(bytes(blob))


@pytest.mark.parametrize("shape,match", [
    ((40, 8192, 3000), "field 'points': declares 3750 MiB of arrays, more than"),
    ((2, 8192, 300), r"field 'points': expected shape \[T, 8192, 3\], got \(2, 8192, 300\)")])
def test_a_clip_declaring_a_huge_points_array_is_refused_before_it_is_decompressed(tmp_path, shape, match):
    path = make_clip().write(tmp_path / "clip.npz")
    _declare(path, {"points": shape})  # up to 3.9 GB declared in a file of a few hundred kB
    tracemalloc.start()
    with pytest.raises(FormatError, match=match):
        ConditionClip.read(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 5 * 2**20, peak
    proc = cli("inspect", str(path))
    assert proc.returncode == 1 and "field 'points'" in proc.stderr + proc.stdout


def test_consistent_declared_shapes_over_the_limit_are_refused(tmp_path):
    path = make_clip().write(tmp_path / "clip.npz")
    T = 9000  # 1.2 GB of consistent arrays: a clip of 7.5 minutes at 20 fps
    _declare(path, {"points": (T, 8192, 3), "labels": (T, 8192), "colors": (T, 8192, 3), "n_real": (T,),
                    "cam_from_world": (T, 4, 4), "timestamps_ns": (T,)})
    with pytest.raises(FormatError, match="MiB of arrays, more than the 1024 MiB a hoicap .npz may hold"):
        ConditionClip.read(path)


def test_an_npy_header_disagreeing_with_its_zip_member_is_refused(tmp_path):
    w = make_scan(tmp_path / "scan")
    path = w.root / "points" / "000001.npz"
    _declare(path, {"xyz": (10**6, 3)}, sizes=False)
    tracemalloc.start()
    with pytest.raises(FormatError, match=r"field 'xyz': declares shape \(1000000, 3\) float32 \(12000000 bytes\) "
                       "but holds 1200 bytes"):
        hoicap.load(w.root).points(1)
    assert tracemalloc.get_traced_memory()[1] < 5 * 2**20
    tracemalloc.stop()


def _png_declaring(path: Path, width: int, height: int) -> None:
    data = path.read_bytes()
    ihdr = b"IHDR" + struct.pack(">II", width, height) + data[24:29]
    path.write_bytes(data[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr) & 0xFFFFFFFF) + data[33:])


@pytest.mark.parametrize("size", [(32000, 32000), (8193, 8192), (100_000, 1000)])
def test_an_image_declaring_too_many_pixels_is_refused_from_its_header(tmp_path, size):
    from hoicap.evaluate.pairing import discover_clips

    root = make_session(tmp_path / "s", frames=2)
    png = root / "cam0" / "rgb" / "000001.png"
    _png_declaring(png, *size)
    s = Session.read(root)
    with pytest.raises(FormatError, match="000001.png: declares .*more than the 67108864 pixels"):
        s.rgb("cam0", 1)
    with pytest.raises(FormatError, match="000001.png: declares"):  # evaluate's reader (PIL) likewise
        discover_clips(root / "cam0").popitem()[1].read()


def test_the_largest_allowed_image_reads(tmp_path):
    path = tmp_path / "big.png"
    hio.write_gray(path, np.zeros((8192, 8192), np.uint8))
    assert hio.image_size(path) == (8192, 8192)
    assert hio.read_gray(path).shape == (8192, 8192)


def test_json_files_over_the_limit_are_refused_unread(tmp_path, monkeypatch):
    root = make_session(tmp_path / "s", frames=1)
    monkeypatch.setattr(hio, "MAX_JSON_BYTES", 100)
    with pytest.raises(FormatError, match=r"session.json: is 0.0 MiB, more than the 0 MiB a JSON file may hold"):
        Session.read(root)


def test_a_frame_index_that_is_not_utf8_is_one_error(tmp_path):
    """Found by the fuzzer: a bit flip in frames.csv was a raw UnicodeDecodeError."""
    root = make_session(tmp_path / "s", frames=2)
    index = root / "cam0" / "frames.csv"
    index.write_bytes(index.read_bytes().replace(b"000001", b"0000\xac1"))
    with pytest.raises(FormatError, match="frames.csv: is not UTF-8 text"):
        Session.read(root)


def test_a_ragged_intrinsics_list_is_one_error(tmp_path):
    """Found by the fuzzer: a ragged K in manifest.json was a raw numpy ValueError."""
    w = make_scan(tmp_path / "scan")
    doc = json.loads((w.root / "manifest.json").read_text())
    doc["K"][1] = [1.0]
    (w.root / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="manifest.json: field 'K': expected shape \\[3, 3\\], got a ragged list"):
        hoicap.load(w.root)


@pytest.mark.parametrize("entry", ["x", "²", "-1"])
def test_a_video_camera_index_holds_frame_numbers(tmp_path, entry):
    sys.path.insert(0, str(Path(__file__).parent))
    import fuzz

    root = fuzz.build_corpus(tmp_path / "c") / "session" / "s"
    index = root / "cam1" / "frames.csv"
    index.write_text(index.read_text().replace(",1,,", f",{entry},,"))
    with pytest.raises(FormatError, match=f"cam1/frames.csv: field 'rgb': entry '{entry}' is not a frame number"):
        Session.read(root)


def test_read_meta_refuses_a_video_outside_the_clip_folder(tmp_path):
    """read_meta alone (what the CogVideoX latent cache keys on) confines the names too."""
    clip = make_clip()
    clip.video_name = "../elsewhere.mp4"
    path = clip.write(tmp_path / "c" / "clip.npz")
    with pytest.raises(FormatError, match="field 'meta.video'"):
        ConditionClip.read_meta(path)


def test_a_timestamp_beyond_int64_is_one_error(tmp_path):
    """Found by the fuzzer (seed 1): a 20-digit timestamp in frames.csv was a raw OverflowError."""
    root = make_session(tmp_path / "s", frames=2)
    index = root / "cam0" / "frames.csv"
    index.write_text(index.read_text().replace("1050000000", "99999999999999999999"))
    with pytest.raises(FormatError, match="field .timestamp_ns.: line 3: timestamp 99999999999999999999 ns does not"):
        Session.read(root)
