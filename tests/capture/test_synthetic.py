"""``hoicap capture synthetic``: presets, determinism, the command line, the cache, the contact sheet."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

import hoicap
from hoicap.capture.synthetic import PRESETS, SyntheticConfig, record
from hoicap.capture.synthetic.hand import HandShape, joints_local
from hoicap.capture.synthetic.recorder import render_into
from hoicap.conventions import HAND_JOINT_PARENTS

TINY = {"frames": 4, "size": "96x72", "depth": True, "gt_points": 64}
HANDS = {"lift": {"right"}, "pour": {"right"}, "slide": {"right"}, "handover": {"left", "right"},
         "bimanual": {"left", "right"}, "charuco": set()}


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("scene", PRESETS)
def test_every_preset_renders_a_valid_session_with_ground_truth(synthetic_session, scene):
    s = hoicap.load(synthetic_session(scene, **TINY))
    gt = s.gt
    assert s.status == "complete" and s.doc.has_gt and s.num_frames() == 4
    assert s.rgb("cam0", 3).shape == (72, 96, 3) and s.depth("cam0", 3).shape == (72, 96)
    assert s.take.task and s.take.objects
    present = {side for h, side in enumerate(("left", "right")) if np.isfinite(gt.hand_joints(0)[h]).all()}
    assert present == HANDS[scene]
    names = set(gt.label_names.values())
    assert {f"{side}_hand" for side in present} | set(s.take.objects) == names
    xyz, labels = gt.points(2)
    assert set(np.unique(labels)) == set(gt.label_names) and len(xyz) == 64 * len(gt.label_names)
    seen = set().union(*(np.unique(gt.masks("cam0", f)).tolist() for f in range(4)))
    assert seen - {0}, "no labelled instance is visible in any frame"
    assert gt.object_poses(0).shape == (len(gt.doc.objects), 4, 4)


def test_same_seed_gives_byte_identical_files_and_another_seed_does_not(tmp_path):
    cfg = SyntheticConfig(scene="handover", cameras=2, frames=3, width=64, height=48, depth=True, seed=11,
                          gt_points=32)
    a, b = render_into(cfg, tmp_path / "a"), render_into(cfg, tmp_path / "b")
    da, db = _digest(a), _digest(b)
    assert len(da) > 20 and da == db
    c = render_into(SyntheticConfig(**{**cfg.__dict__, "seed": 12}), tmp_path / "c")
    dc = _digest(c)
    assert dc.keys() == da.keys()
    assert dc["cam0/rgb/000000.png"] != da["cam0/rgb/000000.png"]


@pytest.mark.slow
def test_worker_processes_give_the_same_bytes(tmp_path):
    cfg = SyntheticConfig(scene="pour", frames=4, width=64, height=48, depth=True, seed=4, gt_points=32)
    assert _digest(render_into(cfg, tmp_path / "a", workers=0)) == _digest(render_into(cfg, tmp_path / "b",
                                                                                        workers=2))


def test_handheld_camera_moves_with_parallax(synthetic_session):
    s = hoicap.load(synthetic_session("lift", camera_path="handheld", frames=5, size="64x48", gt_points=32))
    T = s.gt.cam_from_world("cam0")
    centres = np.stack([-t[:3, :3].T @ t[:3, 3] for t in T])
    assert np.linalg.norm(centres[-1] - centres[0]) > 0.3  # a wide baseline for SfM
    assert np.all(np.linalg.norm(np.diff(centres, axis=0), axis=1) > 0.01)
    np.testing.assert_allclose(s.camera("cam0").rig_pose, np.eye(4))


def test_hand_model_proportions_and_flexion():
    shape = HandShape(length=0.19)
    J0, J1 = joints_local(shape, 0.0), joints_local(shape, 1.0)
    bones = [np.linalg.norm(J0[j] - J0[p]) for j, p in enumerate(HAND_JOINT_PARENTS) if p >= 0]
    assert len(bones) == 20 and min(bones) > 0.01
    assert np.linalg.norm(J0[12] - J0[0]) == pytest.approx(0.19, rel=0.04)  # wrist to middle tip = hand length
    for tip in (8, 12, 16, 20):  # fingers curl towards the palm (-z) as the grasp closes
        assert np.linalg.norm(J1[tip] - J1[0]) < 0.8 * np.linalg.norm(J0[tip] - J0[0])
        assert J1[tip - 1, 2] < J0[tip - 1, 2] - 0.02  # the DIP joint moves under the palm
    for j, p in enumerate(HAND_JOINT_PARENTS):  # bone lengths do not change with the pose
        if p >= 0:
            assert np.linalg.norm(J1[j] - J1[p]) == pytest.approx(np.linalg.norm(J0[j] - J0[p]), rel=1e-9)


def test_hand_size_and_skin_are_randomised_per_seed(synthetic_session):
    lengths, skins = set(), set()
    for seed in (0, 1, 2):
        gt = hoicap.load(synthetic_session("lift", frames=1, size="32x24", seed=seed, gt_points=16)).gt
        hand = gt.doc.scene["hands"]["right"]
        assert 0.17 <= hand["length_m"] <= 0.20
        lengths.add(hand["length_m"])
        skins.add(tuple(hand["skin_rgb"]))
    assert len(lengths) == 3 and len(skins) >= 2


@pytest.mark.parametrize("scene", ["lift", "pour", "slide", "handover", "bimanual"])
def test_motion_variants_keep_the_scene_and_frame_0_and_take_the_object_elsewhere(scene):
    from hoicap.capture.synthetic.presets import run_preset

    u, dirs = np.arange(49) / 48, np.array([[0.0, -0.6, 0.8]])
    moved = []
    for seed in range(4):
        base = run_preset(scene, np.random.default_rng([seed, 2]), u, dirs)
        for k in (1, 2):
            var = run_preset(scene, np.random.default_rng([seed, 2]), u, dirs, np.random.default_rng([seed, 9, k]))
            assert var.task == base.task and [o.name for o in var.objects] == [o.name for o in base.objects]
            assert np.array_equal(var.object_poses[:2], base.object_poses[:2])
            for side in base.hand_poses:
                assert np.array_equal(var.hand_poses[side][:2], base.hand_poses[side][:2])
            moved.append(max(np.abs(var.hand_poses[s][:, :3, 3] - base.hand_poses[s][:, :3, 3]).max()
                             for s in base.hand_poses))
    assert min(moved) > 0.01 and np.median(moved) > 0.03  # metres: the hands go elsewhere


@pytest.mark.parametrize("scene", ["lift", "pour", "slide", "handover", "bimanual"])
def test_wander_variants_keep_frame_0_and_the_objects_and_move_the_free_hands_over_the_table(scene):
    from hoicap.capture.synthetic.presets import WANDER_REACH, run_preset, wanders

    assert [k for k in range(5) if wanders(k)] == [2, 4]
    u, dirs = np.arange(49) / 48, np.array([[0.0, -0.6, 0.8]])
    moved = []
    for seed in range(4):
        base = run_preset(scene, np.random.default_rng([seed, 2]), u, dirs)
        var = run_preset(scene, np.random.default_rng([seed, 2]), u, dirs, np.random.default_rng([seed, 9, 2]),
                         wander_variant=True)
        assert var.task != base.task and [o.name for o in var.objects] == [o.name for o in base.objects]
        assert np.array_equal(var.object_poses, np.repeat(base.object_poses[:1], 49, axis=0))  # nothing is moved
        assert sorted(var.hand_poses) == sorted(base.hand_poses)
        for side, poses in var.hand_poses.items():
            assert np.array_equal(poses[:2], base.hand_poses[side][:2]) and np.isnan(var.wraps[side]).all()
            d = poses[:, :3, 3] - poses[0, :3, 3]
            assert np.all(d[:, 2] >= WANDER_REACH[2][0] - 1e-9) and np.all(d[:, 2] <= WANDER_REACH[2][1] + 1e-9)
            moved.append(np.linalg.norm(d[:, :2], axis=1).max())
    assert min(moved) > 0.02 and np.median(moved) > 0.12  # metres over the table, away from the preset's path


def test_motion_variant_renders_frame_0_byte_identical_and_keeps_variant_0_cache_keys(tmp_path):
    from dataclasses import asdict

    from hoicap.capture.synthetic import cache

    cfg = SyntheticConfig(scene="slide", frames=9, width=64, height=48, seed=3, gt_points=32)
    a = render_into(cfg, tmp_path / "a")
    b = render_into(SyntheticConfig(**{**cfg.__dict__, "motion": 1}), tmp_path / "b")
    da, db = _digest(a), _digest(b)
    assert da["cam0/rgb/000000.png"] == db["cam0/rgb/000000.png"]
    assert da["cam0/rgb/000008.png"] != db["cam0/rgb/000008.png"]
    ga, gb = hoicap.load(a).gt, hoicap.load(b).gt
    assert np.array_equal(ga.points(0)[0], gb.points(0)[0]) and not np.allclose(ga.points(8)[0], gb.points(8)[0])
    # variant 0 hashes as before the option existed, so old caches stay valid
    opts = asdict(cfg)
    del opts["motion"], opts["follow"]
    blob = json.dumps({"cfg": opts, "version": hoicap.__version__, "cache": cache.CACHE_VERSION}, sort_keys=True)
    assert cache.cache_key(cfg) == hashlib.sha256(blob.encode()).hexdigest()[:16]
    assert cache.cache_key(SyntheticConfig(**{**cfg.__dict__, "motion": 1})) != cache.cache_key(cfg)
    # an even variant wanders: the render's objects stay put, its frame 0 is still the same
    c = render_into(SyntheticConfig(**{**cfg.__dict__, "motion": 2}), tmp_path / "c")
    assert _digest(c)["cam0/rgb/000000.png"] == da["cam0/rgb/000000.png"]
    gc = hoicap.load(c).gt
    assert np.array_equal(gc.object_poses(8), gc.object_poses(0)) and not np.allclose(ga.object_poses(8),
                                                                                      ga.object_poses(0))


def test_follow_variant_puts_the_hands_where_the_other_captures_are_and_keeps_the_objects(tmp_path):
    """--follow SCENE:SEED: the wrists land on the other capture's wrists in the image (every frame, camera 0),
    the objects keep frame 0's pose, the scene (frame 0's objects) is this capture's; bad values are one error."""
    from hoicap.capture.synthetic import cache
    from hoicap.errors import InputError

    cfg = SyntheticConfig(scene="slide", frames=9, width=64, height=48, seed=3, gt_points=32)
    a = hoicap.load(render_into(cfg, tmp_path / "a")).gt
    b = hoicap.load(render_into(SyntheticConfig(**{**cfg.__dict__, "scene": "bimanual", "seed": 5}),
                                tmp_path / "b")).gt
    fcfg = SyntheticConfig(**{**cfg.__dict__, "follow": "bimanual:5"})
    f = hoicap.load(render_into(fcfg, tmp_path / "f")).gt
    for i in range(9):
        jb, jf = b.joints_2d("cam0", i), f.joints_2d("cam0", i)
        present = np.isfinite(jf[:, 0, 0]) & np.isfinite(jb[:, 0, 0])
        assert present.any() and np.allclose(jf[present, 0], jb[present, 0], atol=1e-6)  # wrists, px
        assert np.array_equal(f.object_poses(i), a.object_poses(0))
    assert not np.allclose(f.joints_2d("cam0", 0)[1, 0], a.joints_2d("cam0", 0)[1, 0], atol=1.0)
    assert cache.cache_key(fcfg) != cache.cache_key(cfg)
    for bad in ("bimanual", "charuco:1", "nope:2", "lift:-1"):
        with pytest.raises(InputError, match="--follow"):
            SyntheticConfig(scene="slide", follow=bad)
    with pytest.raises(InputError, match="exclusive"):
        SyntheticConfig(scene="slide", follow="lift:1", motion=2)


def test_cache_renders_once_and_leaves_no_temporary_folders(tmp_path):
    from hoicap.capture.synthetic.cache import cached_capture

    a = cached_capture("slide", cache_dir=tmp_path, frames=2, size="32x24", gt_points=16)
    stamp = (a / "session.json").stat().st_mtime_ns
    b = cached_capture("slide", cache_dir=tmp_path, frames=2, size="32x24", gt_points=16)
    assert a == b and (b / "session.json").stat().st_mtime_ns == stamp
    c = cached_capture("slide", cache_dir=tmp_path, frames=2, size="32x24", gt_points=16, seed=1)
    assert c != a
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([a.name, c.name])


def test_contact_sheet_has_a_row_per_stream_and_a_column_per_frame(synthetic_session, tmp_path):
    from hoicap.io import read_rgb
    from hoicap.preview import session_contact_sheet

    s = hoicap.load(synthetic_session("pour", cameras=2, **TINY))
    out = session_contact_sheet(s, tmp_path / "sheet.png", frames=3)
    img = read_rgb(out)
    assert img.shape == (2 * 4 * 72, 3 * 96, 3)  # 2 cameras x (rgb, depth, confidence, masks), 3 frames
    one = read_rgb(session_contact_sheet(s, tmp_path / "one.png", frames=2, camera="cam1"))
    assert one.shape == (4 * 72, 2 * 96, 3)


def test_record_refuses_to_replace_a_session_without_overwrite(tmp_path):
    cfg = SyntheticConfig(scene="lift", frames=1, width=32, height=24, gt_points=16)
    out = record(cfg, tmp_path / "s")
    with pytest.raises(hoicap.errors.InputError, match="--overwrite"):
        record(cfg, out)
    assert record(cfg, out, overwrite=True, preview=True) == out
    assert (out / "preview.png").is_file() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


# -- the command line -----------------------------------------------------------------------------------------


def _cli(capsys, *args: str) -> tuple[int, str]:
    from hoicap.cli.main import main

    code = main(["capture", "synthetic", *args])
    return code, capsys.readouterr().err


def test_cli_writes_a_session_with_the_documented_options(tmp_path, capsys):
    out = tmp_path / "s"
    code, err = _cli(capsys, "--scene", "pour", "--cameras", "2", "--frames", "2", "--fps", "20", "--size", "48x32",
                     "--depth", "--seed", "7", "--gt-points", "16", "--distortion", "mild", "-o", str(out))
    assert code == 0, err
    s = hoicap.load(out)
    src = s.doc.source
    assert (src["scene"], src["cameras"], src["frames"], src["fps"], src["seed"], src["depth"]) == \
        ("pour", 2, 2, 20.0, 7, True)
    assert s.camera("cam1").has_depth and len(s.camera("cam0").dist) == 5
    assert s.doc.created.startswith("2024-01-01")  # deterministic, derived from the seed


@pytest.mark.parametrize(("args", "message"), [
    (["--scene", "juggle"], "unknown scene 'juggle'"),
    (["--frames", "0"], "--frames must be at least 1"),
    (["--size", "big"], "--size must be WIDTHxHEIGHT"),
    (["--cameras", "0"], "--cameras must be 1..16"),
    (["--camera-path", "handheld", "--cameras", "2"], "use --cameras 1"),
    (["--distortion", "1,2"], "--distortion needs 4 or 5"),
    (["--motion", "-1"], "--motion must be >= 0"),
])
def test_cli_bad_inputs_fail_with_one_clear_line(tmp_path, capsys, args, message):
    code, err = _cli(capsys, *args, "-o", str(tmp_path / "s"))
    assert code == 1
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()


def test_cli_refuses_an_existing_session_without_overwrite(tmp_path, capsys):
    out = tmp_path / "s"
    assert _cli(capsys, "--frames", "1", "--size", "32x24", "--gt-points", "16", "-o", str(out))[0] == 0
    code, err = _cli(capsys, "--frames", "1", "--size", "32x24", "-o", str(out))
    assert code == 1 and "already holds a session; pass --overwrite" in err
