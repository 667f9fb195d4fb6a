"""The classical tracker on small synthetic captures, compared with their ground-truth masks."""

from __future__ import annotations

import numpy as np
import pytest

import hoicap
from hoicap.errors import InputError
from hoicap.reconstruct.masks import track, track_clip
from hoicap.reconstruct.masks.api import clip_from_session
from hoicap.reconstruct.masks.config import HandConfig, MaskConfig
from hoicap.reconstruct.masks.evaluation import gt_prompts, score_track
from hoicap.reconstruct.masks.hands import Detection, HandIdentities, landmark_mask
from hoicap.reconstruct.masks.metrics import region_similarity

PROMPT_ONLY = {"objects": {"mode": "prompt"}, "hands": {"detector": "prompt"}}


@pytest.fixture(scope="module")
def pour(synthetic_session):
    return hoicap.load(synthetic_session("pour", frames=24, size="320x240", depth=True, seed=1))


def test_prompted_tracking_matches_ground_truth(pour) -> None:
    t = track(pour, config=PROMPT_ONLY, prompts=gt_prompts(pour))
    assert t.labels(0).shape == (240, 320) and t.labels(0).dtype == np.uint8
    assert set(t.label_names.values()) == set(pour.gt.label_names.values())
    scores = score_track(t, pour)
    for name, s in scores.items():
        floor = 0.8 if name.endswith("hand") else 0.85  # measured: hand 0.90, objects 0.95 / 0.98
        assert s["J"] >= floor, (name, s)
        assert s["F"] >= floor - 0.1, (name, s)
    assert t.info["backend"] == "classical" and t.info["inputs"]["depth"] is True


def test_tracking_without_depth(pour) -> None:
    clip = clip_from_session(pour, use_depth=False)
    t = track_clip(clip, PROMPT_ONLY, gt_prompts(pour, hands=False))
    scores = score_track(t, pour)
    objects = [s["J"] for n, s in scores.items() if not n.endswith("hand")]
    # measured: mug 0.86, kettle 0.79 (the objects target is 0.80)
    assert np.mean(objects) >= 0.78 and min(objects) >= 0.7, scores


def test_prompted_hand_without_depth(pour) -> None:
    # the hand grasps and lifts the kettle: without depth only its colour model (the prompt's) and the flow
    # keep the hand off the kettle, its shadow and the table
    clip = clip_from_session(pour, use_depth=False)
    t = track_clip(clip, PROMPT_ONLY, gt_prompts(pour, hands=True))
    s = score_track(t, pour)["right_hand"]
    assert s["J"] >= 0.72 and s["F"] >= 0.72, s  # measured J 0.81, F 0.84


def test_propagates_backwards_from_a_later_prompt(pour) -> None:
    last = pour.num_frames() - 1
    prompts = [p for p in gt_prompts(pour, frame=last, hands=False)]
    t = track(pour, config=PROMPT_ONLY, prompts=prompts)
    by = {v: k for k, v in t.label_names.items()}
    g = pour.gt.masks("cam0", 0)
    inv = {v: k for k, v in pour.gt.label_names.items()}
    js = [region_similarity(t.labels(0) == by[p.name], g == inv[p.name]) for p in prompts]
    assert min(js) >= 0.85, js  # measured 0.95, 0.98


def test_automatic_objects_with_depth(synthetic_session) -> None:
    s = hoicap.load(synthetic_session("lift", frames=24, size="320x240", depth=True, seed=2))
    t = track(s, config={"refine": "colour", "objects": {"mode": "auto"}, "hands": {"detector": "prompt"}},
              prompts=[p for p in gt_prompts(s) if p.is_hand])
    found = t.info["objects"]["found"]
    assert found, t.info["objects"]
    assert "depth" in found[0]["why"]
    # each automatic object is (a part of) a ground-truth object at the frame it was found
    for f in found:
        label = next(k for k, v in t.label_names.items() if v == f["name"])
        g = s.gt.masks("cam0", f["frame"])
        best = max(region_similarity(t.labels(f["frame"]) == label, g == k) for k in s.gt.label_names if k >= 3)
        assert best >= 0.5, (f, best)


def test_bad_prompts_raise(pour) -> None:
    with pytest.raises(InputError, match="outside the 320x240 frame"):
        track(pour, config=PROMPT_ONLY, prompts=["mug:10,10,330,50@0"])
    with pytest.raises(InputError, match="clip has 24 frames"):
        track(pour, config=PROMPT_ONLY, prompts=["mug:10,10,50,50@24"])


def _det(x: float, side: int, score: float = 0.9) -> Detection:
    xy = np.stack([np.full(21, x), np.linspace(0, 40, 21)], 1).astype(np.float32)
    xy[9] = [x, 30]  # palm length 30 px
    return Detection(xy, np.zeros((21, 3), np.float32), side, score)


def test_identities_survive_handedness_flips() -> None:
    # a right hand at x=100 and a left hand at x=300 drifting; frames 5 and 6 report the handedness swapped,
    # frame 8 reports both as right
    frames = []
    for i in range(12):
        r, left = _det(100 + 2 * i, 1), _det(300 - 2 * i, 0)
        if i in (5, 6):
            r.side, left.side = 0, 1
        if i == 8:
            left.side = 1
        frames.append([r, left])
    out = HandIdentities(HandConfig()).assign_clip(frames)
    for i, (left, right) in enumerate(out):
        assert right is not None and left is not None
        assert right.xy[0, 0] < 200 < left.xy[0, 0], i


def test_landmark_mask_covers_the_hand(synthetic_session) -> None:
    s = hoicap.load(synthetic_session("pour", frames=24, size="320x240", depth=True, seed=1))
    i = 8
    j2 = s.gt.joints_2d("cam0", i)
    g = s.gt.masks("cam0", i)
    hand = 1 if not np.isnan(j2[0]).any() else 2
    m = landmark_mask(j2[hand - 1], g.shape, HandConfig().finger_width).astype(bool)
    assert region_similarity(m, g == hand) >= 0.4  # the skeleton drawing, before any refinement


def _frames(images: list[np.ndarray]):
    from hoicap.reconstruct.masks.classical import Frames

    h, w = images[0].shape[:2]
    return Frames(lambda i: images[i], len(images), (w, h), 640)


def test_background_plate_static_and_moving_camera() -> None:
    from hoicap.reconstruct.masks.tracker.plate import _on_plate, background_plate

    rng = np.random.default_rng(0)
    scene = rng.integers(0, 256, (60, 120, 3), dtype=np.uint8)
    static = []
    for i in range(12):  # a hand-coloured square crossing a textured, still background
        im = scene.copy()
        im[20:40, 5 + 8 * i:25 + 8 * i] = (200, 150, 120)
        static.append(im)
    plate = background_plate(_frames(static))
    assert plate is not None
    assert np.mean(np.abs(plate.astype(int) - scene)) < 2  # the square never stays: the plate is the background
    on = _on_plate(static[5], plate)
    assert on[22:38, 47:63].mean() < 0.02 and on[45:, :].mean() > 0.95
    # a shadow (the background darkened, its texture kept) counts as the plate
    shaded = static[5].copy()
    shaded[45:, :60] = (shaded[45:, :60] * 0.6).astype(np.uint8)
    assert _on_plate(shaded, plate)[48:57, 3:57].mean() > 0.9
    # a panning camera has no plate
    moving = [np.roll(scene, 6 * i, axis=1) for i in range(12)]
    assert background_plate(_frames(moving)) is None


def test_joint_refinement_area_limits() -> None:
    from hoicap.reconstruct.masks.tracker.colour import colour_hist, refine_joint

    rgb = np.zeros((80, 120, 3), np.uint8)
    rgb[20:60, 10:110] = (200, 150, 120)  # one skin-coloured bar: two same-coloured hands touching
    a = np.zeros((80, 120), bool)
    a[20:60, 10:70] = True  # the left prior covers most of the bar
    b = np.zeros((80, 120), bool)
    b[20:60, 90:110] = True
    model = colour_hist(rgb, a | b)
    free = refine_joint(rgb, {1: a, 2: b}, {1: model, 2: model}, 12)
    capped = refine_joint(rgb, {1: a, 2: b}, {1: model, 2: model}, 12,
                          limits={1: (0.0, 1.05 * a.sum()), 2: (0.8 * 40 * 35, 1e9)})
    assert free[1].sum() > 1.1 * a.sum()  # without limits the big prior takes the gap between the two
    assert capped[1].sum() <= 1.05 * a.sum() + 40  # its area limit (the median filter may move a few pixels)
    assert capped[2].sum() >= 0.8 * 40 * 35 - 40  # the other takes what it gave up, up to its minimal area
    assert not (capped[1] & capped[2]).any()


def test_a_seed_on_part_of_a_thing_is_completed_by_its_colour() -> None:
    """An automatic object's first mask on the lit side of a red cup becomes the cup (not the table around it,
    not what another label holds); a seed whose colour fills much of the frame is kept as it is."""
    from hoicap.reconstruct.masks.tracker.colour import complete_by_colour

    rng = np.random.default_rng(1)
    rgb = np.clip(rng.normal(225, 4, (120, 200, 3)), 0, 255).astype(np.uint8)  # a white table (the cup: 5%)
    rgb[30:70, 40:70] = (200, 30, 50)  # the cup
    rgb[30:70, 40:48] = (235, 80, 100)  # its lit side, where the flow saw it move
    seed = np.zeros((120, 200), bool)
    seed[30:70, 40:50] = True  # the lit side and a little of the red beside it
    forbid = np.zeros((120, 200), bool)
    out = complete_by_colour(rgb, seed, forbid)
    cup = np.zeros((120, 200), bool)
    cup[30:70, 40:70] = True
    assert (out & cup).sum() >= 0.95 * cup.sum() and not (out & ~cup).any()
    forbid[30:70, 62:70] = True  # another label holds the cup's right edge
    assert not (complete_by_colour(rgb, seed, forbid) & forbid).any()
    # a red over 15% of the frame (a tablecloth): far more than 4x the seed, kept as it is
    cloth = rgb.copy()
    cloth[:, :30] = (200, 30, 50)
    small = np.zeros((120, 200), bool)
    small[40:44, 10:14] = True
    assert (complete_by_colour(cloth, small, np.zeros((120, 200), bool)) == small).all()


def test_tracking_is_deterministic(pour) -> None:
    import cv2

    clip = clip_from_session(pour, use_depth=False)
    first = track_clip(clip, PROMPT_ONLY, gt_prompts(pour, hands=True))
    cv2.setRNGSeed(12345)  # GrabCut's k-means draws from OpenCV's RNG: another state must not change the masks
    cv2.randu(np.zeros((100, 100), np.float32), 0, 1)
    second = track_clip(clip, PROMPT_ONLY, gt_prompts(pour, hands=True))
    for i in range(len(first)):
        assert np.array_equal(first.labels(i), second.labels(i)), i


def test_hand_grows_back_to_its_largest_area_with_depth() -> None:
    from hoicap.reconstruct.masks.tracker.colour import colour_hist, refine_joint
    from hoicap.reconstruct.masks.tracker.propagate import _hand_area_limits

    assert _hand_area_limits(100.0) == (80.0, 136.0)  # without depth: no doubling in one frame
    assert _hand_area_limits(100.0, 900.0) == (80.0, 900.0)  # with depth: back to its largest area at once
    assert _hand_area_limits(1000.0, 900.0)[1] == 1216.0
    # a hand coming out from behind a box: its prior is the fingertips that showed, the image the whole hand
    rgb = np.zeros((80, 120, 3), np.uint8)
    rgb[20:50, 30:50] = (200, 150, 120)  # 600 px
    tips = np.zeros((80, 120), bool)
    tips[20:50, 30:36] = True
    model = colour_hist(rgb, tips)
    capped = refine_joint(rgb, {1: tips}, {1: model}, 12, limits={1: _hand_area_limits(tips.sum())})[1]
    grown = refine_joint(rgb, {1: tips}, {1: model}, 12, limits={1: _hand_area_limits(tips.sum(), 600.0)})[1]
    assert capped.sum() <= 1.2 * tips.sum() + 16 + 30  # the median filter may move a few pixels
    free = refine_joint(rgb, {1: tips}, {1: model}, 12)[1]
    assert free.sum() > 1.5 * capped.sum()  # the limit binds without the largest area...
    assert np.array_equal(grown, free)  # ...and not with it
    assert (grown & ~(rgb[..., 0] > 0)).sum() < 30


def test_tracker_applies_the_depth_only_rules_only_with_depth(pour, monkeypatch) -> None:
    import hoicap.reconstruct.masks.tracker.propagate as propagate

    calls, taken = [], []
    limits, take = propagate._hand_area_limits, propagate._taken
    monkeypatch.setattr(propagate, "_hand_area_limits", lambda prev, largest=None: calls.append(largest)
                        or limits(prev, largest))
    monkeypatch.setattr(propagate, "_taken", lambda *a: taken.append(a[5]) or take(*a))
    for depth in (True, False):
        calls.clear()
        taken.clear()
        track_clip(clip_from_session(pour, use_depth=depth), PROMPT_ONLY, gt_prompts(pour, hands=True))
        assert calls and taken, depth
        assert set(taken) == {depth}  # a re-detection takes back from a grown instance only with depth
        if depth:  # the largest area so far (at least the prompt's) goes with every frame's limits
            assert all(c is not None and c > 0 for c in calls)
        else:
            assert all(c is None for c in calls)


def test_redetection_takes_back_a_grown_instance_only_with_depth() -> None:
    from hoicap.reconstruct.masks.tracker.propagate import _taken

    forbid = np.zeros((40, 60), bool)
    forbid[0, :] = True
    prior_a, prior_b = np.zeros((40, 60), bool), np.zeros((40, 60), bool)
    prior_a[10:20, 5:15] = True
    prior_b[10:30, 30:50] = True  # b (400 px) grew to twice its largest area (200 px): it took a's pixels
    held = {1: prior_a, 2: prior_b}
    largest = {1: 100.0, 2: 200.0}
    with_depth = _taken(forbid, {1: prior_a, 2: prior_b}, held, largest, 1, True)
    without = _taken(forbid, {1: prior_a, 2: prior_b}, held, largest, 1, False)
    assert with_depth[0].all() and without[0].all()  # forbid stays forbidden
    assert not with_depth[prior_b].any()  # with depth a's re-detection may take back what b holds
    assert without[prior_b].all()  # without depth never (same-coloured hands: as often b's own pixels)
    assert not with_depth[prior_a].any()  # its own pixels are never taken
    same = _taken(forbid, {1: prior_a, 2: prior_b}, held, {1: 100.0, 2: 400.0}, 1, True)
    assert same[prior_b].all()  # b did not grow: its pixels stay its own, with depth too
    # what the frame's label map already gives another label (the forward sweep, when a is carried backward)
    painted = np.zeros((40, 60), np.uint8)
    painted[30:40, 0:20] = 3
    painted[10:20, 5:15] = 1
    back = _taken(forbid, {1: prior_a}, {1: prior_a}, {1: 100.0}, 1, True, painted)
    assert back[30:40, 0:20].all() and not back[10:20, 5:15].any()


def test_backward_redetection_keeps_off_what_the_forward_sweep_tracked(pour, monkeypatch) -> None:
    import hoicap.reconstruct.masks.tracker.propagate as propagate

    seen = []
    take = propagate._taken
    monkeypatch.setattr(propagate, "_taken", lambda *a: seen.append((a[4], a[6])) or take(*a))
    prompts = gt_prompts(pour, hands=True)
    last = pour.num_frames() - 1
    late = [p for p in gt_prompts(pour, frame=last, hands=False)][:1]  # one object prompted on the last frame
    track_clip(clip_from_session(pour, use_depth=False), PROMPT_ONLY,
               [p for p in prompts if p.name != late[0].name] + late)
    # carried backward from the last frame, that object's re-detection is given the frame's label map, which
    # holds the other instances the forward sweep tracked there
    assert any(painted is not None and ((painted > 0) & (painted != label)).any() for label, painted in seen)


def test_a_hand_is_found_again_from_its_fingertips(pour, monkeypatch) -> None:
    import hoicap.reconstruct.masks.tracker.propagate as propagate
    from hoicap.reconstruct.masks.tracker.colour import colour_hist
    from hoicap.reconstruct.masks.tracker.state import _Reference, _TrackState

    rgb = np.full((120, 160, 3), 90, np.uint8)
    rgb[::2, ::2] = (40, 120, 200)
    rgb[50:60, 70:85] = (200, 150, 120)  # 150 px of skin: the fingertips of a hand of 1000 px
    skin = np.zeros((120, 160), bool)
    skin[50:60, 70:85] = True
    st = _TrackState(ref=_Reference(1000, np.zeros((30, 32), np.float32)), centre=(77.0, 55.0))
    band = MaskConfig().band
    args = (rgb, colour_hist(rgb, skin), st, np.zeros((120, 160), bool), band, np.ones((120, 160), bool))
    found = propagate.redetect_colour(*args, min_frac=propagate._FOUND_HAND)
    assert found is not None and (found & skin).sum() >= 0.9 * skin.sum()
    assert propagate.redetect_colour(*args, min_frac=propagate._FOUND_OBJECT) is None  # an object: too small a piece
    assert propagate.redetect_colour(*args) is None  # the default is the objects' fraction
    # the tracker asks for the hands' fraction for hands and the objects' for objects
    seen = []
    real = propagate.redetect_colour
    monkeypatch.setattr(propagate, "redetect_colour", lambda rgb, model, st, forbid, band, above=None, motion=None,
                        min_frac=propagate._FOUND_OBJECT: seen.append((st.ref.area, min_frac))
                        or real(rgb, model, st, forbid, band, above, motion, min_frac))
    monkeypatch.setattr(propagate, "_FOUND_HAND", 0.123)
    cfg = {"objects": {"mode": "prompt", "lost_ratio": 2.0}, "hands": {"detector": "prompt"}}  # search every frame
    track_clip(clip_from_session(pour, use_depth=False), cfg, gt_prompts(pour, hands=True))
    assert {f for _, f in seen} == {0.123, 0.3}


def test_table_plane_is_deterministic() -> None:
    from hoicap.reconstruct.masks.tracker.plane import ransac_plane

    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(20000, 3))
    pts[:, 2] = 0.3 * pts[:, 0] + 1.0 + 0.003 * rng.standard_normal(20000)  # a tilted, noisy table
    pts[:4000, 2] -= rng.uniform(0.05, 0.3, 4000)  # things standing on it
    planes = [ransac_plane(pts, 0.01) for _ in range(3)]
    assert all(np.array_equal(planes[0], p) for p in planes[1:])  # the same plane, run after run
    n = planes[0][:3] * np.sign(planes[0][2])
    assert np.allclose(n, np.array([-0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0), atol=0.01)
    assert abs(planes[0][3] * np.sign(planes[0][2]) + 1.0 / np.hypot(0.3, 1.0)) < 0.01
