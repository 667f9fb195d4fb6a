"""The dataset recipes (generate.prepare): clips made by ``hoicap scan`` itself, motion variants, follow clips,
and the GT box prompts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import hoicap
from hoicap.condition.gt_eval import gt_box_prompts
from hoicap.formats.condition import ConditionClip
from hoicap.generate.data import list_clips, load_clip_tensors, project_clip
from hoicap.generate.prepare import prepare_scans


def test_gt_box_prompts_enclose_every_instance(synthetic_session) -> None:
    session = hoicap.load(synthetic_session("lift", frames=2, size="144x96", depth=True, seed=3))
    m = session.gt.masks(session.gt.camera_names[0], 0)
    prompts = gt_box_prompts(session)
    assert len(prompts) == len(set(np.unique(m)) - {0})
    for p in prompts:
        name, rest = p.split(":")
        box, frame = rest.split("@")
        x0, y0, x1, y1 = map(int, box.split(","))
        k = next(k for k, v in session.gt.label_names.items() if v == name)
        ys, xs = np.nonzero(m == k)
        assert frame == "0" and (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max(), ys.max())


def test_scanned_training_clips_are_real_scans_and_resume(synthetic_session, synthetic_cache_dir, tmp_path) -> None:
    train = tmp_path / "train"
    out = prepare_scans(train, ("lift",), [3], frames=9, size="144x96", clip_size=(48, 32),
                        cache_dir=synthetic_cache_dir, work_dir=tmp_path / "work")
    assert out == [train / "scan_lift_00003" / "clip_000.npz"] and list_clips(train) == out
    assert not list(train.glob("*.part"))
    clip = ConditionClip.read(out[0])
    assert clip.num_frames == 9 and clip.image_size == (48, 32) and clip.points.shape[1] == 8192
    assert clip.provenance.get("session_frames") is not None  # made by the scan's builder, not from GT
    tensors = load_clip_tensors(out[0], (48, 32), 9)
    assert tensors.video.shape == (9, 32, 48, 3)
    # the scanned hand points land on the ground-truth hand (the masks and depth are the pipeline's own)
    session = hoicap.load(synthetic_session("lift", frames=9, size="144x96", depth=True, seed=3))
    gt = session.gt
    hand = {v: int(k) for k, v in gt.label_names.items()}["right_hand"]
    lab = {v: int(k) for k, v in clip.label_names.items()}["right_hand"]
    uv = project_clip(clip)
    inside = []
    for t in range(9):
        m = cv2.dilate((gt.masks(gt.camera_names[0], t) == hand).astype(np.uint8), np.ones((3, 3), np.uint8))
        p = (uv[t][clip.labels[t] == lab] * [m.shape[1], m.shape[0]]).astype(int)
        p = p[(p[:, 0] >= 0) & (p[:, 0] < m.shape[1]) & (p[:, 1] >= 0) & (p[:, 1] < m.shape[0])]
        if len(p):
            inside.append(m[p[:, 1], p[:, 0]].mean())
    assert len(inside) >= 2 and np.mean(inside) > 0.9, inside
    stamp = out[0].stat().st_mtime_ns
    assert prepare_scans(train, ("lift",), [3], frames=9, size="144x96", clip_size=(48, 32),
                         cache_dir=synthetic_cache_dir) == out
    assert out[0].stat().st_mtime_ns == stamp  # a finished scan is not redone


def test_motion_variant_clips_share_the_reference_and_move_elsewhere(synthetic_cache_dir, tmp_path) -> None:
    from hoicap.generate.prepare import prepare_synthetic

    out = prepare_synthetic(tmp_path, ("slide",), [2], frames=9, size="48x32", cache_dir=synthetic_cache_dir,
                            motions=(0, 1))
    assert [p.name for p in out] == ["slide_00002.npz", "slide_00002_m1.npz"] and list_clips(tmp_path) == out
    a, b = (load_clip_tensors(p, (48, 32), 9) for p in out)
    pa, pb = (hoicap.io.read_rgb(p.with_suffix(".png")) for p in out)
    assert np.array_equal(pa, pb)  # one reference (the mp4s differ by their encoding only)
    first, last = (np.abs(a.video[i].astype(int) - b.video[i]).mean() for i in (0, -1))
    assert first < 0.5 * last
    assert np.allclose(a.uv[0], b.uv[0], atol=1e-4) and not np.allclose(a.uv[-1], b.uv[-1], atol=1e-2)  # two motions


def test_follow_clips_start_from_the_scenes_own_frame_0_and_carry_the_other_clips_hands(synthetic_cache_dir,
                                                                                     tmp_path) -> None:
    """prepare_follow: reference and frame 0 are A's own, frames 1.. and the condition are A's scene with B's hand
    motion (B's hand points' projections), A's objects still."""
    from hoicap import io as hio
    from hoicap.generate.prepare import follow_name, prepare_follow, prepare_synthetic

    kw = dict(frames=9, size="48x32", cache_dir=synthetic_cache_dir)
    a, b = prepare_synthetic(tmp_path / "own", ("slide",), [3], **kw)[0], \
        prepare_synthetic(tmp_path / "own", ("bimanual",), [5], **kw)[0]
    out = prepare_follow(tmp_path / "f", [(("slide", 3), ("bimanual", 5))], **kw)
    assert out == [tmp_path / "f" / f"{follow_name(('slide', 3), ('bimanual', 5))}.npz"]
    ta, tb, tf = (load_clip_tensors(p, (48, 32), 9) for p in (a, b, out[0]))
    assert np.array_equal(hio.read_rgb(out[0].with_suffix(".png")), hio.read_rgb(a.with_suffix(".png")))
    d0, d8 = (np.abs(tf.video[t].astype(int) - ta.video[t]).mean() for t in (0, 8))
    assert d0 < 3.0 and d8 > 2 * d0, (d0, d8)  # frame 0 is A's (two H.264 encodes apart), frame 8 is not
    right = 2
    for t in (4, 8):  # the follow clip's right hand is where B's is in the image (hand shapes differ a little)
        cf = tf.uv[t][tf.labels[t] == right].mean(0) * [48, 32]
        cb = tb.uv[t][tb.labels[t] == right].mean(0) * [48, 32]
        assert np.linalg.norm(cf - cb) < 1.5, (cf, cb)
    still = [tf.uv[t][tf.labels[t] >= 3].mean(0) for t in (0, 8)]  # the objects' points stay (resampled each frame)
    assert np.linalg.norm((still[1] - still[0]) * [48, 32]) < 0.3
    assert ConditionClip.read(out[0]).prompt.startswith("move the hands as in bimanual:5")
    mtime = out[0].stat().st_mtime_ns
    assert prepare_follow(tmp_path / "f", [(("slide", 3), ("bimanual", 5))], **kw) == out
    assert out[0].stat().st_mtime_ns == mtime  # done: skipped


def test_prepare_has_no_follow_training_options(tmp_path, capsys) -> None:
    """--follow-seeds and --follow-swaps (training on follow clips and swap pairs, tried and dropped) moved to
    research/generate/; prepare refuses them before writing anything."""
    from hoicap.generate.prepare import main

    for opt in ("--follow-seeds", "--follow-swaps"):
        with pytest.raises(SystemExit) as e:
            main([str(tmp_path / "out"), opt, "4"] if opt == "--follow-seeds" else [str(tmp_path / "out"), opt])
        assert e.value.code == 2 and opt in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
