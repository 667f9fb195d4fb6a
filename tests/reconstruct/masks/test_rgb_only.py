"""Masks on RGB-only video: hands drawn from landmarks, objects found without prompts, against ground truth."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap.errors import InputError
from hoicap.reconstruct.masks import MaskConfig
from hoicap.reconstruct.masks.api import clip_from_session, track_clip
from hoicap.reconstruct.masks.evaluation import gt_landmarks, score_track
from hoicap.reconstruct.masks.metrics import region_similarity

REAL = Path(__file__).resolve().parents[4] / "shared" / "data" / "real"


def _rgb_clip(session, landmarks: bool = True):
    clip = clip_from_session(session, use_depth=False)
    if landmarks:
        clip.landmarks = gt_landmarks(session, seed=0)
    return clip


def test_gt_landmarks_noise_and_visibility(synthetic_session) -> None:
    s = hoicap.load(synthetic_session("handover", frames=24, size="320x240", depth=True, seed=1))
    lm = gt_landmarks(s, seed=0)
    assert lm.shape == (24, 2, 21, 2)
    j2 = np.stack([s.gt.joints_2d("cam0", i) for i in range(24)])
    seen = np.isfinite(lm).all(axis=(2, 3))
    areas = np.array([[(s.gt.masks("cam0", i) == k).sum() for k in (1, 2)] for i in range(24)])
    assert seen.any() and not seen[areas == 0].any()  # no landmarks for a hand that is not in view
    palm = np.linalg.norm(j2[:, :, 9] - j2[:, :, 0], axis=-1)
    err = np.linalg.norm(lm - j2, axis=-1)[seen] / palm[seen][:, None]  # [seen hands, 21] in palm lengths
    assert 0.02 < np.median(err) < 0.15  # noisy like MediaPipe, not the exact joints, not far off
    np.testing.assert_array_equal(lm, gt_landmarks(s, seed=0))  # seeded


def test_given_landmarks_of_the_wrong_shape_are_refused() -> None:
    from hoicap.reconstruct.masks.backends.base import Clip

    frames = [np.full((48, 64, 3), 40 * i, np.uint8) for i in range(6)]
    clip = Clip(lambda i: frames[i], 6, 64, 48, landmarks=np.zeros((5, 2, 21, 2), np.float32))
    with pytest.raises(InputError, match=r"\[6, 2, 21, 2\]"):
        track_clip(clip, MaskConfig.from_dict({"objects": {"mode": "prompt"}}))


def test_rgb_only_hands_from_landmarks_match_the_ground_truth(synthetic_session) -> None:
    """Without depth, hands drawn from noisy landmarks (wrist included) and assigned jointly: J >= 0.8 on this
    clip, where the previous drawing (cut at the wrist landmark, GrabCut per hand) scores 0.66."""
    s = hoicap.load(synthetic_session("slide", frames=24, size="320x240", depth=True, seed=1))
    tr = track_clip(_rgb_clip(s), MaskConfig.from_dict({"objects": {"mode": "prompt"}}))
    assert tr.info["hands"]["detector"] == "given" and not tr.info["inputs"]["depth"]
    j = score_track(tr, s)["right_hand"]["J"]
    assert j >= 0.8, j
    old = track_clip(_rgb_clip(s), MaskConfig.from_dict({"objects": {"mode": "prompt"}, "refine": "grabcut",
                                                         "hands": {"wrist_length": 0.0}}))
    assert score_track(old, s)["right_hand"]["J"] < j - 0.1  # the wrist and the joint assignment matter


def test_landmark_mask_with_the_wrist_covers_more_of_the_hand(synthetic_session) -> None:
    from hoicap.reconstruct.masks.hands import landmark_mask

    s = hoicap.load(synthetic_session("slide", frames=24, size="320x240", depth=True, seed=1))
    gains = []
    for i in range(0, 24, 4):
        g = s.gt.masks("cam0", i) == 2
        xy = s.gt.joints_2d("cam0", i)[1]
        if g.sum() < 200 or not np.isfinite(xy).all():
            continue
        cut = landmark_mask(xy, g.shape, 0.28).astype(bool)
        wrist = landmark_mask(xy, g.shape, 0.28, wrist_length=0.6).astype(bool)
        assert (wrist & ~cut).any() and not (cut & ~wrist).any()
        gains.append(region_similarity(wrist, g) - region_similarity(cut, g))
    assert gains and np.mean(gains) > 0.03


@pytest.mark.slow
def test_rgb_only_automatic_object_found_and_none_before_the_touch(synthetic_session) -> None:
    """No prompts, no depth: the mug the hand lifts is found (J vs ground truth); on the frames before the
    hand touches anything, nothing is."""
    s = hoicap.load(synthetic_session("lift", frames=49, size="320x240", depth=True, seed=3))
    tr = track_clip(_rgb_clip(s), MaskConfig())
    objs = [k for k in tr.label_names if k >= 3]
    assert objs and len(tr.info["objects"]["found"]) == len(objs)
    gt_mug = next(k for k, v in s.gt.label_names.items() if v == "mug")
    n = len(tr)
    best = 0.0
    for k in objs:
        inter = sum(int(((tr.labels(i) == k) & (s.gt.masks("cam0", i) == gt_mug)).sum()) for i in range(n))
        union = sum(int(((tr.labels(i) == k) | (s.gt.masks("cam0", i) == gt_mug)).sum()) for i in range(n))
        best = max(best, inter / union)
    assert best >= 0.45, best
    # the hand reaches for the mug: before frame 16 it touches nothing (the mug starts moving at frame 18)
    poses = np.stack([s.gt.object_poses(i) for i in range(16)])
    assert np.abs(poses[:, :, :3, 3] - poses[:1, :, :3, 3]).max() < 1e-4
    clip = _rgb_clip(s)
    clip.num_frames = 16
    clip.landmarks = clip.landmarks[:16]
    before = track_clip(clip, MaskConfig())
    assert before.info["objects"]["found"] == [] and all(k < 3 for k in before.label_names)


def test_a_candidate_the_flow_does_not_carry_is_no_object() -> None:
    """The photometric test of an automatic object's candidate: a textured patch that moves 5 px with the flow
    is carried by it; the same flow bled over a still patch that a hand's motion blur fades over is not (the
    flow explains its change no better than standing still), nor over a still patch that does not change, nor
    a patch the flow takes to pixels 30 grey levels off."""
    from hoicap.reconstruct.masks.tracker.auto import _flow_explains

    rng = np.random.default_rng(0)
    bg = rng.integers(0, 255, (60, 80, 3)).astype(np.uint8)
    patch = rng.integers(0, 255, (20, 20, 3)).astype(np.uint8)
    rgb0, rgb1 = bg.copy(), bg.copy()
    rgb0[20:40, 20:40] = patch
    rgb1[20:40, 25:45] = patch
    comp = np.zeros((60, 80), bool)
    comp[20:40, 20:40] = True
    flow = np.zeros((60, 80, 2), np.float32)
    flow[comp] = (5.0, 0.0)
    assert _flow_explains(rgb0, rgb1, flow, comp)
    # a still patch the blur of a passing hand fades over, with the hand's flow bled onto it
    blur = bg.copy()
    blur[20:40, 20:40] = (0.5 * bg[20:40, 20:40] + 0.5 * np.array([220, 170, 150])).astype(np.uint8)
    assert not _flow_explains(bg, blur, flow, comp)
    assert not _flow_explains(bg, bg, flow, comp)  # nothing changes: the flow explains nothing
    # the flow takes it somewhere it half fits (30 grey levels off, still far better than standing still): the
    # clothes an arm slides over, with the arm's flow on them
    shaded = rgb1.copy()
    shaded[20:40, 25:45] = np.clip(patch.astype(np.int16) + 30, 0, 255).astype(np.uint8)
    assert not _flow_explains(rgb0, shaded, flow, comp)


def test_an_accepted_automatic_object_is_completed_and_tracked_again(monkeypatch) -> None:
    """Without depth an accepted object's first mask (the part the flow saw) is completed by its colour and the
    object tracked again from the whole of it, keeping off the hands; a mask that is whole already is kept with
    its tracking (no second pass)."""
    from types import SimpleNamespace

    from hoicap.reconstruct.masks.tracker import auto
    from hoicap.reconstruct.masks.tracker.state import _Instance

    rng = np.random.default_rng(2)
    rgb = np.clip(rng.normal(225, 4, (120, 200, 3)), 0, 255).astype(np.uint8)
    rgb[30:70, 40:70] = (200, 30, 50)  # a red cup on a white table
    calls = []
    monkeypatch.setattr(auto, "track_all", lambda clip, insts, base: calls.append(insts[0]) or base + 1)
    search = auto._AutoObjects.__new__(auto._AutoObjects)
    search.clip = SimpleNamespace(frames=SimpleNamespace(rgb=lambda i: rgb))
    search.moving = False
    hand = np.zeros((120, 200), bool)
    hand[30:70, 66:80] = True  # the hand holds the cup's right edge
    look = SimpleNamespace(i=5, hand_zone=hand)
    part = np.zeros((120, 200), bool)
    part[30:70, 40:50] = True
    claimed = np.zeros((8, 120, 200), np.uint8)
    inst, tracked = search._completed(look, _Instance(3, "object_1", {5: (part, None)}, auto=True), claimed, claimed)
    whole = inst.anchors[5][0]
    cup = np.zeros((120, 200), bool)
    cup[30:70, 40:70] = True
    assert (whole & cup & ~hand).sum() >= 0.95 * (cup & ~hand).sum() and not (whole & (hand | ~cup)).any()
    assert calls == [inst] and (tracked == 1).all()  # tracked again from the completed mask
    again, kept = search._completed(look, inst, claimed, tracked)
    assert again is inst and kept is tracked and len(calls) == 1


class _ShiftFlows:
    """Flows of a moving camera for the completion test: the background moves ``bg`` px per frame, the pixels of
    each region (bool [h, w]) by its own motion; the regions stay where they are (masks are not moved)."""

    def __init__(self, bg: tuple[float, float], regions: list[tuple[np.ndarray, tuple[float, float]]]) -> None:
        self.bg, self.regions = bg, regions

    def flow(self, i: int, j: int) -> np.ndarray:
        f = np.empty(self.regions[0][0].shape + (2,), np.float32)
        f[:] = self.bg
        for m, v in self.regions:
            f[m] = v
        return f

    def warp(self, mask: np.ndarray, src: int, dst: int) -> np.ndarray:
        return mask


def test_on_a_moving_camera_a_completion_that_stays_with_the_background_refuses_the_object(monkeypatch) -> None:
    """On a moving camera the pixels an object's colour completion adds must move with its first mask: a dark
    patch the hand's flow bled onto, completed into the rest of the dark cloth that moves with the background,
    is refused (None, not tracked again); the same completion moving with the patch (the rest of a held thing)
    is kept, and on a static camera the completion is kept either way."""
    from types import SimpleNamespace

    from hoicap.reconstruct.masks.tracker import auto
    from hoicap.reconstruct.masks.tracker.state import _Instance

    rng = np.random.default_rng(3)
    rgb = np.clip(rng.normal(225, 4, (120, 200, 3)), 0, 255).astype(np.uint8)
    rgb[30:70, 40:70] = (40, 40, 45)  # dark cloth
    part = np.zeros((120, 200), bool)
    part[30:70, 40:50] = True
    rest = np.zeros((120, 200), bool)
    rest[30:70, 50:70] = True
    calls = []
    monkeypatch.setattr(auto, "track_all", lambda clip, insts, base: calls.append(insts[0]) or base + 1)
    claimed = np.zeros((8, 120, 200), np.uint8)
    look = SimpleNamespace(i=2, hand_zone=np.zeros((120, 200), bool))
    search = auto._AutoObjects.__new__(auto._AutoObjects)
    for moving, fg_rest, kept in ((True, (1.0, 0.0), False), (True, (6.0, 2.0), True), (False, (1.0, 0.0), True)):
        flows = _ShiftFlows((1.0, 0.0), [(part, (6.0, 2.0)), (rest, fg_rest)])
        search.clip = SimpleNamespace(frames=SimpleNamespace(rgb=lambda i: rgb, n=8), flows=flows)
        search.moving = moving
        done = search._completed(look, _Instance(3, "object_1", {2: (part, None)}, auto=True), claimed, claimed)
        assert (done is not None) == kept
        if kept:
            assert done[0].anchors[2][0][rest].mean() > 0.9
    assert len(calls) == 2  # the refused completion is not tracked
    distance = auto._apart_from_seed(_ShiftFlows((1.0, 0.0), [(part, (6.0, 2.0))]), 8, part, rest, 2)
    assert abs(distance - 1.0) < 1e-3  # the rest moves as the background: one seed speed from the seed
    # found on the last frame: no flow follows, so the completion is not judged and not made (kept as found)
    assert np.isnan(auto._apart_from_seed(_ShiftFlows((1.0, 0.0), [(part, (6.0, 2.0))]), 8, part, rest, 7))
    search.moving = True
    last = _Instance(3, "object_1", {7: (part, None)}, auto=True)
    done = search._completed(SimpleNamespace(i=7, hand_zone=look.hand_zone), last, claimed, claimed)
    assert done is not None and done[0] is last and len(calls) == 2


@pytest.mark.realdata
@pytest.mark.slow
def test_cli_masks_on_a_real_clip_finds_a_non_skin_object_where_the_hands_are(tmp_path: Path) -> None:
    """`hoicap masks clip.mp4` with no prompts on real tabletop footage: an automatic object, not skin-coloured,
    next to the hands (the cups the hands shuffle)."""
    pytest.importorskip("mediapipe")
    video = REAL / "hoi-video" / "02_cups.mp4"
    if not video.is_file():
        pytest.skip(f"{video} is absent")
    from hoicap.reconstruct.masks.result import MaskTrack
    from hoicap.reconstruct.masks.tracker.colour import colour_hist
    from hoicap.video import VideoReader

    out = tmp_path / "masks"
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "masks", str(video), "-o", str(out),
                           "--max-frames", "60", "--work-size", "480"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    tr = MaskTrack.load(out)
    objs = [k for k in tr.label_names if k >= 3]
    assert objs, tr.info["objects"]
    reader = VideoReader(video)
    frames = [f for _, f in zip(range(len(tr)), (f for _, f in reader.frames()), strict=False)]
    reader.close()
    # the region the hands reach over the clip: the bounding box of all their pixels
    reach = np.zeros(tr.labels(0).shape, bool)
    for i in range(len(tr)):
        reach |= (tr.labels(i) == 1) | (tr.labels(i) == 2)
    ys, xs = np.nonzero(reach)
    y0, y1, x0, x1 = ys.min(), ys.max(), xs.min(), xs.max()
    rates = {}
    for k in objs:
        ok = []
        for i in range(0, len(tr), 5):
            m = tr.labels(i)
            obj, hands = m == k, (m == 1) | (m == 2)
            if obj.sum() < 200 or hands.sum() < 200:
                continue
            rgb = frames[i]
            idx = (rgb // 16).astype(np.int64)
            idx = (idx[..., 0] * 16 + idx[..., 1]) * 16 + idx[..., 2]
            skin = colour_hist(rgb, hands)[idx] > colour_hist(rgb, ~(hands | obj))[idx]
            oy, ox = np.nonzero(obj)
            near = y0 <= oy.mean() <= y1 and x0 <= ox.mean() <= x1
            ok.append((bool(near), round(float(np.mean(skin[obj])), 2)))
        rates[tr.label_names[k]] = ok
    # at least one found object lies where the hands reach and is not coloured like them on most frames
    best = max(np.mean([n and sk < 0.5 for n, sk in v]) if v else 0.0 for v in rates.values())
    assert best >= 0.7, rates


def test_mediapipe_import_prints_no_protobuf_noise() -> None:
    pytest.importorskip("mediapipe")
    code = ("from hoicap.reconstruct.masks.hands import _hands_class, import_mediapipe_hands; "
            "assert _hands_class() is not None and import_mediapipe_hands()[1].Hands is not None")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-1000:]
    assert "GetPrototype" not in proc.stderr and "MessageFactory" not in proc.stderr, proc.stderr


def test_mediapipe_graph_start_is_quiet_and_still_detects() -> None:
    """The C++ graph's start-up warnings (absl/glog on descriptor 2) are kept out of the user's log, while a
    hand in a real photo is still found and stderr works again afterwards."""
    from hoicap.reconstruct.masks.hands import mediapipe_available

    photo = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "real" / "hands" / "hamer_test1.jpg"
    if not mediapipe_available() or not photo.is_file():
        pytest.skip("needs MediaPipe 0.10.21 and ../shared/data/real/hands")
    code = ("import sys; from hoicap.io import read_rgb; from hoicap.reconstruct.masks.config import HandConfig; "
            "from hoicap.reconstruct.masks.hands import MediaPipeHands; "
            f"h = MediaPipeHands(HandConfig(), static=True); n = len(h.detect(read_rgb({str(photo)!r}))); "
            "[h.detect(read_rgb(" + repr(str(photo)) + ")) for _ in range(4)]; print('hands', n); "
            "sys.stderr.write('after\\n')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-1000:]
    assert "hands 0" not in proc.stdout and "hands" in proc.stdout
    # TFLite's one "INFO: Created TensorFlow Lite XNNPACK delegate for CPU." line comes from a graph thread at any
    # time (racy to silence without hiding hoicap's own stderr), its two writes sometimes around our own line
    # ("INFO: after"), or only its "INFO: " prefix lands after the silencing ends (seen under load); that one
    # message (or its prefix) is taken out, once, and everything else must be off
    text = re.sub(r"Created TensorFlow Lite XNNPACK delegate for CPU\.?", "", proc.stderr, count=1)
    text = text.replace("INFO: ", "", 1)
    rest = [ln for ln in text.splitlines() if ln.strip()]
    assert rest == ["after"], proc.stderr[-2000:]
