"""``hoicap scan`` end to end (a real subprocess): clips, summary, resume, overwrite, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import Scan

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
# first-frame boxes of fixtures/pour_rgbd_1cam's instances (what a user would draw); MediaPipe does not fire
# on rendered hands, so the hand is prompted too
PROMPTS = ["right_hand:0,35,20,61@0", "mug:92,53,108,74@0", "kettle:37,50,78,84@0", "bowl:102,85,133,111@0"]
CLIP = ["--clip-frames", "8", "--stride", "4", "--size", "96x64"]


def hoicap_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hoicap.cli.main", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def _prompt_args() -> list[str]:
    return [a for p in PROMPTS for a in ("--object", p)]


def test_prompt_boxes_match_the_fixture():
    gt = hoicap.load(FIXTURES / "pour_rgbd_1cam").gt
    m = gt.masks("cam0", 0)
    names = {v: k for k, v in gt.label_names.items()}
    for p in PROMPTS:
        name, box = p.split(":")
        x0, y0, x1, y1 = (int(v) for v in box.split("@")[0].split(","))
        ys, xs = np.nonzero(m == names[name])
        assert abs(xs.min() - x0) <= 2 and abs(ys.min() - y0) <= 2 and abs(xs.max() - x1) <= 2, name


@pytest.mark.slow
def test_scan_end_to_end_resume_and_overwrite(tmp_path):
    out = tmp_path / "scan"
    args = ["scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), "--hands", "prompt", *_prompt_args(), *CLIP]
    proc = hoicap_cli(*args, "--no-report")
    assert proc.returncode == 0, proc.stderr
    assert "condition clips 2: clip_000.npz, clip_001.npz" in proc.stdout
    assert "posed 12, with points 12" in proc.stdout
    scan = Scan.read(out)
    assert [scan.stages[s].status for s in ("masks", "frames", "poses", "depth", "points", "condition")] == \
        ["done"] * 6
    assert scan.stages["depth"].inputs["source"] == "sensor"
    clip = ConditionClip.read(out / "conditions" / "clip_001.npz")
    assert clip.points.shape == (8, 8192, 3)
    assert clip.provenance["source_frames"] == list(range(4, 12))
    assert {"right_hand", "mug", "kettle", "bowl"} <= {clip.label_names[int(k)] for k in np.unique(clip.labels) if k}
    from hoicap.condition.gt_eval import evaluate_scan_clips

    res = evaluate_scan_clips(out, hoicap.load(FIXTURES / "pour_rgbd_1cam"))
    for name, d in res["clips"]["clip_000"]["chamfer_mean_m"].items():
        assert d <= 0.005, (name, d)  # tracked masks, sensor depth: within the 5 mm target
    # a rerun skips every stage
    mtime = (out / "conditions" / "clip_000.npz").stat().st_mtime_ns
    proc = hoicap_cli(*args, "--no-report")
    assert proc.returncode == 0, proc.stderr
    assert (out / "conditions" / "clip_000.npz").stat().st_mtime_ns == mtime
    # another clip setting redoes only the condition stage; --overwrite redoes everything
    proc = hoicap_cli(*args[:-len(CLIP)], "--clip-frames", "12", "--size", "96x64", "--no-report")
    assert proc.returncode == 0, proc.stderr
    assert "condition clips 1: clip_000.npz" in proc.stdout
    assert not (out / "conditions" / "clip_001.npz").exists()
    masks_mtime = (out / "masks" / "000000.png").stat().st_mtime_ns
    proc = hoicap_cli(*args, "--no-report", "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert (out / "masks" / "000000.png").stat().st_mtime_ns != masks_mtime
    assert (out / "conditions" / "clip_001.npz").is_file()
    # the condition stage alone, an export and inspect, through the same CLI
    proc = hoicap_cli("condition", str(out), "--clip-frames", "6", "--size", "96x64", "--no-maps")
    assert proc.returncode == 0, proc.stderr
    printed = [ln.strip() for ln in proc.stdout.splitlines() if ln.strip().endswith(".npz")]  # logs share stdout
    assert printed == [str(out / "conditions" / f"clip_00{k}.npz") for k in (0, 1)]
    proc = hoicap_cli("export", str(out), "--to", "colmap", "-o", str(tmp_path / "colmap"))
    assert proc.returncode == 0, proc.stderr
    import pycolmap

    assert len(pycolmap.Reconstruction(str(tmp_path / "colmap" / "sparse" / "0")).images) == 12
    proc = hoicap_cli("inspect", str(out / "conditions" / "clip_000.npz"), "--json")
    assert proc.returncode == 0 and '"points_per_frame": 8192' in proc.stdout


@pytest.mark.parametrize("case", ["missing", "not_video", "truncated", "audio_only", "empty_dir", "black",
                                  "no_masks", "size"])
def test_scan_bad_input_is_one_clear_line(tmp_path, case):
    from hoicap.video import write_video

    out = tmp_path / "out"
    extra: list[str] = []
    if case == "missing":
        inp, want = tmp_path / "nope.mp4", "not found"
    elif case == "not_video":
        inp, want = tmp_path / "x.mp4", "cannot be opened as a video"
        inp.write_text("not a video")
    elif case == "truncated":
        inp, want = tmp_path / "cut.mp4", "cannot be opened as a video"
        ok = tmp_path / "ok.mp4"
        write_video(ok, np.random.default_rng(0).integers(0, 255, (20, 48, 64, 3), dtype=np.uint8), 10)
        inp.write_bytes(ok.read_bytes()[: ok.stat().st_size // 3])  # the moov atom (at the end) is lost
    elif case == "audio_only":
        import av

        inp, want = tmp_path / "sound.mp4", "has no video stream"
        with av.open(str(inp), "w") as c:
            stream = c.add_stream("aac", rate=16000)
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            frame.sample_rate = 16000
            for packet in [*stream.encode(frame), *stream.encode()]:
                c.mux(packet)
    elif case == "empty_dir":
        inp, want = tmp_path / "frames", "holds no video, images"
        inp.mkdir()
    elif case == "black":
        inp, want = tmp_path / "black.mp4", "every frame of camera 'cam0' is black"
        write_video(inp, np.zeros((6, 48, 64, 3), np.uint8), 10)
    elif case == "no_masks":
        inp, want = FIXTURES / "pour_rgbd_1cam", "the masks are empty: 0 hand/object pixels"
        extra = ["--masks", "none", *CLIP]
    else:
        inp, want = FIXTURES / "pour_rgbd_1cam", "--size must be WIDTHxHEIGHT"
        extra = ["--size", "720"]
    proc = hoicap_cli("scan", str(inp), "-o", str(out), "--no-report", *extra)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("hoicap: error:")]
    assert len(lines) == 1 and want in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    if case in ("missing", "not_video", "truncated", "audio_only", "empty_dir"):
        assert not out.exists()  # nothing left behind
    if case == "no_masks":
        assert not list((out / "conditions").glob("*.npz"))


def _readme_main_job() -> list[str]:
    import re
    import shlex

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    m = re.search(r"bash install\.sh && \.venv/bin/hoicap (scan [^\n]+)", text)
    assert m, "the README's main-job command is not `bash install.sh && .venv/bin/hoicap scan ...`"
    return shlex.split(m.group(1))


@pytest.mark.slow
def test_readme_main_job_runs_and_its_prompts_fit_the_demo(tmp_path):
    args = _readme_main_job()
    assert args[:2] == ["scan", "fixtures/demo"]
    gt = hoicap.load(FIXTURES / "demo").gt
    m = gt.masks("cam0", 0)
    names = {v: k for k, v in gt.label_names.items()}
    prompts = [args[i + 1] for i, a in enumerate(args) if a == "--object"]
    assert {p.split(":")[0] for p in prompts} == set(gt.label_names.values())
    for p in prompts:
        name, box = p.split(":")
        x0, y0, x1, y1 = (int(v) for v in box.split("@")[0].split(","))
        ys, xs = np.nonzero(m == names[name])
        assert max(abs(xs.min() - x0), abs(ys.min() - y0), abs(xs.max() - x1), abs(ys.max() - y1)) <= 2, name
    out = args.index("-o")
    args[out + 1] = str(tmp_path / "demo_scan")
    args[1] = str(FIXTURES / "demo")
    proc = hoicap_cli(*args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    clip = ConditionClip.read(tmp_path / "demo_scan" / "conditions" / "clip_000.npz")
    assert clip.points.shape == (49, 8192, 3) and clip.image_size == (720, 480)
    assert (tmp_path / "demo_scan" / "report.html").is_file()


def test_condition_config_file_is_not_reset_by_cli_defaults(tmp_path):
    from hoicap.reconstruct.pipeline import run

    scan = tmp_path / "scan"
    run(FIXTURES / "pour_rgbd_1cam", scan, {"masks": "gt"})
    cfg = tmp_path / "cond.json"
    cfg.write_text('{"frames": 6, "stride": 3, "width": 96, "height": 64, "maps": false, "fps": 10.0}')
    proc = hoicap_cli("condition", str(scan), "--config", str(cfg), "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    clip = ConditionClip.read(scan / "conditions" / "clip_000.npz")
    p = clip.params
    assert (p["frames"], p["stride"], p["width"], p["height"], p["fps"], p["maps"], p["seed"]) == \
        (6, 3, 96, 64, 10.0, False, 3)


def test_scan_config_file_cut_and_cap_reach_the_points_stage(tmp_path):
    """``hoicap scan --config``: the file's min_confidence and max_points are the points stage's too (before, the
    points stage kept the CLI defaults, 0.5 and 50,000, so a lower cut in the file could not take effect)."""
    cfg = tmp_path / "cond.json"
    cfg.write_text('{"frames": 4, "stride": 4, "width": 96, "height": 64, "maps": false, "min_confidence": 0.2, '
                   '"max_points": 9000}')
    out = tmp_path / "scan"
    proc = hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), "--masks", "gt", "--max-frames", "4",
                      "--no-report", "--config", str(cfg))
    assert proc.returncode == 0, proc.stderr
    points = Scan.read(out).stages["points"].config
    assert (points["min_confidence"], points["max_points"]) == (0.2, 9000)
    clip = ConditionClip.read(out / "conditions" / "clip_000.npz")
    assert (clip.params["min_confidence"], clip.params["max_points"], clip.params["frames"]) == (0.2, 9000, 4)
