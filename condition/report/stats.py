"""Per-frame statistics of a scan: what the plots, the summary and the frames table show."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.formats.scan import Scan

#: bins of the per-frame confidence histogram over [0, 1]
CONF_BINS = 20


def frame_stats(scan: Scan) -> list[dict[str, Any]]:
    """One row per frame: index, name, posed, ``t_s`` (s since the first frame), flags, and, for a frame with
    points, ``points`` (count), ``by_label`` ({label: count}), ``conf_median`` and ``conf_hist`` (int [20]);
    ``points`` is None for a frame without a points file."""
    posed = scan.posed
    rows = []
    for i, name in enumerate(scan.frame_names):
        row: dict[str, Any] = {"index": i, "name": name, "posed": bool(posed[i]),
                               "t_s": float(scan.timestamps_ns[i] - scan.timestamps_ns[0]) / 1e9,
                               "flags": scan.doc.flags.get(name, []), "points": None}
        if scan.has_points(i):
            p = scan.points(i)
            labs, counts = np.unique(p.labels, return_counts=True)
            row.update(points=len(p), by_label={int(k): int(v) for k, v in zip(labs, counts, strict=True)},
                       conf_median=float(np.median(p.confidence)) if len(p) else None,
                       conf_hist=np.histogram(p.confidence, bins=CONF_BINS, range=(0, 1))[0])
        rows.append(row)
    return rows


def with_points(stats: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of :func:`frame_stats` whose frame has a points file."""
    return [r for r in stats if r["points"] is not None]


def even(n: int, k: int) -> list[int]:
    """At most ``k`` evenly spaced indices of ``range(n)``, first and last included, sorted and unique."""
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n, k))}) if n else []
