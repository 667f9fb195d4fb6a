"""The classical tracker's typed state: what a sweep keeps per instance and what the clip forbids."""

from __future__ import annotations

import numpy as np

from hoicap.reconstruct.masks.config import MaskConfig
from hoicap.reconstruct.masks.tracker.flow import FlowCache, Frames
from hoicap.reconstruct.masks.tracker.state import _AREA_MEMORY, _Clip, _Reference, _TrackState


def _mask(area: int, shape: tuple[int, int] = (20, 40)) -> np.ndarray:
    m = np.zeros(shape, bool)
    m.flat[:area] = True
    return m


def test_track_state_keeps_the_recent_areas_and_the_peak() -> None:
    st = _TrackState()
    assert st.ref_area == 0 and st.prev is None  # no anchor yet
    for a in range(1, _AREA_MEMORY + 6):
        st.keep(_mask(10 * a))
    assert np.array_equal(st.prev, _mask(10 * (_AREA_MEMORY + 5)))
    assert st.areas == tuple(10 * a for a in range(6, _AREA_MEMORY + 6))  # the last _AREA_MEMORY frames
    st.keep(_mask(5))
    assert st.peak == 10 * (_AREA_MEMORY + 5) and st.areas[-1] == 5  # the peak outlives a smaller frame


def test_a_new_sweep_restarts_the_position_but_keeps_what_the_anchors_taught() -> None:
    st = _TrackState(ref=_Reference(300, np.zeros((30, 32), np.float32)), centre=(4.0, 5.0))
    st.keep(_mask(200))
    st.since, st.lost = 3, True
    st.restart()
    assert st.prev is None and st.since == 0 and not st.lost and st.areas == ()
    # the backward sweep starts from the forward one's reference, largest area and last centre
    assert st.ref_area == 300 and st.peak == 200 and st.centre == (4.0, 5.0)


def test_clip_forbids_the_base_labels_and_with_depth_the_table() -> None:
    images = [np.zeros((20, 40, 3), np.uint8)] * 3
    frames = Frames(lambda i: images[i], 3, (40, 20), 640)
    table = np.zeros((20, 40), bool)
    table[15:] = True
    base = np.zeros((3, 20, 40), np.uint8)
    base[1, 2:5, 2:5] = 4
    clip = _Clip(MaskConfig(), frames, FlowCache(frames, "fast"), [None] * 3, [None, table, None])
    assert not clip.forbid(0, None).any() and clip.forbid(0, None).shape == (20, 40)
    assert np.array_equal(clip.forbid(1, base), table | (base[1] > 0))
    assert np.array_equal(clip.forbid(2, base), np.zeros((20, 40), bool))  # no depth on that frame
