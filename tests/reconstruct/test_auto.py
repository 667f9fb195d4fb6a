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


def _held_box_clip(frames: int = 12, pan: int = 3) -> tuple[object, np.ndarray]:
    """A handheld-camera clip (RGB 240x320): a textured background panning ``pan`` px per frame, and a hand
    (drawn from its landmarks, fingers down) holding a blue box at its fingertips, both moving 4 px right and 2 px down
    per frame; the box (100 x 100 px) is 6x the hand. Returns the masks Clip (landmarks given) and the box's
    ground truth (bool [F, 240, 320])."""
    import cv2

    from hoicap.reconstruct.masks.backends.base import Clip
    from hoicap.reconstruct.masks.hands import landmark_mask

    h, w = 240, 320
    rng = np.random.default_rng(0)
    canvas = cv2.GaussianBlur(rng.integers(0, 255, (h, w + pan * frames + 8, 3)).astype(np.uint8), (0, 0), 1.5)
    # greyish green and contrasted (no blue: the box's colour), so that a panning camera shows no plate
    canvas = np.clip((canvas.astype(float) - 128) * 3 * np.array([0.5, 0.7, 0.5]) + 110, 0, 255).astype(np.uint8)
    box_tex = cv2.GaussianBlur(rng.integers(0, 255, (100, 100)).astype(np.uint8), (0, 0), 1.5)
    images, lm, gt = [], np.full((frames, 2, 21, 2), np.nan, np.float32), np.zeros((frames, h, w), bool)
    for j in range(frames):
        im = np.ascontiguousarray(canvas[:, pan * j:pan * j + w])
        x, y = 100 + 4 * j, 40 + 2 * j
        box = np.zeros((h, w), bool)
        box[y + 50:y + 150, x - 50:x + 50] = True
        im[box] = np.stack([box_tex // 4, box_tex // 3, 90 + box_tex // 2], -1).reshape(-1, 3)
        lm[j, 1] = _hand_pointing_down((float(x), float(y)), 30.0)
        hand = landmark_mask(lm[j, 1], (h, w), 0.28, 1.0, 0.6, 0.45).astype(bool)
        im[hand] = (205, 150, 120)
        gt[j] = box & ~hand
        images.append(im)
    return Clip(lambda i: images[i], frames, w, h, landmarks=lm), gt


def test_a_box_held_on_a_moving_camera_is_found_as_what_moves_as_the_hand():
    """Handheld camera, no depth, no plate: the region moving with the hand holds the box and is larger than 3
    hands, so the moving-region search refuses it as too large; the held search (pixels whose flow is the
    hand's) finds it and tracks it onto the box."""
    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.api import track_clip

    clip, gt = _held_box_clip()
    tr = track_clip(clip, MaskConfig())
    found = tr.info["objects"]["found"]
    assert found and found[0]["why"].startswith("held:"), tr.info["objects"]
    assert tr.info["objects"]["rejected"].get("size", 0) >= 1  # the moving-region search: too large
    k = [k for k in tr.label_names if k >= 3][0]
    labels = np.stack([tr.labels(i) for i in range(len(tr))]) == k
    assert (labels & gt).sum() / (labels | gt).sum() > 0.6


def test_an_object_whose_colour_goes_on_to_the_border_continues_out_of_view():
    """A patch of the trousers (same colour as the cloth around it, which reaches the image border) continues
    out of view; a box of its own colour inside the image does not, nor does the same box with the hand (left
    out) between it and a border-touching band of the box's colour."""
    from hoicap.reconstruct.masks.tracker.auto import _continues_to_border

    h, w = 120, 160
    rgb = np.full((h, w, 3), (60, 160, 80), np.uint8)  # green background
    rgb[70:, :] = (30, 30, 30)  # the trousers, down to the bottom border
    rgb[20:60, 60:100] = (40, 60, 200)  # a blue box
    hands = np.zeros((h, w), bool)
    patch = np.zeros((h, w), bool)
    patch[75:90, 70:90] = True
    box = np.zeros((h, w), bool)
    box[20:60, 60:100] = True
    assert _continues_to_border(rgb, patch, hands)
    assert not _continues_to_border(rgb, box, hands)
    rgb[0:10, 60:100] = (40, 60, 200)  # a band of the box's colour at the top border ...
    hands[10:20, 55:105] = True  # ... behind the hand that holds the box
    assert not _continues_to_border(rgb, box, hands)
    hands[:] = False
    rgb[10:20, 60:100] = (40, 60, 200)  # the box's colour goes on to the border: not an object in the hand
    assert _continues_to_border(rgb, box, hands)


def test_on_a_moving_camera_a_tracked_patch_of_the_background_continues_out_of_view():
    """The tracked-object checks of a moving camera (no plate): a patch of the panning background, whose colours
    go on to the border on every frame, is refused as continuing out of view; the held box is kept."""
    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.classical import ClassicalTracker
    from hoicap.reconstruct.masks.hands import landmark_mask
    from hoicap.reconstruct.masks.tracker.auto import _AutoObjects
    from hoicap.reconstruct.masks.tracker.flow import FlowCache, Frames

    clip, gt = _held_box_clip()
    cfg = MaskConfig()
    frames = Frames(clip.read, clip.num_frames, (clip.width, clip.height), cfg.work_size)
    state = ClassicalTracker(cfg)._clip(frames, FlowCache(frames, cfg.flow), None, None)
    assert state.plate is None  # the camera moves
    maps = np.zeros(gt.shape, np.uint8)
    for j in range(len(maps)):  # the right hand, as drawn
        maps[j][landmark_mask(clip.landmarks[j, 1], gt.shape[1:], 0.28, 1.0, 0.6, 0.45) > 0] = 2
    tracked = maps.copy()
    tracked[gt] = 3
    tracked[:, 20:60, 250:300] = 4  # a patch of the background
    search = _AutoObjects(state)
    assert search._tracked_unlike_object(tracked, maps, 3) == ""
    assert search._tracked_unlike_object(tracked, maps, 4) == "tracked: continues out of view"


def test_the_held_search_needs_a_moving_camera_not_only_a_missing_plate():
    """A static camera whose plate was missed (02_cups is at the plate's threshold) is no moving camera: the
    background's median flow is ~0 there, ~3 px per frame when the camera pans 3 px."""
    import dataclasses

    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.classical import ClassicalTracker
    from hoicap.reconstruct.masks.tracker.auto import _AutoObjects
    from hoicap.reconstruct.masks.tracker.flow import FlowCache, Frames

    cfg = MaskConfig()
    for pan, moving in ((3, True), (0, False)):
        clip, _ = _held_box_clip(pan=pan)
        frames = Frames(clip.read, clip.num_frames, (clip.width, clip.height), cfg.work_size)
        flows = FlowCache(frames, cfg.flow)
        assert abs(flows.background_speed() - pan) < 0.5
        state = dataclasses.replace(ClassicalTracker(cfg)._clip(frames, flows, None, None), plate=None)
        assert _AutoObjects(state).moving is moving
