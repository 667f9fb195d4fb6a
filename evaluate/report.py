"""Writing an evaluation: ``metrics.json``, ``metrics.csv``, ``table.md`` (the layout of HVG-3D's Tab. S1) and
PNG plots (per-clip distributions, per-frame PSNR curves)."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from hoicap.errors import FormatError, InputError
from hoicap.evaluate.runner import HIGHER_IS_BETTER, METRICS, PER_CLIP
from hoicap.io import atomic_write_bytes, atomic_write_json, read_json
from hoicap.log import get_logger

log = get_logger("evaluate")

SCHEMA = "hoicap.evaluate/1"
LABELS = {"l1": "L1", "psnr": "PSNR", "ssim": "SSIM", "lpips": "LPIPS", "clipscore": "CLIPScore",
          "st_ssim": "ST-SSIM", "gmsd_t": "GMSD-T", "fid": "FID", "fvd": "FVD", "clip_fid": "CLIP-FID"}
REGION_LABEL = {"full": "Full Frame", "masked": "Masked Region"}
DIGITS = {"l1": 2, "psnr": 2, "ssim": 3, "lpips": 3, "clipscore": 3, "st_ssim": 3, "gmsd_t": 4, "fid": 1,
          "fvd": 1, "clip_fid": 2}


def _clean(x: Any) -> Any:
    """NaN/inf -> None, recursively (JSON has no NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def write_report(out: str | Path, result: dict[str, Any], label: str, inputs: dict[str, Any] | None = None,
                 compare: list[dict[str, Any]] | None = None, plots: bool = True) -> dict[str, Any]:
    """Write every output file of one evaluation into ``out``; returns the JSON document written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    others = []
    for c in compare or []:
        if c.get("schema") != SCHEMA:  # evaluated just now (--compare LABEL=DIR): keep its full report too
            c = {"schema": SCHEMA, **_clean(c)}
            atomic_write_json(out / "compare" / _safe(c["label"]) / "metrics.json", c)
        others.append(c)
    doc = {"schema": SCHEMA, "label": label, "inputs": inputs or {}, **_clean(result),
           "compared_with": [c["label"] for c in others]}
    atomic_write_json(out / "metrics.json", doc)
    runs = [doc] + others
    atomic_write_bytes(out / "metrics.csv", metrics_csv(runs).encode())
    atomic_write_bytes(out / "table.md", table_md(runs).encode())
    if plots:
        doc_plots = write_plots(out, runs)
        if doc_plots:
            log.info("plots: %s", ", ".join(p.name for p in doc_plots))
    return doc


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name) or "run"


def load_run(path: str | Path) -> dict[str, Any]:
    """A previous evaluation (its report folder or its ``metrics.json``), for ``--compare``."""
    p = Path(path)
    f = p / "metrics.json" if p.is_dir() else p
    if not f.is_file():
        raise InputError(f"--compare {path}: no metrics.json there; run `hoicap evaluate ... -o {path}` first")
    doc = read_json(f)
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA or "aggregate" not in doc:
        raise FormatError(f, f"is not a hoicap evaluation report (schema {SCHEMA})")
    return doc


def _fmt(m: str, v: Any) -> str:
    return "n/a" if v is None else f"{v:.{DIGITS[m]}f}"


def table_md(runs: list[dict[str, Any]]) -> str:
    """Tab. S1 layout: one row per run and region (all full-frame rows, then all masked rows), one column per
    metric with its direction; the best value of each column within a region is bold."""
    metrics = [m for m in METRICS if any(m in r.get("metrics", []) for r in runs)]
    head = "| Method | " + " | ".join(f"{LABELS[m]}{'↑' if HIGHER_IS_BETTER[m] else '↓'}" for m in metrics) + " |"
    lines = [head, "|" + "---|" * (len(metrics) + 1)]
    for region in ("full", "masked"):
        rows = [r for r in runs if region in r["aggregate"]]
        best: dict[str, float] = {}
        for m in metrics:
            vals = [r["aggregate"][region].get(m) for r in rows]
            vals = [v for v in vals if v is not None]
            if len(vals) > 1:
                best[m] = max(vals) if HIGHER_IS_BETTER[m] else min(vals)
        for r in rows:
            cells = []
            for m in metrics:
                v = r["aggregate"][region].get(m)
                s = _fmt(m, v)
                cells.append(f"**{s}**" if v is not None and m in best and v == best[m] else s)
            lines.append(f"| {r['label']} ({REGION_LABEL[region]}) | " + " | ".join(cells) + " |")
    notes = []
    for r in runs:
        c = r.get("counts", {})
        bits = [f"{c.get('clips', '?')} clips", f"{c.get('frames', '?')} frames"]
        if "fvd_samples" in c:
            bits.append(f"{c['fvd_samples']} FVD segments")
        notes.append(f"- {r['label']}: " + ", ".join(bits))
        for m, u in r.get("unavailable", {}).items():
            notes.append(f"  - {LABELS[m]} unavailable: enable with `{u['enable']}`")
        for w in r.get("warnings", []):
            if "unavailable" not in w:
                notes.append(f"  - warning: {w}")
    policy = next((r.get("masked_policy") for r in runs if r.get("masked_policy")), None)
    if policy:
        notes.append(f"- Masked region: {policy}.")
    notes.append("- Definitions: HVG-3D supplement A.1, eqs. 1-16; see docs/evaluate.md.")
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


def metrics_csv(runs: list[dict[str, Any]]) -> str:
    """One row per run, clip and region with every per-clip metric; aggregate rows carry clip ``*``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "clip", "region", "frames", *METRICS])
    for r in runs:
        for region, agg in r["aggregate"].items():
            w.writerow([r["label"], "*", region, r.get("counts", {}).get("frames", "")]
                       + ["" if agg.get(m) is None else f"{agg[m]:.6g}" for m in METRICS])
        for name, e in r.get("per_clip", {}).items():
            for region in ("full", "masked"):
                if region not in e:
                    continue
                vals = e[region]
                w.writerow([r["label"], name, region, e.get("frames", "")]
                           + ["" if vals.get(m) is None else f"{vals[m]:.6g}" for m in METRICS])
    return buf.getvalue()


def write_plots(out: Path, runs: list[dict[str, Any]]) -> list[Path]:
    """``per_clip_<region>.png`` (box + points per metric and run) and ``psnr_per_frame.png``."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("plots skipped: matplotlib is not installed; enable with `pip install matplotlib`")
        return []
    written: list[Path] = []
    for region in ("full", "masked"):
        metrics = [m for m in PER_CLIP if any(
            e.get(region, {}).get(m) is not None for r in runs for e in r.get("per_clip", {}).values())]
        if not metrics:
            continue
        fig, axes = plt.subplots(1, len(metrics), figsize=(2.6 * len(metrics), 3.2), squeeze=False)
        for ax, m in zip(axes[0], metrics, strict=True):
            data = [[e[region][m] for e in r.get("per_clip", {}).values()
                     if e.get(region, {}).get(m) is not None] for r in runs]
            data = [d if d else [math.nan] for d in data]  # a run without this metric: an empty slot
            ax.boxplot(data, showfliers=False)
            for i, d in enumerate(data, 1):
                ax.plot([i] * len(d), d, "o", ms=3, alpha=0.5)
            ax.set_xticks(range(1, len(runs) + 1), [r["label"] for r in runs], rotation=30, fontsize=7)
            ax.set_title(f"{LABELS[m]} {'↑' if HIGHER_IS_BETTER[m] else '↓'}", fontsize=9)
        fig.suptitle(f"per-clip values ({REGION_LABEL[region]})", fontsize=10)
        fig.tight_layout()
        p = out / f"per_clip_{region}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    curves = [(r, region, c) for r in runs for region, c in r.get("per_frame_psnr", {}).items() if c]
    if curves:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for r, region, c in curves:
            import numpy as np

            T = max(len(v) for v in c.values())
            arr = np.full((len(c), T), np.nan)
            for i, v in enumerate(c.values()):
                arr[i, :len(v)] = [np.nan if x is None else x for x in v]
            for row in arr:
                ax.plot(row, lw=0.5, alpha=0.25, color="C0" if region == "full" else "C1")
            with np.errstate(all="ignore"):
                mean = np.nanmean(arr, axis=0) if np.isfinite(arr).any() else arr[0]
            ax.plot(mean, lw=2, label=f"{r['label']} ({REGION_LABEL[region]}) mean")
        ax.set_xlabel("frame")
        ax.set_ylabel("PSNR [dB]")
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / "psnr_per_frame.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    return written
