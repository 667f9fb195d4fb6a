"""Runtime data of the generator: condition clips read at model resolution for training, sampling and evaluation.

:func:`load_clip_tensors` reads a clip at the model's resolution: the video resized with area averaging, a
fixed random subset of the points, their projections into the image and the hand/object mask made by
splatting the projected condition points (the loss weight ``1 + mask``). The training data sets themselves are
made by :mod:`hoicap.generate.prepare` (the dataset recipes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import InputError, NotFoundError
from hoicap.formats.condition import ConditionClip

#: the per-frame fields of :class:`ClipTensors` (and of a training batch), first axis = frame
PER_FRAME = ("video", "points", "labels", "uv", "mask")


@dataclass
class ClipTensors:
    """One clip at model resolution.

    video uint8 [T, h, w, 3]; points float32 [T, P, 3] (normalised); labels int64 [T, P];
    uv float32 [T, P, 2] projected pixel coordinates as fractions of the image (outside [0, 1) = off-image);
    mask float32 [T, h, w] in {0, 1} (projected hand/object points, dilated one pixel).
    ``latents``: a backend's precomputed encoding of the video (CogVideoX's latent cache: the video's and the
    reference's latents, torch [F', C, h', w'] each), or None; with it ``video`` may be a placeholder.
    """

    name: str
    video: np.ndarray
    points: np.ndarray
    labels: np.ndarray
    uv: np.ndarray
    mask: np.ndarray
    image_size: tuple[int, int]
    fps: float
    prompt: str
    latents: tuple[Any, Any] | None = None


def project_clip(clip: ConditionClip) -> np.ndarray:
    """Projected pixel coordinates of every condition point as fractions of the image, float32 [T, P, 2]."""
    from hoicap.geometry import project_points

    W, H = clip.image_size
    world = clip.world_points()
    out = np.empty(clip.points.shape[:2] + (2,), np.float32)
    for t in range(clip.num_frames):
        uv, z = project_points(clip.K, clip.cam_from_world[t], world[t])
        uv = (uv + 0.5) / np.array([W, H])  # pixel centres at integers: the image spans [-0.5, W - 0.5)
        uv[~(z > 1e-6)] = -1.0
        out[t] = uv
    return out


def splat_mask(uv: np.ndarray, labels: np.ndarray, size: tuple[int, int], dilate: int = 1) -> np.ndarray:
    """Hand/object mask float32 [T, h, w] from projected points (uv fractions, labels > 0), dilated."""
    import cv2

    w, h = size
    T = uv.shape[0]
    mask = np.zeros((T, h, w), np.uint8)
    for t in range(T):
        keep = (labels[t] > 0) & (uv[t, :, 0] >= 0) & (uv[t, :, 0] < 1) & (uv[t, :, 1] >= 0) & (uv[t, :, 1] < 1)
        x = (uv[t, keep, 0] * w).astype(int)
        y = (uv[t, keep, 1] * h).astype(int)
        mask[t, y, x] = 1
        if dilate:
            mask[t] = cv2.dilate(mask[t], np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8))
    return mask.astype(np.float32)


def resize_video(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize RGB uint8 frames [T, H, W, 3] to ``size = (w, h)`` with area averaging (bilinear when growing)."""
    import cv2

    w, h = size
    if frames.shape[1:3] == (h, w):
        return frames
    interp = cv2.INTER_AREA if w <= frames.shape[2] else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (w, h), interpolation=interp) for f in frames])


def load_clip_tensors(path: str | Path, size: tuple[int, int], frames: int, points: int = 2048,
                      seed: int = 0, with_video: bool = True) -> ClipTensors:
    """Read a clip (and its video) at model resolution ``size = (w, h)``; keep ``points`` points per frame."""
    from hoicap.video import read_video

    clip = ConditionClip.read(path)
    if clip.num_frames < frames:
        raise InputError(f"{path}: has {clip.num_frames} frames, the generator needs {frames}; "
                         "make clips of 49 frames (hoicap scan --clip-frames 49)")
    uv_all = project_clip(clip)[:frames]
    labels_all = clip.labels[:frames]
    mask = splat_mask(uv_all, labels_all, size)
    rng = np.random.default_rng(seed)
    P = clip.points.shape[1]
    idx = np.sort(rng.choice(P, size=min(points, P), replace=False))
    video = np.zeros((frames, size[1], size[0], 3), np.uint8)
    if with_video:
        if clip.video is None or not clip.video.is_file():
            raise NotFoundError(clip.video or Path(path).with_suffix(".mp4"), "clip video",
                                "training needs the RGB mp4 beside the clip")
        v = read_video(clip.video)
        if len(v) < frames:
            raise InputError(f"{clip.video}: has {len(v)} frames, the clip needs {frames}")
        video = resize_video(v[:frames], size)
    return ClipTensors(name=Path(path).stem, video=video, points=clip.points[:frames, idx].astype(np.float32),
                       labels=labels_all[:, idx].astype(np.int64), uv=uv_all[:, idx], mask=mask,
                       image_size=clip.image_size, fps=clip.fps, prompt=clip.prompt)


def list_clips(data: str | Path) -> list[Path]:
    """Every ``*.npz`` condition clip under ``data`` (recursively), sorted."""
    data = Path(data)
    if not data.is_dir():
        raise NotFoundError(data, "training data folder", "give a folder of condition clips (.npz + .mp4)")
    clips = sorted(p for p in data.rglob("*.npz") if p.with_suffix(".mp4").is_file())
    if not clips:
        raise InputError(f"{data} holds no condition clips with their .mp4 beside them; make them with "
                         "`hoicap scan` or `python -m hoicap.generate.prepare`")
    return clips
