"""The shipped weights themselves on a held-out synthetic capture (a seed never trained on)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from hoicap.evaluate.metrics.pixel import psnr
from hoicap.formats.condition import ConditionClip
from hoicap.formats.gt import GroundTruth
from hoicap.generate.checkpoint import bundled_weights_path, load_bundled
from hoicap.generate.data import load_clip_tensors
from hoicap.generate.pipeline import generate_frames
from hoicap.generate.prepare import prepare_synthetic

SEED = 9100  # training used seeds 0..47 (and scans of 1000..1009), the bench 9000..9005


def masked_psnr(video: np.ndarray, gt: np.ndarray, labels: np.ndarray) -> float:
    """Mean over frames 1.. of the PSNR inside the GT hand/object mask (docs/evaluate.md's masked policy)."""
    p, g = (torch.from_numpy(v[1:]).permute(0, 3, 1, 2).double() for v in (video, gt))
    m = torch.from_numpy(labels[1:] > 0)[:, None]
    keep = m.flatten(1).any(1)
    return float(psnr(p * m, g * m, m)[keep].mean())


@pytest.mark.slow
def test_shipped_weights_move_the_hands_where_a_wander_condition_says(synthetic_cache_dir: Path,
                                                                       tmp_path: Path) -> None:
    """The same scene and reference, the hands sent along random waypoints (motion variant 2): generating from
    the variant's condition must match the variant's ground-truth video in the hand/object region far better
    than generating from the clip's own condition or from none (the bench: 36 of 36 such clips)."""
    assert bundled_weights_path().stat().st_size <= 25 * 2**20
    model = load_bundled()
    cfg = model.cfg
    size = (cfg.width, cfg.height)
    own_path, wander_path = prepare_synthetic(tmp_path, ("lift",), [SEED], frames=cfg.frames,
                                              cache_dir=synthetic_cache_dir, motions=(0, 2))
    own, wander = (load_clip_tensors(p, size, cfg.frames, points=8192) for p in (own_path, wander_path))
    gt = GroundTruth.read(Path(ConditionClip.read(wander_path).provenance["input"]) / "gt")
    cam = gt.camera_names[0]
    labels = np.stack([cv2.resize(gt.masks(cam, i), size, interpolation=cv2.INTER_NEAREST)
                       for i in range(cfg.frames)])
    scores = {name: masked_psnr(generate_frames(model, own.video[0], cond, steps=8, seed=0, show_progress=False),
                                wander.video, labels)
              for name, cond in (("wander", wander), ("own", own), ("none", None))}
    # measured: 22.2 / 20.7 / 18.7 dB (the weights shipped before, trained without wander variants: 20.8 / 20.0)
    assert scores["wander"] > scores["own"] + 1.0 and scores["wander"] > scores["none"] + 2.0, scores
