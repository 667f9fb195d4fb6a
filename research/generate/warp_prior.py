"""The warp prior (tried and not shipped, 2026-12-14; research/generate/README.md has its results).

The reference moved along the condition, as an extra ControlNet input: every instance's frame-0 pixels shifted
frame by frame by the 2D motion of its points' projected centroid. In hoicap up to commit a149b03 it was
``hoicap.generate.model.warp_prior``, fed to the ControlNet through its own zero-initialised linear
(``ModelConfig.warp_prior``, ``hoicap train generator --init W --warp-prior``); this file keeps the function
itself (torch only), with its tests beside it (``pytest research/generate``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def warp_prior(ref: torch.Tensor, uv: torch.Tensor, labels: torch.Tensor, dilate: int = 1
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference moved along the condition: every instance's frame-0 pixels shifted, frame by frame, by the
    2D motion of its points' projected centroid.

    ``ref`` [B, 3, H, W] in [-1, 1]; ``uv`` [B, T, P, 2] projections as fractions of the image; ``labels``
    [B, T, P] (0 = unused). An instance's frame-0 footprint is the pixels its frame-0 points fall in, dilated by
    ``dilate`` pixels; in frame t it is moved (bilinearly) by the centroid's shift from frame 0 to t, in pixels.
    Objects (labels >= 3) are pasted first, the hands over them. Returns ``delta`` [B, T, 3, H, W], the moved
    reference minus the reference where a footprint lands (0 elsewhere), and ``cover`` [B, T, 1, H, W] in
    {0, 1}. Frame 0 gives ``delta = 0`` and the frame-0 footprints. Translation only: a hand that turns or
    closes is moved, not reshaped; points carry no correspondence between frames, so the centroid is the
    motion that can be read off them.
    """
    B, _, H, W = ref.shape
    T = uv.shape[1]
    ok = (labels > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < 1) & (uv[..., 1] >= 0) & (uv[..., 1] < 1)
    px = uv * uv.new_tensor([W, H])  # pixels
    cell = px[:, 0, :, 1].long().clamp(0, H - 1) * W + px[:, 0, :, 0].long().clamp(0, W - 1)  # frame 0 [B, P]
    moved = ref[:, None].expand(B, T, 3, H, W).clone()
    cover = ref.new_zeros(B, T, 1, H, W)
    ys, xs = torch.meshgrid(torch.arange(H, device=ref.device, dtype=ref.dtype),
                            torch.arange(W, device=ref.device, dtype=ref.dtype), indexing="ij")
    present = sorted(int(v) for v in torch.unique(labels[ok]).tolist())
    for lab in [v for v in present if v >= 3] + [v for v in present if v < 3]:
        sel = ok & (labels == lab)
        n = sel.sum(-1).to(ref.dtype)  # [B, T]
        centre = (px * sel[..., None]).sum(-2) / n.clamp(min=1)[..., None]  # [B, T, 2]
        fp = ref.new_zeros(B, H * W)
        fp.scatter_add_(1, torch.where(sel[:, 0], cell, 0), sel[:, 0].to(ref.dtype))
        fp = (fp.reshape(B, 1, H, W) > 0).to(ref.dtype)
        if dilate:
            fp = F.max_pool2d(fp, 2 * dilate + 1, stride=1, padding=dilate)
        shift = centre - centre[:, :1]  # [B, T, 2] pixels
        live = (n > 0) & (n[:, :1] > 0)  # the instance is seen in frame 0 and in frame t
        gx = (xs[None, None] - shift[..., 0, None, None] + 0.5) / W * 2 - 1
        gy = (ys[None, None] - shift[..., 1, None, None] + 0.5) / H * 2 - 1
        src = torch.cat([ref * fp, fp], dim=1)[:, None].expand(B, T, 4, H, W).reshape(B * T, 4, H, W)
        out = F.grid_sample(src, torch.stack([gx, gy], -1).reshape(B * T, H, W, 2), mode="bilinear",
                            padding_mode="zeros", align_corners=False).reshape(B, T, 4, H, W)
        m = out[:, :, 3:]
        hit = (m > 0.5) & live[..., None, None, None]
        moved = torch.where(hit, out[:, :, :3] / m.clamp(min=1e-6), moved)
        cover = torch.maximum(cover, hit.to(ref.dtype))
    return (moved - ref[:, None]) * cover, cover
