"""The page, ``SCAN/report.html``: its sections rendered from the scan and the written assets, filled into
``templates/report.html`` (with ``report.css`` and ``report.js`` inlined) by :class:`string.Template`."""

from __future__ import annotations

import datetime as _dt
import html
import json
from dataclasses import dataclass, field
from importlib import resources
from string import Template
from typing import Any

import numpy as np

from hoicap.condition.report.colors import label_color
from hoicap.condition.report.stats import with_points
from hoicap.conventions import CONDITION_POINTS, FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.formats.scan import Scan

REPORT_FILE = "report.html"
REPORT_DIR = "report"
#: the page's title once its scripts ran (a headless check waits for it)
READY_TITLE = "hoicap scan report (ready)"
#: the 2D condition map videos a clip section links, by file suffix ("" is the clip's RGB video)
CLIP_VIDEOS = ("", "_normals", "_segmentation", "_skeleton", "_tracking")


@dataclass
class Assets:
    """What was written under ``SCAN/report/`` for the page to show."""

    plots: list[str]  # plot file names
    sheet: dict[str, Any]  # the scan sheet's frames and whether it has masks
    images_available: bool  # RGB from the scan's session
    images_why: str  # why not
    clips: list[dict[str, Any]] | None  # the condition index's entries (None: no index)
    canvas: tuple[int, int]  # the 3D viewer's canvas (W, H) in pixels
    clip_info: list[dict[str, Any]] = field(default_factory=list)  # per readable clip, from its sheet
    clip_errors: list[tuple[str, str]] = field(default_factory=list)  # (clip name, why it cannot be read)
    ply_links: dict[int, str] = field(default_factory=dict)  # {frame index: relative link}


def template(name: str) -> str:
    """The text of ``templates/<name>``, shipped as package data."""
    return resources.files(__package__).joinpath("templates", name).read_text(encoding="utf-8")


def render_page(scan: Scan, stats: list[dict[str, Any]], assets: Assets) -> str:
    """The whole page (no trailing newline), its sections joined by newlines."""
    legend = _legend_html(scan)
    sections = [_summary_html(scan, stats, legend), "<h2>Stages</h2>", _stages_html(scan)]
    if scan.doc.flags:
        sections.append("<h2>Flagged frames</h2><table><tr><th>frame</th><th>reasons</th></tr>" + "".join(
            f"<tr><td>{_e(k)}</td><td>{_e('; '.join(v))}</td></tr>" for k, v in scan.doc.flags.items()) + "</table>")
    sections.append("<h2>Points and confidence</h2>")
    sections += [f"<img class='plot' src='{REPORT_DIR}/{p}' alt='{p}'>" for p in assets.plots] or [
        "<p>No frame has points yet (the points stage has not run), or matplotlib is missing.</p>"]
    sections.append(_scan_frames_html(assets, legend))
    sections += _clips_html(scan, assets)
    page = Template(template("report.html")).substitute(
        name=_e(scan.root.name), css=template("report.css"), js=template("report.js"), report_dir=REPORT_DIR,
        written=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), sections="\n".join(sections),
        canvas_width=assets.canvas[0], canvas_height=assets.canvas[1],
        downloads=_downloads_html(scan, stats, assets.ply_links))
    return page.removesuffix("\n")  # the template file ends with a newline, the page does not


def _legend_html(scan: Scan) -> str:
    return "".join(f"<span><i style='background:rgb{label_color(k)}'></i>{k} {_e(v)}</span>"
                   for k, v in sorted(scan.label_names.items()))


def _summary_html(scan: Scan, stats: list[dict[str, Any]], legend: str) -> str:
    W, H = scan.image_size
    posed = sum(r["posed"] for r in stats)
    counts = [r["points"] for r in with_points(stats)]
    dur = float(scan.timestamps_ns[-1] - scan.timestamps_ns[0]) / 1e9 if len(scan) > 1 else 0.0
    summary = [
        ("scan", _e(scan.root.resolve())), ("input", _e(_short(scan.doc.input, 400))),
        ("camera", f"{_e(scan.doc.camera)}, {W}x{H} px, fx {scan.K[0, 0]:.1f}, fy {scan.K[1, 1]:.1f}"),
        ("frames", f"{len(scan)} ({dur:.2f} s)"),
        ("posed frames", f"{posed} of {len(scan)}" + ("" if posed else " — no poses: points cannot be "
                                                      "projected, COLMAP/nerfstudio exports are unavailable")),
        ("frames with points", f"{len(counts)}" + (f" — min {min(counts)}, median {int(np.median(counts))}, "
                                                   f"max {max(counts)} points (background included)"
                                                   if counts else "")),
        ("hand/object points", _labelled_html(stats)),
        ("pose path", _pose_path_html(scan)),
        *([("depth fit", fit)] if (fit := _depth_fit_html(scan)) else []),
        ("flagged frames", str(len(scan.doc.flags))),
        ("labels", f"<span class='legend'>{legend}</span>" if legend else "none (no masks)"),
        ("sources", _sources_html(scan)),
    ]
    return ("<h2>Summary</h2><table class='kv'>" + "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in summary)
            + "</table>")


def _scan_frames_html(assets: Assets, legend: str) -> str:
    return ("<h2>Scan frames</h2><p class='note'>RGB (from the scan's source session"
            + ("" if assets.images_available else f"; <b>unavailable</b>: {_e(assets.images_why)}")
            + "), masks over RGB" + ("" if assets.sheet["masks"] else " (<b>no masks</b> in this scan)")
            + ", and each frame's points projected with its own pose (hands and objects in their label colour, "
            "background points in their own colour).</p>"
            + (f"<p class='legend'>label colours: {legend}</p>" if legend else "")
            + f"<img class='sheet' src='{REPORT_DIR}/sheet_scan.jpg' alt='scan contact sheet'>")


def _clips_html(scan: Scan, assets: Assets) -> list[str]:
    out = ["<h2>Condition clips</h2>"]
    if assets.clips is None:
        out.append("<p>No condition clips yet (<code>conditions/index.json</code> not found): <code>hoicap "
                   "scan</code> builds them.</p>")
    elif not assets.clips:
        out.append("<p>The condition index lists no clips.</p>")
    out += [_clip_html(scan, c) for c in assets.clip_info]
    out += [f"<h3>{_e(n)}</h3><p><b>cannot be read</b>: {_e(err)}</p>" for n, err in assets.clip_errors]
    return out


def _clip_html(scan: Scan, c: dict[str, Any]) -> str:
    n = c["name"]
    videos = [f"<a href='conditions/{_e(n)}{suf}.mp4'>{(suf or '_rgb')[1:]}</a>"
              for suf in CLIP_VIDEOS if (scan.root / "conditions" / f"{n}{suf}.mp4").is_file()]
    return (
        f"<h3>{_e(n)}</h3><table class='kv'><tr><td>frames</td><td>{c['frames']} at {c['fps']:g} fps, "
        f"{c['size'][0]}x{c['size'][1]}</td></tr><tr><td>prompt</td><td>{_e(c['prompt']) or '—'}</td></tr>"
        f"<tr><td>real points per frame</td><td>min {c['n_real'][0]}, median {c['n_real'][1]}, max "
        f"{c['n_real'][2]} (of {CONDITION_POINTS})</td></tr><tr><td>flags</td><td>"
        f"{_e(_short(c['flags'], 400)) if c['flags'] else '—'}"
        f"</td></tr><tr><td>files</td><td><a href='conditions/{_e(n)}.npz'>{_e(n)}.npz</a> "
        + (f"<a href='conditions/{_e(c['reference'])}'>reference</a> " if c["reference"] else "")
        + " ".join(videos) + "</td></tr></table>"
        + "<p class='note'>RGB (the clip's video), masks (its segmentation map, else the scan's masks), its "
        f"{CONDITION_POINTS:,} points projected with the clip's K and poses" + "".join(f", {m}" for m in c["maps"])
        + ".</p>" + f"<img class='sheet' src='{REPORT_DIR}/sheet_{_e(n)}.jpg' alt='contact sheet {_e(n)}'>")


def _downloads_html(scan: Scan, stats: list[dict[str, Any]], ply_links: dict[int, str]) -> str:
    return "<h2>Frames and PLY downloads</h2>" + (
        "<p class='note'>PLY: binary little-endian; x, y, z float32 (world, metres), red, green, blue uchar, "
        "confidence float32, label uchar (Open3D, MeshLab, CloudCompare read it).</p>" if ply_links else
        "<p class='note'>No PLY files (no frame has points, or the report was written without them).</p>") \
        + f"<div class='frames-wrap'>{_frames_html(scan, stats, ply_links)}</div>"


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _short(v: Any, limit: int = 160) -> str:
    s = v if isinstance(v, str) else json.dumps(v, default=str)
    return s if len(s) <= limit else s[:limit - 1] + "…"


def _duration(rec: Any) -> str:
    try:
        a, b = _dt.datetime.fromisoformat(rec.started), _dt.datetime.fromisoformat(rec.finished)
        return f"{(b - a).total_seconds():.0f} s"
    except (TypeError, ValueError):
        return ""


def _stages_html(scan: Scan) -> str:
    if not scan.stages:
        return "<p>No stage has run.</p>"
    rows = []
    for name, rec in scan.stages.items():
        chosen = {k: rec.inputs[k] for k in ("source", "kind", "why", "note") if k in rec.inputs}
        info = ", ".join(f"{k}: {_short(v, 60)}" for k, v in rec.info.items())
        rows.append(
            f"<tr class='st-{_e(rec.status)}'><td><b>{_e(name)}</b></td><td class='status'>{_e(rec.status)}</td>"
            f"<td>{_e(_duration(rec))}</td><td>{_e(_short(chosen, 300)) if chosen else ''}</td>"
            f"<td>{_e(_short(info, 300))}</td><td><details><summary>config, inputs</summary><pre>"
            f"{_e(json.dumps({'config': rec.config, 'inputs': rec.inputs}, indent=1, default=str)[:20000])}"
            "</pre></details></td></tr>")
    return ("<table><tr><th>stage</th><th>status</th><th>time</th><th>what it chose, and why</th>"
            "<th>measured</th><th></th></tr>" + "".join(rows) + "</table>")


def _sources_html(scan: Scan) -> str:
    out = []
    for stage in ("poses", "depth", "masks"):
        rec = scan.stages.get(stage)
        if rec is None:
            out.append(f"<li><b>{stage}</b>: not run</li>")
            continue
        src = rec.inputs.get("source") or rec.inputs.get("kind") or rec.config.get("source") or "?"
        why = rec.inputs.get("why") or rec.inputs.get("note") or ""
        out.append(f"<li><b>{stage}</b>: <code>{_e(src)}</code>{' — ' + _e(why) if why else ''}</li>")
    return "<ul>" + "".join(out) + "</ul>"


def _labelled_html(stats: list[dict[str, Any]]) -> str:
    """Frames with hand points, with object points, and the median hand/object (label > 0) points per frame."""
    rows = [r for r in stats if r["points"] is not None]
    if not rows:
        return "—"
    lab = [sum(v for k, v in r["by_label"].items() if k > 0) for r in rows]
    hands = sum(any(k in HAND_LABELS and v for k, v in r["by_label"].items()) for r in rows)
    objects = sum(any(k >= FIRST_OBJECT_LABEL and v for k, v in r["by_label"].items()) for r in rows)
    have = [n for n in lab if n]
    med = f", median {int(np.median(have)):,} per frame that has any" if have else ""
    return f"hands in {hands} of {len(stats)} frames, objects in {objects}{med}"


def _kv_html(d: dict[str, Any]) -> str:
    """A dict as ``key: value`` items (nested dicts nested), whatever keys it has."""
    items = []
    for k, v in d.items():
        val = _kv_html(v) if isinstance(v, dict) and v else _e(_short(v, 200))
        items.append(f"<li><b>{_e(k)}</b>: {val}</li>")
    return "<ul class='kv-list'>" + "".join(items) + "</ul>"


def _pose_path_html(scan: Scan) -> str:
    """The poses stage's decision: its source and ``why``, and the camera-motion evidence when recorded
    (``info["camera_motion"]``: a decision and the numbers behind it, rendered key by key)."""
    rec = scan.stages.get("poses")
    if rec is None:
        return "the poses stage has not run"
    src = rec.inputs.get("source") or rec.config.get("source") or "?"
    requested = rec.inputs.get("requested")
    out = f"<code>{_e(src)}</code>" + (f" (requested: {_e(requested)})" if requested and requested != src else "")
    if rec.inputs.get("why"):
        out += f" — {_e(rec.inputs['why'])}"
    motion = rec.info.get("camera_motion")
    if isinstance(motion, dict) and motion:
        out += "<br>camera motion:" + _kv_html(motion)
    elif motion is not None:
        out += f"<br>camera motion: {_e(_short(motion, 300))}"
    return out


def _depth_fit_html(scan: Scan) -> str:
    """Learned / imported depth's metric fit (``depth.info.metric_fit``): its map, residual and units, and key by
    key the clues per source and the missing ones; '' when the depth had no fit."""
    rec = scan.stages.get("depth")
    fit = rec.info.get("metric_fit") if rec is not None else None
    if not isinstance(fit, dict) or "clues" not in fit:
        return ""
    more = {"clues": fit["clues"], **({"missing clues": fit["missing_clues"]} if fit.get("missing_clues") else {})}
    return (f"<code>{_e(fit.get('map', fit.get('model', '?')))}</code>, residual "
            f"{_e(fit.get('residual_median_rel', '—'))}, units {_e(fit.get('units', '?'))}" + _kv_html(more))


def _frames_html(scan: Scan, stats: list[dict[str, Any]], ply: dict[int, str]) -> str:
    rows = []
    for r in stats:
        link = f"<a href='{_e(ply[r['index']])}' download>PLY</a>" if r["index"] in ply else ""
        rows.append(f"<tr{' class=flagged' if r['flags'] else ''}><td>{r['index']}</td><td>{_e(r['name'])}</td>"
                    f"<td>{r['t_s']:.3f}</td><td>{'yes' if r['posed'] else '<b>no</b>'}</td>"
                    f"<td>{'' if r['points'] is None else r['points']}</td><td>{_e('; '.join(r['flags']))}</td>"
                    f"<td>{link}</td></tr>")
    return ("<table class='frames'><tr><th>#</th><th>frame</th><th>t (s)</th><th>posed</th><th>points</th>"
            "<th>flags</th><th>download</th></tr>" + "".join(rows) + "</table>")
