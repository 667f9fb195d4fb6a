"""auto: what each input gets, and why, in the manifest; inputs nothing applies to are refused clearly."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.capture.record import record
from hoicap.capture.sources.files import FileSource
from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.reconstruct.masks.hands import mediapipe_available
from hoicap.reconstruct.pipeline import run

from .helpers import REAL, synthetic

SEVEN = REAL / "rgbd" / "7scenes"


def test_static_rgb_camera_without_depth_is_refused_with_alternatives(tmp_path, monkeypatch):
    from hoicap.reconstruct import backends

    real = backends.backends_status

    def no_mediapipe():
        return [dict(b, available=False, enable="pip install x") if b["name"] == "hand-lift" else b for b in real()]

    monkeypatch.setattr(backends, "backends_status", no_mediapipe)
    cap = synthetic(scene="pour", cameras=1, frames=3, width=160, height=120, seed=4)
    with pytest.raises(InputError, match="one static RGB camera without depth.*depth camera or a second"):
        run(cap, tmp_path / "scan")
    assert Scan.read(tmp_path / "scan").stages["poses"].inputs["source"] == "rig"


@pytest.mark.realdata
@pytest.mark.skipif(not SEVEN.is_dir(), reason="../shared/data/real/rgbd/7scenes is absent")
def test_a_scene_without_hands_reconstructs(tmp_path):
    """7-Scenes (no hands): auto takes the dataset's poses and the sensor depth; points land in one world."""
    record(FileSource(SEVEN), tmp_path / "session", max_frames=4, handle_signals=False)
    scan = Scan.read(run(tmp_path / "session", tmp_path / "scan"))
    assert scan.stages["poses"].inputs["source"] == "session"
    assert scan.stages["depth"].inputs["source"] == "sensor"
    assert "masks" not in scan.stages
    summary = scan.summary()
    assert summary["points_per_frame"]["min"] > 10_000 and summary["posed_frames"] == 4
    # consecutive frames see the same room: their clouds overlap within a few cm
    from scipy.spatial import cKDTree

    a, b = scan.points(0).xyz, scan.points(1).xyz
    d, _ = cKDTree(a).query(b[::20])
    assert np.median(d) < 0.02


def _hand_pointing_down(wrist: tuple[float, float], palm: float = 30.0) -> np.ndarray:
    """Landmarks [21, 2] px of a hand whose fingers point down the image from ``wrist`` (x, y)."""
    xy = np.zeros((21, 2))
    xy[:] = wrist
    xy[1:, 1] += np.linspace(0.3, 2.0, 20) * palm  # the fingers below the wrist
    xy[1:, 0] += np.tile([-12.0, -4.0, 4.0, 12.0, 0.0], 4)
    xy[9] = (wrist[0], wrist[1] + palm)  # the middle MCP one palm length below the wrist
    return xy


def test_body_behind_the_wrists_is_refused_and_a_held_object_is_not():
    """The torso above two hands that reach down (larger than a hand, behind the wrists) is the body; a cup at
    the fingers, and a large box the hands carry at the palms, are objects."""
    from hoicap.reconstruct.masks.auto_checks import behind_wrist_fraction, body_behind_wrists

    F, h, w = 6, 240, 320
    lm = np.full((F, 2, 21, 2), np.nan)
    maps = np.zeros((F, h, w), np.uint8)
    tracked = np.zeros((F, h, w), np.uint8)
    for j in range(F):
        x = 90 + 4 * j  # the hands move; so does the flow's patch of shirt
        lm[j, 0] = _hand_pointing_down((x, 100.0))
        lm[j, 1] = _hand_pointing_down((x + 140, 100.0))
        maps[j, 105:160, x - 15:x + 15] = 1
        maps[j, 105:160, x + 125:x + 155] = 2
        tracked[j, 10:80, x:x + 140] = 3  # the torso: between and above the wrists
        tracked[j, 150:190, x - 20:x + 20] = 4  # a cup under the fingers of the left hand
        tracked[j, 110:200, x + 20:x + 120] = 5  # a box carried between the palms (larger than a hand)
    assert behind_wrist_fraction(tracked[0] == 3, lm[0]) > 0.9
    assert behind_wrist_fraction(tracked[0] == 4, lm[0]) == 0.0
    assert behind_wrist_fraction(np.zeros((h, w), bool), lm[0]) is None
    assert behind_wrist_fraction(tracked[0] == 3, np.full((2, 21, 2), np.nan)) is None
    frames = list(range(F))
    assert body_behind_wrists(tracked, maps, 3, lm, frames)
    assert not body_behind_wrists(tracked, maps, 4, lm, frames)
    assert not body_behind_wrists(tracked, maps, 5, lm, frames)
    # a patch of shirt smaller than the hands is left to the other checks (it may be a small object held up)
    small = np.where(tracked == 3, 0, tracked)
    small[:, 60:75, 100:110] = 6
    assert not body_behind_wrists(small, maps, 6, lm, frames)


def test_a_region_touched_at_the_wrist_is_refused_and_one_at_the_fingertips_is_kept():
    """The lap or a sleeve beside the wrist, which the hand rests on (the teddy clip's trousers), is touched by
    the hand but never by the fingertips, and is refused; a cup under the fingertips, and one the fingertips
    touch on half of the frames that touch it (the side of the fingers on the rest), are kept; so is a region
    touched on fewer than two frames."""
    from hoicap.reconstruct.masks.auto_checks import hand_contact, touched_not_by_fingers

    F, h, w = 8, 240, 320
    lm = np.full((F, 2, 21, 2), np.nan)
    tracked = np.zeros((F, h, w), np.uint8)
    for j in range(F):
        x = 90 + 4 * j
        lm[j, 0] = _hand_pointing_down((x, 100.0))
        tracked[j, 80:115, x - 50:x - 14] = 3  # the lap beside the wrist and the heel of the palm
        tracked[j, 150:190, x - 20:x + 20] = 4  # a cup under the fingertips
        if j % 2:  # the fingertips on it on every other frame, the side of the fingers on the rest
            tracked[j, 138:150, x + 18:x + 50] = 5
        else:
            tracked[j, 100:130, x + 26:x + 60] = 5
    assert hand_contact(tracked[0] == 3, lm[0]) == (True, False)
    assert hand_contact(tracked[0] == 4, lm[0]) == (True, True)
    assert hand_contact(tracked[0] == 5, lm[0]) == (True, True)
    assert hand_contact(tracked[1] == 5, lm[1]) == (True, False)
    assert hand_contact(np.zeros((h, w), bool), lm[0]) is None
    assert hand_contact(tracked[0] == 4, np.full((2, 21, 2), np.nan)) is None
    frames = list(range(F))
    assert touched_not_by_fingers(tracked, 3, lm, frames)
    assert not touched_not_by_fingers(tracked, 4, lm, frames)
    assert not touched_not_by_fingers(tracked, 5, lm, frames)
    assert not touched_not_by_fingers(tracked, 3, lm, [0])  # one touching frame says nothing


@pytest.mark.realdata
@pytest.mark.slow
def test_cli_masks_on_a_real_clip_takes_no_part_of_the_body(tmp_path):
    """`hoicap masks 02_cups.mp4` with no prompts: the flow follows the orange shirt behind the arms when they
    move; the torso is refused (it was taken as an object, and got the hand's depth), and no automatic object
    is the body behind the wrists."""
    video = REAL / "hoi-video" / "02_cups.mp4"
    if not video.is_file() or not mediapipe_available():
        pytest.skip(f"needs {video} and MediaPipe 0.10.21")
    import cv2
    from typer.testing import CliRunner

    from hoicap.cli.main import app
    from hoicap.reconstruct.masks.auto_checks import body_behind_wrists
    from hoicap.reconstruct.masks.result import MaskTrack

    # the clip at the 20 fps a scan resamples it to (the shirt is followed at that frame step, not at 30 fps)
    src, clip = cv2.VideoCapture(str(video)), tmp_path / "cups_20fps.mp4"
    fps, n = src.get(cv2.CAP_PROP_FPS), int(src.get(cv2.CAP_PROP_FRAME_COUNT))
    keep = set(np.round(np.arange(0, n / fps, 1 / 20) * fps).astype(int).clip(0, n - 1).tolist())
    size = (int(src.get(cv2.CAP_PROP_FRAME_WIDTH)), int(src.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, size)
    for k, (ok, frame) in enumerate(iter(src.read, (False, None))):
        if ok and k in keep:
            writer.write(frame)
    writer.release()
    src.release()
    out = tmp_path / "masks"
    r = CliRunner().invoke(app, ["masks", str(clip), "-o", str(out)])
    assert r.exit_code == 0, r.output[-2000:]
    tr = MaskTrack.load(out)
    # the shirt's candidates are refused: as the body behind the wrists once tracked or, since the flow test, before
    # (the flow there is the arm's, bled over: it does not carry the shirt's pixels)
    rejected = tr.info["objects"]["rejected"]
    assert rejected.get("tracked: the body behind the wrists", 0) + rejected.get("the flow does not carry its pixels",
                                                                                  0) >= 1, tr.info["objects"]
    labels = np.stack([tr.labels(i) for i in range(len(tr))])
    objs = [k for k in tr.label_names if k >= 3]
    assert objs, tr.info["objects"]  # the cups are still found
    sample = list(range(0, len(tr), 4))
    assert not any(body_behind_wrists(labels, labels, k, tr.landmarks_2d, sample) for k in objs)
