"""scan/report.html: its files, its contents for full and bare scans, and a headless-Chromium run of its scripts."""

from __future__ import annotations

import base64
import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hoicap.condition.report import write_report
from hoicap.condition.report.page import template
from hoicap.condition.report.stats import even
from hoicap.conventions import CONDITION_POINTS
from hoicap.errors import InputError, NotFoundError
from hoicap.formats.scan import Scan
from hoicap.video import write_video

from .chromium import chromium_render, find_chromium, page_state
from .test_export import N_FRAMES, UNPOSED, add_clips, make_scan

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def session(synthetic_session: Callable[..., Path]) -> Path:
    return synthetic_session(frames=N_FRAMES, size="64x48")


@pytest.fixture
def full_scan(tmp_path: Path, session: Path) -> Path:
    root = make_scan(tmp_path / "full", session)
    add_clips(root, n_clips=1, size=(96, 72))
    for suffix in ("", "_tracking"):  # videos the lead's builder writes beside the clip
        write_video(root / "conditions" / f"clip_000{suffix}.mp4",
                    np.full((N_FRAMES - 1, 72, 96, 3), 120, np.uint8), 20.0)
    return root


@pytest.fixture
def bare_scan(tmp_path: Path) -> Path:
    """No RGB session, no masks, no poses, no points, no clips."""
    return make_scan(tmp_path / "bare", None, posed=False, masks=False, points=False)


def _data(root: Path) -> dict:
    text = (root / "report" / "data.js").read_text()
    assert text.startswith("window.HOICAP_REPORT = ") and text.rstrip().endswith(";")
    return json.loads(text[len("window.HOICAP_REPORT = "):].rstrip().rstrip(";"))


def test_full_report_files_and_contents(full_scan: Path) -> None:
    out = write_report(full_scan, viewer_frames=2, viewer_points=100)
    assert out == full_scan / "report.html"
    page = out.read_text()
    for asset in ("data.js", "points_per_frame.png", "confidence.png", "sheet_scan.jpg", "sheet_clip_000.jpg"):
        assert (full_scan / "report" / asset).is_file(), asset
        assert f"report/{asset}" in page
    # offline: nothing from the network, no fetch() (Chromium blocks it on file://)
    js = (full_scan / "report" / "data.js").read_text()
    assert not re.search(r"(src|href)=['\"]?(https?:)?//", page) and "fetch(" not in page + js
    scan = Scan.read(full_scan)
    for name in ("frames", "poses", "masks", "points"):
        assert f"<td><b>{name}</b></td>" in page
    assert f"{N_FRAMES - 1} of {N_FRAMES}" in page  # posed frames
    assert "ground truth" in page  # the pose source's "why"
    # every PLY link resolves to the frame's points
    links = re.findall(r"href='(report/ply/[^']+)'", page)
    assert len(links) == N_FRAMES
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(full_scan / links[1]))
    np.testing.assert_array_equal(np.asarray(pc.points, np.float32), scan.points(1).xyz)
    # clip section: its files linked, the sheet drawn at the clip's size
    assert "conditions/clip_000.npz" in page and "conditions/clip_000_tracking.mp4" in page
    assert "pour the mug" in page
    # the viewer's data decode to the scan's points (subsampled, seeded)
    data = _data(full_scan)
    assert len(data["frames"]) == 2
    f0 = data["frames"][0]
    xyz = np.frombuffer(base64.b64decode(f0["xyz"]), "<f4").reshape(-1, 3)
    p = scan.points(f0["index"])
    assert f0["n"] == len(xyz) == 100 and f0["total"] == len(p)
    assert {tuple(r) for r in xyz} <= {tuple(r) for r in p.xyz}
    assert f0["cam_from_world"] == scan.cam_from_world[f0["index"]].tolist()


def test_report_of_a_bare_scan_says_what_is_missing(bare_scan: Path) -> None:
    page = write_report(bare_scan).read_text()
    assert "No condition clips yet" in page
    assert "no masks" in page and "unavailable" in page and "0 of 4" in page
    assert "No frame has points" in page
    assert _data(bare_scan)["frames"] == []
    assert not (bare_scan / "report" / "ply").exists() or not any((bare_scan / "report" / "ply").iterdir())


def test_rewriting_replaces_the_report(full_scan: Path) -> None:
    write_report(full_scan)
    (full_scan / "report" / "stale.txt").write_text("old")
    write_report(full_scan, ply=False)
    assert not (full_scan / "report" / "stale.txt").exists()
    assert "report/ply/" not in (full_scan / "report.html").read_text()
    assert not list(full_scan.glob(".report.*"))


@pytest.mark.skipif(find_chromium() is None, reason="needs Chromium (apt-get install -y chromium)")
@pytest.mark.parametrize("which", ["full_scan", "bare_scan"])
def test_page_scripts_run_in_headless_chromium(which: str, request: pytest.FixtureRequest) -> None:
    root = request.getfixturevalue(which)
    dom = chromium_render(write_report(root, viewer_frames=2), window=(1280, 1600))
    state = page_state(dom)
    assert state.errors == "" and state.ready
    if which == "full_scan":
        # frame 0's camera is the viewer's start: all its points project inside the image, nearly all are drawn
        assert state.drawn is not None and state.drawn > 0.9 * 300
    else:
        assert state.drawn is None and "no frame has points" in dom


def test_an_unreadable_clip_is_reported_not_fatal(full_scan: Path) -> None:
    (full_scan / "conditions" / "clip_000.npz").write_bytes(b"truncated")
    page = write_report(full_scan, ply=False).read_text()
    assert "<h3>clip_000</h3><p><b>cannot be read</b>" in page and "truncated or corrupt" in page


def test_the_page_inlines_its_packaged_templates(full_scan: Path) -> None:
    page = write_report(full_scan, ply=False).read_text()
    css, js = template("report.css"), template("report.js")
    assert f"<style>\n{css}</style>" in page and f"<script>\n{js}</script></body></html>" in page
    assert "window.addEventListener(\"error\"" in page.split("</head>")[0]  # the error hook runs before the rest
    assert page.endswith("</html>") and "${" not in page  # every placeholder filled
    assert f"(of {CONDITION_POINTS})" in page and f"its {CONDITION_POINTS:,} points projected" in page


def test_the_report_reads_the_scan_through_its_format(full_scan: Path) -> None:
    """Scan access is hoicap.formats.scan's; the exporter is imported only to write the PLY downloads."""
    code = ("import sys; from hoicap.condition.report import write_report; write_report(sys.argv[1], ply=False); "
            "print('exporter imported:', 'hoicap.condition.export' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code, str(full_scan)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == "exporter imported: False"


def test_scan_format_says_which_frames_are_posed_and_have_points(full_scan: Path, bare_scan: Path) -> None:
    full, bare = Scan.read(full_scan), Scan.read(bare_scan)
    np.testing.assert_array_equal(full.posed, np.arange(N_FRAMES) != UNPOSED)
    assert full.posed.dtype == bool and not bare.posed.any()
    assert all(full.has_points(i) for i in range(N_FRAMES)) and not any(bare.has_points(i) for i in range(N_FRAMES))
    (full_scan / "points" / f"{full.frame_names[1]}.npz").unlink()
    assert not full.has_points(1) and full.has_points(2)
    with pytest.raises(InputError, match="out of range"):
        full.has_points(N_FRAMES)


def test_a_folder_that_is_not_a_scan_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(NotFoundError):
        write_report(tmp_path / "missing")
    with pytest.raises(InputError, match="is not a scan"):
        write_report(tmp_path)


def _screenshot_script(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "bench" / "report_screenshot.py"), *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.skipif(find_chromium() is None, reason="needs Chromium (apt-get install -y chromium)")
def test_the_screenshot_script_writes_and_checks_a_report(full_scan: Path, tmp_path: Path) -> None:
    png = tmp_path / "shot.png"
    res = _screenshot_script(str(full_scan), "--write", "--out", str(png), "--size", "800x600")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "ready marker: True" in res.stdout and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_screenshot_script_rejects_a_folder_that_is_not_a_scan(tmp_path: Path) -> None:
    res = _screenshot_script(str(tmp_path), "--out", str(tmp_path / "x.png"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines() == [f"error: {tmp_path} is not a scan (no manifest.json); give the "
                                               "folder `hoicap reconstruct` or `hoicap scan` wrote"]


def test_even_picks_spread_over_the_frames_ends_included() -> None:
    assert even(10, 4) == [0, 3, 6, 9]
    assert even(3, 8) == [0, 1, 2]  # fewer frames than columns: every frame once
    assert even(1, 8) == [0] and even(0, 8) == []
