"""Crash safety: Ctrl-C / SIGTERM finalise; kill -9, a full disk and a truncated last file are reported by
``session check`` and made valid by ``session repair``, keeping every fully written frame."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import hoicap
from hoicap import io as hio
from hoicap.capture import session_ops
from hoicap.capture.record import record
from hoicap.capture.sources.files import FileSource
from hoicap.errors import FormatError, HoicapError
from hoicap.video import write_video

from .helpers import pattern


@pytest.fixture
def video(tmp_path):
    write_video(tmp_path / "v.mp4", [pattern(i) for i in range(100)], fps=20)
    return tmp_path / "v.mp4"


def _start_recording(video, out):
    return subprocess.Popen([sys.executable, "-m", "hoicap.cli.main", "capture", "file", str(video), "-o", str(out),
                             "--realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_rows(out, n, proc, timeout=60):
    index = out / "cam0" / "frames.csv"
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if index.is_file() and index.read_text().count("\n") > n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the recording did not start")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_and_finalises(tmp_path, video, sig):
    out = tmp_path / "s"
    proc = _start_recording(video, out)
    _wait_for_rows(out, 6, proc)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    s = hoicap.load(out)  # complete and valid
    assert 6 <= s.num_frames() < 100
    assert "stopped by signal" in stdout
    assert session_ops.check(out).valid


@pytest.mark.slow
def test_kill_9_leaves_a_repairable_session(tmp_path, video):
    out = tmp_path / "s"
    proc = _start_recording(video, out)
    _wait_for_rows(out, 8, proc)
    proc.kill()
    proc.wait(timeout=30)
    with pytest.raises(FormatError, match="not finalised"):
        hoicap.load(out)
    rep = session_ops.check(out)
    assert not rep.valid and rep.status == "recording"
    assert any("did not finish cleanly" in p for p in rep.problems)
    complete = rep.cameras[0].good_frames
    assert complete >= 8
    session_ops.repair(out)
    s = hoicap.load(out)
    assert s.num_frames() == complete
    np.testing.assert_allclose(np.diff(s.timestamps_ns()), 50_000_000, atol=1e6)
    assert np.abs(s.rgb(None, 5).astype(int) - pattern(5)).mean() < 6  # frames are the right ones
    assert s.doc.history[-1]["action"] == "repair"


def test_full_disk_keeps_every_written_frame(tmp_path, video, monkeypatch):
    real = hio.atomic_write_bytes
    calls = {"n": 0}

    def failing(path, data):
        calls["n"] += 1
        if calls["n"] > 16:  # session.json, then one PNG per frame
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(hio, "atomic_write_bytes", failing)
    out = tmp_path / "s"
    with pytest.raises(HoicapError, match=r"disk full after 15 frames.*hoicap session repair"):
        record(FileSource(video), out, handle_signals=False)
    monkeypatch.setattr(hio, "atomic_write_bytes", real)
    rep = session_ops.check(out)
    assert not rep.valid and rep.cameras[0].good_frames == 15
    session_ops.repair(out)
    assert hoicap.load(out).num_frames() == 15


def test_truncated_last_frame_and_row(tmp_path, video):
    out = record(FileSource(video), tmp_path / "s", max_frames=10).path
    # simulate a crash while frame 9 was written: its image cut short, its index row unterminated
    png = out / "cam0" / "rgb" / "000009.png"
    png.write_bytes(png.read_bytes()[:40])
    index = out / "cam0" / "frames.csv"
    index.write_text(index.read_text()[:-3])
    (out / "cam0" / "rgb" / "000010.png").write_bytes(b"\x89PNG half")  # written, never indexed
    (out / "cam0" / "rgb" / ".000011.png.abc.tmp").write_bytes(b"partial")
    doc = json.loads((out / "session.json").read_text())
    doc["status"] = "recording"
    (out / "session.json").write_text(json.dumps(doc))

    rep = session_ops.check(out)
    assert not rep.valid
    cam = rep.cameras[0]
    assert cam.truncated_last_row and cam.indexed_rows == 9 and cam.good_frames == 9
    assert cam.orphan_files == ["cam0/rgb/000009.png", "cam0/rgb/000010.png"]
    assert cam.temp_files == ["cam0/rgb/.000011.png.abc.tmp"]
    assert any("cut off" in p for p in rep.problems)

    session_ops.repair(out)
    s = hoicap.load(out)
    assert s.num_frames() == 9
    assert (out / ".orphans" / "cam0" / "rgb" / "000010.png").is_file()  # moved, not deleted
    assert session_ops.check(out).valid
    assert session_ops.repair(out).valid  # repairing a valid session changes nothing


def test_repair_refuses_when_nothing_was_written(tmp_path):
    from hoicap.errors import InputError
    from hoicap.formats.session import SessionWriter

    w = SessionWriter(tmp_path / "s", [SessionWriter.camera("cam0", 32, 24, None)])
    w.close_files()
    rep = session_ops.check(tmp_path / "s")
    assert not rep.valid and any("no complete frame" in p for p in rep.problems)
    with pytest.raises(InputError, match="no complete frame"):
        session_ops.repair(tmp_path / "s")


def test_session_list(tmp_path, video):
    record(FileSource(video), tmp_path / "ws" / "take1", max_frames=4,
           take=hoicap.formats.session.Take(task="pour water", take=1))
    (tmp_path / "ws" / "broken").mkdir(parents=True)
    (tmp_path / "ws" / "broken" / "session.json").write_text("{")
    rows = {r["path"]: r for r in session_ops.list_sessions(tmp_path / "ws")}
    assert rows["take1"]["status"] == "complete" and rows["take1"]["frames"] == 4
    assert rows["take1"]["task"] == "pour water"
    assert rows["broken"]["status"] == "invalid" and "not valid JSON" in rows["broken"]["error"]


def test_cli_check_exit_codes(tmp_path, video):
    out = record(FileSource(video), tmp_path / "s", max_frames=3).path
    run = [sys.executable, "-m", "hoicap.cli.main", "session", "check", str(out)]
    assert subprocess.run(run, capture_output=True).returncode == 0
    os.remove(out / "cam0" / "rgb" / "000001.png")
    proc = subprocess.run(run, capture_output=True, text=True)
    assert proc.returncode == 1 and "rgb file 000001.png is missing" in proc.stdout
