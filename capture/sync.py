"""Timestamps across the cameras of a rig: dropped frames, clock offsets, matched frame sets."""

from __future__ import annotations

from typing import Any

import numpy as np


def median_period_ns(ts: np.ndarray) -> float | None:
    """Median frame interval (ns) of timestamps [F], or None for fewer than 2 frames."""
    return float(np.median(np.diff(ts))) if len(ts) > 1 else None


def dropped_frames(ts: np.ndarray, period_ns: float | None = None) -> int:
    """Frames missing from a regular stream: gaps longer than 1.5 periods count ``round(gap / period) - 1``."""
    period = period_ns or median_period_ns(ts)
    if period is None or period <= 0:
        return 0
    gaps = np.diff(ts) / period
    return int(np.sum(np.rint(gaps[gaps > 1.5]) - 1))


def nearest(ref: np.ndarray, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``ref`` [N]: index of the nearest of ``ts`` [M] and the signed difference ``ts - ref`` (ns)."""
    j = np.searchsorted(ts, ref).clip(1, len(ts) - 1) if len(ts) > 1 else np.zeros(len(ref), dtype=np.int64)
    if len(ts) > 1:
        j = np.where(np.abs(ts[j - 1] - ref) <= np.abs(ts[j] - ref), j - 1, j)
    return j, ts[j] - ref


def sync_report(timestamps: dict[str, np.ndarray], tolerance_ns: float | None = None) -> dict[str, Any]:
    """Per camera: frames, dropped frames, offset to the reference camera (the first), matched fraction.

    ``offset_ns`` is the median of ``t_cam - t_ref`` over nearest frames: the residual clock/phase offset of a
    camera whose clock is already mapped to the host's (0 for hardware-synchronised cameras).
    """
    names = list(timestamps)
    ref = timestamps[names[0]]
    period = median_period_ns(ref)
    tol = tolerance_ns if tolerance_ns is not None else (period / 2 if period else 0.0)
    cams: dict[str, Any] = {}
    for name in names:
        ts = timestamps[name]
        entry: dict[str, Any] = {"frames": len(ts), "dropped_frames": dropped_frames(ts)}
        if len(ts) and len(ref):
            _, diff = nearest(ref, ts)
            entry["offset_ns"] = int(np.median(diff))
            entry["matched_fraction"] = round(float(np.mean(np.abs(diff) <= tol)), 4)
        cams[name] = entry
    return {"reference": names[0], "tolerance_ns": int(tol), "cameras": cams}


def match_frames(timestamps: dict[str, np.ndarray], tolerance_ns: float | None = None) -> list[dict[str, int]]:
    """Synchronised frame sets: for each reference frame with every camera within tolerance, {camera: index}.

    The default tolerance is half the reference camera's median frame interval.
    """
    names = list(timestamps)
    ref = timestamps[names[0]]
    period = median_period_ns(ref)
    tol = tolerance_ns if tolerance_ns is not None else (period / 2 if period else 0.0)
    matches = {names[0]: np.arange(len(ref))}
    ok = np.ones(len(ref), dtype=bool)
    for name in names[1:]:
        if len(timestamps[name]) == 0:
            return []
        j, diff = nearest(ref, timestamps[name])
        matches[name] = j
        ok &= np.abs(diff) <= tol
    return [{n: int(matches[n][i]) for n in names} for i in np.flatnonzero(ok)]
