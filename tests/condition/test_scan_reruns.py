"""Reruns never return stale results, outputs never destroy user data, one writer per folder, killed recordings
resume (issue 24), through the ``hoicap`` CLI in real subprocesses."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap import io as hio
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import Scan

from .test_scan_cli import FIXTURES, PROMPTS, hoicap_cli

FAST = ["--masks", "gt", "--clip-frames", "4", "--size", "96x64", "--no-maps", "--no-report"]


@pytest.fixture(scope="module")
def sessions(synthetic_session) -> tuple[Path, Path]:
    """Two small RGB-D takes of the same scene and length (other seeds: other motions)."""
    return (synthetic_session("pour", frames=8, size="96x72", depth=True, seed=0),
            synthetic_session("pour", frames=8, size="96x72", depth=True, seed=1))


def _ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _one_error(proc: subprocess.CompletedProcess, want: str) -> None:
    assert proc.returncode != 0, proc.stdout
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("hoicap: error:")]
    assert len(lines) == 1 and want in lines[0], proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr


def _tum(folder: Path, session: Path, repeat: int = 1) -> Path:
    """A TUM RGB-D folder (rgb.txt, depth.txt, 5000 values per metre) of a synthetic take, ``repeat`` times over."""
    s = hoicap.load(session)
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rgb_rows, depth_rows = [], []
    n = s.num_frames("cam0")
    for k in range(n * repeat):
        t = 1.0 + k / 20
        hio.write_rgb(folder / "rgb" / f"{t:.6f}.png", s.rgb("cam0", k % n))
        d = s.depth("cam0", k % n)
        hio.write_gray(folder / "depth" / f"{t:.6f}.png",
                       np.where(np.isfinite(d), np.rint(d * 5000), 0).astype(np.uint16))
        rgb_rows.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_rows.append(f"{t:.6f} depth/{t:.6f}.png")
    (folder / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rgb_rows) + "\n")
    (folder / "depth.txt").write_text("# timestamp filename\n" + "\n".join(depth_rows) + "\n")
    return folder


def _intrinsics(session: Path) -> str:
    """``--intrinsics fx,fy,cx,cy`` of a synthetic take (a TUM folder without them gets the 640x480 table's)."""
    K = hoicap.load(session).camera("cam0").intrinsics
    return f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"


def _log(proc: subprocess.CompletedProcess) -> str:
    """What the run printed and logged, with the console's line wrapping undone."""
    return " ".join((proc.stdout + proc.stderr).split())


def _tree_bytes(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hoicap.cli.main", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


# -- stale results --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_another_input_into_the_same_folder_reruns_every_stage(sessions, tmp_path):
    a, b = sessions
    out, ref = tmp_path / "scan", tmp_path / "ref"
    fast = [*FAST, "--max-frames", "4"]
    _ok(hoicap_cli("scan", str(a), "-o", str(out), *fast))
    proc = _ok(hoicap_cli("scan", str(b), "-o", str(out), *fast))
    assert "skipped" not in _log(proc)  # nothing of A's scan is reused, and the log claims no reuse
    _ok(hoicap_cli("scan", str(b), "-o", str(ref), *fast))  # the reference: B scanned afresh
    scan = Scan.read(out)
    assert scan.doc.input["path"] == str(b.resolve())
    for name in ("clip_000.npz",):
        got, want = ConditionClip.read(out / "conditions" / name), ConditionClip.read(ref / "conditions" / name)
        np.testing.assert_array_equal(got.points, want.points)
        np.testing.assert_array_equal(got.labels, want.labels)
    for i in range(len(scan)):
        np.testing.assert_array_equal(scan.points(i).xyz, Scan.read(ref).points(i).xyz)


def test_a_scan_of_other_frames_is_refused_saying_what_differs(sessions, tmp_path):
    """A rerun that picks other frames (here --max-frames; also --fps or a version with another rate) says how
    many frames each has and which options change them, and leaves the earlier scan as it was."""
    a, _ = sessions
    out = tmp_path / "scan"
    _ok(hoicap_cli("scan", str(a), "-o", str(out), *FAST, "--max-frames", "4"))
    before = (out / "manifest.json").read_bytes()
    _one_error(hoicap_cli("scan", str(a), "-o", str(out), *FAST, "--max-frames", "5"),
               "holds a scan of 4 frames (000000..000003) where this run takes 5 frames (000000..000004) "
               "(another --fps, --max-frames, input or hoicap version picks other frames); pass --overwrite")
    assert (out / "manifest.json").read_bytes() == before


@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_changed_masks_rerun_the_points_after_them(sessions, tmp_path):
    """A mask folder whose maps changed reruns the masks, poses, depth and points stages (not 'done before')."""
    a, _ = sessions
    gt = hoicap.load(a).gt
    masks = tmp_path / "labels"
    masks.mkdir()
    names = [f"{i:06d}" for i in range(8)]
    for i, n in enumerate(names):
        hio.write_gray(masks / f"{n}.png", gt.masks("cam0", i).astype(np.uint8))
    (masks / "labels.json").write_text(json.dumps({str(k): v for k, v in gt.label_names.items()}))
    out = tmp_path / "scan"
    args = ["reconstruct", str(a), "-o", str(out), "--masks", str(masks), "--max-frames", "4"]
    _ok(hoicap_cli(*args))
    assert (Scan.read(out).points(0).labels > 0).any()
    empty = np.zeros_like(gt.masks("cam0", 0), dtype=np.uint8)
    hio.write_gray(masks / "000000.png", empty)  # the user redraws frame 0: empty
    proc = _ok(hoicap_cli(*args))
    assert "points: done before" not in _log(proc)
    scan = Scan.read(out)
    assert not (scan.points(0).labels > 0).any()  # what the new mask says
    assert (scan.points(1).labels > 0).any()


@pytest.mark.slow
def test_changed_prompts_rerun_the_points_and_clips(tmp_path):
    """docs/scan.md: a changed option reruns that stage and the ones after it (the prompts: masks -> clips)."""
    out = tmp_path / "scan"
    base = ["scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), "--hands", "prompt", "--objects", "prompt",
            "--max-frames", "4", *FAST[2:]]
    hand_mug = [a for p in PROMPTS[:2] for a in ("--object", p)]
    _ok(hoicap_cli(*base, *hand_mug))
    proc = _ok(hoicap_cli(*base, *hand_mug, "--object", PROMPTS[2]))  # the kettle too
    assert "points: done before" not in _log(proc)
    scan = Scan.read(out)
    names = {scan.label_names[int(k)] for i in range(len(scan)) for k in np.unique(scan.points(i).labels) if k}
    assert {"right_hand", "mug", "kettle"} <= names
    clip = ConditionClip.read(out / "conditions" / "clip_000.npz")
    assert "kettle" in {clip.label_names[int(k)] for k in np.unique(clip.labels) if k}


# -- user data ------------------------------------------------------------------------------------------
@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_output_in_the_input_or_in_a_foreign_folder_is_refused(sessions, tmp_path):
    a, _ = sessions
    tum = _tum(tmp_path / "tum", a)
    before = _tree_bytes(tum)
    _one_error(hoicap_cli("reconstruct", str(tum), "-o", str(tum)), "is the input")
    _one_error(hoicap_cli("reconstruct", str(tum), "-o", str(tum / "scan"), "--overwrite"), "inside the input")
    assert _tree_bytes(tum) == before  # the dataset's own depth/ untouched
    user = tmp_path / "mine"
    (user / "depth").mkdir(parents=True)
    (user / "depth" / "0.png").write_bytes(b"my depth")
    (user / "notes.txt").write_text("keep me")
    mine = _tree_bytes(user)
    for extra in ([], ["--overwrite"]):
        _one_error(hoicap_cli("scan", str(a), "-o", str(user), *FAST, *extra), "is not a hoicap scan")
        _one_error(hoicap_cli("reconstruct", str(a), "-o", str(user), *extra), "is not a hoicap scan")
    assert _tree_bytes(user) == mine


@pytest.mark.realdata
@pytest.mark.parametrize("sub", ["", "scan"])
def test_a_real_7scenes_folder_is_never_an_output_of_its_own_reconstruction(sub):
    from tests.reconstruct.helpers import REAL

    data = REAL / "rgbd" / "7scenes"
    if not data.is_dir():
        pytest.skip(f"{data} is absent")
    before = {p.name: p.stat().st_mtime_ns for p in data.iterdir()}
    _one_error(hoicap_cli("reconstruct", str(data), "-o", str(data / sub), "--overwrite"), "the input")
    assert {p.name: p.stat().st_mtime_ns for p in data.iterdir()} == before


@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_a_failed_condition_rebuild_keeps_the_earlier_clips(sessions, tmp_path):
    a, _ = sessions
    out = tmp_path / "scan"
    _ok(hoicap_cli("scan", str(a), "-o", str(out), *FAST))
    clips = _tree_bytes(out / "conditions")
    (out / "points" / "000001.npz").write_bytes(b"PK\x03\x04 corrupt")
    proc = hoicap_cli("condition", str(out), "--clip-frames", "2", "--size", "96x64", "--no-maps")
    _one_error(proc, "000001.npz")
    assert _tree_bytes(out / "conditions") == clips  # the old clips, whole
    assert not (out / ".conditions.partial").exists()


@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_a_failed_points_rerun_keeps_the_earlier_points(sessions, tmp_path):
    a, _ = sessions
    out = tmp_path / "scan"
    _ok(hoicap_cli("reconstruct", str(a), "-o", str(out), "--masks", "gt"))
    points = _tree_bytes(out / "points")
    (out / "depth" / "000003.png").write_bytes(b"\x89PNG truncated")
    _one_error(hoicap_cli("reconstruct", str(a), "-o", str(out), "--masks", "gt", "--min-confidence", "0.3"),
               "000003.png")
    assert _tree_bytes(out / "points") == points  # built aside: the failed rebuild swapped nothing in
    assert Scan.read(out).stages["points"].status == "failed"
    assert not list(out.glob(".*.partial"))


# -- one writer per folder ----------------------------------------------------------------------------------
def _wait_for(path: Path | list[Path], proc: subprocess.Popen, timeout: float = 60) -> Path:
    """Wait until ``path`` (or one of several) exists while ``proc`` runs; returns it."""
    paths = path if isinstance(path, list) else [path]
    t0 = time.monotonic()
    while not (found := [p for p in paths if p.exists()]):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, f"{path} never appeared"
        time.sleep(0.02)
    return found[0]


@pytest.mark.slow
def test_two_scans_into_one_folder(sessions, tmp_path):
    a, _ = sessions
    out = tmp_path / "scan"
    first = _spawn("scan", str(a), "-o", str(out), *FAST)
    _wait_for(out / "manifest.json", first)  # the first scan is writing
    _one_error(hoicap_cli("scan", str(a), "-o", str(out), *FAST), f"being written by process {first.pid}")
    lock = json.loads((out / ".hoicap.lock").read_text())
    assert lock["pid"] == first.pid and lock["host"]
    waiting = _spawn("condition", str(out), "--clip-frames", "2", "--size", "96x64", "--no-maps", "--wait")
    assert first.wait(timeout=300) == 0, first.communicate()
    out_w, err_w = waiting.communicate(timeout=300)
    assert waiting.returncode == 0, err_w  # it waited for the scan, then ran
    assert len(list((out / "conditions").glob("clip_*.npz"))) == 4  # 8 frames in clips of 2
    assert not (out / ".hoicap.lock").exists()
    _ok(hoicap_cli("inspect", str(out)))  # (a dead writer's lock is taken over: tests/spine/test_outdir.py)


# -- resume a killed recording -------------------------------------------------------------------------
@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_a_scan_killed_while_recording_its_input_records_it_whole_on_rerun(sessions, tmp_path):
    a, _ = sessions
    tum = _tum(tmp_path / "tum", a, repeat=25)  # 200 frames
    out = tmp_path / "scan"
    args = ["reconstruct", str(tum), "-o", str(out), "--max-frames", "4", "--intrinsics", _intrinsics(a)]
    proc = _spawn(*args)
    csv = _wait_for([out / d / "cam0" / "frames.csv" for d in (".session.partial", "session")], proc)
    while len(csv.read_text().splitlines()) < 20:
        assert proc.poll() is None, "the recording finished before it could be killed"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "session").exists()  # the partial recording never stands in for the input
    rerun = _ok(hoicap_cli(*args))
    assert "none recorded there yet" in _log(rerun)
    assert hoicap.load(out / "session").num_frames("cam0") == 200
    assert not (out / ".session.partial").exists()


@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_a_repaired_partial_recording_is_recorded_again(sessions, tmp_path):
    """The advice an interrupted recording prints (`session repair`) must not make a scan use part of its input."""
    a, _ = sessions
    tum = _tum(tmp_path / "tum", a, repeat=25)
    out = tmp_path / "scan"
    K = _intrinsics(a)
    proc = _spawn("capture", "file", str(tum), "-o", str(out / "session"), "--intrinsics", K)  # as a scan records
    csv = out / "session" / "cam0" / "frames.csv"
    _wait_for(csv, proc)
    while len(csv.read_text().splitlines()) < 20:
        assert proc.poll() is None, "the recording finished before it could be killed"
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _ok(hoicap_cli("session", "repair", str(out / "session")))
    assert hoicap.load(out / "session").num_frames("cam0") < 200
    rerun = _ok(hoicap_cli("reconstruct", str(tum), "-o", str(out), "--max-frames", "4", "--intrinsics", K))
    assert "repaired after an interrupted recording" in _log(rerun)
    assert hoicap.load(out / "session").num_frames("cam0") == 200


# -- stale state after a failed scan ------------------------------------------------------------------------
@pytest.mark.slow  # several hoicap processes (each a few seconds of start-up on a shared CPU)
def test_rerun_of_a_failed_scan_recomputes_flags_and_inspect_agrees(sessions, tmp_path):
    a, _ = sessions
    out = tmp_path / "scan"
    fast = [x for x in FAST if x != "--no-report"]
    # the synthetic sensor's confidence is at most 0.81: no frame keeps a point, no clip can be made
    failed = hoicap_cli("scan", str(a), "-o", str(out), *fast, "--min-confidence", "0.9")
    _one_error(failed, "no condition clip can be made")
    assert (out / "report.html").is_file()  # a failed scan still writes its report, saying so
    page = (out / "report.html").read_text()
    assert "st-failed" in page and "no condition clip can be made" in page
    bad = hoicap_cli("inspect", str(out))
    _one_error(bad, "stage 'condition' failed")
    assert all("no points" in r for f in Scan.read(out).doc.flags.values() for r in f)
    proc = _ok(hoicap_cli("scan", str(a), "-o", str(out), *FAST, "--min-confidence", "0.2"))
    scan = Scan.read(out)
    with_points = [i for i in range(len(scan)) if len(scan.points(i))]
    assert f"with points {len(with_points)}," in proc.stdout
    for i, name in enumerate(scan.frame_names):
        reasons = scan.doc.flags.get(name, [])
        assert len(reasons) == len(set(reasons)), reasons  # never doubled
        assert ("no points" in reasons) == (i not in with_points), (name, reasons)
    info = json.loads(_ok(hoicap_cli("inspect", str(out), "--json")).stdout)
    assert info["valid"] and info["points_per_frame"]["frames_with_points"] == len(with_points)
