import numpy as np
import pytest
from conftest import moving_pattern
from PIL import Image

from hoicap.errors import InputError, NotFoundError
from hoicap.evaluate.pairing import discover_clips, find_masks, pair_clips
from hoicap.evaluate.runner import evaluate_dirs
from hoicap.video import write_video


def _frames_dir(path, video):
    path.mkdir(parents=True)
    for t, f in enumerate(video):
        Image.fromarray(f).save(path / f"{t:06d}.png")


def test_pairs_videos_and_frame_folders_by_name(tmp_path):
    v = moving_pattern(T=4, H=32, W=32)
    write_video(tmp_path / "pred" / "a.mp4", v, 20)
    _frames_dir(tmp_path / "pred" / "b", v)
    _frames_dir(tmp_path / "gt" / "a", v)
    write_video(tmp_path / "gt" / "b.mp4", v, 20)
    (tmp_path / "gt" / "notes.txt").write_text("ignored")
    pairs = pair_clips(tmp_path / "pred", tmp_path / "gt")
    assert [n for n, _, _ in pairs] == ["a", "b"]
    np.testing.assert_array_equal(pairs[0][2].read(), v)  # PNG frames are lossless
    assert pairs[0][1].read().shape == v.shape


def test_unpaired_names_are_listed(tmp_path):
    v = moving_pattern(T=4, H=32, W=32)
    for n in ("a", "b", "c"):
        _frames_dir(tmp_path / "pred" / n, v)
    for n in ("a", "d"):
        _frames_dir(tmp_path / "gt" / n, v)
    with pytest.raises(InputError, match=r"only in --pred: b, c; only in --gt: d"):
        pair_clips(tmp_path / "pred", tmp_path / "gt")


def test_duplicate_and_empty_and_missing(tmp_path):
    v = moving_pattern(T=4, H=32, W=32)
    _frames_dir(tmp_path / "x" / "a", v)
    write_video(tmp_path / "x" / "a.mp4", v, 20)
    with pytest.raises(InputError, match="exists twice"):
        discover_clips(tmp_path / "x")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no clips"):
        discover_clips(tmp_path / "empty")
    with pytest.raises(NotFoundError):
        discover_clips(tmp_path / "nope")


def test_frame_count_and_size_mismatch(tmp_path):
    v = moving_pattern(T=6, H=32, W=32)
    _frames_dir(tmp_path / "gt" / "a", v)
    _frames_dir(tmp_path / "pred" / "a", v[:5])
    with pytest.raises(InputError, match="5 generated frames but 6 ground-truth frames"):
        evaluate_dirs(tmp_path / "pred", tmp_path / "gt", metrics="psnr", device="cpu")
    big = v.repeat(2, axis=1).repeat(2, axis=2)  # the same clip at twice the size
    _frames_dir(tmp_path / "pred2" / "a", big)
    with pytest.raises(InputError, match="--resize pred-to-gt"):
        evaluate_dirs(tmp_path / "pred2", tmp_path / "gt", metrics="psnr", device="cpu")
    r = evaluate_dirs(tmp_path / "pred2", tmp_path / "gt", metrics="psnr", device="cpu", resize="pred-to-gt")
    assert r["counts"]["resized_clips"] == 1 and r["aggregate"]["full"]["psnr"] > 30
    with pytest.raises(InputError, match="--resize must be one of"):
        evaluate_dirs(tmp_path / "pred2", tmp_path / "gt", metrics="psnr", resize="stretch")


def test_masks_lookup_and_errors(tmp_path):
    v = moving_pattern(T=3, H=32, W=32)
    _frames_dir(tmp_path / "gt" / "a", v)
    _frames_dir(tmp_path / "pred" / "a", v)
    with pytest.raises(InputError, match="no masks for clip 'a'"):
        find_masks(tmp_path / "masks", "a")
    # the scan-stage layout: masks/<clip>/masks/000000.png
    (tmp_path / "masks" / "a" / "masks").mkdir(parents=True)
    for t in range(2):  # one mask too few
        Image.fromarray(np.full((32, 32), 3, np.uint8)).save(tmp_path / "masks" / "a" / "masks" / f"{t:06d}.png")
    assert find_masks(tmp_path / "masks", "a").path.name == "masks"
    with pytest.raises(InputError, match="one mask per frame"):
        evaluate_dirs(tmp_path / "pred", tmp_path / "gt", tmp_path / "masks", metrics="psnr", device="cpu")
    Image.fromarray(np.zeros((32, 32), np.uint8)).save(tmp_path / "masks" / "a" / "masks" / "000002.png")
    m = find_masks(tmp_path / "masks", "a").read()
    assert m.dtype == bool and m[:2].all() and not m[2].any()
