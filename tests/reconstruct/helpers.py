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
