"""depth.objects='table': a table plane from the hands and the objects, objects placed on it or in a hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hoicap.conventions import FIRST_OBJECT_LABEL
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.reconstruct.config import TableConfig
from hoicap.reconstruct.depth import handlift
from hoicap.reconstruct.depth import tabletop as tt

from .helpers import synthetic
from .test_handlift import _gt_detector

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def _gt_plane(session: Session) -> tuple[np.ndarray, float]:
    T = session.gt.cam_from_world("cam0")[0]
    n = T[:3, 2]  # the world's z (up) in the camera; the table top is z = 0
    return n, -float(n @ T[:3, 3])


def _gt_hand_depth(session: Session, i: int) -> tuple[np.ndarray, np.ndarray]:
    lab = session.gt.masks("cam0", i)
    d = np.where(np.isin(lab, [1, 2]), session.gt.depth("cam0", i), np.nan).astype(np.float32)
    return d, np.isfinite(d).astype(np.float32)


@pytest.fixture(scope="module")
def pour():
    """A static RGB camera (no depth stream) over a pour: seed 60 (the benchmark uses 40-42, tuning 50-51)."""
    return Session.read(synthetic(scene="pour", cameras=1, frames=24, width=320, height=240, seed=60))


def _project(X: np.ndarray) -> np.ndarray:
    return X[:, :2] / X[:, 2:3] @ K[:2, :2].T + K[:2, 2]


def test_plane_from_synthetic_contacts_is_the_true_plane():
    """Hand points hovering over a known table, vertical object edges and touched objects' feet: the plane."""
    rng = np.random.default_rng(1)
    pitch = np.radians(35.0)
    n = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])  # up, in the camera
    d = 0.55  # the camera is 0.55 m above the table
    fwd = np.cross(n, [1.0, 0, 0])
    fwd = fwd if fwd[2] > 0 else -fwd  # along the table, away from the camera
    base = -d * n  # the table point under the camera

    def on_table(x: float, y: float, h: float = 0.0) -> np.ndarray:
        return base + x * np.array([1.0, 0, 0]) + y * fwd + h * n

    contacts = []
    for k in range(20):
        hover = 0.04 + 0.03 * np.sin(k / 3)  # the hands never rest: >= 1 cm above the table
        hand = np.array([on_table(rng.uniform(-0.15, 0.15), rng.uniform(0.6, 0.8), hover + rng.uniform(0, 0.05))
                         for _ in range(60)])
        edges = []
        for x in (-0.12, 0.0, 0.1):  # three standing boxes' vertical side edges
            for dx in (-0.03, 0.03):
                a, b = _project(np.array([on_table(x + dx, 0.75, 0.01), on_table(x + dx, 0.75, 0.09)]))
                v = (b - a) / np.linalg.norm(b - a)
                edges.append([*(a + b) / 2, *(v if v[1] > 0 else -v)])
        # a touch at 5 cm height on a standing object; the hand's visible surface a finger in front of it
        wall = on_table(0.0, 0.75, 0.05)
        touch_pt = wall * (1 - tt.FINGER_THICKNESS_M / np.linalg.norm(wall))
        feet = _project(np.array([on_table(0.0 + dx, 0.75) for dx in np.linspace(-0.02, 0.02, 9)]))
        cols = np.rint(feet[:, 0]).astype(int)
        contacts.append(tt.FrameContacts(hand, [tt.TouchFoot(touch_pt * (1 + tt.FINGER_THICKNESS_M / np.linalg.norm(
            touch_pt)), cols, np.rint(feet[:, 1]).astype(int))], np.asarray(edges)))
    plane = tt.fit_table(contacts, K, TableConfig())
    assert plane.source == "edges+touches"  # the hands hovered: the touched object's foot set the height
    assert np.degrees(np.arccos(plane.normal @ n)) < 1.0
    assert abs(plane.offset - d) < 0.01
    # the evidence, for the manifest: the touches' readings of the height, and how far the hands came down
    lo, mid, hi = plane.info["touch_offsets_m"]
    assert lo <= mid <= hi and abs(mid - d) < 0.01 and plane.info["touch_support"] > 0.9
    hover = 0.04 + 0.03 * np.sin(np.arange(20) / 3)  # each frame's lowest hand point is at least this high
    lo, mid, hi = plane.info["hands_above_mm"]
    assert lo <= mid <= hi and 5.0 < mid < 80.0 and lo > 1000 * hover.min() - 10
    # without the touches, the hands' lowest points bound the table from above
    no_touch = [tt.FrameContacts(c.hand, [], c.edges) for c in contacts]
    p2 = tt.fit_table(no_touch, K, TableConfig())
    assert p2.source == "edges+hands" and 0.0 < d - p2.offset < 0.05 and p2.quality < plane.quality
    # without edges or touches: the prior orientation, said so, and a lower quality
    p3 = tt.fit_table([tt.FrameContacts(c.hand, [], np.zeros((0, 4))) for c in contacts], K, TableConfig())
    assert p3.source == "prior+hands" and "prior" in p3.info["orientation"] and p3.quality < p2.quality
    assert tt.fit_table([tt.FrameContacts(np.zeros((0, 3)), [], np.zeros((0, 4)))], K, TableConfig()) is None


def test_plane_from_gt_hands_on_a_synthetic_static_scene(pour):
    """Rendered scene, GT hand depth: the hands never rest (their lowest points hover 4-9 cm over the table), the
    object edges are too few (3 of 12 agree: the prior orientation, said so) and the touches set the height."""
    rng = np.random.default_rng(0)
    cfg = TableConfig()
    K_ = pour.camera("cam0").intrinsics
    contacts = [tt.frame_contacts(*_gt_hand_depth(pour, i), pour.gt.masks("cam0", i), K_, cfg, rng) for i in range(24)]
    plane = tt.fit_table(contacts, K_, cfg)
    n, d = _gt_plane(pour)
    assert plane.source == "prior+touches" and "prior" in plane.info["orientation"]
    assert np.degrees(np.arccos(plane.normal @ n)) < 8.0  # the prior's 45 degrees vs the camera's ~38
    hands = np.concatenate([c.hand for c in contacts])
    assert np.quantile(hands @ plane.normal + plane.offset, 0.01) >= -1e-6  # never above the hands
    # the hands alone would put the table 4-9 cm too high; the touches bring it within 7 cm at the centre
    r = np.linalg.inv(K_) @ [K_[0, 2], K_[1, 2], 1.0]
    X = r * (-d / (r @ n))  # the GT table under the image centre
    assert abs(plane.height(X)) < 0.07 and plane.info["hover_m"] > 0.02


def test_objects_on_a_synthetic_static_scene_are_near_the_gt_depth(pour):
    K_ = pour.camera("cam0").intrinsics
    labels = [pour.gt.masks("cam0", i) for i in range(24)]
    info: dict = {}
    out = list(tt.with_table_objects((_gt_hand_depth(pour, i) for i in range(24)), lambda k: labels[k], K_,
                                     TableConfig(), info))
    errs, frames = [], 0
    for i, (d, c) in enumerate(out):
        obj = (labels[i] >= FIRST_OBJECT_LABEL) & np.isfinite(d) & (c >= 0.5)
        frames += int(obj.any())
        gt = pour.gt.depth("cam0", i)
        errs.append(np.abs(d[obj] - gt[obj]))
        hand = np.isin(labels[i], [1, 2])
        np.testing.assert_array_equal(d[hand], _gt_hand_depth(pour, i)[0][hand])  # hands unchanged
        assert not np.isfinite(d[labels[i] == 0]).any()  # never the background
    e = np.concatenate(errs)
    assert frames >= 20 and len(e) > 1000
    assert np.median(e) < 0.04, np.median(e)
    assert info["table"]["source"] == "prior+touches" and info["objects_placed"]["standing"] > 0


def _scene(hand_depth: float = 0.5, object_foot_row: int = 60):
    """A 240x320 frame: a right hand (depth known) whose right edge touches an object; the object's foot at
    ``object_foot_row`` (high in the image: off the table) with background below it."""
    lab = np.zeros((240, 320), np.uint8)
    lab[80:120, 100:140] = 2
    lab[object_foot_row - 50:object_foot_row, 141:181] = 3
    d = np.where(lab == 2, hand_depth, np.nan).astype(np.float32)
    c = np.where(lab == 2, 0.9, 0.0).astype(np.float32)
    return d, c, lab


def _level_plane(source: str = "edges+touches", height: float = 0.5) -> tt.TablePlane:
    p = np.radians(40.0)
    return tt.TablePlane(np.array([0.0, -np.cos(p), -np.sin(p)]), height, source)


def test_a_held_object_gets_the_hands_depth():
    d, c, lab = _scene(hand_depth=0.5, object_foot_row=110)
    out_d, out_c, n = tt.place_objects(d, c, lab, K, _level_plane(), TableConfig())
    obj = lab == 3
    assert n == {"standing": 0, "held": 1, "remembered": 0, "fused": 0}
    np.testing.assert_allclose(out_d[obj], 0.5 + tt.FINGER_THICKNESS_M, atol=1e-6)
    np.testing.assert_allclose(out_c[obj], tt.HELD_WEIGHT * 0.9, atol=1e-6)
    np.testing.assert_array_equal(out_d[lab == 2], d[lab == 2])


def test_a_standing_object_sits_on_the_plane_and_the_confidence_orders_the_cases():
    plane = _level_plane()
    lab = np.zeros((240, 320), np.uint8)
    lab[150:200, 60:100] = 3  # foot at row 199, table below
    lab[150:200, 200:240] = 4
    lab[200:215, 215:245] = 5  # object 5 stands in front of 4 and hides 25 of its 40 foot columns
    d0 = np.full((240, 320), np.nan, np.float32)
    c0 = np.zeros((240, 320), np.float32)
    d, c, n = tt.place_objects(d0, c0, lab, K, plane, TableConfig())
    assert n["standing"] == 3
    # object 3's foot is on the table: its lowest pixels' rays meet the plane at the placed depth
    r = tt.rays(K, np.arange(60, 100, dtype=float), np.full(40, 199.0))
    X = r * d[199, 60:100][:, None]
    np.testing.assert_allclose(plane.height(X), 0.0, atol=1e-4)
    # a vertical wall: a column's pixels lie on the vertical plane through its foot that faces the camera
    col = tt.rays(K, np.full(50, 80.0), np.arange(150, 200, dtype=float)) * d[150:200, 80][:, None]
    foot = col[-1]
    m = -(foot - (foot @ plane.normal) * plane.normal)
    np.testing.assert_allclose((col - foot) @ (m / np.linalg.norm(m)), 0.0, atol=1e-4)
    assert plane.height(col[0]) > 0.05  # the top of the column stands well above the table
    # confidence: a clean foot > a partly hidden one (its hidden columns take the visible neighbours' foot)
    q = plane.quality * min(1.0, float(np.abs(r[0] / np.linalg.norm(r[0])) @ -plane.normal) / 0.2)
    assert c[170, 80] == pytest.approx(q, rel=1e-3) and c[170, 80] > 0.5
    assert c[170, 230] == pytest.approx(q * (0.5 + 0.5 * 15 / 40), rel=0.02)
    assert np.isfinite(d[lab == 4]).all()
    # an object with no visible foot and no hand touching it gets nothing
    hidden = lab.copy()
    hidden[200:215, 195:245] = 5
    dh_, _, nh = tt.place_objects(d0, c0, hidden, K, plane, TableConfig())
    assert not np.isfinite(dh_[hidden == 4]).any() and nh["standing"] == 2
    # the same object on a prior plane is below the 0.5 cut
    _, c_prior, _ = tt.place_objects(d0, c0, lab, K, _level_plane("prior+hands"), TableConfig())
    assert c_prior[170, 80] < c[170, 80]
    # a held object (0.9 hand) ranks below a standing one on a well-fitted plane
    dh, ch, lh = _scene(object_foot_row=110)
    assert tt.place_objects(dh, ch, lh, K, plane, TableConfig())[1][lh == 3].max() < c[170, 80]


def test_nothing_is_placed_without_object_labels():
    d, c, lab = _scene()
    hands_only = np.where(lab == 3, 0, lab).astype(np.uint8)
    for labels in (hands_only, None):
        out_d, out_c, n = tt.place_objects(d, c, labels, K, _level_plane(), TableConfig())
        assert n == {"standing": 0, "held": 0, "remembered": 0, "fused": 0}
        np.testing.assert_array_equal(out_d, d)
        np.testing.assert_array_equal(out_c, c)
    info: dict = {}
    out = list(tt.with_table_objects([(d, c)], lambda k: hands_only, K, TableConfig(), info))
    assert np.isfinite(out[0][0]).sum() == (lab == 2).sum()
    assert info["objects_placed"] == {"standing": 0, "held": 0, "remembered": 0, "fused": 0, "frames_with_objects": 0}


def test_a_bad_table_option_is_one_clear_error():
    from hoicap.errors import InputError
    from hoicap.reconstruct.config import ReconstructConfig, from_dict

    with pytest.raises(InputError, match="depth.objects must be one of table, none"):
        from_dict(ReconstructConfig, {"depth": {"objects": "floor"}})
    with pytest.raises(InputError, match="depth.table.shape must be one of vertical, facing"):
        TableConfig(shape="box")


def test_cli_hand_lift_places_objects_with_their_labels(tmp_path, monkeypatch, capsys):
    """``hoicap reconstruct SESSION --poses rig --depth hand-lift --masks gt`` on an RGB-only static session,
    landmarks from the GT (MediaPipe does not fire on rendered hands): object points with object labels."""
    from hoicap.cli.main import main

    root = synthetic(scene="pour", cameras=1, frames=12, width=320, height=240, seed=61)
    s = Session.read(root)
    assert not s.camera("cam0").has_depth
    monkeypatch.setattr(handlift, "mediapipe_detector", lambda: _gt_detector(s, noise_px=0.5))
    code = main(["reconstruct", str(root), "-o", str(tmp_path / "scan"), "--poses", "rig", "--depth", "hand-lift",
                 "--masks", "gt"])
    assert code == 0, capsys.readouterr().err
    scan = Scan.read(tmp_path / "scan")
    stage = scan.stages["depth"]
    assert stage.config["objects"] == "table" and "table plane" in stage.inputs["confidence_meaning"]
    assert stage.info["table"]["source"] in ("edges+touches", "edges+hands", "edges+rests", "prior+touches",
                                             "prior+hands")
    objects = {k for k, v in s.gt.label_names.items() if k >= FIRST_OBJECT_LABEL}
    with_obj = 0
    for k in range(len(scan)):
        p = scan.points(k)
        labs = set(np.unique(p.labels).tolist())
        with_obj += bool(labs & objects)
        assert labs <= objects | {1, 2}  # hands and objects only, never background
    assert with_obj >= 0.75 * len(scan), with_obj
    memory = stage.info["table"]["memory"]  # held memory: how many object-frames, from which contacts
    assert memory["object_frames"] >= memory["remembered"] + memory["fused"] >= 0
    assert all(isinstance(o, str) and runs for o, runs in memory["contacts"].items())


def _hold_and_release(moves_after: bool):
    """12 frames: an object standing still (0-3), touched by a hand at 0.5 m (4-7: held, its foot high in the
    image, off the table), the hand gone (8-11); the object still, or moving 15 px a frame after the release."""
    frames, labels = [], []
    for k in range(12):
        d, c, lab = _scene(hand_depth=0.5, object_foot_row=110)
        if k < 4 or k >= 8:  # the hand is away: no touch
            lab[lab == 2] = 0
            lab[200:230, 10:40] = 2
            d = np.where(lab == 2, 0.5, np.nan).astype(np.float32)
            c = np.where(lab == 2, 0.9, 0.0).astype(np.float32)
        if moves_after and k >= 8:
            obj = lab == 3
            lab[obj] = 0
            lab[np.roll(obj, 15 * (k - 7), axis=1)] = 3
        frames.append((d, c))
        labels.append(lab)
    return frames, labels


#: a table whose height only the hands' lowest points tell (quality 0.55): surer than a standing object on it is
#: the hand's depth where it touched the object, remembered while the object stands still
HANDS_PLANE = _level_plane("edges+hands")


def test_an_object_a_hand_held_keeps_its_depth_while_it_stands_still():
    frames, labels = _hold_and_release(moves_after=False)
    info: dict = {}
    out = list(tt.with_table_objects(frames, lambda k: labels[k], K, TableConfig(), info, plane=HANDS_PLANE))
    held = 0.5 + tt.FINGER_THICKNESS_M
    for k, (d, c) in enumerate(out):
        obj = labels[k] == 3
        # before the grab and after the release: the hand's depth (within 1 cm), sure enough for the points
        assert abs(float(np.median(d[obj])) - held) < 0.01, (k, np.median(d[obj]))
        assert float(np.median(c[obj])) >= 0.5, (k, np.median(c[obj]))
    memory = info["table"]["memory"]
    assert memory["object_frames"] == 8 and memory["contacts"] == {"3": [[4, 4], [7, 7]]}
    assert info["objects_placed"]["held"] == 4


def test_an_object_that_moves_after_the_release_does_not_keep_the_hands_depth():
    frames, labels = _hold_and_release(moves_after=True)
    info: dict = {}
    out = list(tt.with_table_objects(frames, lambda k: labels[k], K, TableConfig(), info, plane=HANDS_PLANE))
    for k in range(8, 12):  # moved: no remembered depth (the standing hypothesis or nothing)
        d, c = out[k]
        obj = labels[k] == 3
        assert not (np.isfinite(d[obj]).any() and abs(float(np.nanmedian(d[obj])) - 0.518) < 0.01 and
                    float(np.median(c[obj])) >= 0.5), k
    assert info["table"]["memory"]["contacts"] == {"3": [[4, 4]]}  # only the frames before the grab remember
    d_off, _ = list(tt.with_table_objects(frames, lambda k: labels[k], K, TableConfig(memory=False), {},
                                          plane=HANDS_PLANE))[0]
    obj0 = labels[0] == 3  # before the grab: the foot's standing depth without memory, the hand's with it
    held = 0.5 + tt.FINGER_THICKNESS_M
    assert abs(float(np.median(d_off[obj0])) - held) > TableConfig().held_tol_m
    assert abs(float(np.median(out[0][0][obj0])) - held) < 0.01


def test_a_moving_camera_gets_no_table_and_says_why():
    d, c, lab = _scene()
    still = np.repeat(np.eye(4)[None], 2, axis=0)
    moving = still.copy()
    moving[1, 0, 3] = 0.05  # the camera moved 5 cm
    frames = [(d, c), (d, c)]
    info: dict = {}
    out, placed = tt.place_on_table(frames, lambda k: lab, K, moving, TableConfig(), info)
    assert not placed and out is frames and "camera moves" in info["table"]["why"]
    info = {}
    out, placed = tt.place_on_table(frames, lambda k: lab, K, still, TableConfig(), info)
    got = list(out)
    assert placed and len(got) == 2 and info["table"]["source"].startswith("prior")
    assert sum(info["objects_placed"][k] for k in ("standing", "held")) == 2
    assert all(np.isfinite(dk[lab == 3]).all() for dk, _ in got)


def _flat_scene(rest_noise_m: float, through_m: float = 0.0, edge_roll_deg: float = 0.0, edges: bool = True
                ) -> tuple[list[tt.FrameContacts], np.ndarray, float]:
    """20 frames over a table 0.5 m below a camera pitched 40 degrees: 12 object side edges give the vertical;
    on frames 0-7 and 12-19 a hand lies flat and still on the table (its visible surface a finger's thickness
    above it, its reading off by ``rest_noise_m`` per run), moving 6 cm higher on frames 8-11. Hand points
    go ``through_m`` below the table on half of the frames (a hand-lift depth error between frames). The two
    runs lie 30 cm apart. ``edge_roll_deg``: the edges stand along a vertical rolled by that much (cubes seen
    from above, whose silhouette sides are not vertical lines); ``edges=False``: none."""
    rng = np.random.default_rng(3)
    pitch = np.radians(40.0)
    n = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])
    d = 0.5
    fwd = np.cross(n, [1.0, 0, 0])
    fwd = fwd if fwd[2] > 0 else -fwd

    def on_table(x: float, y: float, h: float = 0.0) -> np.ndarray:
        return -d * n + x * np.array([1.0, 0, 0]) + y * fwd + h * n

    roll = np.radians(edge_roll_deg)
    up = np.cos(roll) * n + np.sin(roll) * np.array([1.0, 0, 0])
    segments = []
    for x in (-0.15, -0.05, 0.05, 0.15, 0.2, -0.2) if edges else ():
        for dx in (-0.02, 0.02):
            foot = on_table(x + dx, 0.7, 0.01)
            a, b = _project(np.array([foot, foot + 0.07 * up]))
            v = (b - a) / np.linalg.norm(b - a)
            segments.append([*(a + b) / 2, *(v if v[1] > 0 else -v)])
    contacts = []
    for k in range(20):
        x0 = -0.15 if k < 10 else 0.15
        run_off = rest_noise_m * (1 if k < 10 else -1)
        h = tt.FINGER_THICKNESS_M + (0.06 if 8 <= k < 12 else 0.0) + run_off
        hand = np.array([on_table(x0 + rng.uniform(-0.04, 0.04), 0.6 + rng.uniform(-0.04, 0.04), h - 0.008)
                         for _ in range(60)])
        if k % 2 and through_m:
            hand[:5] -= (through_m + h) * n  # a few points of the frame's hand under the table
        centre = on_table(x0, 0.6, h)
        uv = _project(centre[None])[0] + (30.0 * (k - 7) if 8 <= k < 12 else 0.0)  # the hovering hand moves
        shape = tt.HandShape(2, n + rng.normal(0, 0.02, 3), 0.2, uv, 400.0, centre)
        contacts.append(tt.FrameContacts(hand, [], np.asarray(segments).reshape(-1, 4), [shape]))
    return contacts, n, d


def test_hands_lying_flat_and_still_set_the_table_height_with_an_honest_error():
    contacts, n, d = _flat_scene(rest_noise_m=0.003)
    plane = tt.fit_table(contacts, K, TableConfig())
    # the first and last frames (one neighbour) and the moving frames and their neighbours do not rest
    assert plane.source == "edges+rests" and plane.info["rest_frames"] == 12 and plane.info["rest_runs"] == 2
    assert abs(plane.offset - d) < 0.006 and plane.height_se_m < 0.01
    assert plane.quality > 0.9  # measured and consistent: a good plane passes 0.5
    # the error carried to an object's depth: the same plane is less sure of a far object than of a near one
    assert plane.height_weight(0.6) > plane.height_weight(1.5) > plane.height_weight(3.0)
    from math import erf
    assert plane.height_weight(1.0) == pytest.approx(erf(0.04 * plane.offset / (np.sqrt(2) * plane.height_se_m)))
    # resting readings that disagree between the runs by 6 cm: unsure, below the cut
    unsure = tt.fit_table(_flat_scene(rest_noise_m=0.03)[0], K, TableConfig())
    assert unsure.source == "edges+rests" and unsure.height_se_m > 0.02 and unsure.quality < 0.5
    # hands that go 8 cm through the resting table on half the frames: hand-lift's depth disagrees with itself
    through = tt.fit_table(_flat_scene(rest_noise_m=0.003, through_m=0.08)[0], K, TableConfig())
    assert through.info["hands_below_m"] > 0.05 and through.quality < 0.5
    # a hand that is not flat, or tilted against the table, or moving, is not resting
    for change in ({"flatness": 0.8}, {"normal": np.array([1.0, 0.0, 0.0])}):
        c2 = [tt.FrameContacts(c.hand, [], c.edges, [tt.HandShape(**{**vars(c.shapes[0]), **change})])
              for c in contacts]
        assert tt.fit_table(c2, K, TableConfig()).source == "edges+hands"
    moving = [tt.FrameContacts(c.hand, [], c.edges, [tt.HandShape(**{**vars(c.shapes[0]),
                                                                     "uv": c.shapes[0].uv + [10.0 * k, 0]})])
              for k, c in enumerate(contacts)]
    assert tt.fit_table(moving, K, TableConfig()).source == "edges+hands"
    with pytest.raises(Exception, match="rest_angle_deg"):
        TableConfig(rest_angle_deg=0.0)


def test_a_standing_objects_confidence_carries_the_heights_error_to_its_depth():
    """Two objects on a measured plane: the farther one's confidence is lower by its height weight."""
    p = np.radians(40.0)
    plane = tt.TablePlane(np.array([0.0, -np.cos(p), -np.sin(p)]), 0.5, "edges+rests", height_se_m=0.02)
    lab = np.zeros((240, 320), np.uint8)
    lab[150:200, 60:100] = 3  # near (low in the image)
    lab[60:90, 200:240] = 4  # far
    d, c, n = tt.place_objects(np.full((240, 320), np.nan, np.float32), np.zeros((240, 320), np.float32), lab, K,
                               plane, TableConfig())
    assert n["standing"] == 2
    z3, z4 = float(np.nanmedian(d[199, 60:100])), float(np.nanmedian(d[89, 200:240]))
    assert z4 > z3
    r = tt.rays(K, np.array([80.0]), np.array([199.0]))[0]
    graze = min(1.0, float(abs(r / np.linalg.norm(r)) @ -plane.normal) / 0.2)
    assert c[170, 80] == pytest.approx(plane.height_weight(z3) * graze, rel=0.02)
    assert c[75, 220] < c[170, 80]


def test_the_resting_palms_orient_the_table_where_the_edges_are_wrong_or_missing():
    """Edges along a vertical rolled 12 degrees (within the plausible 15): the resting readings of the two runs,
    30 cm apart, disagree under it; the palms' normal makes them agree and replaces it. No edges at all: the
    palms, not the prior."""
    contacts, n, d = _flat_scene(rest_noise_m=0.003, edge_roll_deg=12.0)
    assert tt.up_from_edges(_distinct_edges(contacts), K, TableConfig(), np.random.default_rng(0))[0] is not None
    plane = tt.fit_table(contacts, K, TableConfig())
    assert plane.source == "palms+rests" and plane.info["palms_angle_deg"] > 8.0
    assert plane.info["edges_height_se_m"] > plane.height_se_m  # the edges' vertical read a less consistent one
    assert np.degrees(np.arccos(plane.normal @ n)) < 3.0 and abs(plane.offset - d) < 0.01 and plane.quality > 0.5
    prior = tt.fit_table(_flat_scene(rest_noise_m=0.003, edges=False)[0], K, TableConfig())
    assert prior.source == "palms+rests" and np.degrees(np.arccos(prior.normal @ n)) < 3.0
    # the true edges stand: the palms agree with them within a few degrees
    assert tt.fit_table(_flat_scene(rest_noise_m=0.003)[0], K, TableConfig()).source == "edges+rests"


def _distinct_edges(contacts: list[tt.FrameContacts]) -> np.ndarray:
    return tt._distinct(np.concatenate([c.edges for c in contacts]))


def test_two_depth_readings_fuse_by_inverse_variance_or_keep_the_surer():
    tol = 0.04
    z, c, fused = tt.fuse(0.50, 0.6, 0.52, 0.6, tol)  # agree: halfway, surer than either (sigma / sqrt 2)
    assert fused and abs(z - 0.51) < 1e-9 and c > 0.6
    sigma = tt._sigma(0.6, tol)
    assert abs(c - math.erf(tol * math.sqrt(2) / (math.sqrt(2.0) * sigma))) < 1e-9
    z, c, fused = tt.fuse(0.50, 0.9, 0.70, 0.6, tol)  # 20 cm apart: the surer one, unchanged
    assert not fused and (z, c) == (0.50, 0.9)
    z, c, fused = tt.fuse(0.50, 0.6, 0.70, 0.9, tol)
    assert not fused and (z, c) == (0.70, 0.9)
