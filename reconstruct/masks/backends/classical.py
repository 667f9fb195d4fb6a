"""``classical``: DIS flow + GrabCut + MediaPipe hands, offline and without weights (the default)."""

from __future__ import annotations

from typing import Any

from hoicap.reconstruct.masks.backends.base import Clip, MaskBackend, register
from hoicap.reconstruct.masks.prompts import Prompt


@register
class ClassicalBackend(MaskBackend):
    name = "classical"
    default_conf: dict[str, Any] = {}
    required_inputs = ()

    def run(self, clip: Clip, prompts: list[Prompt]) -> dict[str, Any]:
        from hoicap.reconstruct.masks.classical import ClassicalTracker, Frames

        frames = Frames(clip.read, clip.num_frames, (clip.width, clip.height), self.cfg.work_size)
        return ClassicalTracker(self.cfg).run(frames, prompts, clip.depth, clip.K, clip.landmarks)
