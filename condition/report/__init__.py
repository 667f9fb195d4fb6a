"""``SCAN/report.html``: a static, offline report of a scan (works from ``file://``; no CDN, no fetch()).

``write_report(scan_root)`` writes ``SCAN/report.html`` and its assets under ``SCAN/report/``:

* ``data.js`` — the page's data (``window.HOICAP_REPORT``): the 3D viewer's points as base64 arrays. It is a
  ``<script src>``, not a fetch(), so Chromium's file:// rules do not block it.
* ``points_per_frame.png``, ``confidence.png`` — matplotlib plots (points per frame by label, flagged and
  unposed frames marked; the points' confidence histogram and per-frame median).
* ``sheet_scan.jpg`` and ``sheet_<clip>.jpg`` — contact sheets: RGB, masks over RGB, points projected over
  RGB (coloured by label), for evenly spaced frames of the scan and of every condition clip.
* ``ply/<frame>.ply`` — per-frame PLY downloads (the ``ply`` exporter's files).

The page states the scan's summary (frames, posed frames, every stage with its status, what it chose and why,
flagged frames) from ``manifest.json``. It copes with a scan that has no condition clips, no masks, no poses
or no RGB session beside it (each section says what is missing). The report folder is built beside the scan's
files and swapped in when complete; ``report.html`` is written last.

Modules: ``stats`` (per-frame statistics), ``plots``, ``sheets`` (contact sheets), ``viewer`` (``data.js``),
``page`` (the HTML, from ``templates/report.{html,css,js}``, shipped as package data), ``colors``. The scan is
read through :mod:`hoicap.formats.scan` (``open_scan``, ``ScanImages``, ``read_condition_index``).
"""

from __future__ import annotations

from pathlib import Path

from hoicap import io as hio
from hoicap.condition.report.colors import label_color
from hoicap.condition.report.page import READY_TITLE, REPORT_DIR, REPORT_FILE, Assets, render_page
from hoicap.condition.report.plots import write_plots
from hoicap.condition.report.sheets import clip_sheet, scan_sheet
from hoicap.condition.report.stats import frame_stats
from hoicap.condition.report.viewer import canvas_size, write_data_js
from hoicap.formats.scan import Scan, ScanImages, open_scan, read_condition_index
from hoicap.log import get_logger

__all__ = ["READY_TITLE", "REPORT_DIR", "REPORT_FILE", "label_color", "write_report"]

log = get_logger("report")


def write_report(scan_root: str | Path, *, columns: int = 8, viewer_frames: int = 6, viewer_points: int = 30_000,
                 ply: bool = True, seed: int = 0) -> Path:
    """Write ``SCAN/report.html`` and ``SCAN/report/``; returns the HTML file.

    ``columns``: frames per contact sheet. ``viewer_frames``: frames selectable in the 3D viewer (evenly spaced
    among frames with points), each subsampled to ``viewer_points`` (seeded). ``ply``: write per-frame PLY
    downloads (about 17 bytes per point).
    """
    scan = open_scan(scan_root)
    root = scan.root
    with hio.atomic_directory(root / REPORT_DIR) as tmp:
        body = _build(scan, tmp, columns=columns, viewer_frames=viewer_frames, viewer_points=viewer_points,
                      ply=ply, seed=seed)
    out = root / REPORT_FILE
    hio.atomic_write_bytes(out, body.encode("utf-8"))
    log.info("report: %s", out)
    return out


def _build(scan: Scan, tmp: Path, *, columns: int, viewer_frames: int, viewer_points: int, ply: bool,
           seed: int) -> str:
    """Write the assets into ``tmp`` (the report folder being built); returns the page."""
    stats = frame_stats(scan)
    images = ScanImages(scan)
    clips = read_condition_index(scan.root)
    plots = write_plots(scan, stats, tmp)
    assets = Assets(plots=plots, sheet=scan_sheet(scan, images, columns, tmp / "sheet_scan.jpg"),
                    images_available=images.available, images_why=images.why, clips=clips,
                    canvas=canvas_size(scan.image_size))
    for entry in clips or []:
        try:
            assets.clip_info.append(clip_sheet(scan, images, entry, columns, tmp / f"sheet_{entry['name']}.jpg"))
        except (ValueError, FileNotFoundError) as e:  # FormatError / NotFoundError: say so in the page
            assets.clip_errors.append((entry.get("name", "?"), str(e)))
    if ply:
        from hoicap.condition.export import export_ply_frames  # the PLY downloads are the ply exporter's files

        assets.ply_links = {i: f"{REPORT_DIR}/ply/{p.name}" for i, p in export_ply_frames(scan, tmp / "ply").items()}
    write_data_js(tmp / "data.js", scan, stats, ready_title=READY_TITLE, frames=viewer_frames,
                  max_points=viewer_points, seed=seed)
    return render_page(scan, stats, assets)
