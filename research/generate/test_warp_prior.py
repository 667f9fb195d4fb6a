"""The warp prior's function checked against hand-built motions (moved here from tests/generate/ with it)."""

from __future__ import annotations

import torch
from warp_prior import warp_prior

H, W, T = 32, 48, 3


def square_points(x0: int, y0: int, size: int, label: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Points at the centres of the pixels of a size x size square at (x0, y0): uv [size^2, 2], labels."""
    ys, xs = torch.meshgrid(torch.arange(y0, y0 + size), torch.arange(x0, x0 + size), indexing="ij")
    uv = torch.stack([(xs.reshape(-1) + 0.5) / W, (ys.reshape(-1) + 0.5) / H], -1)
    return uv, torch.full((size * size,), label)


def clip_of(frames: list[list[tuple[int, int, int, int]]]) -> tuple[torch.Tensor, torch.Tensor]:
    """uv [1, T, P, 2] and labels [1, T, P] from per-frame lists of squares (x0, y0, size, label); frames padded
    with unused points (label 0)."""
    per = [[square_points(*sq) for sq in f] for f in frames]
    P = max(sum(len(u) for u, _ in f) for f in per)
    uv, lab = torch.zeros(1, len(frames), P, 2), torch.zeros(1, len(frames), P, dtype=torch.long)
    for t, f in enumerate(per):
        if f:
            u, lbl = torch.cat([u for u, _ in f]), torch.cat([v for _, v in f])
            uv[0, t, :len(u)], lab[0, t, :len(u)] = u, lbl
    return uv, lab


def test_a_translated_instance_carries_its_reference_pixels() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    # a hand square of 6 px at (10, 8), moved by (+7, +3) px in frame 1 and by (+20, -2) in frame 2
    uv, lab = clip_of([[(10, 8, 6, 2)], [(17, 11, 6, 2)], [(30, 6, 6, 2)]])
    delta, cover = warp_prior(ref, uv, lab, dilate=0)
    assert delta.shape == (1, T, 3, H, W) and cover.shape == (1, T, 1, H, W)
    assert delta[0, 0].abs().max() < 1e-5  # frame 0: the reference itself
    assert torch.equal(cover[0, 0, 0, 8:14, 10:16], torch.ones(6, 6)) and cover[0, 0].sum() == 36
    moved = ref[:, None] + delta
    for t, (dx, dy) in ((1, (7, 3)), (2, (20, -2))):
        assert cover[0, t].sum() == 36  # the footprint, moved
        assert torch.allclose(moved[0, t, :, 8 + dy:14 + dy, 10 + dx:16 + dx], ref[0, :, 8:14, 10:16], atol=1e-5)
        outside = cover[0, t, 0] == 0
        assert torch.equal(delta[0, t][:, outside], torch.zeros(3, int(outside.sum())))  # the rest stays


def test_the_dilation_grows_the_footprint() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    uv, lab = clip_of([[(10, 8, 4, 2)], [(14, 8, 4, 2)], [(14, 8, 4, 2)]])
    _, cover = warp_prior(ref, uv, lab, dilate=1)
    assert cover[0, 0].sum() == 36 and cover[0, 1].sum() == 36  # 4x4 grown by a pixel on every side
    assert cover[0, 1, 0, 7:13, 13:19].sum() == 36


def test_hands_are_pasted_over_objects_and_unseen_instances_are_not_moved() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    # an object (label 3) at (4, 4) and a hand (label 1) at (30, 20); in frame 1 both move onto (20, 10);
    # in frame 2 the hand is gone (no points), the object moves to (0, 20)
    uv, lab = clip_of([[(4, 4, 5, 3), (30, 20, 5, 1)], [(20, 10, 5, 3), (20, 10, 5, 1)], [(0, 20, 5, 3)]])
    delta, cover = warp_prior(ref, uv, lab, dilate=0)
    moved = ref[:, None] + delta
    assert torch.allclose(moved[0, 1, :, 10:15, 20:25], ref[0, :, 20:25, 30:35], atol=1e-5)  # the hand on top
    assert cover[0, 2].sum() == 25  # the object alone
    assert torch.allclose(moved[0, 2, :, 20:25, 0:5], ref[0, :, 4:9, 4:9], atol=1e-5)


def test_a_half_pixel_shift_is_bilinear() -> None:
    ref = torch.rand(1, 3, H, W) * 2 - 1
    uv, lab = clip_of([[(10, 8, 6, 2)], [(10, 8, 6, 2)], [(10, 8, 6, 2)]])
    uv[0, 1, :, 0] += 0.5 / W  # half a pixel right
    delta, cover = warp_prior(ref, uv, lab, dilate=0)
    moved = ref[:, None] + delta
    want = (ref[0, :, 8:14, 11:16] + ref[0, :, 8:14, 10:15]) / 2  # pixel x samples x - 0.5
    assert torch.allclose(moved[0, 1, :, 8:14, 11:16], want, atol=1e-5)


def test_follow_pairs_cross_presets_and_are_seeded() -> None:
    from follow_clips import follow_pairs

    pairs = follow_pairs(("lift", "pour", "slide"), 4, 10)
    assert len(pairs) == 12 and all(pa[0] != pb[0] and pb[1] < 10 for pa, pb in pairs)
    assert pairs == follow_pairs(("lift", "pour", "slide"), 4, 10)
