"""Streaming evaluation: frames decoded a window at a time give the values of the whole-video computation."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import add_noise, moving_pattern
from PIL import Image

from hoicap.evaluate.metrics.pixel import l1, psnr
from hoicap.evaluate.metrics.temporal import GmsdStream, SsimStream, gmsd_t_frames, ssim_and_st_ssim
from hoicap.evaluate.runner import Evaluator, evaluate_dirs

METRICS = ["l1", "psnr", "ssim", "st_ssim", "gmsd_t"]


def _mask(t: int, H: int = 48, W: int = 64) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    if t % 7 != 3:  # some frames have an empty GT mask: left out of the masked metrics and windows
        m[20:40, 8 + t:24 + t] = 2
    return m


def _clips(root, lengths=(37, 40)):
    out = {}
    for i, T in enumerate(lengths):
        gt = moving_pattern(T=T, H=48, W=64, seed=i)
        pred = add_noise(gt, 10, seed=i)
        masks = np.stack([_mask(t) for t in range(T)])
        for sub, video in (("gt", gt), ("pred", pred), ("masks", masks)):
            d = root / sub / f"c{i}"
            d.mkdir(parents=True)
            for t in range(T):
                Image.fromarray(video[t]).save(d / f"{t:06d}.png")
        out[f"c{i}"] = (pred, gt, masks > 0)
    return out


def _nanmean(x: torch.Tensor) -> float:
    x = x[torch.isfinite(x)]
    return float(x.mean()) if x.numel() else math.nan


def _reference(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None) -> dict[str, float]:
    """The whole-video computation (every frame in memory at once), as evaluate did it before streaming."""
    p = torch.from_numpy(pred).permute(0, 3, 1, 2).float()
    g = torch.from_numpy(gt).permute(0, 3, 1, 2).float()
    m = None
    if mask is not None:
        m = torch.from_numpy(mask).unsqueeze(1)
        p, g = p * m, g * m
    T = g.shape[0]
    valid = torch.ones(T, dtype=torch.bool) if m is None else m.flatten(1).any(1)
    per_frame, per_block = ssim_and_st_ssim(p, g)
    bvalid = torch.stack([valid[k:k + T - 2] for k in range(3)]).all(0)
    gm = gmsd_t_frames(p, g)[valid[1:] & valid[:-1]]
    return {"l1": _nanmean(l1(p, g, m)[valid]), "psnr": _nanmean(psnr(p, g, m)[valid]),
            "ssim": _nanmean(per_frame[valid]), "st_ssim": _nanmean(per_block[bvalid]),
            "gmsd_t": math.sqrt(float(gm.mean()))}


@pytest.mark.parametrize("window", [5, 16, 64])
def test_streaming_equals_the_whole_video_computation(tmp_path, window):
    clips = _clips(tmp_path)
    r = evaluate_dirs(str(tmp_path / "pred"), str(tmp_path / "gt"), str(tmp_path / "masks"), METRICS, "cpu",
                      window=window)
    for name, (pred, gt, mask) in clips.items():
        for region, m in (("full", None), ("masked", mask)):
            ref = _reference(pred, gt, m)
            got = r["per_clip"][name][region]
            for k in METRICS:
                assert got[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), (window, name, region, k)
        assert r["per_clip"][name]["masked_frames"] == int(mask.reshape(len(mask), -1).any(1).sum())
        curve = r["per_frame_psnr"]["masked"][name]
        assert len(curve) == len(gt) and math.isnan(curve[3]) and not math.isnan(curve[2])
    assert r["counts"]["frames"] == 77


def test_update_of_arrays_and_streams_agree(video):
    pred = add_noise(video, 20)
    a, b = Evaluator(METRICS, window=3), Evaluator(METRICS, window=64)
    a.update("x", pred, video)
    b.update_stream("x", [(pred[:1], video[:1], None), (pred[1:10], video[1:10], None), (pred[10:], video[10:], None)])
    ea, eb = a.per_clip["x"], b.per_clip["x"]
    assert ea["frames"] == eb["frames"] == len(video)
    for k in METRICS:  # equal up to the last bit of a float64 reduction
        assert ea["full"][k] == pytest.approx(eb["full"][k], rel=1e-12), k


def test_temporal_streams_carry_their_frames():
    rng = np.random.default_rng(0)
    p = torch.from_numpy(rng.uniform(0, 255, (9, 3, 20, 24)).astype(np.float32))
    g = torch.from_numpy(rng.uniform(0, 255, (9, 3, 20, 24)).astype(np.float32))
    s, gm = SsimStream(chunk=2), GmsdStream()
    parts = [(0, 1), (1, 2), (2, 6), (6, 9)]
    frames, blocks, gms = zip(*[(*s.update(p[a:b], g[a:b]), gm.update(p[a:b], g[a:b])) for a, b in parts],
                              strict=True)
    ref_frames, ref_blocks = ssim_and_st_ssim(p, g)
    assert torch.equal(torch.cat(frames), ref_frames) and torch.equal(torch.cat(blocks), ref_blocks)
    torch.testing.assert_close(torch.cat(gms), gmsd_t_frames(p, g), rtol=1e-12, atol=0)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "hoicap.cli.main", "evaluate", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_cli_frame_count_and_mask_count_mismatch_are_one_line(tmp_path):
    from hoicap.video import write_video

    gt = moving_pattern(T=20, H=48, W=64)
    write_video(tmp_path / "gt" / "a.mp4", gt, 20)
    write_video(tmp_path / "pred" / "a.mp4", add_noise(gt[:17], 5), 20)
    proc = _cli("--pred", tmp_path / "pred", "--gt", tmp_path / "gt", "-o", tmp_path / "r", "--metrics", "psnr")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1
    assert "clip 'a': 17 generated frames but 20 ground-truth frames" in lines[0]
    write_video(tmp_path / "pred" / "a.mp4", add_noise(gt, 5), 20)
    (tmp_path / "masks" / "a").mkdir(parents=True)
    for t in range(18):
        Image.fromarray(_mask(t)).save(tmp_path / "masks" / "a" / f"{t:06d}.png")
    proc = _cli("--pred", tmp_path / "pred", "--gt", tmp_path / "gt", "--masks", tmp_path / "masks",
                "-o", tmp_path / "r", "--metrics", "psnr,ssim")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1
    assert "are (18, 48, 64) (T, H, W) but ground-truth frames are (20, 48, 64)" in lines[0]
    assert not (tmp_path / "r").exists()
    for t in range(18, 20):
        Image.fromarray(_mask(t)).save(tmp_path / "masks" / "a" / f"{t:06d}.png")
    proc = _cli("--pred", tmp_path / "pred", "--gt", tmp_path / "gt", "--masks", tmp_path / "masks",
                "-o", tmp_path / "r", "--metrics", "psnr,ssim")
    assert proc.returncode == 0, proc.stderr
    assert "Masked Region" in proc.stdout



_MMAPPED = """
import ctypes, sys
import numpy as np
from hoicap.evaluate.runner import release_freed_memory
class Info(ctypes.Structure):  # glibc's struct mallinfo2
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
if sys.argv[1] == "release":
    assert release_freed_memory()
big = np.ones(16 << 20, np.uint8); del big  # glibc's adaptive threshold rises past window-sized buffers
before = libc.mallinfo2().hblks
window = np.ones(2 << 20, np.uint8)  # a window-sized buffer: mmapped (given back when freed) or in the heap
print(libc.mallinfo2().hblks - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt and mallinfo2")
def test_freed_windows_go_back_to_the_system():
    """With :func:`release_freed_memory` a window-sized buffer gets its own mapping, returned to the system when
    freed; without it glibc's adaptive threshold puts it in the heap, where freed windows stayed resident,
    fragmented (the growth seen over a 1,500-frame clip)."""
    def mmapped(mode: str) -> int:
        r = subprocess.run([sys.executable, "-c", _MMAPPED, mode], capture_output=True, text=True, check=True)
        return int(r.stdout.split()[-1])

    assert mmapped("default") == 0  # the heap: the test can fail
    assert mmapped("release") == 1
