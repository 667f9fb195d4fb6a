"""Does the camera move? Decided from the frames before SfM runs, and the static pose path.

:func:`camera_motion` tracks sparse background features (OpenCV ``goodFeaturesToTrack`` + pyramidal
Lucas-Kanade, forward-backward checked) between a few dozen frames sampled over the clip, at a small working size.
Hands and objects are left out: the scan's label maps when it has them, else a cheap skin mask; what remains
of them is a minority of the tracks, so the statistics are robust ones:

* a pair of sampled frames is *still* when at least ``still_fraction`` of the background features found again
  in the second frame (forward-backward consistent) lie within ``still_px`` (working-size pixels) of where they
  were: people, hands, objects and foliage that move take some tracks, a static background keeps the rest,
  while a camera move moves them all (fewer than ``min_found`` found again: lost track, not still);
* a *static segment* is a run of consecutive sampled frames whose pairs are still and whose drift (the still
  tracks' median flow, summed over the run) stays below ``still_px`` (a slow pan breaks it);
* the decision: ``static`` (one static segment covers the clip), ``moving`` (static segments cover less than
  ``min_static_fraction`` of the frames), else ``partly moving``.

The evidence (per-pair still fractions and median motion, the homography residual of moving pairs: near 0 px
for a camera that only turns, i.e. no parallax for SfM) goes into the manifest's poses stage.

The static path (:func:`static_poses`): every frame's ``cam_from_world`` is the identity, the world is the camera
frame. Exact for a static camera. When the camera moves and SfM cannot pose it (a camera that moves for part of
the clip, a close-up where a held object fills the frame), the scan falls back to it: frames outside the longest
static segment are then posed in their own camera frame and flagged, so hand and object points stay right in
each image while the background is not one world across the clip.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.log import get_logger
from hoicap.reconstruct.labels import LabelSource, NoLabels
from hoicap.reconstruct.poses import PoseResult

log = get_logger("reconstruct")

DECISIONS = ("static", "moving", "partly moving")
#: flag of a frame the static fallback poses in its own camera frame (the camera moved there)
MOVING_FLAG = "camera moving: posed in its own camera frame (world = camera), not in the static segment's world"


@dataclass(frozen=True)
class MotionConfig:
    """How :func:`camera_motion` decides whether the camera moves."""

    #: frames sampled evenly over the clip (the first and the last included)
    samples: int = 40
    #: long side of the working images (pixels)
    long_side: int = 320
    #: features detected per sampled frame (Shi-Tomasi corners on the background)
    max_corners: int = 400
    #: a background feature within this many working-size pixels of its place is still (~4 px at 1280 wide)
    still_px: float = 1.0
    #: a pair of frames is still when at least this fraction of the background features found again in the
    #: second frame are still (a static camera: 0.45-0.9 on the real tabletop clips, whose people, cups and
    #: foliage move; a moving camera: near 0)
    still_fraction: float = 0.3
    #: a pair where fewer than this fraction of the first frame's features are found again has lost track
    min_found: float = 0.1
    #: static segments covering less than this fraction of the frames: 'moving'
    min_static_fraction: float = 0.2

    def __post_init__(self) -> None:
        if self.samples < 2 or self.long_side < 64 or self.max_corners < 16:
            raise InputError("motion.samples must be >= 2, long_side >= 64 and max_corners >= 16")
        if self.still_px <= 0 or not 0 < self.still_fraction < 1 or not 0 <= self.min_static_fraction <= 1:
            raise InputError("motion.still_px must be > 0, still_fraction in (0, 1), min_static_fraction in [0, 1]")


@dataclass
class CameraMotion:
    """The decision, the static segments (scan frame ranges, inclusive) and the evidence for the manifest."""

    decision: str
    #: [(first, last)] scan frames of each static segment, inclusive, in time order
    segments: list[tuple[int, int]]
    frames: int
    evidence: dict[str, Any] = field(default_factory=dict)

    @property
    def longest(self) -> tuple[int, int] | None:
        """The longest static segment (the earliest of equals), or None."""
        return max(self.segments, key=lambda s: (s[1] - s[0], -s[0])) if self.segments else None

    def static_mask(self) -> np.ndarray:
        """bool [frames]: the frame lies in a static segment."""
        m = np.zeros(self.frames, bool)
        for a, b in self.segments:
            m[a:b + 1] = True
        return m

    def why(self) -> str:
        """One human line for the manifest and the report."""
        e = self.evidence
        if self.decision == "static":
            return (f"the camera does not move: {100 * e['still_fraction_median']:.0f}% of the background features "
                    f"stay within {e['still_px']:g} px over {e['sampled']} sampled frames")
        moving = self.frames - int(self.static_mask().sum())
        if self.decision == "moving":
            return (f"the camera moves: median background motion {e['motion_px_median']:.1f} px between sampled "
                    f"frames, {moving} of {self.frames} frames outside static segments")
        segs = ", ".join(f"{a}-{b}" for a, b in self.segments)
        return f"the camera moves in {moving} of {self.frames} frames; static segments (scan frames) {segs}"

    def as_info(self) -> dict[str, Any]:
        """``info["camera_motion"]``: the decision, the segments and the evidence."""
        return {"decision": self.decision, "static_segments": [list(s) for s in self.segments],
                "static_frames": int(self.static_mask().sum()), "frames": self.frames, **self.evidence}


def _small(rgb: np.ndarray, long_side: int) -> tuple[np.ndarray, float]:
    import cv2

    s = min(1.0, long_side / max(rgb.shape[:2]))
    small = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rgb
    return small, s


def _background(small: np.ndarray, labels: np.ndarray | None) -> np.ndarray:
    """uint8 [h, w] 255 where features may be taken: not a hand/object (dilated), else not skin."""
    import cv2

    from hoicap.reconstruct.poses.sfm import SKIN_MAX_FRACTION, skin_mask

    h, w = small.shape[:2]
    if labels is not None:
        fg = cv2.resize((labels > 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    else:
        fg = skin_mask(small).astype(np.uint8)
        if fg.mean() > SKIN_MAX_FRACTION:  # skin-coloured surroundings: not hands
            fg[:] = 0
    fg = cv2.dilate(fg, np.ones((7, 7), np.uint8))
    return np.where(fg > 0, 0, 255).astype(np.uint8)


class _Frame:
    """A sampled frame at working size: grey image, background mask, its features."""

    def __init__(self, gray: np.ndarray, mask: np.ndarray, cfg: MotionConfig) -> None:
        import cv2

        self.gray, self.mask = gray, mask
        pts = cv2.goodFeaturesToTrack(gray, cfg.max_corners, 0.01, 5, mask=mask)
        self.pts = np.zeros((0, 1, 2), np.float32) if pts is None else pts.astype(np.float32)


def _pair(a: _Frame, b: _Frame, cfg: MotionConfig) -> dict[str, float]:
    """Still fraction, median motion (px) and homography residual (px) of ``a``'s features tracked into ``b``."""
    import cv2

    n = len(a.pts)
    if n < 8:
        return {"still": float("nan"), "motion_px": float("nan"), "residual_px": float("nan"), "tracks": n,
                "drift": np.zeros(2)}
    lk = {"winSize": (21, 21), "maxLevel": 4,
          "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    q, st, _ = cv2.calcOpticalFlowPyrLK(a.gray, b.gray, a.pts, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b.gray, a.gray, q, None, **lk)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - a.pts).reshape(-1, 2), axis=1) < 0.5)
    p, q = a.pts.reshape(-1, 2)[ok], q.reshape(-1, 2)[ok]
    h, w = b.gray.shape
    inside = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < w) & (q[:, 1] < h)
    p, q = p[inside], q[inside]
    d = np.linalg.norm(q - p, axis=1)
    # among the tracks found again (forward-backward consistent): moving hands, a swaying torso or foliage lose
    # theirs, a static background keeps its own; too few found again is a lost track (a large camera move)
    still = float((d < cfg.still_px).mean()) if len(d) >= max(8, cfg.min_found * n) else 0.0
    flow = (q - p)[d < cfg.still_px]
    drift = np.median(flow, axis=0) if len(flow) else np.zeros(2)
    residual = float("nan")
    if len(p) >= 8:
        H, _ = cv2.findHomography(p, q, cv2.RANSAC, 1.0)
        if H is not None:
            hp = cv2.perspectiveTransform(p.reshape(-1, 1, 2), H).reshape(-1, 2)
            residual = float(np.median(np.linalg.norm(hp - q, axis=1)))
    return {"still": still, "motion_px": float(np.median(d)) if len(d) else float("nan"), "residual_px": residual,
            "tracks": n, "drift": drift}


def _still(r: dict[str, float], cfg: MotionConfig) -> bool:
    return bool(np.isfinite(r["still"]) and r["still"] >= cfg.still_fraction)


def camera_motion(read_rgb: Callable[[int], np.ndarray], n: int, labels: LabelSource | None = None,
                  cfg: MotionConfig | None = None) -> CameraMotion:
    """Whether the camera of scan frames ``0..n-1`` moves: static, moving or partly moving (see the module).

    ``read_rgb(k)``: RGB uint8 [H, W, 3] of scan frame ``k``; ``labels``: the scan's label maps (hands and
    objects left out), or None / :class:`NoLabels` (a skin mask leaves the hands out). Reads ``cfg.samples``
    frames in increasing order (a video decodes forward once). A clip of one frame is 'static' (no motion to
    measure; the evidence says so).
    """
    import time

    import cv2

    cfg = cfg or MotionConfig()
    labels = labels or NoLabels()
    t0 = time.perf_counter()
    if n < 1:
        raise InputError("camera motion: the clip has no frames")
    idx = sorted(set(np.linspace(0, n - 1, min(n, cfg.samples)).round().astype(int).tolist()))
    if len(idx) < 2:
        return CameraMotion("static", [(0, n - 1)], n, {
            "sampled": len(idx), "note": "one frame: no motion to measure, posed as a static camera",
            "still_px": cfg.still_px, "still_fraction_median": 1.0, "motion_px_median": 0.0})
    frames: list[_Frame] = []
    scale = 1.0
    for k in idx:
        small, scale = _small(read_rgb(k), cfg.long_side)
        frames.append(_Frame(cv2.cvtColor(small, cv2.COLOR_RGB2GRAY), _background(small, labels.labels_for_frame(k)),
                             cfg))
    consecutive = [_pair(frames[j - 1], frames[j], cfg) for j in range(1, len(frames))]
    # runs of still pairs; the still tracks' median flow summed over a run is its drift (a slow pan whose every
    # step is below still_px adds up; far-apart frames are not compared directly: hands moving over a repetitive
    # texture, a cutting mat's grid, make such a match slip by a cell)
    runs: list[list[int]] = []
    run, drift = [0], np.zeros(2)
    for j in range(1, len(frames)):
        c = consecutive[j - 1]
        drift = drift + c["drift"]
        if _still(c, cfg) and np.linalg.norm(drift) < cfg.still_px:
            run.append(j)
        else:
            runs.append(run)
            run, drift = [j], np.zeros(2)
    runs.append(run)
    segments = [(idx[r[0]], idx[r[-1]]) for r in runs if len(r) >= 2]
    static = np.zeros(n, bool)
    for a, b in segments:
        static[a:b + 1] = True
    stills = np.array([c["still"] for c in consecutive])
    motions = np.array([c["motion_px"] for c in consecutive])
    moving_pairs = [c for c in consecutive if not _still(c, cfg)]
    resid = [c["residual_px"] for c in moving_pairs if np.isfinite(c["residual_px"])]
    if static.all():
        decision = "static"
    elif static.mean() < cfg.min_static_fraction:
        decision = "moving"
    else:
        decision = "partly moving"
    seconds = time.perf_counter() - t0
    evidence = {
        "sampled": len(idx), "working_scale": round(scale, 4), "still_px": cfg.still_px,
        "still_fraction": cfg.still_fraction,
        "still_fraction_median": round(float(np.nanmedian(stills)), 4) if np.isfinite(stills).any() else None,
        "motion_px_median": round(float(np.nanmedian(motions)), 3) if np.isfinite(motions).any() else None,
        "moving_pairs": len(moving_pairs), "pairs": len(consecutive),
        "homography_residual_px_median": round(float(np.median(resid)), 3) if resid else None,
        "tracks_median": int(np.median([c["tracks"] for c in consecutive])),
        "per_pair": [{"frames": [idx[j - 1], idx[j]], "still": round(c["still"], 3),
                      "motion_px": round(c["motion_px"], 2)} for j, c in enumerate(consecutive, start=1)],
        "seconds": round(seconds, 3), "seconds_per_sample": round(seconds / len(idx), 4),
    }
    if evidence["tracks_median"] < 8:
        evidence["note"] = "too few background features to track (a blank or fully masked image): taken as moving"
    return CameraMotion(decision, segments, n, evidence)


def static_poses(n: int, K: np.ndarray, motion: CameraMotion | None = None, reason: str = "") -> PoseResult:
    """Identity ``cam_from_world`` for all ``n`` frames: the world is the camera frame (see the module).

    ``motion``: the decision; frames outside its longest static segment are listed in ``info["moving_frames"]``
    (the caller flags them). ``reason``: why the static path was taken (e.g. SfM's refusal).
    """
    T = np.repeat(np.eye(4)[None], n, axis=0)
    info: dict[str, Any] = {"world": "the camera frame (static camera: cam_from_world = identity)"}
    if motion is not None:
        seg = motion.longest
        info["static_segment"] = list(seg) if seg else None
        inside = np.zeros(n, bool)
        if seg:
            inside[seg[0]:seg[1] + 1] = True
        info["moving_frames"] = [int(k) for k in np.flatnonzero(~inside)]
    if reason:
        info["fallback"] = reason
    return PoseResult(T, np.asarray(K, dtype=np.float64), info)
