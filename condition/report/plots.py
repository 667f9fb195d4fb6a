"""The report's matplotlib plots: points per frame by label, and the points' confidence."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hoicap.condition.report.colors import label_color
from hoicap.condition.report.stats import CONF_BINS, with_points
from hoicap.formats.scan import Scan
from hoicap.log import get_logger

log = get_logger("report")


def write_plots(scan: Scan, stats: list[dict[str, Any]], folder: Path) -> list[str]:
    """Write ``points_per_frame.png`` and ``confidence.png`` into ``folder``; returns the names written (none
    when no frame has points, or matplotlib is missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("report: plots skipped; they need `pip install matplotlib`")
        return []
    have = with_points(stats)
    if not have:
        return []
    _points_plot(plt, scan, stats, have, folder / "points_per_frame.png")
    _confidence_plot(plt, have, folder / "confidence.png")
    return ["points_per_frame.png", "confidence.png"]


def _points_plot(plt: Any, scan: Scan, stats: list[dict[str, Any]], have: list[dict[str, Any]], path: Path) -> None:
    import matplotlib.ticker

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
    fig.savefig(path)
    plt.close(fig)


def _confidence_plot(plt: Any, have: list[dict[str, Any]], path: Path) -> None:
    import matplotlib.ticker

    x = np.array([r["index"] for r in have])
    hist = np.sum([r["conf_hist"] for r in have], axis=0)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.0), dpi=100)
    half = 0.5 / CONF_BINS  # bin centres, bars 90% of a bin wide
    a1.bar(np.linspace(half, 1 - half, CONF_BINS), hist, width=0.9 / CONF_BINS, color="#4a7")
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
    fig.savefig(path)
    plt.close(fig)
