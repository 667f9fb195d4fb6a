"""Training clips made by ``hoicap scan`` itself (generate.data.prepare_scans) and the GT box prompts."""

from __future__ import annotations

import cv2
import numpy as np

import hoicap
from hoicap.condition.gt_eval import gt_box_prompts
from hoicap.formats.condition import ConditionClip
from hoicap.generate.data import list_clips, load_clip_tensors, prepare_scans, project_clip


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
    from hoicap.generate.data import prepare_synthetic

    out = prepare_synthetic(tmp_path, ("slide",), [2], frames=9, size="48x32", cache_dir=synthetic_cache_dir,
                            motions=(0, 1))
    assert [p.name for p in out] == ["slide_00002.npz", "slide_00002_m1.npz"] and list_clips(tmp_path) == out
    a, b = (load_clip_tensors(p, (48, 32), 9) for p in out)
    pa, pb = (hoicap.io.read_rgb(p.with_suffix(".png")) for p in out)
    assert np.array_equal(pa, pb)  # one reference (the mp4s differ by their encoding only)
    first, last = (np.abs(a.video[i].astype(int) - b.video[i]).mean() for i in (0, -1))
    assert first < 0.5 * last
    assert np.allclose(a.uv[0], b.uv[0], atol=1e-4) and not np.allclose(a.uv[-1], b.uv[-1], atol=1e-2)  # two motions
