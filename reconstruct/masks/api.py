"""The entry point: ``track(session, camera, config, prompts) -> MaskTrack``, and the backend probe."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.log import get_logger
from hoicap.reconstruct.masks.backends.base import Clip, get_backend
from hoicap.reconstruct.masks.config import MaskConfig, to_dict
from hoicap.reconstruct.masks.prompts import Prompt, parse_prompt
from hoicap.reconstruct.masks.quality import compute_quality
from hoicap.reconstruct.masks.result import MaskTrack

log = get_logger("masks")


def clip_from_session(session: Any, camera: str | None = None, use_depth: bool = True) -> Clip:
    """A :class:`Clip` reading frames (and depth, when the camera has it) of one camera of a Session."""
    cam = session.camera(camera)
    depth = (lambda i: session.depth(cam.name, i)) if (use_depth and cam.has_depth) else None
    return Clip(lambda i: session.rgb(cam.name, i), session.num_frames(cam.name), cam.width, cam.height, depth,
                cam.intrinsics, f"{session.root}:{cam.name}")


def clip_from_video(path: str | Path, max_frames: int | None = None) -> Clip:
    """A :class:`Clip` of a video file (all frames decoded once and kept in memory)."""
    from hoicap.video import VideoReader

    reader = VideoReader(path)
    frames = []
    for _, f in reader.frames():
        if max_frames is not None and len(frames) >= max_frames:
            break
        frames.append(f)
    reader.close()
    if not frames:
        raise InputError(f"{path} holds no frames")
    return Clip(lambda i: frames[i], len(frames), frames[0].shape[1], frames[0].shape[0], source=str(path))


def _prompts(prompts: Sequence[Prompt | str] | None) -> list[Prompt]:
    return [parse_prompt(p) if isinstance(p, str) else p for p in (prompts or [])]


def track_clip(clip: Clip, config: MaskConfig | dict[str, Any] | None = None,
               prompts: Sequence[Prompt | str] | None = None) -> MaskTrack:
    """Track hands and objects through a :class:`Clip`; see :func:`track`."""
    cfg = config if isinstance(config, MaskConfig) else MaskConfig.from_dict(config)
    ps = _prompts(prompts)
    for p in ps:
        p.check(clip.width, clip.height, clip.num_frames)
    if clip.landmarks is not None and np.shape(clip.landmarks) != (clip.num_frames, 2, 21, 2):
        raise InputError(f"given hand landmarks must be [{clip.num_frames}, 2, 21, 2] (frames, left/right, joints, "
                         f"xy px), got {list(np.shape(clip.landmarks))}")
    backend = get_backend(cfg.backend)(cfg)
    backend.check_inputs(ps)
    log.info("masks: backend %s on %d frames of %s (%dx%d), %d prompt(s)", cfg.backend, clip.num_frames,
             clip.source or "input", clip.width, clip.height, len(ps))
    log.debug("masks config: %s", to_dict(cfg))
    t = time.perf_counter()
    out = backend.run(clip, ps)
    seconds = time.perf_counter() - t
    maps = out["label_maps"]
    quality = compute_quality(maps, out["label_names"], cfg.quality)
    info = {"backend": cfg.backend, "config": to_dict(cfg),
            "inputs": {"source": clip.source, "prompts": [_prompt_json(p) for p in ps],
                       "depth": clip.depth is not None},
            "seconds": round(seconds, 3), "fps": round(clip.num_frames / max(seconds, 1e-9), 2), **out["info"]}
    track = MaskTrack(maps, dict(sorted(out["label_names"].items())), [f"{i:06d}" for i in range(clip.num_frames)],
                      out["landmarks_2d"].astype(np.float32), out["landmarks_3d"].astype(np.float32),
                      out["hand_scores"].astype(np.float32), quality, info)
    log.info("masks: %s", track.summary())
    return track


def track(session: Any, camera: str | None = None, config: MaskConfig | dict[str, Any] | None = None,
          prompts: Sequence[Prompt | str] | None = None) -> MaskTrack:
    """Hand and object label maps of one camera of a Session.

    ``config``: a :class:`MaskConfig` or a dict of its fields (unknown keys raise); ``prompts``:
    :class:`Prompt` objects or strings ``name:x0,y0,x1,y1@F`` / ``name:x,y;x,y@F`` in full-size pixels.
    """
    return track_clip(clip_from_session(session, camera), config, prompts)


def _prompt_json(p: Prompt) -> dict[str, Any]:
    return {"name": p.name, "frame": p.frame, "box": list(p.box) if p.box else None,
            "points": [list(q) for q in p.points]}


def backends_status() -> list[dict[str, Any]]:
    """Mask backends for ``hoicap env``: name, used_by, available, where, enable."""
    import importlib.util

    from hoicap.reconstruct.masks.backends.sam2 import sam2_status
    from hoicap.reconstruct.masks.hands import MEDIAPIPE_INSTALL, mediapipe_available

    mp_ok = mediapipe_available()
    where = ""
    if mp_ok:
        spec = importlib.util.find_spec("mediapipe")
        where = str(Path(next(iter(spec.submodule_search_locations))) / "modules" / "hand_landmark")  # type: ignore
    return [
        {"name": "classical mask tracker (DIS flow + GrabCut)", "used_by": "masks --backend classical",
         "available": True, "where": "opencv", "enable": ""},
        {"name": "MediaPipe hand landmarker", "used_by": "masks (hands), hand-lift depth", "available": mp_ok,
         "where": where, "enable": "" if mp_ok else MEDIAPIPE_INSTALL},
        sam2_status(),
        {"name": "imported masks", "used_by": "masks --backend import --masks-from DIR", "available": True,
         "where": "", "enable": ""},
    ]
