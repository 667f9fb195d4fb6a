"""Plane-sweep stereo in torch (warps and separable box filters): ``rig-mvs`` (synchronised calibrated views per
timestep) and ``video-mvs`` (temporal neighbours of one camera posed by SfM).

Coarse to fine per reference image: a sweep over fronto-parallel planes uniform in inverse depth at 1/4
resolution, then per-pixel sweeps around the winner at 1/2 and full resolution. The matching cost is
1 - NCC (zero-mean normalised cross-correlation over a ``window`` x ``window`` patch of the grey images),
in [0, 2]; the cost of a depth hypothesis is the mean over the best half of the source views
(occlusion-robust; video-mvs uses all views, so parts that moved between frames match no view). Confidence in [0, 1]:
``exp(-c_best / cost_scale) * clip(1 - c_best / c_second, 0, 1) ** 0.5`` with ``c_second`` the best cost
farther than 2 planes from the winner (a flat or repetitive cost curve gives low confidence); 0 where the
coarse winner is the first or last plane (the surface lies outside the swept range).

With ``refine='patchmatch'`` (the default) the sweep's depth seeds a PatchMatch refinement with slanted
windows (per-pixel depth and normal, Bleyer et al. 2011 / Gipuma-style propagation from neighbours at 1, 3
and 7 pixels plus random perturbation, run on whole images at once). Fronto-parallel windows fail across the
wide baselines of a workstation rig (adjacent cameras 43-130 degrees apart): a slanted table or a curved mug
looks sheared between the views, and 1 - NCC of the right depth stays high. With the window following the
surface plane, the cost of the right depth drops to ~0.05 (measured on the synthetic rig), and the confidence
is ``exp(-ln 2 * c / pm_cost_half)`` (0.5 at ``c = pm_cost_half``) of that slanted-window cost.

``method='fast'`` (what ``'auto'`` picks for rig-mvs) computes the same quantities for less: the sweep stops at
1/2 resolution, and PatchMatch runs its rounds on the 1/2-resolution images first, then a couple of rounds at
full resolution from those planes (:func:`patchmatch_coarse_to_fine`); the confidence is the same function of
the full-resolution slanted-window cost. On a CPU the box filters are OpenCV's running sums, and every warp is
the plane-induced homography of the reference pixel's ray (``A + b / z``), with no 3D points formed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.reconstruct.config import SweepConfig


def _device(name: str) -> Any:
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device here; use --device cpu or auto")
    return torch.device("cuda" if name in ("auto", "cuda") and torch.cuda.is_available() else "cpu")


def _gray(rgb: np.ndarray, device: Any) -> Any:
    import torch

    g = torch.from_numpy(rgb.astype(np.float32) / 255.0).to(device)
    return (0.299 * g[..., 0] + 0.587 * g[..., 1] + 0.114 * g[..., 2])[None, None]  # [1, 1, H, W]


class _View:
    """A source view prepared for warping: grey image [1, 1, H, W] and, for the reference pixels' rays, the
    projective map ``p = A + b / z`` of the point at reference depth z into grid_sample's [-1, 1] units
    (``p[:2] / p[2]``; A [H_ref, W_ref, 3] = G R ray, b [3] = G t, G = the source's pixel-to-grid map @ K)."""

    def __init__(self, gray: Any, K: np.ndarray, src_from_ref: np.ndarray, rays: Any) -> None:
        import torch

        self.gray = gray
        Hs, Ws = gray.shape[-2:]
        G = np.array([[2.0 / (Ws - 1), 0, -1], [0, 2.0 / (Hs - 1), -1], [0, 0, 1]]) @ np.asarray(K, np.float64)
        GR = torch.as_tensor(G @ src_from_ref[:3, :3], dtype=torch.float32, device=gray.device)
        self.A = rays @ GR.T
        self.b = torch.as_tensor(G @ src_from_ref[:3, 3], dtype=torch.float32, device=gray.device)


def _warp(view: _View, inv_depth: Any, box: tuple[slice, slice] = (slice(None), slice(None))) -> Any:
    """Source grey image seen from the reference at per-pixel inverse depths ``inv_depth`` [D, h, w] (1/m) of the
    reference pixels ``box`` -> [D, 1, h, w] (NaN where the point falls outside the source image or behind it).
    A plane-induced homography per pixel: no 3D points are formed."""
    import torch

    D = inv_depth.shape[0]
    p = torch.addcmul(view.A[box][None], inv_depth[..., None], view.b)  # [D, h, w, 3]
    z = p[..., 2:3]
    grid = p[..., :2] / z.clamp(min=1e-9)
    out = torch.nn.functional.grid_sample(view.gray.expand(D, -1, -1, -1), grid, mode="bilinear",
                                          padding_mode="zeros", align_corners=True)
    bad = (z[..., 0] <= 0) | (grid.abs() > 1).any(-1)
    return out.masked_fill(bad[:, None], float("nan"))


def _blur(x: Any, k: tuple[int, int]) -> Any:
    """Mean over ``k`` windows of x [B, C, H, W], borders reflected (as kornia's ``box_blur``): OpenCV's running
    box filter per image on a CPU (~15x faster than pooling), two separable 1-D averages on a GPU."""
    import torch.nn.functional as F

    if x.device.type == "cpu":
        import cv2
        import torch

        a = x.detach().contiguous().reshape(-1, *x.shape[-2:]).numpy()
        out = np.empty_like(a)
        for i in range(len(a)):
            cv2.boxFilter(a[i], -1, (k[1], k[0]), dst=out[i], borderType=cv2.BORDER_REFLECT_101)
        return torch.from_numpy(out).reshape(x.shape)
    ph, pw = k[0] // 2, k[1] // 2
    x = F.pad(x, (pw, pw, ph, ph), mode="reflect")
    return F.avg_pool2d(F.avg_pool2d(x, (1, k[1]), stride=1), (k[0], 1), stride=1)


def _ref_stats(ref: Any, window: int) -> tuple[Any, Any]:
    """Local mean and variance of the reference grey image [1, 1, H, W] over ``window`` patches."""
    k = (window, window)
    mr = _blur(ref, k)
    return mr, _blur(ref * ref, k) - mr * mr


def _ncc_cost(ref: Any, warped: Any, window: int, stats: tuple[Any, Any] | None = None) -> Any:
    """1 - NCC over ``window`` patches: ref [1, 1, H, W], warped [D, 1, H, W] -> cost [D, H, W] (NaN = no view).

    ``stats``: the reference's (mean, variance) from :func:`_ref_stats`, computed once per image.
    """
    import torch

    valid = torch.isfinite(warped)
    w = torch.nan_to_num(warped, nan=0.0)
    k = (window, window)
    mr, vr = stats if stats is not None else _ref_stats(ref, window)
    m = _blur(valid.float(), k)
    mw = _blur(w, k)
    vw = _blur(w * w, k) - mw * mw
    cov = _blur(ref * w, k) - mr * mw
    ncc = cov / torch.sqrt((vr * vw).clamp(min=1e-10))
    cost = (1.0 - ncc.clamp(-1, 1))[:, 0]
    # textureless patches (no variance) and patches leaving the source image carry no information
    bad = (m[:, 0] < 0.99) | (vr[:, 0] < 1e-5) | (vw[:, 0] < 1e-5)
    return cost.masked_fill(bad, float("nan"))


def _aggregate(costs: list[Any], best_of: int) -> Any:
    """Mean of the ``best_of`` lowest costs over views per hypothesis and pixel; NaN views ignored."""
    import torch

    c = torch.stack(costs)  # [V, D, H, W]
    c = torch.nan_to_num(c, nan=2.5)
    k = max(1, min(best_of, c.shape[0]))
    best = torch.topk(c, k, dim=0, largest=False).values.mean(0)
    return best


def _rays(K: np.ndarray, H: int, W: int, dev: Any) -> Any:
    import torch

    Kt = torch.as_tensor(K, dtype=torch.float32, device=dev)
    v, u = torch.meshgrid(torch.arange(H, device=dev, dtype=torch.float32),
                          torch.arange(W, device=dev, dtype=torch.float32), indexing="ij")
    return torch.stack([(u - Kt[0, 2]) / Kt[0, 0], (v - Kt[1, 2]) / Kt[1, 1], torch.ones_like(u)], -1)


def _scaled(K: np.ndarray, s: float) -> np.ndarray:
    """Intrinsics of an image resized by ``s`` (pixel centres at integers)."""
    Ks = np.asarray(K, dtype=np.float64).copy()
    Ks[:2, :2] *= s
    Ks[:2, 2] = (Ks[:2, 2] + 0.5) * s - 0.5
    return Ks


def _resize(rgb: np.ndarray, s: float) -> np.ndarray:
    import cv2

    if s == 1:
        return rgb
    return cv2.resize(rgb, (round(rgb.shape[1] * s), round(rgb.shape[0] * s)), interpolation=cv2.INTER_AREA)


def _bbox(region: np.ndarray | None, margin: int) -> tuple[slice, slice]:
    """The bounding box of ``region`` (bool [H, W]; None = all) widened by ``margin`` pixels."""
    if region is None:
        return slice(None), slice(None)
    ys, xs = np.nonzero(region)
    if len(ys) == 0:
        return slice(0, 0), slice(0, 0)
    H, W = region.shape
    return (slice(max(0, ys.min() - margin), min(H, ys.max() + margin + 1)),
            slice(max(0, xs.min() - margin), min(W, xs.max() + margin + 1)))


def sweep_depth(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                cfg: SweepConfig, depth_range: tuple[float, float] | None = None, best_of: int | None = None,
                region: np.ndarray | None = None, full_res: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m, NaN = none) and confidence [0, 1] of the reference image [H, W, 3] (intrinsics K [3, 3]) from
    source views ``(rgb, K_src, src_from_ref [4, 4])``.

    Coarse to fine: a sweep of ``cfg.planes`` fronto-parallel planes at 1/4 resolution, then per-pixel
    hypotheses (+-2 steps of the level above, 11 of them, at 1/2 resolution; +-1.5 steps, 7 of them, at full
    resolution), then a parabola fit. With ``region`` (bool [H, W]) the full-resolution level runs only on the
    region's bounding box; the other pixels keep the 1/2-resolution result (upsampled). ``full_res=False``: no
    full-resolution level (PatchMatch refines the region after it): every pixel gets the 1/2-resolution result.
    """
    import torch
    import torch.nn.functional as F

    if not sources:
        raise InputError("plane sweep needs at least one source view besides the reference")
    dev = _device(cfg.device)
    best_of = best_of or max(1, (len(sources) + 1) // 2)
    lo, hi = depth_range or (cfg.min_depth, cfg.max_depth)
    H, W = ref_rgb.shape[:2]
    box = _bbox(region, cfg.window + 2)
    with torch.no_grad():
        inv = prev_second = c_best = None
        step = (1.0 / lo - 1.0 / hi) / (cfg.planes - 1)
        for level, s in enumerate((0.25, 0.5, 1.0) if full_res else (0.25, 0.5)):
            ref = _gray(_resize(ref_rgb, s), dev)
            h, w = ref.shape[-2:]
            rays = _rays(_scaled(K, s), h, w, dev)
            views = [_View(_gray(_resize(rgb, s), dev), _scaled(Ks, s), T, rays) for rgb, Ks, T in sources]
            win = cfg.window if s == 1 else max(3, cfg.window - 2)
            sub_box = (slice(None), slice(None))
            if level == 0:
                hyp = torch.linspace(1.0 / lo, 1.0 / hi, cfg.planes, device=dev)[:, None, None].expand(-1, h, w)
            else:
                inv = F.interpolate(inv[None, None], size=(h, w), mode="bilinear", align_corners=False)[0, 0]
                offs = (torch.linspace(-2.0, 2.0, 11, device=dev) if level == 1 else
                        torch.linspace(-1.5, 1.5, 7, device=dev)) * step
                step = float(offs[1] - offs[0])
                if level == 2:  # full resolution: only the region's box; the rest keeps level 1 (upsampled)
                    inv_full = inv
                    c_full = F.interpolate(c_best[None, None], size=(h, w), mode="bilinear",
                                           align_corners=False)[0, 0]
                    ref, inv, sub_box = ref[..., box[0], box[1]], inv[box], box
                    if inv.numel() == 0:  # an empty region
                        inv, c_best = inv_full[box], c_full[box]
                        break
                hyp = (inv[None] + offs[:, None, None]).clamp(min=0.5 / hi)
            costs = []
            stats = _ref_stats(ref, win)
            for chunk in torch.split(hyp, 16):
                costs.append(_aggregate([_ncc_cost(ref, _warp(vw, chunk, sub_box), win, stats) for vw in views],
                                        best_of))
            cost = torch.cat(costs)
            c_best, i_best = cost.min(0)
            if level == 0:
                idx = torch.arange(cost.shape[0], device=dev)[:, None, None]
                far = (idx - i_best[None]).abs() > 2
                prev_second = torch.where(far, cost, torch.full_like(cost, 9.0)).min(0).values
                # a winner on the first or last plane: the surface is probably outside the swept range
                edge = ((i_best <= 0) | (i_best >= cost.shape[0] - 1)).float()
            jc = i_best.clamp(1, cost.shape[0] - 2)
            c0, c1, c2 = (cost.gather(0, (jc + o)[None])[0] for o in (-1, 0, 1))
            denom = c0 - 2 * c1 + c2
            sub = torch.where(denom > 1e-6, 0.5 * (c0 - c2) / denom, torch.zeros_like(denom)).clamp(-1, 1)
            inv = hyp.gather(0, jc[None])[0] + sub * (hyp[1] - hyp[0] if level == 0 else step)
        if full_res:
            inv_full[box], c_full[box] = inv, c_best
            inv, c_best = inv_full, c_full
        else:  # the 1/2-resolution result at every pixel
            inv, c_best = (F.interpolate(x[None, None], size=(H, W), mode="bilinear", align_corners=False)[0, 0]
                           for x in (inv, c_best))
        second = F.interpolate(prev_second[None, None], size=(H, W), mode="bilinear", align_corners=False)[0, 0]
        ratio = (c_best / second.clamp(min=1e-6)).clamp(0, 1)
        conf = torch.exp(-c_best / cfg.cost_scale) * (1 - ratio).clamp(0, 1).sqrt()
        no_view = c_best >= 2.4  # no source view saw the pixel with texture
        out_of_range = F.interpolate(edge[None, None], size=(H, W), mode="nearest")[0, 0] > 0.5
        conf = conf.masked_fill(no_view | out_of_range, 0.0)
        depth = (1.0 / inv.clamp(min=1e-6)).masked_fill(no_view, float("nan"))
        return depth.cpu().numpy().astype(np.float32), conf.cpu().numpy().astype(np.float32)


def _neighbours(ys: Any, xs: Any, H: int, W: int, pos: Any, dy: int, dx: int) -> Any:
    """Per pixel of a subset (rows ``ys``, columns ``xs`` [N]): the subset index of the pixel ``(dy, dx)`` away
    (clamped at the image edges), or its own index when that pixel is not in
    the subset. ``pos`` [H * W]: subset index of every pixel, -1 outside."""
    import torch

    q = pos[(ys + dy).clamp(0, H - 1) * W + (xs + dx).clamp(0, W - 1)]
    return torch.where(q >= 0, q, torch.arange(len(ys), device=ys.device))


class _Pixels:
    """The pixels PatchMatch refines: flat indices ``flat`` [P] of an H x W image, their rows and columns, and
    every pixel's index in the subset (``pos`` [H * W], -1 outside)."""

    def __init__(self, flat: np.ndarray, H: int, W: int, dev: Any) -> None:
        import torch

        self.H, self.W, self.P = H, W, len(flat)
        idx = torch.as_tensor(flat, dtype=torch.int64, device=dev)
        self.ys, self.xs = idx // W, idx % W
        self.pos = torch.full((H * W,), -1, dtype=torch.int64, device=dev)
        self.pos[idx] = torch.arange(self.P, device=dev)

    def at(self, img: Any, dy: int = 0, dx: int = 0) -> Any:
        """``img`` [..., H, W] at the subset's pixels moved by (dy, dx) (clamped at the edges): [..., P]."""
        H, W = self.H, self.W
        q = (self.ys + dy).clamp(0, H - 1) * W + (self.xs + dx).clamp(0, W - 1)
        return img.reshape(*img.shape[:-2], H * W)[..., q]


class _PmWindow:
    """The reference windows: (2 * ``cfg.pm_half`` + 1)^2 px sampled every 2nd pixel around each pixel, their
    bilateral weights and normalised grey levels, and each window pixel's ray offset from the centre ray."""

    def __init__(self, ref_rgb: np.ndarray, K: np.ndarray, cfg: SweepConfig, px: _Pixels, dev: Any) -> None:
        import torch

        ref = _gray(ref_rgb, dev)[0, 0]
        half, stride = cfg.pm_half, 2
        offs = [(oy, ox) for oy in range(-half, half + 1, stride) for ox in range(-half, half + 1, stride)]
        S = len(offs)
        refp = torch.stack([px.at(ref, oy, ox) for oy, ox in offs])  # [S, P]
        # bilateral weights (colour similarity to the centre pixel): a window straddling a hand's edge matches
        # the hand, not the table texture behind it
        colf = torch.from_numpy(ref_rgb.astype(np.float32) / 255.0).to(dev).permute(2, 0, 1)
        col = px.at(colf)
        wts = torch.stack([torch.exp(-(px.at(colf, oy, ox) - col).abs().sum(0) / cfg.pm_color_sigma)
                           for oy, ox in offs]) if cfg.pm_color_sigma > 0 else torch.ones_like(refp)
        self.wts = wts / wts.sum(0, keepdim=True)
        refp = refp - (self.wts * refp).sum(0)
        rn = (self.wts * refp * refp).sum(0).sqrt()
        refp = refp / rn.clamp(min=1e-6)
        self.textured = rn > 0.004
        # the window pixels' rays are the centre ray plus a constant offset (ox / fx, oy / fy, 0)
        self.ax = torch.tensor([ox / K[0, 0] for _, ox in offs], dtype=torch.float32, device=dev)[:, None]
        self.ay = torch.tensor([oy / K[1, 1] for oy, _ in offs], dtype=torch.float32, device=dev)[:, None]
        self.wr = self.wts * refp
        n_side = len(range(-half, half + 1, stride))
        self.corners = [0, n_side - 1, S - n_side, S - 1]  # the window's corners: a plane maps it to a convex shape


def _pm_view(rgb: np.ndarray, Ks: np.ndarray, T: np.ndarray, rays: Any, win: _PmWindow, dev: Any) -> tuple:
    """A source view (RGB, intrinsics, ``T`` src_from_ref) as PatchMatch samples it: its grey image and the
    coefficients that map a window point at depth z to (z A_uv + b_uv) / (z A_z + b_z) in grid_sample's [-1, 1]
    units (A_uv [2, S, P], b_uv [2, 1, 1], A_z [S, P], b_z); also R @ rays [3, P] and (fx, fy)."""
    import torch

    gray = _gray(rgb, dev)
    Hs, Ws = gray.shape[-2:]
    R = torch.as_tensor(T[:3, :3], dtype=torch.float32, device=dev)
    Rr = R @ rays  # [3, P]
    su, sv = 2.0 / (Ws - 1), 2.0 / (Hs - 1)
    rows = [Rr[i][None] + float(R[i, 0]) * win.ax + float(R[i, 1]) * win.ay for i in range(3)]  # R @ window ray
    t = [float(v) for v in T[:3, 3]]
    fx, fy, cx, cy = (float(v) for v in (Ks[0, 0], Ks[1, 1], Ks[0, 2], Ks[1, 2]))
    Auv = torch.stack([rows[0] * (fx * su) + rows[2] * (cx * su - 1), rows[1] * (fy * sv) + rows[2] * (cy * sv - 1)])
    buv = torch.tensor([t[0] * fx * su + t[2] * (cx * su - 1), t[1] * fy * sv + t[2] * (cy * sv - 1)],
                       dtype=torch.float32, device=dev)[:, None, None]
    return gray, Auv, rows[2], buv, t[2], Rr, (fx, fy)


def _pm_cost(win: _PmWindow, views: list[tuple], rays: Any, best_of: int, D: Any, N: Any) -> Any:
    """The cost [P] of the planes (depth ``D`` [P] along the rays [3, P], normal ``N`` [3, P]): 1 - NCC of the
    window warped into each view by the plane's homography, 2.5 where it leaves the view or either side is
    untextured; the mean of the ``best_of`` lowest over the views."""
    import torch
    import torch.nn.functional as F

    nr = (N * rays).sum(0)
    # n . (window ray) [S, P]; in place: torch's outer-product broadcast ([1, P] x [S, 1]) is ~6x slower on a CPU
    nrq = torch.addcmul(nr[None], N[0][None], win.ax).addcmul_(N[1][None], win.ay).clamp_(max=-1e-4)
    z = nrq.reciprocal_().mul_((D * nr)[None])  # depth of the plane on each window ray, [S, P]
    cs = []
    corners, wts = win.corners, win.wts
    for gray, Auv, Az, buv, bz, _, _ in views:
        zs = torch.mul(z, Az).add_(bz)
        behind = (zs[corners] <= 0).any(0)
        izs = zs.clamp_(min=1e-6).reciprocal_()
        # planar [2, S, P] (contiguous elementwise work: twice as fast as [S, P, 2]), viewed as grid_sample's
        grid = torch.addcmul(buv, z[None], Auv).mul_(izs[None]).permute(1, 2, 0)  # [S, P, 2]
        bad = (grid[corners].abs() > 1).any(-1).any(0) | behind
        smp = F.grid_sample(gray, grid[None], mode="bilinear", padding_mode="zeros", align_corners=True)[0, 0]
        ws = wts * smp
        m = ws.sum(0)
        sn = (ws.mul_(smp).sum(0) - m * m).clamp_(min=0).sqrt_()
        c = 1 - (smp.mul_(win.wr).sum(0) / sn.clamp(min=1e-6)).clamp_(-1, 1)  # refp has zero weighted mean
        cs.append(c.masked_fill_(bad | (sn < 0.004) | ~win.textured, 2.5))
    if len(cs) == 1:
        return cs[0]
    c = torch.stack(cs)
    if best_of <= 1:
        return c.min(0).values
    return torch.topk(c, min(best_of, c.shape[0]), dim=0, largest=False).values.mean(0)


def _pm_search(cost: Callable[[Any, Any], Any], px: _Pixels, rays: Any, d0: Any, lo: float, hi: float,
               cfg: SweepConfig, gen: Any, dev: Any, n0: Any = None, rounds: int | None = None,
               distances: tuple[int, ...] | None = None) -> tuple[Any, Any, Any]:
    """PatchMatch from the depths ``d0`` [P] (NaN / <= 0: random in inverse depth within [lo, hi]) facing the
    camera: ``cfg.pm_iterations`` rounds of propagation from the neighbours at ``cfg.pm_distances`` px in 4
    directions and random perturbation (depth +-10 %, normal, halving each round; drawn from ``gen``). Depth
    [P], normals [3, P], cost [P].

    ``n0`` [3, P]: start from these planes (a coarser level's; no random restart), ``rounds`` rounds at
    ``distances`` with the perturbation at the scale the last of ``cfg.pm_iterations`` rounds ended on.
    """
    import torch

    P = px.P

    def rand(*shape: int) -> Any:
        return torch.rand(shape, generator=gen).to(dev)

    def randn(*shape: int) -> Any:
        return torch.randn(shape, generator=gen).to(dev)

    def face(N: Any) -> Any:  # unit normals pointing at the camera
        N = N / N.norm(dim=0, keepdim=True).clamp(min=1e-9)
        return N * torch.where((N * rays).sum(0) > 0, -1.0, 1.0)

    rnd = 1.0 / (1.0 / hi + rand(P) * (1.0 / lo - 1.0 / hi))
    D = torch.where(torch.isfinite(d0) & (d0 > 0), d0, rnd)
    N = face(-rays) if n0 is None else face(torch.where(torch.isfinite(n0).all(0), n0, -rays))
    C = cost(D, N)

    def consider(D2: Any, N2: Any) -> None:
        nonlocal D, N, C
        C2 = cost(D2, N2)
        b = C2 < C
        D, N, C = torch.where(b, D2, D), torch.where(b[None], N2, N), torch.where(b, C2, C)

    if n0 is None:
        consider(rnd, face(-rays + 0.5 * randn(3, P)))
    steps = [(dy, dx) for dist in distances or cfg.pm_distances
             for dy, dx in ((dist, 0), (-dist, 0), (0, dist), (0, -dist))]
    nbrs = {s: _neighbours(px.ys, px.xs, px.H, px.W, px.pos, *s) for s in steps}
    first = 0 if n0 is None else max(0, cfg.pm_iterations - 1)
    for it in range(first, first + (cfg.pm_iterations if rounds is None else rounds)):
        for s in steps:
            q = nbrs[s]
            Dq, Nq, rq_ = D[q], N[:, q], rays[:, q]
            Dp = Dq * (Nq * rq_).sum(0) / (Nq * rays).sum(0).clamp(max=-1e-4)  # q's plane on p's ray
            consider(torch.where((Dp > 0.8 * lo) & (Dp < 1.25 * hi), Dp, D), Nq)
        sc = 0.5 ** it
        dd = torch.exp((rand(P) * 2 - 1) * 0.1 * sc)
        consider(D * dd, N)
        consider(D, face(N + 0.6 * sc * randn(3, P)))
        consider(D * dd, face(N + 0.6 * sc * randn(3, P)))
    return D, N, C


def _pm_ambiguity(cost: Callable[[Any, Any], Any], D: Any, N: Any, view: tuple, T: np.ndarray, px_shift: float,
                  dev: Any) -> Any:
    """The cost [P] of the same planes moved along the rays by ~``px_shift`` pixels of parallax in the first
    source ``view`` (``T`` its src_from_ref), nearer or farther, the lower: a flat cost (stripes along the
    epipolar lines, no texture) is not a match however low it is."""
    import torch

    Rr, (fx, fy) = view[5], view[6]
    tt = torch.as_tensor(T[:3, 3], dtype=torch.float32, device=dev)[:, None]

    def uv(Z: Any) -> Any:
        Xs = Z[None] * Rr + tt
        return torch.stack([Xs[0] / Xs[2].clamp(min=1e-6) * fx, Xs[1] / Xs[2].clamp(min=1e-6) * fy])

    shift = (uv(D * 1.01) - uv(D)).norm(dim=0) / 0.01  # pixels per unit relative depth change
    delta = (px_shift / shift.clamp(min=1e-6)).clamp(0.002, 0.2)
    return torch.minimum(cost(D * (1 + delta), N), cost(D * (1 - delta), N))


def patchmatch(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
               depth0: np.ndarray, cfg: SweepConfig, depth_range: tuple[float, float] | None = None,
               best_of: int = 1, region: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slanted-window PatchMatch refinement of a depth map ``depth0`` [H, W] (m, NaN = unknown: random start).

    Per pixel a plane (depth, normal in the reference camera frame). The cost of a plane is 1 - NCC of a
    (2 * ``cfg.pm_half`` + 1)^2 window sampled every 2nd pixel and warped into each source by the plane's
    homography; views aggregate as the mean of the ``best_of`` lowest. ``cfg.pm_iterations`` rounds of
    propagation (the neighbours' planes at 1, 3 and 7 pixels in 4 directions) and random perturbation (depth
    +-10 %, normal, shrinking by half each round). Only the pixels of ``region`` (bool [H, W]; None = all) are
    refined, and propagate only among themselves; the others get depth NaN and cost 2.5. Returns depth [H, W],
    cost [H, W] (2.5 = no textured view) and the cost of the same plane moved by ``cfg.pm_ambiguity_px``
    pixels of parallax (nearer or farther, the lower) [H, W].
    """
    d, c, a, _ = _patchmatch(ref_rgb, K, sources, depth0, cfg, depth_range, best_of, region)
    return d, c, a


def _patchmatch(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                depth0: np.ndarray, cfg: SweepConfig, depth_range: tuple[float, float] | None, best_of: int,
                region: np.ndarray | None, normals0: np.ndarray | None = None, rounds: int | None = None,
                distances: tuple[int, ...] | None = None, ambiguity: bool = True
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`patchmatch`, also returning the normals [3, H, W] (NaN outside the region); ``normals0``
    [3, H, W], ``rounds``, ``distances``: see :func:`_pm_search`; ``ambiguity=False``: no uniqueness cost
    (2.5)."""
    import functools

    import torch

    dev = _device(cfg.device)
    lo, hi = depth_range or (cfg.min_depth, cfg.max_depth)
    H, W = ref_rgb.shape[:2]
    full = region is None or bool(np.all(region))
    flat = np.arange(H * W) if full else np.flatnonzero(region)
    out_d, out_c, out_a = (np.full(H * W, v, np.float32) for v in (np.nan, 2.5, 2.5))
    out_n = np.full((3, H * W), np.nan, np.float32)
    if len(flat) == 0:
        return out_d.reshape(H, W), out_c.reshape(H, W), out_a.reshape(H, W), out_n.reshape(3, H, W)
    gen = torch.Generator(device="cpu").manual_seed(0)
    with torch.no_grad():
        px = _Pixels(flat, H, W, dev)
        rays = px.at(_rays(K, H, W, dev).permute(2, 0, 1))  # [3, P]
        win = _PmWindow(ref_rgb, K, cfg, px, dev)
        views = [_pm_view(rgb, Ks, T, rays, win, dev) for rgb, Ks, T in sources]
        cost = functools.partial(_pm_cost, win, views, rays, best_of)
        d0 = torch.as_tensor(np.asarray(depth0, np.float32).reshape(-1)[flat], device=dev)
        n0 = None if normals0 is None else torch.as_tensor(
            np.asarray(normals0, np.float32).reshape(3, -1)[:, flat], device=dev)
        D, N, C = _pm_search(cost, px, rays, d0, lo, hi, cfg, gen, dev, n0, rounds, distances)
        if ambiguity:
            out_a[flat] = _pm_ambiguity(cost, D, N, views[0], sources[0][2], cfg.pm_ambiguity_px, dev).cpu().numpy()
        out_d[flat], out_c[flat] = D.cpu().numpy(), C.cpu().numpy()
        out_n[:, flat] = N.cpu().numpy()
        return out_d.reshape(H, W), out_c.reshape(H, W), out_a.reshape(H, W), out_n.reshape(3, H, W)


def patchmatch_coarse_to_fine(ref_rgb: np.ndarray, K: np.ndarray,
                              sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]], depth0: np.ndarray,
                              cfg: SweepConfig, depth_range: tuple[float, float] | None = None, best_of: int = 1,
                              region: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`patchmatch` in two levels (``method='fast'``): ``cfg.pm_coarse_rounds`` rounds on the images at
    1/2 resolution (the window half-size halved, so it covers about the same scene patch; the propagation
    distances reach twice as far; 1/4 of the pixels), then each full-resolution pixel starts from its
    1/2-resolution pixel's plane (the same plane, met on its own ray) for ``cfg.pm_fine_rounds`` rounds of
    propagation at ``cfg.pm_fine_distances`` px and perturbation from the scale of the last of
    ``cfg.pm_iterations`` full-resolution rounds on. Same inputs and outputs as :func:`patchmatch`; 25
    full-resolution cost evaluations per pixel instead of 64 (defaults)."""
    import cv2

    H, W = ref_rgb.shape[:2]
    s = 0.5
    ref_h = _resize(ref_rgb, s)
    h, w = ref_h.shape[:2]
    K_h = _scaled(K, s)
    src_h = [(_resize(rgb, s), _scaled(Ks, s), T) for rgb, Ks, T in sources]
    reg_h = None if region is None else cv2.resize(region.astype(np.float32), (w, h),
                                                   interpolation=cv2.INTER_AREA) > 0  # any pixel of the block
    d0_h = cv2.resize(np.asarray(depth0, np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    cfg_h = dataclasses.replace(cfg, pm_half=max(1, cfg.pm_half // 2), pm_iterations=cfg.pm_coarse_rounds)
    d_h, _, _, n_h = _patchmatch(ref_h, K_h, src_h, d0_h, cfg_h, depth_range, best_of, reg_h, ambiguity=False)
    # the full-resolution pixels' parents and their planes n . X = n . X_parent, met on the pixels' own rays
    from hoicap.geometry import pixel_rays

    py = np.minimum(np.arange(H) // 2, h - 1)[:, None]
    px_ = np.minimum(np.arange(W) // 2, w - 1)[None, :]
    ray_h = np.concatenate([pixel_rays(K_h, (w, h)), np.ones((h, w, 1))], -1)  # [h, w, 3] with z = 1
    X_par = (ray_h * d_h[..., None])[py, px_]  # [H, W, 3]
    n = np.moveaxis(n_h, 0, -1)[py, px_]  # [H, W, 3]
    ray = np.concatenate([pixel_rays(K, (W, H)), np.ones((H, W, 1))], -1)
    nr = (n * ray).sum(-1)
    d1 = np.where(nr < -1e-4, (n * X_par).sum(-1) / np.minimum(nr, -1e-4), np.nan).astype(np.float32)
    d, c, a, _ = _patchmatch(ref_rgb, K, sources, d1, cfg, depth_range, best_of, region,
                             normals0=np.moveaxis(n, -1, 0), rounds=cfg.pm_fine_rounds,
                             distances=cfg.pm_fine_distances)
    return d, c, a


def mvs_region(labels: np.ndarray | None, cfg: SweepConfig) -> np.ndarray | None:
    """Where full-resolution MVS runs: the hand/object pixels of a label map uint8 [H, W] dilated by
    ``cfg.mask_dilate`` pixels (bool [H, W]); None (every pixel) with ``cfg.region='all'`` or no label map."""
    if cfg.region == "all" or labels is None:
        return None
    return _dilate(np.asarray(labels) > 0, cfg.mask_dilate)


def _dilate(mask: np.ndarray, r: float) -> np.ndarray:
    """The pixels within Euclidean distance ``r`` (pixels) of ``mask`` (bool [H, W])."""
    import cv2

    if r <= 0 or not mask.any():
        return mask.copy()
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= r


def mvs_depth(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
              cfg: SweepConfig, depth_range: tuple[float, float] | None = None, best_of: int | None = None,
              region: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth and confidence [0, 1]: rectified SGBM (``cfg.method='sgbm'``, :mod:`.stereo`), or the
    coarse-to-fine sweep (``'sweep'``; ``'auto'`` here too: :func:`resolve_method` picks per source) refined by
    PatchMatch when ``cfg.refine`` says so, or (``'fast'``) the sweep without its full-resolution level, refined
    by :func:`patchmatch_coarse_to_fine`.

    ``region`` (bool [H, W], None = every pixel, see :func:`mvs_region`): the full-resolution sweep level and
    PatchMatch run only there; outside it ``cfg.background`` decides: 'coarse' keeps the sweep's
    1/2-resolution depth and its confidence, 'none' gives no depth (NaN, confidence 0).
    """
    if cfg.method == "sgbm":
        from hoicap.reconstruct.depth.stereo import sgbm_depth

        return sgbm_depth(ref_rgb, K, sources, cfg, depth_range, region)
    fast = cfg.method == "fast" and cfg.refine == "patchmatch"
    d, c = sweep_depth(ref_rgb, K, sources, cfg, depth_range, best_of, region, full_res=not fast)
    if cfg.refine == "patchmatch":
        bo = best_of or max(1, len(sources) // 2)
        d2, cost, alt = (patchmatch_coarse_to_fine if fast else patchmatch)(ref_rgb, K, sources, d, cfg, depth_range,
                                                                           bo, region)
        unique = np.sqrt(np.clip(1.0 - (cost + 0.02) / (alt + 0.02), 0.0, 1.0))  # + 0.02: equal costs near 0 are flat
        conf = (np.exp(-np.log(2.0) * cost / cfg.pm_cost_half) * unique).astype(np.float32)
        conf[cost >= 2.4] = 0.0
        d2 = np.where(cost >= 2.4, np.nan, d2).astype(np.float32)
        if region is None:
            return d2, conf
        d, c = np.where(region, d2, d), np.where(region, conf, c)
    if region is not None and cfg.background == "none":
        d, c = np.where(region, d, np.nan), np.where(region, c, 0.0)
    return d.astype(np.float32), c.astype(np.float32)


def resolve_method(cfg: SweepConfig, source: str) -> SweepConfig:
    """``cfg`` with ``method='auto'`` resolved for ``source``: 'sgbm' for video-mvs, 'fast' for rig-mvs."""
    if cfg.method != "auto":
        return cfg
    return dataclasses.replace(cfg, method="sgbm" if source == "video-mvs" else "fast")


def select_views(target: Any, cams: list[Any], max_angle_deg: float) -> list[Any]:
    """The cameras (not ``target``) whose optical axis is within ``max_angle_deg`` of the target's; at least
    the nearest one (by angle)."""
    def axis(c: Any) -> np.ndarray:
        return c.rig_pose[2, :3]  # the optical axis in rig coordinates (row 3 of R_cam_from_rig)

    others = [c for c in cams if c.name != target.name]
    ang = {c.name: float(np.degrees(np.arccos(np.clip(axis(c) @ axis(target), -1, 1)))) for c in others}
    near = [c for c in others if ang[c.name] <= max_angle_deg]
    return near or [min(others, key=lambda c: ang[c.name])]


def _project_region(depth: np.ndarray, region: np.ndarray, K: np.ndarray, K_dst: np.ndarray,
                    dst_from_src: np.ndarray, size: tuple[int, int], dilate: int) -> np.ndarray:
    """Where the ``region`` pixels (bool [H, W]) with finite ``depth`` (m) land in another camera (intrinsics
    ``K_dst``, image ``size = (W, H)``), dilated by ``dilate`` pixels: bool [H_dst, W_dst]."""
    from hoicap.geometry import pixel_rays, transform_points

    W, H = size
    ok = region & np.isfinite(depth)
    rays = pixel_rays(K, depth.shape[::-1])[ok]
    z = depth[ok].astype(np.float64)
    q = transform_points(dst_from_src, np.concatenate([rays * z[:, None], z[:, None]], axis=1))
    front = q[:, 2] > 1e-6
    u = np.rint(q[front, 0] / q[front, 2] * K_dst[0, 0] + K_dst[0, 2]).astype(np.int64)
    v = np.rint(q[front, 1] / q[front, 2] * K_dst[1, 1] + K_dst[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    m = np.zeros((H, W), bool)
    m[v[inside], u[inside]] = True
    return _dilate(m, max(dilate, 1.5))  # at least the gaps between splatted pixels


def rig_mvs(session: Session, camera: str, frames: list[int], cfg: SweepConfig,
            regions: Callable[[int], np.ndarray | None] | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per timestep of the reference camera: plane sweep against the other calibrated cameras' matching frames.

    With ``cfg.consistency > 0`` the nearest other camera's depth is swept too, and reference pixels whose 3D
    point that camera sees at a different depth (relative difference > ``cfg.consistency``) get confidence 0.
    ``regions(k)``: where full-resolution MVS runs in frame ``k`` (:func:`mvs_region`; None = everywhere); the
    nearest camera's region is where the reference's region lands in it (by the reference's depth), dilated by
    ``cfg.consistency_dilate`` pixels.
    """
    from hoicap.capture.sync import match_frames
    from hoicap.reconstruct.points import consistency

    cfg = resolve_method(cfg, "rig-mvs")
    ref = session.camera(camera)
    others = [c for c in session.cameras if c.name != camera]
    if not others:
        raise InputError(f"--depth rig-mvs needs >= 2 synchronised cameras; {session.root} has one (use "
                         "--depth sensor, video-mvs or hand-lift)")
    for c in [ref, *others]:
        if c.K is None or c.cam_from_rig is None:
            raise InputError(f"--depth rig-mvs: camera '{c.name}' has no {'intrinsics' if c.K is None else 'rig pose'}"
                             "; calibrate the rig (`hoicap calibrate`)")
        if c.dist and np.any(c.dist):
            raise InputError(f"--depth rig-mvs: camera '{c.name}' has lens distortion; undistorted images are needed "
                             "(distortion support in the sweep is not implemented yet)")
    ts = {camera: session.timestamps_ns(camera), **{c.name: session.timestamps_ns(c.name) for c in others}}
    matches = {m[camera]: m for m in match_frames(ts)}
    centre = {c.name: -(c.rig_pose[:3, :3].T @ c.rig_pose[:3, 3]) for c in [ref, *others]}
    nearest = min(others, key=lambda c: float(np.linalg.norm(centre[c.name] - centre[camera])))
    for k, i in enumerate(frames):
        m = matches.get(i)
        if m is None:
            H, W = ref.height, ref.width
            yield np.full((H, W), np.nan, np.float32), np.zeros((H, W), np.float32)
            continue
        rgb = {c.name: session.rgb(c.name, m[c.name]) for c in [ref, *others]}

        def sweep_for(target: Any, region: np.ndarray | None, rgb: dict[str, np.ndarray] = rgb
                      ) -> tuple[np.ndarray, np.ndarray]:
            srcs = [(rgb[c.name], c.intrinsics, c.rig_pose @ invert_pose(target.rig_pose))
                    for c in select_views(target, [ref, *others], cfg.max_view_angle_deg)]
            return mvs_depth(rgb[target.name], target.intrinsics, srcs, cfg, region=region)

        region = regions(k) if regions is not None else None
        d, c = sweep_for(ref, region)
        if cfg.consistency > 0:
            reg_n = None if region is None else _project_region(
                d, region, ref.intrinsics, nearest.intrinsics, nearest.rig_pose @ invert_pose(ref.rig_pose),
                (nearest.width, nearest.height), cfg.consistency_dilate)
            d_n, c_n = sweep_for(nearest, reg_n)
            d_n = np.where(c_n >= 0.1, d_n, np.nan)
            ok = consistency(d, ref.rig_pose, ref.intrinsics, [(d_n, nearest.rig_pose, nearest.intrinsics)],
                             cfg.consistency, require_seen=True)
            c = np.where(ok, c, 0.0).astype(np.float32)
        yield d, c


def video_mvs(session: Session, camera: str, frames: list[int], cam_from_world: np.ndarray, K: np.ndarray,
              cfg: SweepConfig, depth_ranges: list[tuple[float, float] | None] | None = None,
              regions: Callable[[int], np.ndarray | None] | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: MVS against ``cfg.neighbours`` posed temporal neighbours on each side (SfM poses; with SGBM
    the ``2 x neighbours`` nearest in a window shifted inwards at the clip's ends);
    ``regions(k)``: where full-resolution MVS runs in frame ``k`` (:func:`mvs_region`; None = everywhere)."""
    cfg = resolve_method(cfg, "video-mvs")
    n = len(frames)
    posed = np.isfinite(cam_from_world[:, 0, 0])
    cam = session.camera(camera)
    for k in range(n):
        H, W = cam.height, cam.width
        lo, hi = max(0, k - cfg.neighbours), min(n, k + cfg.neighbours + 1)
        if cfg.method == "sgbm":  # SGBM trusts two agreeing views: at the clip's ends, the window shifts inwards
            lo = max(0, min(k - cfg.neighbours, n - 1 - 2 * cfg.neighbours))
            hi = min(n, lo + 2 * cfg.neighbours + 1)
        nb = [j for j in range(lo, hi) if j != k and posed[j]]
        if not posed[k] or not nb:
            yield np.full((H, W), np.nan, np.float32), np.zeros((H, W), np.float32)
            continue
        srcs = [(session.rgb(camera, frames[j]), K, cam_from_world[j] @ invert_pose(cam_from_world[k])) for j in nb]
        rng = depth_ranges[k] if depth_ranges else None
        yield mvs_depth(session.rgb(camera, frames[k]), K, srcs, cfg, rng, best_of=len(srcs),
                        region=regions(k) if regions is not None else None)
