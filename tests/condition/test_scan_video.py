"""``hoicap scan`` on the videos users have (issue 22's "also seen"): portrait and rotated phone video, the tail
of a video, options checked before any work, hand/object point counts, no-hand and 3-frame clips, diagnoses
that follow what happened, progress on stderr, and no protobuf noise. Real subprocesses, through the CLI."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import hoicap
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import Scan

from .test_scan_cli import FIXTURES, hoicap_cli

FAST = ["--masks", "gt", "--size", "96x64", "--no-maps", "--no-report"]


def _one_error(proc: subprocess.CompletedProcess, want: str) -> str:
    assert proc.returncode != 0, proc.stdout
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("hoicap: error:")]
    assert len(lines) == 1 and want in lines[0], proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    return lines[0]


def _ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _log(proc: subprocess.CompletedProcess) -> str:
    """stdout and stderr, the console's line wrapping undone."""
    return " ".join((proc.stdout + proc.stderr).split())


def _textured(T: int, H: int, W: int, seed: int = 0) -> np.ndarray:
    """T frames uint8 [T, H, W, 3]: a smooth random table texture and a red box sliding over it (no hand)."""
    import cv2

    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3)).astype(np.uint8), (0, 0), 3)
    bg = cv2.normalize(bg, None, 40, 220, cv2.NORM_MINMAX)
    frames = []
    for t in range(T):
        f = bg.copy()
        x = W // 5 + 4 * t
        cv2.rectangle(f, (x, H // 2 - 15), (x + W // 5, H // 2 + 15), (200, 40, 40), -1)
        frames.append(f)
    return np.stack(frames)


# -- orientation ------------------------------------------------------------------------------------------
def test_rotated_phone_video_is_recorded_upright(tmp_path):
    """A video stored landscape with a 90-degree display matrix (as phones record portrait) becomes upright
    portrait frames: the session is 48x64 and each frame is the stored one turned counter-clockwise."""
    import av

    stored = _textured(5, 48, 64)
    stored[:, :8, :8] = 255  # a white top-left corner shows which way it turned
    path = tmp_path / "phone.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.options = {"crf": "0"}
        s.set_display_rotation(90)  # counter-clockwise, as VideoFrame.rotation reads it back
        for f in stored:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    _ok(hoicap_cli("capture", "file", str(path), "-o", str(tmp_path / "sess")))
    sess = hoicap.load(tmp_path / "sess")
    cam = sess.camera("cam0")
    assert (cam.width, cam.height) == (48, 64)
    for i in (0, 4):
        got = sess.rgb("cam0", i).astype(int)
        want = np.rot90(stored[i], 1).astype(int)
        assert np.abs(got - want).mean() < 4, i  # lossless but for the YUV 4:2:0 round trip
    assert sess.rgb("cam0", 0)[-4:, :4].min() > 200  # the white corner is now bottom-left


def test_portrait_video_gets_portrait_clips_and_keep_crops_half(synthetic_session, tmp_path):
    """A portrait source (72x96) gives 64x96 clips (--size 96x64 turned), not a centre crop of its middle third:
    the clip image covers >= 85 % of the source frame (with --orientation keep: about half), its reference is
    the source frame resized and cropped, and the clip's meta and the log say which."""
    import cv2

    sess = synthetic_session("pour", frames=4, size="72x96", depth=True, seed=3)
    out = tmp_path / "scan"
    proc = _ok(hoicap_cli("scan", str(sess), "-o", str(out), *FAST, "--clip-frames", "4"))
    assert "portrait source, clip size turned to 64x96" in _log(proc)
    clip = ConditionClip.read(out / "conditions" / "clip_000.npz")
    assert clip.image_size == (64, 96)
    assert clip.params["fit"]["orientation"].startswith("portrait source, clip size turned")
    K_src = hoicap.load(sess).camera("cam0").intrinsics

    def covered(c: ConditionClip) -> float:
        """Fraction of the source frame's pixels that land inside the clip image (through the clips' K)."""
        ys, xs = np.mgrid[0:96, 0:72]
        rays = np.linalg.inv(K_src) @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
        uv = (c.K @ rays)[:2]
        W, H = c.image_size
        return float(np.mean((uv[0] > -0.5) & (uv[0] < W - 0.5) & (uv[1] > -0.5) & (uv[1] < H - 0.5)))

    assert covered(clip) >= 0.85
    ref = hoicap.io.read_rgb(out / "conditions" / "clip_000.png").astype(int)
    src = hoicap.load(sess).rgb("cam0", 0)
    want = cv2.resize(src, (72, 96), interpolation=cv2.INTER_AREA)[:, 4:68].astype(int)  # 8 px cropped
    assert np.abs(ref - want).mean() < 3
    _ok(hoicap_cli("condition", str(out), "--clip-frames", "4", "--size", "96x64", "--no-maps",
                   "--orientation", "keep"))
    kept = ConditionClip.read(out / "conditions" / "clip_000.npz")
    assert kept.image_size == (96, 64) and 0.4 < covered(kept) < 0.6


# -- the tail, short clips ---------------------------------------------------------------------------------
def test_tail_of_a_video_is_listed_with_its_frames(tmp_path):
    """12 frames at 20 fps in clips of 5: two clips, and frames 10..11 listed as skipped (index schema 2),
    in the summary's warnings too."""
    out = tmp_path / "scan"
    proc = _ok(hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), *FAST, "--clip-frames", "5"))
    index = json.loads((out / "conditions" / "index.json").read_text())
    assert index["schema_version"] == 2
    assert [c["scan_frames"] for c in index["clips"]] == [list(range(5)), list(range(5, 10))]
    assert index["skipped"] == [{"name": None, "reason": "tail", "scan_frames": [10, 11], "clip_frames": 2,
                                 "seconds": 0.1}]
    assert "not in any clip: scan frames 10..11 (tail)" in proc.stdout
    # a stride longer than the clip leaves gaps: listed too, each with its frames
    _ok(hoicap_cli("condition", str(out), "--clip-frames", "3", "--stride", "5", "--size", "96x64", "--no-maps"))
    index = json.loads((out / "conditions" / "index.json").read_text())
    assert [c["scan_frames"] for c in index["clips"]] == [[0, 1, 2], [5, 6, 7]]
    assert [(s["reason"], s["scan_frames"], s["clip_frames"]) for s in index["skipped"]] == \
        [("between windows", [3, 4], 2), ("tail", [8, 11], 4)]
    # one window that holds every frame: nothing skipped
    _ok(hoicap_cli("condition", str(out), "--clip-frames", "12", "--size", "96x64", "--no-maps"))
    assert json.loads((out / "conditions" / "index.json").read_text())["skipped"] == []


def test_a_three_frame_clip_is_one_flagged_short_clip(tmp_path):
    out = tmp_path / "scan"
    proc = _ok(hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), *FAST, "--max-frames", "3"))
    clip = ConditionClip.read(out / "conditions" / "clip_000.npz")
    assert clip.num_frames == 3 and clip.flags["short"] == {"frames": 3, "expected": 49}
    assert "condition clips 1: clip_000.npz" in proc.stdout and "clip_000: short" in proc.stdout
    assert "fewer than the 49 of a clip" in _log(proc)


# -- options checked first ---------------------------------------------------------------------------------
@pytest.mark.parametrize("extra, want", [
    (["--object", "pillow:10,20,30"], "cannot read the coordinates of prompt 'pillow:10,20,30'"),
    (["--object", "pillow:30,20,10,40@0"], "the box needs x1 > x0 and y1 > y0"),
    (["--object", "pillow:10,20,30,40@-2"], "frame index @-2 is negative"),
    (["--object", "pillow:10,20,30,40", "--masks", "none"], "--object prompts need a mask tracker"),
    (["--masks", "nowhere"], "--masks must be auto, classical, sam2, none, gt or a folder"),
    (["--hands", "yes"], "--hands must be mediapipe, prompt or off"),
    (["--orientation", "sideways"], "orientation must be 'auto'"),
    (["--intrinsics", "100,100,40"], "give 'fx,fy,cx,cy'"),
])
def test_bad_options_are_refused_before_the_video_is_recorded(tmp_path, extra, want):
    from hoicap.video import write_video

    video = tmp_path / "clip.mp4"
    write_video(video, _textured(4, 48, 64), 20)
    out = tmp_path / "out"
    _one_error(hoicap_cli("scan", str(video), "-o", str(out), *extra), want)
    assert not out.exists()  # nothing recorded, no stage ran


# -- what the summary and the diagnoses say ------------------------------------------------------------------
def test_summary_counts_hand_and_object_points_not_the_background(tmp_path):
    out = tmp_path / "scan"
    proc = _ok(hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), *FAST, "--clip-frames", "6"))
    scan = Scan.read(out)
    labs = [scan.points(i).labels for i in range(len(scan))]
    fg = [int((lab > 0).sum()) for lab in labs]
    bg = [int((lab == 0).sum()) for lab in labs]
    assert min(bg) > 0  # the sensor's background points are in the scan ...
    hands = sum(bool(np.isin(lab, [1, 2]).any()) for lab in labs)
    assert 0 < hands < len(scan)  # the sensor misses the hand in some frames (its fingers are thin at 160x120)
    assert f"with hand points {hands}, with object points {len(scan)}" in proc.stdout
    # ... but not in the median the summary prints
    assert f"median hand/object points per frame with points {int(np.median(fg)):,} (background, not in " \
           f"clips: {int(np.median(bg)):,})" in proc.stdout
    assert "poses: rig (" in proc.stdout  # the pose path and its reason


def test_no_confident_depth_on_full_masks_is_said_with_its_numbers(tmp_path):
    """The masks are full; the synthetic sensor's confidence is at most 0.81, so a 0.9 cutoff keeps nothing:
    the error says that (with the confidence it found), not that the masks are empty."""
    out = tmp_path / "scan"
    line = _one_error(hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), *FAST,
                                 "--clip-frames", "6", "--min-confidence", "0.9"),
                      "but none has depth confidence >= 0.9 (depth: sensor; median 0.")
    assert "masks are empty" not in line and "hand/object pixels in the 12 frames checked" in line
    scan = Scan.read(out)
    c = np.concatenate([scan.depth(i)[1][scan.masks(i) > 0] for i in range(len(scan))])
    assert f"max {c.max():.3f})" in line


def test_masks_none_is_diagnosed_as_no_mask_stage(tmp_path):
    _one_error(hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(tmp_path / "scan"), "--masks",
                          "none", "--size", "96x64", "--no-report", "--clip-frames", "6"),
               "the masks are empty: 0 hand/object pixels in the 12 frames checked (the mask stage did not run")


def test_a_video_without_hands_labels_no_hand_and_says_so(tmp_path):
    """No hand in the video: MediaPipe runs (and its import prints no protobuf error), no pixel or point is
    labelled a hand, and the one error line says the detector found none; progress lines go to stderr."""
    from hoicap.video import write_video

    video = tmp_path / "table.mp4"
    write_video(video, _textured(12, 120, 160), 20)
    out = tmp_path / "scan"
    proc = hoicap_cli("scan", str(video), "-o", str(out), "--poses", "rig", "--depth", "hand-lift",
                      "--intrinsics", "150,150,80,60", "--size", "96x64", "--clip-frames", "8", "--no-report")
    _one_error(proc, "the hand detector (mediapipe) found a hand in none of the 12 frames")
    assert "GetPrototype" not in proc.stdout + proc.stderr
    assert "hand landmarks: 12/12" in proc.stderr and "hand landmarks" not in proc.stdout
    scan = Scan.read(out)
    for i in range(len(scan)):
        assert not np.isin(scan.masks(i), [1, 2]).any()
        if (out / "points" / f"{scan.frame_names[i]}.npz").is_file():
            assert not np.isin(scan.points(i).labels, [1, 2]).any()


# -- the report ------------------------------------------------------------------------------------------------
def test_report_shows_the_pose_decision_and_its_evidence(tmp_path):
    """The report renders the poses stage's source and why, and a ``camera_motion`` record key by key, whatever
    its keys (the record another stage adds)."""
    from hoicap.condition.report import write_report
    from hoicap.formats.scan import ScanWriter

    out = tmp_path / "scan"
    _ok(hoicap_cli("scan", str(FIXTURES / "pour_rgbd_1cam"), "-o", str(out), *FAST, "--clip-frames", "6"))
    page = write_report(out).read_text()
    assert "pose path" in page and "a static calibrated camera" in page and "camera motion" not in page
    w = ScanWriter.open(out)
    w.doc.stages["poses"].info["camera_motion"] = {"decision": "static", "background_parallax_px": 0.21,
                                                   "evidence": {"frames": 12, "tracks": 140}}
    w.save()
    page = write_report(out).read_text()
    for text in ("camera motion", "<b>decision</b>: static", "<b>background_parallax_px</b>: 0.21",
                 "<b>tracks</b>: 140"):
        assert text in page, text
    scan = Scan.read(out)
    hands = sum(bool(np.isin(scan.points(i).labels, [1, 2]).any()) for i in range(12))
    assert f"hands in {hands} of 12 frames, objects in 12" in page
