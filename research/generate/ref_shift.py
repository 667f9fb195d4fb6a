"""References that disagree with the condition (``--ref-shift``, tried and dropped; research/generate/README.md).

In hoicap up to commit a149b03 ``hoicap train generator --ref-shift F`` applied this to every control batch
after the time warp (``hoicap.generate.train.shift_reference``, ``TrainConfig.ref_shift``).
"""

from __future__ import annotations

import numpy as np
import torch


def shift_reference(batch: dict[str, torch.Tensor], frac: float, rng: np.random.Generator
                    ) -> dict[str, torch.Tensor]:
    """Give a ``frac`` fraction of the batch's clips a reference that disagrees with their condition.

    The reference (frame 0 of ``video`` [B, T, 3, H, W]) of each picked clip is replaced by a random later frame
    of the same clip (static camera: same scene, hands and objects elsewhere); frames 1.., the targets, and the
    condition stay. Without it every training reference shows the hands where the condition's frame 0 puts
    them, and the ControlNet learns to keep the reference's hands; with it the hands must go where the points
    say (the motion-swap measure in docs/generate.md; 774 steps at 0.5 cost 2.6 dB of masked gain and did not
    help the swaps, so the shipped recipe leaves it at 0). Returns a new batch; the input is not changed.
    """
    if frac <= 0:
        return batch
    video = batch["video"].clone()
    B, T = video.shape[:2]
    for b in np.flatnonzero(rng.random(B) < frac):
        video[b, 0] = video[b, int(rng.integers(1, T))]
    return dict(batch, video=video)
