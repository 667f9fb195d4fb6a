"""Small condition clips built in memory (no renderer, no weights)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hoicap import io as hio
from hoicap.formats.condition import ConditionClip
from hoicap.video import write_video

W, H = 144, 96
K = np.array([[120.0, 0, (W - 1) / 2], [0, 120.0, (H - 1) / 2], [0, 0, 1]])


def make_clip(path: Path, frames: int = 49, size: tuple[int, int] = (W, H), shift: float = 0.0,
              seed: int = 0) -> Path:
    """A clip whose 'hand' (label 2) is a blob of points moving along x, and its rendered video.

    World = camera frame (identity poses), the blob 0.5 m in front of the camera.
    """
    rng = np.random.default_rng(seed)
    w, h = size
    k = K.copy()
    k[0] *= w / W
    k[1] *= h / H
    T, P = frames, 8192
    t = np.linspace(0, 1, T)
    centre = np.stack([-0.1 + 0.2 * t + shift, np.zeros(T), np.full(T, 0.5)], -1)
    pts = centre[:, None] + rng.normal(scale=0.02, size=(T, P, 3))
    labels = np.full((T, P), 2, np.uint8)
    labels[:, P // 2:] = 3
    pts[:, P // 2:] = np.array([0.05, 0.05, 0.55]) + rng.normal(scale=0.02, size=(T, P - P // 2, 3))
    video = np.full((T, h, w, 3), 90, np.uint8)
    for i in range(T):
        uv = pts[i, :, :2] / pts[i, :, 2:] @ k[:2, :2].T + k[:2, 2]
        u = np.clip(np.rint(uv[:, 0]), 0, w - 1).astype(int)
        v = np.clip(np.rint(uv[:, 1]), 0, h - 1).astype(int)
        video[i, v, u] = np.where(labels[i, :, None] == 2, [220, 170, 140], [40, 60, 200])
    clip = ConditionClip.from_world(
        pts, labels=labels, colors=np.zeros((T, P, 3), np.uint8), n_real=np.full(T, P, np.int32), K=k,
        cam_from_world=np.repeat(np.eye(4)[None], T, 0), image_size=(w, h), fps=20.0,
        timestamps_ns=np.arange(T, dtype=np.int64) * 50_000_000, prompt="move the hand",
        label_names={1: "left_hand", 2: "right_hand", 3: "box"},
        reference_name=path.with_suffix(".png").name, video_name=path.with_suffix(".mp4").name)
    hio.write_rgb(path.with_suffix(".png"), video[0])
    write_video(path.with_suffix(".mp4"), video, 20.0)
    clip.write(path)
    return path


@pytest.fixture(scope="session")
def clip_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("clips")
    make_clip(d / "a_000.npz", seed=0)
    make_clip(d / "b_000.npz", shift=0.05, seed=1)
    return d
