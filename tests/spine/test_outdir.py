"""hoicap.outdir: which output folders may be written, one writer per folder (real processes), input identity."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hoicap.errors import InputError
from hoicap.io import replace_directory
from hoicap.outdir import LOCK_FILE, OutputLock, check_output, path_identity

HOLD = ("import sys, time\nfrom hoicap.outdir import OutputLock\n"
        "with OutputLock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(float(sys.argv[2]))\n"
        "    print('releasing', flush=True)\n")


def _holder(out: Path, seconds: float) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(out), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def test_a_second_writer_refuses_waits_or_takes_over_a_dead_ones_lock(tmp_path):
    out = tmp_path / "scan"
    holder = _holder(out, 60)
    try:
        lock = json.loads((out / LOCK_FILE).read_text())
        assert lock["pid"] == holder.pid
        with pytest.raises(InputError, match=f"being written by process {holder.pid} on {lock['host']}"), \
                OutputLock(out):
            pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert (out / LOCK_FILE).is_file()  # a killed holder leaves its lock ...
    with OutputLock(out):  # ... which is taken over: that process is gone
        assert json.loads((out / LOCK_FILE).read_text())["pid"] == os.getpid()
        with OutputLock(out):  # re-entrant in one process
            pass
        assert (out / LOCK_FILE).is_file()
    assert not (out / LOCK_FILE).exists()
    short = _holder(out, 1.5)
    with OutputLock(out, wait=True, poll_s=0.05):  # it waits for the holder to finish:
        assert short.stdout is not None  # what the holder printed just before it let go is there already
        assert select.select([short.stdout], [], [], 0)[0] and short.stdout.readline().strip() == "releasing"
    assert short.wait() == 0


def test_a_lock_from_another_host_is_taken_over_only_when_its_heartbeat_stopped(tmp_path, caplog):
    """A cluster node that died leaves its lock: refused while its mtime is fresh (the holder may run),
    taken over once it is older than ``stale_s``; a holder's heartbeat keeps its own lock fresh."""
    out = tmp_path / "scan"
    out.mkdir()
    lock = out / LOCK_FILE
    lock.write_text(json.dumps({"pid": 4242, "host": "node-7.cluster", "since": "2026-12-22T00:00:00+00:00"}))
    with pytest.raises(InputError, match="being written by process 4242 on node-7.cluster"), \
            OutputLock(out, stale_s=300):
        pass
    old = time.time() - 400
    os.utime(lock, (old, old))
    with caplog.at_level("WARNING"), OutputLock(out, stale_s=300, heartbeat_s=0.05):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
        assert "taking over the lock of process 4242 on node-7.cluster (silent for 400 s" in caplog.text
        os.utime(lock, (old, old))
        time.sleep(0.5)
        assert time.time() - lock.stat().st_mtime < 5  # the heartbeat refreshed it
    assert not lock.exists()


def test_output_rules(tmp_path):
    data = tmp_path / "tum"
    (data / "depth").mkdir(parents=True)
    (data / "rgb.txt").write_text("1.0 rgb/1.png\n")
    for out in (data, data / "scan", data / "depth" / "x"):
        with pytest.raises(InputError, match="input"):
            check_output(out, "scan", [data])
    assert check_output(tmp_path / "new", "scan", [data]) == tmp_path / "new"  # absent
    (tmp_path / "empty").mkdir()
    check_output(tmp_path / "empty", "scan")
    with pytest.raises(InputError, match="is not a hoicap scan"):
        check_output(data, "scan")
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "session").mkdir()  # a first run killed after recording its input
    check_output(tmp_path / "half", "scan", allowed=("session",))
    scan = tmp_path / "s"
    scan.mkdir()
    (scan / "manifest.json").write_text(json.dumps({"format": "hoicap.scan", "schema_version": 2}))
    check_output(scan, "scan")
    with pytest.raises(InputError, match="already holds a scan; pass --overwrite"):
        check_output(scan, "scan", overwrite=False)
    with pytest.raises(InputError, match="not a hoicap session"):
        check_output(scan, "session", overwrite=True)
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        check_output(tmp_path / "f", "scan")


def test_path_identity_follows_content_size_and_mtime(tmp_path):
    d = tmp_path / "take"
    d.mkdir()
    (d / "rgb.txt").write_text("1.0 a.png\n")
    (d / "big.bin").write_bytes(b"\0" * (1 << 20))
    a = path_identity(d)
    assert path_identity(d) == a
    (d / LOCK_FILE).write_text("{}")  # a writer's lock is not part of what the input is
    assert path_identity(d) == a
    st = (d / "rgb.txt").stat()
    (d / "rgb.txt").write_text("2.0 a.png\n")
    os.utime(d / "rgb.txt", ns=(st.st_atime_ns, st.st_mtime_ns))  # same size and mtime, other content
    assert path_identity(d) != a
    b = path_identity(d)
    os.utime(d / "big.bin", ns=(1, 1))  # a large file: size and mtime
    assert path_identity(d) != b
    assert path_identity(d, skip=("big.bin",))["count"] == 1


def test_replace_directory_swaps_whole(tmp_path):
    old, new = tmp_path / "clips", tmp_path / ".clips.partial"
    old.mkdir()
    (old / "a").write_text("old")
    new.mkdir()
    (new / "b").write_text("new")
    replace_directory(new, old)
    assert [p.name for p in old.iterdir()] == ["b"] and not new.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["clips"]  # the old folder is gone too
