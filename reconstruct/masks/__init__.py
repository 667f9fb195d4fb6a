"""Hand and object masks through a clip: label maps (0 background, 1 left hand, 2 right hand, 3.. objects),
hand landmarks and per-frame quality. Entry point: :func:`track`. See docs/masks.md."""

from __future__ import annotations

from hoicap.reconstruct.masks.api import backends_status, clip_from_session, clip_from_video, track, track_clip
from hoicap.reconstruct.masks.config import HandConfig, MaskConfig, ObjectConfig, QualityConfig
from hoicap.reconstruct.masks.prompts import Prompt, parse_prompt
from hoicap.reconstruct.masks.result import MaskTrack

__all__ = ["HandConfig", "MaskConfig", "MaskTrack", "ObjectConfig", "Prompt", "QualityConfig", "backends_status",
           "clip_from_session", "clip_from_video", "parse_prompt", "track", "track_clip"]
