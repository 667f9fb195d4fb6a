"""Shared inputs of the reconstruct tests: small synthetic captures (cached) and the real-data folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoicap.formats.session import SessionWriter

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
if not REAL.is_dir():  # the repository may sit in a worktree beside shared/
    REAL = Path(__file__).resolve().parents[4] / "shared" / "data" / "real"


def synthetic(**kw):
    """A cached synthetic capture (rendered once per option set)."""
    from hoicap.capture.synthetic.cache import cached_capture

    return cached_capture(**kw)


def write_session(root: Path, frames: list[np.ndarray], K: np.ndarray | None, depth: bool = False) -> Path:
    """A one-camera session holding ``frames`` (RGB uint8 [H, W, 3], one size) and optional flat depth."""
    H, W = frames[0].shape[:2]
    cam = SessionWriter.camera("cam0", W, H, K, depth=depth, confidence=depth)
    with SessionWriter(root, [cam], source={"kind": "test"}) as w:
        for i, f in enumerate(frames):
            w.add_frame("cam0", i * 50_000_000, f, depth=np.full((H, W), 0.8) if depth else None,
                        confidence=np.full((H, W), 0.9) if depth else None)
    return root


def gt_masks_folder(session, folder: Path, noise=None, seed: int = 0, info: dict | None = None) -> Path:
    """A `hoicap masks` folder made from a synthetic session's ground truth: GT label maps + GT hand landmarks
    (``noise``: :class:`hoicap.reconstruct.depth.handlift.LandmarkNoise`, None = exact)."""
    from hoicap.reconstruct.depth import handlift
    from hoicap.reconstruct.masks.result import MaskTrack

    gt = session.gt
    F = session.num_frames("cam0")
    l2, l3, sc = handlift.gt_landmarks(gt, "cam0", list(range(F)), noise, seed=seed)
    maps = np.stack([gt.masks("cam0", k) for k in range(F)]).astype(np.uint8)
    MaskTrack(maps, dict(gt.label_names), [f"{k:06d}" for k in range(F)], l2.astype(np.float32),
              l3.astype(np.float32), sc.astype(np.float32), [{} for _ in range(F)], info or {}).save(folder)
    return folder
