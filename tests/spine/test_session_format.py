"""Session format: round trip and one test per bad-input case."""

from __future__ import annotations

import json

import numpy as np
import pytest

import hoicap
from hoicap.errors import FormatError, InputError, NotFoundError, SchemaVersionError
from hoicap.formats.session import Session, SessionWriter

from .factories import K_SMALL, make_session


def test_round_trip(tmp_path):
    root = make_session(tmp_path / "s", frames=4, cameras=2)
    s = hoicap.load(root)
    assert isinstance(s, Session)
    assert s.camera_names == ["cam0", "cam1"]
    np.testing.assert_array_equal(s.timestamps_ns("cam1"), 1_000_000_000 + np.arange(4) * 50_000_000)
    np.testing.assert_allclose(s.cameras[0].intrinsics, K_SMALL)
    rgb = s.rgb("cam0", 2)
    assert rgb.dtype == np.uint8 and rgb.shape == (24, 32, 3)
    np.testing.assert_array_equal(rgb[0, :, 0], np.arange(32) * 8)
    assert rgb[0, 0, 1] == 2
    np.testing.assert_allclose(s.depth("cam0", 1), 0.7, atol=5e-4)  # 1 mm quantisation on disk
    np.testing.assert_allclose(s.confidence("cam0", 1), 0.8, atol=1 / 255)
    assert s.take.task == "lift the mug"
    assert s.gt is None
    assert s.summary()["cameras"][0]["fps"] == pytest.approx(20.0)


def test_no_depth_stream_returns_none(tmp_path):
    s = Session.read(make_session(tmp_path / "s", depth=False))
    assert s.depth(None, 0) is None and s.confidence(None, 0) is None


def test_frame_out_of_range(tmp_path):
    s = Session.read(make_session(tmp_path / "s"))
    with pytest.raises(InputError, match="out of range"):
        s.rgb(None, 3)
    with pytest.raises(InputError, match="no camera 'cam9'"):
        s.rgb("cam9", 0)


def _edit_json(root, fn):
    doc = json.loads((root / "session.json").read_text())
    fn(doc)
    (root / "session.json").write_text(json.dumps(doc))


def test_missing_field(tmp_path):
    root = make_session(tmp_path / "s")
    _edit_json(root, lambda d: d.pop("cameras"))
    with pytest.raises(FormatError, match=r"session.json: field 'cameras': missing"):
        hoicap.load(root)


def test_wrong_shape_intrinsics(tmp_path):
    root = make_session(tmp_path / "s")
    _edit_json(root, lambda d: d["cameras"][0].__setitem__("K", [[1, 0], [0, 1]]))
    with pytest.raises(FormatError, match=r"field 'cameras.0.K'"):
        hoicap.load(root)


def test_unknown_key_is_an_error(tmp_path):
    root = make_session(tmp_path / "s")
    _edit_json(root, lambda d: d["take"].__setitem__("tsak", "typo"))
    with pytest.raises(FormatError, match=r"take.tsak.*unknown field"):
        hoicap.load(root)


def test_newer_schema_version(tmp_path):
    root = make_session(tmp_path / "s")
    _edit_json(root, lambda d: d.__setitem__("schema_version", 99))
    with pytest.raises(SchemaVersionError, match="newer than this hoicap reads"):
        hoicap.load(root)


def test_truncated_session_json(tmp_path):
    root = make_session(tmp_path / "s")
    text = (root / "session.json").read_text()
    (root / "session.json").write_text(text[: len(text) // 2])
    with pytest.raises(FormatError, match="not valid JSON"):
        hoicap.load(root)


def test_truncated_frame_index(tmp_path):
    root = make_session(tmp_path / "s")
    csv = root / "cam0" / "frames.csv"
    csv.write_text(csv.read_text()[:-5])
    with pytest.raises(FormatError, match="frames.csv.*truncated"):
        hoicap.load(root)


def test_non_increasing_timestamps(tmp_path):
    root = make_session(tmp_path / "s")
    csv = root / "cam0" / "frames.csv"
    lines = csv.read_text().splitlines()
    lines[2] = lines[2].replace("1050000000", "900000000")
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match="timestamps must increase"):
        hoicap.load(root)


def test_truncated_image_file(tmp_path):
    root = make_session(tmp_path / "s")
    png = root / "cam0" / "rgb" / "000001.png"
    png.write_bytes(png.read_bytes()[:20])
    s = hoicap.load(root)
    with pytest.raises(FormatError, match="000001.png.*cannot be decoded"):
        s.rgb("cam0", 1)


def test_unfinished_session_is_refused_until_repaired(tmp_path):
    cam = SessionWriter.camera("cam0", 32, 24, K_SMALL)
    w = SessionWriter(tmp_path / "s", [cam])
    w.add_frame("cam0", 0, np.zeros((24, 32, 3), np.uint8))
    # the process "dies" here: no close()
    with pytest.raises(FormatError, match="status.*not finalised"):
        hoicap.load(tmp_path / "s")
    s = Session.read(tmp_path / "s", allow_incomplete=True)
    assert s.num_frames() == 1


def test_writer_refuses_existing_session(tmp_path):
    root = make_session(tmp_path / "s")
    with pytest.raises(InputError, match="already holds a session.*--overwrite"):
        SessionWriter(root, [SessionWriter.camera("cam0", 32, 24, K_SMALL)])


def test_writer_checks_frames(tmp_path):
    cam = SessionWriter.camera("cam0", 32, 24, K_SMALL, depth=True, confidence=True)
    w = SessionWriter(tmp_path / "s", [cam])
    with pytest.raises(InputError, match="32x24"):
        w.add_frame("cam0", 0, np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10)), np.zeros((10, 10)))
    with pytest.raises(InputError, match="every frame needs depth"):
        w.add_frame("cam0", 0, np.zeros((24, 32, 3), np.uint8))
    w.add_frame("cam0", 5, np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32)), np.zeros((24, 32)))
    with pytest.raises(InputError, match="does not increase"):
        w.add_frame("cam0", 5, np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32)), np.zeros((24, 32)))


def test_missing_path_and_non_hoicap_folder(tmp_path):
    with pytest.raises(NotFoundError):
        hoicap.load(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match="not a hoicap folder"):
        hoicap.load(tmp_path / "empty")
