"""J and F of a mask track against the ground truth of a synthetic capture (DAVIS-style, per label)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.reconstruct.masks.metrics import label_scores, summarize
from hoicap.reconstruct.masks.prompts import Prompt, prompt_from_mask
from hoicap.reconstruct.masks.result import MaskTrack


def gt_prompts(session: Any, camera: str | None = None, frame: int | None = None, hands: bool = True,
               visible: float = 0.5) -> list[Prompt]:
    """Box prompts around the ground-truth instances (hands too when ``hands``), as a user would draw them.

    ``frame`` given: every instance visible on that frame, prompted there. ``frame=None``: each instance on
    the first frame where its area reaches ``visible`` times its largest area in the clip (a hand that
    enters the view later is prompted when it is in view, not on its first fingertip).
    """
    gt = session.gt
    cam = session.camera(camera).name
    n = session.num_frames(cam)
    maps = [gt.masks(cam, i) for i in range(n)] if frame is None else [gt.masks(cam, frame)]
    out = []
    for k, name in sorted(gt.label_names.items()):
        if k <= 2 and not hands:
            continue
        areas = np.array([(m == k).sum() for m in maps])
        if areas.max() == 0:
            continue
        f = int(np.argmax(areas >= visible * areas.max())) if frame is None else 0
        out.append(prompt_from_mask(name, maps[f] == k, f if frame is None else frame))
    return out


#: the noise model of :func:`gt_landmarks`, as fractions of the palm length (wrist to middle MCP): per joint
#: and frame (MediaPipe's jitter) and per hand and frame (its whole-hand offset)
LANDMARK_JITTER, LANDMARK_OFFSET = 0.05, 0.03


def gt_landmarks(session: Any, camera: str | None = None, min_visible: float = 0.25, seed: int = 0,
                 jitter: float = LANDMARK_JITTER, offset: float = LANDMARK_OFFSET) -> np.ndarray:
    """MediaPipe-like 2D hand landmarks float32 [F, 2, 21, 2] (px) made from a synthetic capture's ground-truth
    joints, for the mask tracker on renders MediaPipe does not fire on.

    A hand is "seen" on the frames where its ground-truth mask shows at least ``min_visible`` of its largest
    area in the clip (NaN elsewhere; MediaPipe loses a hand that is mostly hidden). Each seen hand gets
    Gaussian noise: ``offset`` x its palm length for the whole hand and ``jitter`` x palm length per joint,
    drawn anew on every frame with ``seed``.
    """
    gt = session.gt
    cam = session.camera(camera).name
    n = session.num_frames(cam)
    rng = np.random.default_rng(seed)
    j2 = np.stack([gt.joints_2d(cam, i) for i in range(n)]).astype(np.float32)  # [F, 2, 21, 2]
    areas = np.array([[(gt.masks(cam, i) == k).sum() for k in (1, 2)] for i in range(n)], float)  # [F, 2]
    seen = (areas >= min_visible * np.maximum(areas.max(axis=0), 1)) & (areas > 0)
    seen &= np.isfinite(j2).all(axis=(2, 3))
    palm = np.linalg.norm(j2[:, :, 9] - j2[:, :, 0], axis=-1)  # [F, 2]
    noise = (rng.normal(size=(n, 2, 1, 2)) * offset + rng.normal(size=(n, 2, 21, 2)) * jitter) * palm[..., None, None]
    out = np.where(seen[..., None, None], j2 + noise, np.nan).astype(np.float32)
    return out


def score_track(track: MaskTrack, session: Any, camera: str | None = None,
                min_visible: float = 0.0) -> dict[str, dict[str, float]]:
    """{gt label name: {"J", "F", "frames"}} over the frames where the instance is visible in the ground truth
    or predicted; a track label is matched to the ground truth by name. ``min_visible`` > 0 leaves out the
    frames where the instance shows less than that fraction of its largest area in the clip (hidden)."""
    gt = session.gt
    cam = session.camera(camera).name
    by_name = {v: k for k, v in track.label_names.items()}
    gts = [gt.masks(cam, i) for i in range(len(track))]
    biggest = {k: max(int((g == k).sum()) for g in gts) for k in gt.label_names}
    per_frame = []
    for i in range(len(track)):
        g = gts[i]
        p = track.labels(i)
        remapped = np.zeros_like(p)
        for k, name in gt.label_names.items():
            if name in by_name:
                remapped[p == by_name[name]] = k
        labels = [k for k in gt.label_names if ((g == k).any() or (remapped == k).any())
                  and (g == k).sum() >= min_visible * biggest[k]]
        per_frame.append(label_scores(remapped, g, labels))
    return {gt.label_names[k]: v for k, v in summarize(per_frame).items()}


def reference_hands(clip: Any, cfg: Any = None) -> np.ndarray:
    """MediaPipe alone, each frame on its own (static-image mode): hands seen per frame, int [F] (0..2),
    and their wrists [F, 2, 2] px by detector handedness. The reference for "hands found" on real video."""
    from hoicap.reconstruct.masks.config import HandConfig
    from hoicap.reconstruct.masks.hands import MediaPipeHands

    det = MediaPipeHands(cfg or HandConfig(), static=True)
    counts = np.zeros(clip.num_frames, int)
    try:
        for i in range(clip.num_frames):
            counts[i] = min(2, len(det.detect(clip.read(i))))
    finally:
        det.close()
    return counts


def hands_found(track: MaskTrack, reference_counts: np.ndarray) -> dict[str, float]:
    """Of the hands the reference sees per frame, the fraction the track has a mask for
    (sum over frames of min(hands in the track, hands in the reference) / sum of reference hands)."""
    ours = np.array([int((track.labels(i) == 1).any()) + int((track.labels(i) == 2).any()) for i in range(len(track))])
    ref = np.asarray(reference_counts)
    total = int(ref.sum())
    found = int(np.minimum(ours, ref).sum())
    return {"reference_hands": total, "found": found, "rate": found / total if total else 1.0,
            "frames_with_reference_hand": int((ref > 0).sum())}


def count_swaps(track: MaskTrack) -> int:
    """Left/right swaps between consecutive frames: both hands present in both frames and each hand's mask
    centroid is nearer to the other hand's previous centroid than to its own."""
    swaps = 0
    prev = None
    for i in range(len(track)):
        m = track.labels(i)
        cs = []
        for k in (1, 2):
            ys, xs = np.nonzero(m == k)
            cs.append(None if len(xs) == 0 else np.array([xs.mean(), ys.mean()]))
        if prev is not None and all(c is not None for c in cs + prev):
            same = np.linalg.norm(cs[0] - prev[0]) + np.linalg.norm(cs[1] - prev[1])
            cross = np.linalg.norm(cs[0] - prev[1]) + np.linalg.norm(cs[1] - prev[0])
            swaps += int(cross < 0.5 * same)
        prev = cs
    return swaps
