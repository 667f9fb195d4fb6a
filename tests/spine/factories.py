"""Small valid instances of the three formats, built in memory for the spine tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoicap.conventions import CONDITION_POINTS
from hoicap.formats.condition import ConditionClip
from hoicap.formats.scan import ScanWriter
from hoicap.formats.session import SessionWriter, Take
from hoicap.geometry import look_at

K_SMALL = np.array([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]])


def make_session(root: Path, frames: int = 3, depth: bool = True, cameras: int = 1) -> Path:
    """A session of ``cameras`` 32x24 cameras with a gradient image, depth 0.7 m and confidence 0.8."""
    cams = [SessionWriter.camera(f"cam{c}", 32, 24, K_SMALL, depth=depth, confidence=depth, fps=20.0,
                                 cam_from_rig=np.eye(4).tolist()) for c in range(cameras)]
    with SessionWriter(root, cams, source={"kind": "test"}, take=Take(task="lift the mug", objects=["mug"])) as w:
        for i in range(frames):
            for cam in cams:
                rgb = np.zeros((24, 32, 3), np.uint8)
                rgb[..., 0] = np.arange(32, dtype=np.uint8)[None] * 8
                rgb[..., 1] = i
                w.add_frame(cam.name, 1_000_000_000 + i * 50_000_000, rgb,
                            depth=np.full((24, 32), 0.7) if depth else None,
                            confidence=np.full((24, 32), 0.8) if depth else None)
    return root


def make_scan(root: Path, frames: int = 3, points: int = 100) -> ScanWriter:
    """A scan with poses on a circle, random labelled points and one mask per frame."""
    rng = np.random.default_rng(0)
    names = [f"{i:06d}" for i in range(frames)]
    w = ScanWriter.create(root, K=K_SMALL, image_size=(32, 24), frame_names=names,
                          timestamps_ns=np.arange(frames, dtype=np.int64) * 50_000_000, input={"kind": "test"},
                          label_names={1: "left_hand", 2: "right_hand", 3: "mug"})
    poses = np.stack([look_at([np.cos(a), np.sin(a), 0.5], [0, 0, 0]) for a in np.linspace(0, 1, frames)])
    w.set_poses(poses)
    w.start_stage("points", {"confidence": 0.5})
    for i in range(frames):
        w.write_points(i, rng.normal(size=(points, 3)), rng.integers(0, 255, (points, 3)),
                       rng.uniform(0, 1, points), rng.integers(0, 4, points))
        w.write_mask(i, rng.integers(0, 4, (24, 32)).astype(np.uint8))
    w.finish_stage("points", {"frames": frames})
    return w


def make_clip(frames: int = 2, seed: int = 0) -> ConditionClip:
    """A valid clip of ``frames`` frames with points in a 20 cm box around (0.1, 0, 0.8)."""
    rng = np.random.default_rng(seed)
    world = rng.uniform(-0.1, 0.1, (frames, CONDITION_POINTS, 3)) + [0.1, 0.0, 0.8]
    return ConditionClip.from_world(
        world,
        labels=rng.integers(1, 4, (frames, CONDITION_POINTS)).astype(np.uint8),
        colors=rng.integers(0, 256, (frames, CONDITION_POINTS, 3)).astype(np.uint8),
        n_real=np.full(frames, 5000, np.int32), K=K_SMALL.copy(),
        cam_from_world=np.stack([np.eye(4)] * frames), image_size=(32, 24), fps=20.0,
        timestamps_ns=np.arange(frames, dtype=np.int64) * 50_000_000, prompt="pour water from the kettle",
        label_names={1: "left_hand", 2: "right_hand", 3: "kettle"}, params={"points": CONDITION_POINTS},
        provenance={"test": True}, reference_name="clip.png", video_name="clip.mp4",
    )
