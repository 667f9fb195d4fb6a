"""J and F of a mask track against the ground truth of a synthetic capture (DAVIS-style, per label)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.reconstruct.masks.metrics import label_scores, summarize
from hoicap.reconstruct.masks.prompts import Prompt, prompt_from_mask
from hoicap.reconstruct.masks.result import MaskTrack


def gt_prompts(session: Any, camera: str | None = None, frame: int = 0, hands: bool = True) -> list[Prompt]:
    """Box prompts around every ground-truth instance visible on ``frame`` (hands too when ``hands``)."""
    gt = session.gt
    cam = session.camera(camera).name
    m = gt.masks(cam, frame)
    out = []
    for k, name in sorted(gt.label_names.items()):
        if (k <= 2 and not hands) or not (m == k).any():
            continue
        out.append(prompt_from_mask(name, m == k, frame))
    return out


def score_track(track: MaskTrack, session: Any, camera: str | None = None) -> dict[str, dict[str, float]]:
    """{gt label name: {"J", "F", "frames"}} over the frames where the instance is visible in the ground truth
    or predicted; a track label is matched to the ground truth by name."""
    gt = session.gt
    cam = session.camera(camera).name
    by_name = {v: k for k, v in track.label_names.items()}
    per_frame = []
    for i in range(len(track)):
        g = gt.masks(cam, i)
        p = track.labels(i)
        remapped = np.zeros_like(p)
        for k, name in gt.label_names.items():
            if name in by_name:
                remapped[p == by_name[name]] = k
        labels = [k for k in gt.label_names if (g == k).any() or (remapped == k).any()]
        per_frame.append(label_scores(remapped, g, labels))
    return {gt.label_names[k]: v for k, v in summarize(per_frame).items()}
