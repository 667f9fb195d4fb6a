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
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.formats.scan import Scan
from hoicap.log import get_logger

log = get_logger("report")

REPORT_FILE = "report.html"
REPORT_DIR = "report"
READY_TITLE = "hoicap scan report (ready)"

BACKGROUND_COLOR = (150, 150, 150)  # label 0 in the report (the segmentation maps draw it black)


def label_color(label: int) -> tuple[int, int, int]:
    """The report's colour of a label: the segmentation maps' colours (hoicap.condition.maps), grey for 0."""
    from hoicap.condition.maps import label_color as map_color

    return BACKGROUND_COLOR if label == 0 else map_color(label)


def _palette() -> np.ndarray:
    return np.array([label_color(k) for k in range(256)], dtype=np.uint8)


# -- per-frame statistics ------------------------------------------------------------------------------------
def _frame_stats(scan: Scan) -> list[dict[str, Any]]:
    from hoicap.condition.export import has_points, posed_mask

    posed = posed_mask(scan)
    rows = []
    for i, name in enumerate(scan.frame_names):
        row: dict[str, Any] = {"index": i, "name": name, "posed": bool(posed[i]),
                               "t_s": float(scan.timestamps_ns[i] - scan.timestamps_ns[0]) / 1e9,
                               "flags": scan.doc.flags.get(name, []), "points": None}
        if has_points(scan, i):
            p = scan.points(i)
            labs, counts = np.unique(p.labels, return_counts=True)
            row.update(points=len(p), by_label={int(k): int(v) for k, v in zip(labs, counts, strict=True)},
                       conf_median=float(np.median(p.confidence)) if len(p) else None,
                       conf_hist=np.histogram(p.confidence, bins=20, range=(0, 1))[0])
        rows.append(row)
    return rows


# -- plots --------------------------------------------------------------------------------------------------
def _plots(scan: Scan, stats: list[dict[str, Any]], folder: Path) -> list[str]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        log.warning("report: plots skipped; they need `pip install matplotlib`")
        return []
    have = [r for r in stats if r["points"] is not None]
    if not have:
        return []
    written = []
    x = np.array([r["index"] for r in have])
    fig, ax = plt.subplots(figsize=(10, 3.2), dpi=100)
    ax.plot(x, [r["points"] for r in have], color="black", lw=1.5, label="all points")
    labels = sorted({k for r in have for k in r["by_label"]})
    for k in labels:
        name = "background" if k == 0 else scan.label_names.get(k, str(k))
        ax.plot(x, [r["by_label"].get(k, 0) for r in have], lw=1.2, color=np.array(label_color(k)) / 255,
                label=f"{k} {name}")
    for r in stats:
        if not r["posed"]:
            ax.axvspan(r["index"] - 0.5, r["index"] + 0.5, color="0.85", lw=0)
        if r["flags"]:
            ax.axvline(r["index"], color="red", lw=0.8, ls=":")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("frame")
    ax.set_ylabel("points")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_ylim(bottom=0)  # counts: no negative decades
    ax.set_xlim(-0.5, len(scan) - 0.5)
    ax.set_title("points per frame by label (grey: unposed frame, red dotted: flagged frame)", fontsize=10)
    ax.legend(fontsize=8, ncol=min(len(labels) + 1, 6), loc="lower right")
    fig.tight_layout()
    fig.savefig(folder / "points_per_frame.png")
    plt.close(fig)
    written.append("points_per_frame.png")

    hist = np.sum([r["conf_hist"] for r in have], axis=0)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.0), dpi=100)
    a1.bar(np.linspace(0.025, 0.975, 20), hist, width=0.045, color="#4a7")
    a1.set_xlabel("point confidence (0..1)")
    a1.set_ylabel("points, all frames")
    a1.set_title("confidence of the kept points", fontsize=10)
    a2.plot(x, [r["conf_median"] if r["conf_median"] is not None else np.nan for r in have], color="#4a7")
    a2.set_ylim(0, 1.02)
    a2.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    a2.set_xlabel("frame")
    a2.set_ylabel("median confidence")
    a2.set_title("per-frame median point confidence", fontsize=10)
    fig.tight_layout()
    fig.savefig(folder / "confidence.png")
    plt.close(fig)
    written.append("confidence.png")
    return written


# -- contact sheets -----------------------------------------------------------------------------------------
def _resize(img: np.ndarray, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    import cv2

    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def _placeholder(size: tuple[int, int], text: str) -> np.ndarray:
    import cv2

    w, h = size
    tile = np.full((h, w, 3), 40, dtype=np.uint8)
    cv2.putText(tile, text, (6, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (200, 200, 200), 1, cv2.LINE_AA)
    return tile


def _mask_overlay(rgb: np.ndarray | None, mask: np.ndarray) -> np.ndarray:
    col = _palette()[mask].astype(np.float32)
    base = (rgb if rgb is not None else np.zeros(mask.shape + (3,), np.uint8)).astype(np.float32)
    out = np.where((mask > 0)[..., None], 0.45 * base + 0.55 * col, 0.35 * base)
    return np.clip(out, 0, 255).astype(np.uint8)


def _points_overlay(rgb: np.ndarray | None, size: tuple[int, int], K: np.ndarray, cam_from_world: np.ndarray,
                    xyz: np.ndarray, labels: np.ndarray, colors: np.ndarray | None = None) -> np.ndarray:
    """Points [N, 3] projected into an image of ``size`` (W, H), one pixel each: labelled points in their label's
    colour, background points (label 0) in their own RGB (so the row shows where depth gave points)."""
    from hoicap.geometry import project_points

    W, H = size
    img = (rgb.astype(np.float32) * 0.4).astype(np.uint8) if rgb is not None else np.zeros((H, W, 3), np.uint8)
    if len(xyz):
        uv, z = project_points(K, cam_from_world, xyz)
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        col = _palette()[labels]
        if colors is not None:
            col[labels == 0] = colors[labels == 0]
        order = np.flatnonzero(ok)[np.argsort(labels[ok] > 0, kind="stable")]  # labelled points drawn last
        img[v[order].astype(int), u[order].astype(int)] = col[order]
    return img


def _scale_K(K: np.ndarray, size: tuple[int, int], to: tuple[int, int]) -> np.ndarray:
    """Intrinsics of an image of ``size`` (W, H) resized to ``to`` (pixel centres at integers)."""
    sx, sy = to[0] / size[0], to[1] / size[1]
    return np.array([[K[0, 0] * sx, 0, (K[0, 2] + 0.5) * sx - 0.5], [0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5],
                     [0, 0, 1.0]])


def _compose_sheet(rows: list[tuple[str, list[np.ndarray]]], captions: list[str], path: Path) -> None:
    import cv2

    th, tw = rows[0][1][0].shape[:2]
    label_w, cap_h, pad = 86, 18, 2
    n = len(captions)
    H = cap_h + len(rows) * (th + pad)
    W = label_w + n * (tw + pad)
    sheet = np.full((H, W, 3), 255, dtype=np.uint8)
    for c, cap in enumerate(captions):
        cv2.putText(sheet, cap, (label_w + c * (tw + pad) + 3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    for r, (name, tiles) in enumerate(rows):
        y = cap_h + r * (th + pad)
        cv2.putText(sheet, name, (4, y + th // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        for c, tile in enumerate(tiles):
            x = label_w + c * (tw + pad)
            sheet[y:y + th, x:x + tw] = tile
    hio.atomic_write_bytes(path, cv2.imencode(".jpg", np.ascontiguousarray(sheet[..., ::-1]),
                                              [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())


def _tile_size(image_size: tuple[int, int], columns: int, width: int = 1180) -> tuple[int, int]:
    tw = max(64, min(4 * image_size[0], (width - 86) // columns - 2))  # small images are enlarged to be seen
    return tw, max(1, round(tw * image_size[1] / image_size[0]))


def _even(n: int, k: int) -> list[int]:
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n, k))}) if n else []


def _scan_sheet(scan: Scan, images: Any, columns: int, path: Path) -> dict[str, Any]:
    from hoicap.condition.export import has_points

    frames = _even(len(scan), columns)
    ts = _tile_size(scan.image_size, len(frames))
    rgb_row, mask_row, pts_row = [], [], []
    any_mask = False
    for i in frames:
        rgb = images.rgb(i)
        m = scan.masks(i)
        any_mask |= m is not None
        rgb_row.append(_resize(rgb, ts) if rgb is not None else _placeholder(ts, "no RGB"))
        mask_row.append(_resize(_mask_overlay(rgb, m), ts, nearest=True) if m is not None
                        else _placeholder(ts, "no mask"))
        pose = scan.cam_from_world[i]
        if not np.all(np.isfinite(pose)):
            pts_row.append(_placeholder(ts, "not posed"))
        elif not has_points(scan, i):
            pts_row.append(_placeholder(ts, "no points"))
        else:
            p = scan.points(i)  # drawn at the tile's resolution, so no point is lost to the downscale
            pts_row.append(_points_overlay(rgb_row[-1] if rgb is not None else None, ts,
                                           _scale_K(scan.K, scan.image_size, ts), pose, p.xyz, p.labels, p.colors))
    rows = [("RGB", rgb_row), ("masks", mask_row), ("points", pts_row)]
    _compose_sheet(rows, [scan.frame_names[i] for i in frames], path)
    return {"frames": [scan.frame_names[i] for i in frames], "masks": any_mask}


def _clip_sheet(scan: Scan, images: Any, entry: dict[str, Any], columns: int, path: Path) -> dict[str, Any]:
    from hoicap.formats.condition import ConditionClip
    from hoicap.video import read_video

    clip = ConditionClip.read(scan.root / "conditions" / entry["file"])
    W, H = clip.image_size

    def clip_video(path: Path | None) -> np.ndarray | None:
        if path is None or not path.is_file():
            return None
        v = read_video(path)
        return v if v.shape[1:3] == (H, W) else None

    video = clip_video(clip.video)
    # the clip's own segmentation map (same crop/resize as its RGB); else the scan's masks, when the scan frame
    # maps onto the clip frame by a plain resize (same aspect ratio; a cropped clip would not line up)
    seg = clip_video(scan.root / "conditions" / f"{entry['name']}_segmentation.mp4")
    same_aspect = abs(W / H - scan.image_size[0] / scan.image_size[1]) < 0.01
    scan_frames = entry.get("scan_frames") or []
    picks = _even(clip.num_frames, columns)
    ts = _tile_size((W, H), len(picks))
    world = clip.world_points()
    rgb_row, mask_row, pts_row = [], [], []
    for t in picks:
        sf = int(scan_frames[t]) if t < len(scan_frames) and 0 <= int(scan_frames[t]) < len(scan) else None
        rgb = video[t] if video is not None and t < len(video) else None
        if rgb is None and sf is not None and same_aspect:
            r = images.rgb(sf)
            rgb = _resize(r, (W, H)) if r is not None else None
        rgb_row.append(_resize(rgb, ts) if rgb is not None else _placeholder(ts, "no RGB"))
        m = scan.masks(sf) if sf is not None and same_aspect else None
        if seg is not None and t < len(seg):
            s_t = _resize(seg[t], ts)
            base = rgb_row[-1].astype(np.float32) if rgb is not None else np.zeros_like(s_t, np.float32)
            ink = (s_t.astype(int).sum(axis=2) > 60)[..., None]
            mask_row.append(np.where(ink, 0.45 * base + 0.55 * s_t, 0.35 * base).astype(np.uint8))
        elif m is not None:
            mask_row.append(_resize(_mask_overlay(_resize(rgb, scan.image_size) if rgb is not None else None, m), ts,
                                    nearest=True))
        else:
            mask_row.append(_placeholder(ts, "no mask"))
        keep = clip.labels[t] != 0
        pts_row.append(_points_overlay(rgb_row[-1] if rgb is not None else None, ts, _scale_K(clip.K, (W, H), ts),
                                       clip.cam_from_world[t], world[t][keep], clip.labels[t][keep],
                                       clip.colors[t][keep]))
    rows = [("RGB", rgb_row), ("masks", mask_row), ("points", pts_row)]
    maps = []
    for kind in ("normals", "skeleton", "tracking"):  # the 2D condition maps the builder wrote beside the clip
        v = clip_video(scan.root / "conditions" / f"{entry['name']}_{kind}.mp4")
        if v is not None:
            rows.append((kind, [_resize(v[t], ts) if t < len(v) else _placeholder(ts, "missing") for t in picks]))
            maps.append(kind)
    _compose_sheet(rows,
                   [f"t={t}" + (f" ({scan.frame_names[int(scan_frames[t])]})" if t < len(scan_frames) else "")
                    for t in picks], path)
    return {"name": entry["name"], "frames": clip.num_frames, "fps": clip.fps, "size": list(clip.image_size),
            "prompt": clip.prompt, "n_real": [int(clip.n_real.min()), int(np.median(clip.n_real)),
                                               int(clip.n_real.max())],
            "flags": entry.get("flags") or clip.flags, "reference": clip.reference_name,
            "video_found": video is not None, "segmentation_found": seg is not None, "maps": maps}


# -- the 3D viewer's data -------------------------------------------------------------------------------------
def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _viewer_data(scan: Scan, stats: list[dict[str, Any]], frames: int, max_points: int, seed: int
                 ) -> list[dict[str, Any]]:
    have = [r["index"] for r in stats if r["points"]]
    picks = [have[k] for k in _even(len(have), frames)]
    rng = np.random.default_rng(seed)
    out = []
    for i in picks:
        p = scan.points(i)
        take = np.sort(rng.choice(len(p), max_points, replace=False)) if len(p) > max_points else np.arange(len(p))
        pose = scan.cam_from_world[i]
        out.append({"name": scan.frame_names[i], "index": i, "total": len(p), "n": len(take),
                    "xyz": _b64(p.xyz[take].astype("<f4")), "rgb": _b64(p.colors[take]),
                    "labels": _b64(p.labels[take]),
                    "cam_from_world": pose.tolist() if np.all(np.isfinite(pose)) else None})
    return out


# -- HTML -------------------------------------------------------------------------------------------------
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


_CSS = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1220px;padding:16px;
color:#222;background:#fafafa}
h1{font-size:22px;margin:4px 0 8px}h2{font-size:18px;margin:26px 0 8px;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:6px 0;background:#fff}td,th{border:1px solid #ddd;padding:3px 7px;
text-align:left;vertical-align:top}th{background:#f0f0f0}
.kv td:first-child{font-weight:600;white-space:nowrap}.status{font-weight:600}.st-done .status{color:#186a1e}
.st-failed .status{color:#b00020}.st-running .status{color:#a66a00}tr.flagged{background:#fff3f0}
pre{max-height:300px;overflow:auto;font-size:12px;margin:4px 0}img.sheet,img.plot{max-width:100%;display:block;
margin:6px 0;border:1px solid #ddd}.frames-wrap{max-height:420px;overflow:auto;display:inline-block}
.legend span{display:inline-block;margin-right:12px}.legend i{display:inline-block;width:12px;height:12px;
margin-right:4px;vertical-align:-1px;border-radius:2px}.note{color:#666}
#viewer{background:#111;cursor:grab;display:block;border:1px solid #444}.controls{margin:6px 0}
.controls select,.controls button{margin-right:8px}#js-errors{color:#b00020;white-space:pre-wrap}
"""

_JS = r"""
(function () {
  "use strict";
  var D = window.HOICAP_REPORT;
  var status = document.getElementById("viewer-status");
  function decode(b64) {
    var s = atob(b64), a = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);
    return a;
  }
  function ready(msg) {
    status.textContent = msg;
    document.body.setAttribute("data-report-ready", "1");
    document.title = D.readyTitle;
  }
  var canvas = document.getElementById("viewer");
  if (!D || !D.frames.length) { canvas.style.display = "none"; ready("no frame has points: nothing to view"); return; }
  var ctx = canvas.getContext("2d");
  var W = canvas.width, H = canvas.height;
  var img = ctx.createImageData(W, H), buf32 = new Uint32Array(img.data.buffer), zbuf = new Float32Array(W * H);
  var pal = D.palette, frames = D.frames.map(function (f) {
    var xyz = new Float32Array(decode(f.xyz).buffer), rgb = decode(f.rgb), lab = decode(f.labels);
    var c = [0, 0, 0];
    for (var i = 0; i < f.n; i++) { c[0] += xyz[3 * i]; c[1] += xyz[3 * i + 1]; c[2] += xyz[3 * i + 2]; }
    c = c.map(function (v) { return v / Math.max(f.n, 1); });
    var r = 0;
    for (i = 0; i < f.n; i++) {
      var dx = xyz[3 * i] - c[0], dy = xyz[3 * i + 1] - c[1], dz = xyz[3 * i + 2] - c[2];
      r = Math.max(r, Math.sqrt(dx * dx + dy * dy + dz * dz));
    }
    return {f: f, xyz: xyz, rgb: rgb, lab: lab, center: c, radius: r || 1};
  });
  var cur = 0, mode = "rgb", view = null, background = true;
  function matmul(a, b) {
    var o = [];
    for (var i = 0; i < 3; i++) for (var j = 0; j < 3; j++)
      o.push(a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]);
    return o;
  }
  function rotX(t) { var c = Math.cos(t), s = Math.sin(t); return [1, 0, 0, 0, c, -s, 0, s, c]; }
  function rotY(t) { var c = Math.cos(t), s = Math.sin(t); return [c, 0, s, 0, 1, 0, -s, 0, c]; }
  function resetView() {
    // start exactly at the frame's camera (OpenCV axes: x right, y down, z forward), orbiting the centroid:
    // x_view = R (p - c) + pan + [0, 0, dist], which is cam_from_world p when R = R0 and pan, dist = R0 c + t0
    var F = frames[cur], T = F.f.cam_from_world, c = F.center, R0, pan = [0, 0], dist = 3 * F.radius;
    if (T) {
      R0 = [T[0][0], T[0][1], T[0][2], T[1][0], T[1][1], T[1][2], T[2][0], T[2][1], T[2][2]];
      var q = [0, 1, 2].map(function (r) { return R0[3 * r] * c[0] + R0[3 * r + 1] * c[1] + R0[3 * r + 2] * c[2] +
                                                  T[r][3]; });
      if (q[2] > 0) { pan = [q[0], q[1]]; dist = q[2]; }
    } else { R0 = [1, 0, 0, 0, 1, 0, 0, 0, 1]; }
    view = {R0: R0, yaw: 0, pitch: 0, dist: dist, pan: pan};
  }
  function draw() {
    var F = frames[cur], n = F.f.n, xyz = F.xyz, c = F.center;
    var R = matmul(matmul(rotX(view.pitch), rotY(view.yaw)), view.R0);
    var sc = W / D.imageSize[0], f = D.focal * sc, cx = D.principal[0] * sc, cy = D.principal[1] * sc;
    var near = 1e-3 * view.dist;
    buf32.fill(0xff111111);
    zbuf.fill(Infinity);
    var drawn = 0, s = D.pointSize;
    for (var i = 0; i < n; i++) {
      if (!background && F.lab[i] === 0) continue;
      var x = xyz[3 * i] - c[0], y = xyz[3 * i + 1] - c[1], z = xyz[3 * i + 2] - c[2];
      var X = R[0] * x + R[1] * y + R[2] * z + view.pan[0], Y = R[3] * x + R[4] * y + R[5] * z + view.pan[1];
      var Z = R[6] * x + R[7] * y + R[8] * z + view.dist;
      if (Z < near) continue;
      var u = Math.round(f * X / Z + cx), v = Math.round(f * Y / Z + cy);
      if (u < 0 || v < 0 || u >= W - s || v >= H - s) continue;
      var r, g, b;
      if (mode === "rgb") { r = F.rgb[3 * i]; g = F.rgb[3 * i + 1]; b = F.rgb[3 * i + 2]; }
      else { var p = pal[F.lab[i]]; r = p[0]; g = p[1]; b = p[2]; }
      var col = (0xff << 24) | (b << 16) | (g << 8) | r;
      for (var dv = 0; dv < s; dv++) for (var du = 0; du < s; du++) {
        var k = (v + dv) * W + u + du;
        if (Z < zbuf[k]) { zbuf[k] = Z; buf32[k] = col; }
      }
      drawn++;
    }
    ctx.putImageData(img, 0, 0);
    return drawn;
  }
  function redraw() {
    var drawn = draw(), F = frames[cur].f;
    status.textContent = "frame " + F.name + ": " + drawn + " of " + F.n + " points drawn (" + F.total +
      " in the frame)";
    return drawn;
  }
  var sel = document.getElementById("viewer-frame");
  frames.forEach(function (F, k) {
    var o = document.createElement("option");
    o.value = k; o.textContent = F.f.name + " (" + F.f.total + " points)";
    sel.appendChild(o);
  });
  sel.onchange = function () { cur = +sel.value; resetView(); redraw(); };
  document.getElementById("viewer-color").onchange = function (e) { mode = e.target.value; redraw(); };
  document.getElementById("viewer-bg").onchange = function (e) { background = e.target.checked; redraw(); };
  document.getElementById("viewer-reset").onclick = function () { resetView(); redraw(); };
  var drag = null;
  canvas.addEventListener("mousedown", function (e) {
    drag = {x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2}; e.preventDefault();
  });
  canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  window.addEventListener("mouseup", function () { drag = null; });
  window.addEventListener("mousemove", function (e) {
    if (!drag) return;
    var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      var k = view.dist / (D.focal * W / D.imageSize[0]);
      view.pan[0] += dx * k; view.pan[1] += dy * k;
    } else {
      view.yaw -= dx * 0.01;
      view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + dy * 0.01));
    }
    redraw();
  });
  canvas.addEventListener("wheel", function (e) {
    view.dist *= Math.exp(e.deltaY * 0.001); e.preventDefault(); redraw();
  }, {passive: false});
  resetView();
  // an initial view from the URL: report.html#frame=2&yaw=0.8&pitch=0.3&zoom=1.5&color=label
  var h = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var p = kv.split("="); if (p[0]) h[p[0]] = decodeURIComponent(p[1] || "");
  });
  if (h.frame && +h.frame < frames.length) { cur = +h.frame; sel.value = String(cur); resetView(); }
  if (h.color === "label" || h.color === "rgb") {
    mode = h.color; document.getElementById("viewer-color").value = mode;
  }
  if (h.yaw) view.yaw = +h.yaw || 0;
  if (h.pitch) view.pitch = +h.pitch || 0;
  if (h.zoom) view.dist /= (+h.zoom || 1);
  var drawn = redraw();
  ready(status.textContent);
  status.setAttribute("data-drawn", String(drawn));
})();
"""

_ERROR_HOOK = """<script>
window.addEventListener("error", function (e) {
  var box = document.getElementById("js-errors");
  box.textContent += "JavaScript error: " + e.message + " (" + (e.filename || "") + ":" + (e.lineno || 0) + ")\\n";
  document.body.setAttribute("data-js-errors", String((+document.body.getAttribute("data-js-errors") || 0) + 1));
});
</script>"""


def write_report(scan_root: str | Path, *, columns: int = 8, viewer_frames: int = 6, viewer_points: int = 30_000,
                 ply: bool = True, seed: int = 0) -> Path:
    """Write ``SCAN/report.html`` and ``SCAN/report/``; returns the HTML file.

    ``columns``: frames per contact sheet. ``viewer_frames``: frames selectable in the 3D viewer (evenly spaced
    among frames with points), each subsampled to ``viewer_points`` (seeded). ``ply``: write per-frame PLY
    downloads (about 17 bytes per point).
    """
    from hoicap.condition.export import ScanImages, export_ply_frames, open_scan, read_condition_index

    scan = open_scan(scan_root)
    root = scan.root
    with hio.atomic_directory(root / REPORT_DIR) as tmp:
        body = _build(scan, tmp, columns=columns, viewer_frames=viewer_frames, viewer_points=viewer_points,
                      ply=ply, seed=seed, images=ScanImages(scan), clips=read_condition_index(root),
                      export_ply=export_ply_frames)
    out = root / REPORT_FILE
    hio.atomic_write_bytes(out, body.encode("utf-8"))
    log.info("report: %s", out)
    return out


def _build(scan: Scan, tmp: Path, *, columns: int, viewer_frames: int, viewer_points: int, ply: bool, seed: int,
           images: Any, clips: list[dict[str, Any]] | None, export_ply: Any) -> str:
    stats = _frame_stats(scan)
    posed = sum(r["posed"] for r in stats)
    with_pts = [r for r in stats if r["points"] is not None]
    plots = _plots(scan, stats, tmp)
    sheet = _scan_sheet(scan, images, columns, tmp / "sheet_scan.jpg")
    clip_info, clip_errors = [], []
    for entry in clips or []:
        try:
            clip_info.append(_clip_sheet(scan, images, entry, columns, tmp / f"sheet_{entry['name']}.jpg"))
        except (ValueError, FileNotFoundError) as e:  # FormatError / NotFoundError: say so in the page
            clip_errors.append((entry.get("name", "?"), str(e)))
    ply_links: dict[int, str] = {}
    if ply:
        for i, p in export_ply(scan, tmp / "ply").items():
            ply_links[i] = f"{REPORT_DIR}/ply/{p.name}"
    cw = 960
    ch = min(720, round(cw * scan.image_size[1] / scan.image_size[0]))
    data = {"readyTitle": READY_TITLE, "imageSize": list(scan.image_size), "focal": float(scan.K[0, 0]),
            "principal": [float(scan.K[0, 2]), float(scan.K[1, 2])],
            "pointSize": int(np.clip(round(1.2 * cw / scan.image_size[0]), 2, 5)), "palette": _palette().tolist(),
            "frames": _viewer_data(scan, stats, viewer_frames, viewer_points, seed)}
    hio.atomic_write_bytes(tmp / "data.js", ("window.HOICAP_REPORT = " + json.dumps(data) + ";\n").encode())

    W, H = scan.image_size
    dur = float(scan.timestamps_ns[-1] - scan.timestamps_ns[0]) / 1e9 if len(scan) > 1 else 0.0
    counts = [r["points"] for r in with_pts]
    labels_legend = "".join(f"<span><i style='background:rgb{label_color(k)}'></i>{k} {_e(v)}</span>"
                            for k, v in sorted(scan.label_names.items()))
    summary = [
        ("scan", _e(scan.root.resolve())), ("input", _e(_short(scan.doc.input, 400))),
        ("camera", f"{_e(scan.doc.camera)}, {W}x{H} px, fx {scan.K[0, 0]:.1f}, fy {scan.K[1, 1]:.1f}"),
        ("frames", f"{len(scan)} ({dur:.2f} s)"),
        ("posed frames", f"{posed} of {len(scan)}" + ("" if posed else " — no poses: points cannot be "
                                                      "projected, COLMAP/nerfstudio exports are unavailable")),
        ("frames with points", f"{len(with_pts)}" + (f" — min {min(counts)}, median {int(np.median(counts))}, "
                                                     f"max {max(counts)} points (background included)"
                                                     if counts else "")),
        ("hand/object points", _labelled_html(stats)),
        ("pose path", _pose_path_html(scan)),
        ("flagged frames", str(len(scan.doc.flags))),
        ("labels", f"<span class='legend'>{labels_legend}</span>" if labels_legend else "none (no masks)"),
        ("sources", _sources_html(scan)),
    ]
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>hoicap scan report: "
             f"{_e(scan.root.name)}</title><style>{_CSS}</style>{_ERROR_HOOK}</head><body>",
             f"<h1>hoicap scan report: {_e(scan.root.name)}</h1><div id='js-errors'></div>",
             f"<p class='note'>written {_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')} from "
             "manifest.json; open from the file system, works offline.</p>",
             "<h2>Summary</h2><table class='kv'>" + "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in summary)
             + "</table>", "<h2>Stages</h2>", _stages_html(scan)]
    if scan.doc.flags:
        parts.append("<h2>Flagged frames</h2><table><tr><th>frame</th><th>reasons</th></tr>" + "".join(
            f"<tr><td>{_e(k)}</td><td>{_e('; '.join(v))}</td></tr>" for k, v in scan.doc.flags.items()) + "</table>")
    parts.append("<h2>Points and confidence</h2>")
    parts += [f"<img class='plot' src='{REPORT_DIR}/{p}' alt='{p}'>" for p in plots] or [
        "<p>No frame has points yet (the points stage has not run), or matplotlib is missing.</p>"]
    legend = f"<p class='legend'>label colours: {labels_legend}</p>" if labels_legend else ""
    parts.append("<h2>Scan frames</h2><p class='note'>RGB (from the scan's source session"
                 + ("" if images.available else f"; <b>unavailable</b>: {_e(images.why)}")
                 + "), masks over RGB" + ("" if sheet["masks"] else " (<b>no masks</b> in this scan)")
                 + ", and each frame's points projected with its own pose (hands and objects in their label colour, "
                 "background points in their own colour).</p>" + legend
                 + f"<img class='sheet' src='{REPORT_DIR}/sheet_scan.jpg' alt='scan contact sheet'>")
    parts.append("<h2>Condition clips</h2>")
    if clips is None:
        parts.append("<p>No condition clips yet (<code>conditions/index.json</code> not found): <code>hoicap "
                     "scan</code> builds them.</p>")
    elif not clips:
        parts.append("<p>The condition index lists no clips.</p>")
    for c in clip_info:
        n = c["name"]
        videos = [f"<a href='conditions/{_e(n)}{suf}.mp4'>{(suf or '_rgb')[1:]}</a>"
                  for suf in ("", "_normals", "_segmentation", "_skeleton", "_tracking")
                  if (scan.root / "conditions" / f"{n}{suf}.mp4").is_file()]
        parts.append(
            f"<h3>{_e(n)}</h3><table class='kv'><tr><td>frames</td><td>{c['frames']} at {c['fps']:g} fps, "
            f"{c['size'][0]}x{c['size'][1]}</td></tr><tr><td>prompt</td><td>{_e(c['prompt']) or '—'}</td></tr>"
            f"<tr><td>real points per frame</td><td>min {c['n_real'][0]}, median {c['n_real'][1]}, max "
            f"{c['n_real'][2]} (of 8192)</td></tr><tr><td>flags</td><td>"
            f"{_e(_short(c['flags'], 400)) if c['flags'] else '—'}"
            f"</td></tr><tr><td>files</td><td><a href='conditions/{_e(n)}.npz'>{_e(n)}.npz</a> "
            + (f"<a href='conditions/{_e(c['reference'])}'>reference</a> " if c["reference"] else "")
            + " ".join(videos) + "</td></tr></table>"
            + "<p class='note'>RGB (the clip's video), masks (its segmentation map, else the scan's masks), its "
            "8,192 points projected with the clip's K and poses" + "".join(f", {m}" for m in c["maps"])
            + ".</p>" + f"<img class='sheet' src='{REPORT_DIR}/sheet_{_e(n)}.jpg' alt='contact sheet {_e(n)}'>")
    for n, err in clip_errors:
        parts.append(f"<h3>{_e(n)}</h3><p><b>cannot be read</b>: {_e(err)}</p>")
    parts.append(
        "<h2>3D view</h2><div class='controls'><label>frame <select id='viewer-frame'></select></label>"
        "<label>colour <select id='viewer-color'><option value='rgb'>RGB</option><option value='label'>label"
        "</option></select></label><label><input type='checkbox' id='viewer-bg' checked> background (label 0)"
        "</label> <button id='viewer-reset'>reset view</button><span class='note'>drag: "
        "rotate, wheel: zoom, shift-drag or right-drag: pan; starts from the frame's camera (or from the URL: "
        "#frame=0&amp;yaw=0.8&amp;pitch=0.3&amp;zoom=1.5&amp;color=label)</span></div>"
        f"<canvas id='viewer' width='{cw}' height='{ch}'></canvas><p id='viewer-status' class='note'>"
        "the viewer needs JavaScript</p>")
    parts.append("<h2>Frames and PLY downloads</h2>" + (
        "<p class='note'>PLY: binary little-endian; x, y, z float32 (world, metres), red, green, blue uchar, "
        "confidence float32, label uchar (Open3D, MeshLab, CloudCompare read it).</p>" if ply_links else
        "<p class='note'>No PLY files (no frame has points, or the report was written without them).</p>")
        + f"<div class='frames-wrap'>{_frames_html(scan, stats, ply_links)}</div>")
    parts.append(f"<script src='{REPORT_DIR}/data.js'></script><script>{_JS}</script></body></html>")
    return "\n".join(parts)


# -- headless check ----------------------------------------------------------------------------------------
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--virtual-time-budget=5000")


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome binary (Debian's ``chromium`` package), or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def chromium_render(page: str | Path, screenshot: str | Path | None = None, window: tuple[int, int] = (1280, 2000),
                    timeout_s: float = 120.0, fragment: str = "") -> str:
    """Open ``page`` in headless Chromium; return the DOM after its scripts ran, and optionally save a PNG.

    ``fragment``: the URL's ``#...`` part, e.g. ``yaw=0.8&pitch=0.3&color=label`` for the 3D view's start.

    Raises :class:`MissingDependencyError` when no Chromium is installed (``apt-get install chromium``).
    """
    import subprocess

    from hoicap.errors import HoicapError, MissingDependencyError

    exe = find_chromium()
    if exe is None:
        raise MissingDependencyError("Chromium (headless report check)", "apt-get install -y chromium")
    url = Path(page).resolve().as_uri() + (f"#{fragment}" if fragment else "")
    with tempfile.TemporaryDirectory(prefix="hoicap-chromium-") as profile:
        base = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={window[0]},{window[1]}"]
        runs = [[*base, "--dump-dom", url]]
        if screenshot is not None:
            runs.append([*base, f"--screenshot={Path(screenshot).resolve()}", url])
        dom = ""
        for k, cmd in enumerate(runs):
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
            if res.returncode != 0:
                raise HoicapError(f"chromium exited with {res.returncode}: {res.stderr.strip()[-300:]}")
            if k == 0:
                dom = res.stdout
    return dom
