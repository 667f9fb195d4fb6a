"""MediaPipe hands on real photos and video (skipped without mediapipe or ../shared/data/real)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hoicap import io as hio

REAL = Path(__file__).resolve().parents[4] / "shared" / "data" / "real"
pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module", autouse=True)
def _needs() -> None:
    pytest.importorskip("mediapipe")
    if not REAL.is_dir():
        pytest.skip(f"{REAL} is absent")


def test_detects_both_hands_on_a_photo() -> None:
    from hoicap.reconstruct.masks.config import HandConfig
    from hoicap.reconstruct.masks.hands import MediaPipeHands

    img = hio.read_rgb(REAL / "hands" / "hamer_test5.jpg")  # a person facing the camera, both hands up
    det = MediaPipeHands(HandConfig(), static=True)
    try:
        hands = det.detect(img)
    finally:
        det.close()
    assert len(hands) == 2
    left, right = sorted(hands, key=lambda d: d.side)
    assert (left.side, right.side) == (0, 1)
    # facing the camera: the person's right hand is on the image's left
    assert right.xy[0, 0] < left.xy[0, 0]
    assert np.isfinite(right.xyz).all() and abs(right.xyz).max() < 0.2  # world landmarks in metres


@pytest.mark.slow
def test_video_hands_found_without_swaps() -> None:
    from hoicap.reconstruct.masks import MaskConfig, clip_from_video, track_clip
    from hoicap.reconstruct.masks.evaluation import count_swaps, hands_found, reference_hands

    clip = clip_from_video(REAL / "hoi-video" / "02_cups.mp4", max_frames=60)
    ref = reference_hands(clip)
    t = track_clip(clip, MaskConfig.from_dict({"work_size": 480}))
    found = hands_found(t, ref)
    assert found["reference_hands"] > 40
    assert found["rate"] >= 0.95, found
    assert count_swaps(t) == 0
    present = t.hands_present()
    assert present.any() and np.isfinite(t.landmarks_2d[present]).all()
    assert np.isnan(t.landmarks_2d[~present]).all()
