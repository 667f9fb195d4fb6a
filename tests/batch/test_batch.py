"""``hoicap batch``: items, the results table, reruns, failure isolation, a killed worker, the dataset; a real
local Ray of 2 workers through the CLI."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hoicap.batch.dataset import split_of
from hoicap.batch.items import find_items, fingerprint
from hoicap.batch.table import Journal, read_table
from hoicap.errors import InputError
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import Scan

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "pour_rgbd_1cam"
PROMPTS = "right_hand:0,35,20,61@0|mug:92,53,108,74@0"
HEADER = "input,id,object,hands,max_frames,clip_frames,stride,size\n"
ray = pytest.importorskip("ray")


def hoicap_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hoicap.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


def _row(input: str, id: str, frames: int | str = "", prompts: str = PROMPTS, hands: str = "prompt") -> str:
    return f'{input},{id},"{prompts}",{hands},{frames},8,4,96x64\n'


def _manifest(tmp_path: Path) -> Path:
    """6 items: 4 good (the fixture at 4 frame counts), a corrupt video, a clip without hands or prompts."""
    (tmp_path / "corrupt.mp4").write_bytes(os.urandom(4000))
    rows = [_row(str(FIXTURE), f"pour{n}", n) for n in (8, 9, 10, 12)]
    rows += [_row("corrupt.mp4", "corrupt"), _row(str(FIXTURE), "nohands", 8, prompts="", hands="mediapipe")]
    path = tmp_path / "items.csv"
    path.write_text(HEADER + "".join(rows))
    return path


# -- items, fingerprints, splits (no Ray) ------------------------------------------------------------------
def test_items_from_a_folder_a_list_and_a_manifest(tmp_path):
    folder = tmp_path / "videos"
    folder.mkdir()
    for name in ("a.mp4", "b.MOV", "notes.txt", ".hidden.mp4"):
        (folder / name).write_bytes(b"x")
    (folder / "session1").mkdir()
    assert [i.id for i in find_items(folder)] == ["a", "b", "session1"]
    lst = tmp_path / "list.txt"
    lst.write_text("# my videos\nvideos/a.mp4\n\nvideos/b.MOV\nother/a.mp4\n")
    items = find_items(lst)
    assert [i.id for i in items] == ["a", "b", "a-2"]  # a second 'a' gets its own folder
    assert items[0].input == str(tmp_path / "videos" / "a.mp4")  # relative to the list
    csv = tmp_path / "m.csv"
    csv.write_text('input,id,object,max_frames,mirrored\nvideos/a.mp4,take1,"mug:1,2,3,4@0",12,yes\n')
    (item,) = find_items(csv)
    assert (item.id, item.options) == ("take1", {"object": "mug:1,2,3,4@0", "max_frames": 12, "mirrored": True})


def test_items_from_a_parquet_manifest(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"input": ["a.mp4", "b.mp4"], "id": ["take1", None], "max_frames": [12, None],
                             "mirrored": [True, False]}), tmp_path / "m.parquet")
    a, b = find_items(tmp_path / "m.parquet")
    assert (a.id, a.input, a.options) == ("take1", str(tmp_path / "a.mp4"), {"max_frames": 12, "mirrored": True})
    assert (b.id, b.options) == ("b", {"mirrored": False})


@pytest.mark.parametrize("text, message", [
    ("path,id\na.mp4,x\n", "needs an 'input' column"),
    ("input,colour\na.mp4,red\n", "unknown column colour"),
    ("input,max_frames\na.mp4,many\n", "'max_frames' must be an int"),
    ("input,object\na.mp4,mug:1,2,3,4@0\n", "quote a cell that holds commas"),
    ("input\na.mp4\na.mp4\n", "listed twice"),
])
def test_a_bad_manifest_is_one_line(tmp_path, text, message):
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(InputError, match=message):
        find_items(tmp_path / "m.csv")
    proc = hoicap_cli("batch", "scan", str(tmp_path / "m.csv"), "-o", str(tmp_path / "out"))
    assert proc.returncode == 1 and message in proc.stderr and len(proc.stderr.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_fingerprint_follows_content_and_options_not_the_path(tmp_path):
    a = tmp_path / "a"
    shutil.copytree(FIXTURE, a)
    b = tmp_path / "b"
    shutil.copytree(FIXTURE, b)
    (ia,), (ib,) = (find_items(_list(tmp_path, p)) for p in (a, b))
    assert fingerprint(ia, {}) == fingerprint(ib, {})  # a moved or copied dataset is recognised
    assert fingerprint(ia, {}) != fingerprint(ia, {"max_frames": 5})
    session = json.loads((b / "session.json").read_text())
    (b / "session.json").write_text(json.dumps(session, indent=1))
    assert fingerprint(ia, {}) != fingerprint(ib, {})


def _list(tmp_path: Path, p: Path) -> Path:
    lst = tmp_path / f"{p.name}.txt"
    lst.write_text(f"{p}\n")
    return lst


def test_splits_are_by_item_stable_and_near_the_fractions():
    ids = [f"video_{i:04d}" for i in range(2000)]
    splits = [split_of(i, 0.1, 0.2) for i in ids]
    assert splits == [split_of(i, 0.1, 0.2) for i in ids]
    assert abs(splits.count("test") / 2000 - 0.2) < 0.03 and abs(splits.count("val") / 2000 - 0.1) < 0.03


def test_without_ray_the_error_names_the_install(tmp_path):
    lst = tmp_path / "l.txt"
    lst.write_text(f"{FIXTURE}\n")
    code = ("import sys; sys.modules['ray'] = None; from hoicap.cli.main import main; "
            f"sys.exit(main(['batch', 'scan', {str(lst)!r}, '-o', {str(tmp_path / 'out')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert "pip install 'hoicap[batch]'" in proc.stderr and len(proc.stderr.splitlines()) == 1


# -- a real local Ray (2 workers) -----------------------------------------------------------------------------
@pytest.mark.slow
def test_batch_table_isolation_rerun_retry_and_dataset(tmp_path):
    out = tmp_path / "out"
    args = ["batch", "scan", str(_manifest(tmp_path)), "-o", str(out), "--workers", "2", "--quiet"]
    proc = hoicap_cli(*args)
    assert proc.returncode == 1, proc.stderr  # two items failed; the others finished
    rows = {r["id"]: r for r in read_table(out)}
    assert list(rows) == ["pour8", "pour9", "pour10", "pour12", "corrupt", "nohands"]
    for n in (8, 9, 10, 12):
        r = rows[f"pour{n}"]
        assert r["status"] == "done" and r["frames"] == n and r["clips"] == (n - 8) // 4 + 1, r
        assert r["seconds"] > 0 and r["seconds_reconstruct"] > 0 and r["points_per_frame"] > 100
        assert Scan.read(out / f"pour{n}").stages["condition"].status == "done"
    assert rows["corrupt"]["status"] == "failed" and "cannot be opened as a video" in rows["corrupt"]["error"]
    assert rows["nohands"]["status"] == "failed" and rows["nohands"]["error"]
    assert "4 done, 2 failed" in proc.stdout and "failed corrupt:" in proc.stdout
    assert (out / "batch.csv").read_text().count("\n") == 7
    journal = Journal(out).rows()
    assert len(journal) == 6

    again = hoicap_cli(*args)  # nothing to do: the same items, done or failed before
    assert again.returncode == 1 and "scanned 0" in again.stdout
    assert len(Journal(out).rows()) == 6
    assert Scan.read(out / "pour8").stages["condition"].status == "done"

    retry = hoicap_cli(*args, "--retry-failed")
    assert "scanned 2" in retry.stdout
    rows = {r["id"]: r for r in read_table(out)}
    assert rows["corrupt"]["attempt"] == 2 and rows["pour8"]["attempt"] == 1

    data = tmp_path / "data"
    ds = hoicap_cli("batch", "dataset", str(out), "-o", str(data), "--val", "0.25", "--test", "0.25")
    assert ds.returncode == 0, ds.stderr
    index = json.loads((data / "index.json").read_text())
    assert sorted(i["id"] for i in index["items"]) == ["pour10", "pour12", "pour8", "pour9"]
    assert {s["id"] for s in index["skipped"]} == {"corrupt", "nohands"}
    for item in index["items"]:
        assert item["split"] == split_of(item["id"], 0.25, 0.25)
        for clip in item["clips"]:
            got = ConditionClip.read(data / item["split"] / item["id"] / f"{clip}.npz")
            assert got.points.shape == (8, 8192, 3)
    from hoicap.generate.data import list_clips

    assert len(list_clips(data)) == sum(len(i["clips"]) for i in index["items"]) == 5


@pytest.mark.slow
def test_a_worker_killed_mid_item_is_retried_and_its_scan_written_once(tmp_path):
    out = tmp_path / "out"
    lst = tmp_path / "items.csv"
    lst.write_text(HEADER + _row(str(FIXTURE), "pour", 12))
    killed: list[int] = []

    def kill_the_worker() -> None:
        lock = out / "pour" / ".hoicap.lock"
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not killed:
            try:
                pid = json.loads(lock.read_text())["pid"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.02)
                continue
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    thread = threading.Thread(target=kill_the_worker)
    thread.start()
    proc = hoicap_cli("batch", "scan", str(lst), "-o", str(out), "--workers", "1", "--quiet")
    thread.join()
    assert killed, "the worker was never seen writing"
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (row,) = read_table(out)
    assert row["status"] == "done" and row["clips"] == 2
    assert len(Journal(out).rows()) == 1  # one attempt recorded: Ray's retry finished the same scan
    scan = Scan.read(out / "pour")
    assert all(scan.stages[s].status == "done" for s in ("masks", "poses", "depth", "points", "condition"))
    assert sorted(p.name for p in (out / "pour" / "conditions").glob("clip_*.npz")) == ["clip_000.npz",
                                                                                       "clip_001.npz"]
    assert not list((out / "pour").glob(".*.partial"))
    assert "taking over the lock of process" in (out / ".batch" / "logs" / "pour.log").read_text()  # Ray's retry


@pytest.mark.slow
def test_an_item_over_its_timeout_is_stopped_and_fails(tmp_path):
    lst = tmp_path / "items.csv"
    lst.write_text(HEADER + _row(str(FIXTURE), "slow", 12))
    t = time.monotonic()
    proc = hoicap_cli("batch", "scan", str(lst), "-o", str(tmp_path / "out"), "--workers", "1", "--timeout", "2",
                      "--quiet")
    (row,) = read_table(tmp_path / "out")
    assert proc.returncode == 1 and "failed slow: timed out after 2 s" in proc.stdout
    assert row["status"] == "failed" and time.monotonic() - t < 60


def test_an_address_where_no_cluster_answers_is_one_line_at_once(tmp_path):
    lst = tmp_path / "l.txt"
    lst.write_text(f"{FIXTURE}\n")
    t = time.monotonic()
    proc = hoicap_cli("batch", "scan", str(lst), "-o", str(tmp_path / "out"), "--address", "127.0.0.1:1")
    assert proc.returncode == 1 and "no Ray cluster answers at 127.0.0.1:1" in proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and time.monotonic() - t < 60
