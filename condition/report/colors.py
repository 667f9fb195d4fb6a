"""The report's label colours: the segmentation maps' colours (:mod:`hoicap.condition.maps`), grey for label 0."""

from __future__ import annotations

import numpy as np

BACKGROUND_COLOR = (150, 150, 150)  # label 0 in the report (the segmentation maps draw it black)


def label_color(label: int) -> tuple[int, int, int]:
    """RGB of ``label``: the segmentation maps' colour, :data:`BACKGROUND_COLOR` for 0."""
    from hoicap.condition.maps import label_color as map_color

    return BACKGROUND_COLOR if label == 0 else map_color(label)


def palette() -> np.ndarray:
    """uint8 [256, 3]: :func:`label_color` of every label."""
    return np.array([label_color(k) for k in range(256)], dtype=np.uint8)
