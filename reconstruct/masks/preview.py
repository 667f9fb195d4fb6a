"""The contact sheet of a mask track: sampled frames with their label maps and hand skeletons."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoicap.reconstruct.masks.backends.base import Clip
from hoicap.reconstruct.masks.quality import contact_sheet
from hoicap.reconstruct.masks.result import MaskTrack


def write_preview(track: MaskTrack, clip: Clip, path: str | Path, tiles: int = 12, columns: int = 4,
                  tile_width: int = 320) -> Path:
    """A PNG grid of ``tiles`` evenly spaced frames (flagged frames marked ``!``) with the masks overlaid."""
    n = len(track)
    idx = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(tiles, n))})
    flagged = track.flagged_frames()
    titles = [f"{i}{' !' if i in flagged else ''}" for i in idx]
    return contact_sheet([clip.read(i) for i in idx], [track.labels(i) for i in idx], track.label_names, titles,
                         path, columns, tile_width, [track.landmarks_2d[i] for i in idx])
