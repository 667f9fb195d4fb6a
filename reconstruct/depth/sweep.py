"""Plane-sweep stereo in torch (kornia warps and box filters): ``rig-mvs`` (synchronised calibrated views per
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
"""

from __future__ import annotations

from collections.abc import Iterator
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
    """A source view prepared for warping: grey image [1, 1, H, W], K [3, 3], src_from_ref [4, 4]."""

    def __init__(self, gray: Any, K: np.ndarray, src_from_ref: np.ndarray) -> None:
        import torch

        self.gray = gray
        dev = gray.device
        self.K = torch.as_tensor(K, dtype=torch.float32, device=dev)
        self.R = torch.as_tensor(src_from_ref[:3, :3], dtype=torch.float32, device=dev)
        self.t = torch.as_tensor(src_from_ref[:3, 3], dtype=torch.float32, device=dev)


def _warp(view: _View, rays: Any, depth: Any) -> Any:
    """Source grey image seen from the reference at per-pixel depths ``depth`` [D, H, W] -> [D, 1, H, W]
    (NaN where the point falls outside the source image or behind it)."""
    import torch
    from kornia.geometry.conversions import normalize_pixel_coordinates

    D, H, W = depth.shape
    X = rays[None] * depth[..., None]  # [D, H, W, 3] reference camera frame
    Xs = X @ view.R.T + view.t
    z = Xs[..., 2:3]
    uv = (Xs[..., :2] / z.clamp(min=1e-6)) @ view.K[:2, :2].T + view.K[:2, 2]
    Hs, Ws = view.gray.shape[-2:]
    grid = normalize_pixel_coordinates(uv, Hs, Ws)
    out = torch.nn.functional.grid_sample(view.gray.expand(D, -1, -1, -1), grid, mode="bilinear",
                                          padding_mode="zeros", align_corners=True)
    bad = (z[..., 0] <= 0) | (grid.abs() > 1).any(-1)
    return out.masked_fill(bad[:, None], float("nan"))


def _ref_stats(ref: Any, window: int) -> tuple[Any, Any]:
    """Local mean and variance of the reference grey image [1, 1, H, W] over ``window`` patches."""
    from kornia.filters import box_blur

    k = (window, window)
    mr = box_blur(ref, k)
    return mr, box_blur(ref * ref, k) - mr * mr


def _ncc_cost(ref: Any, warped: Any, window: int, stats: tuple[Any, Any] | None = None) -> Any:
    """1 - NCC over ``window`` patches: ref [1, 1, H, W], warped [D, 1, H, W] -> cost [D, H, W] (NaN = no view).

    ``stats``: the reference's (mean, variance) from :func:`_ref_stats`, computed once per image.
    """
    import torch
    from kornia.filters import box_blur

    valid = torch.isfinite(warped)
    w = torch.nan_to_num(warped, nan=0.0)
    k = (window, window)
    mr, vr = stats if stats is not None else _ref_stats(ref, window)
    m = box_blur(valid.float(), k)
    mw = box_blur(w, k)
    vw = box_blur(w * w, k) - mw * mw
    cov = box_blur(ref * w, k) - mr * mw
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


def sweep_depth(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                cfg: SweepConfig, depth_range: tuple[float, float] | None = None, best_of: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m, NaN = none) and confidence [0, 1] of the reference image [H, W, 3] (intrinsics K [3, 3]) from
    source views ``(rgb, K_src, src_from_ref [4, 4])``.

    Coarse to fine: a sweep of ``cfg.planes`` fronto-parallel planes at 1/4 resolution, then per-pixel
    hypotheses (+-2 steps of the level above, 11 of them, at 1/2 resolution; +-1.5 steps, 7 of them, at full
    resolution), then a parabola fit.
    """
    import torch
    import torch.nn.functional as F

    if not sources:
        raise InputError("plane sweep needs at least one source view besides the reference")
    dev = _device(cfg.device)
    best_of = best_of or max(1, (len(sources) + 1) // 2)
    lo, hi = depth_range or (cfg.min_depth, cfg.max_depth)
    H, W = ref_rgb.shape[:2]
    with torch.no_grad():
        inv = prev_second = None
        step = (1.0 / lo - 1.0 / hi) / (cfg.planes - 1)
        for level, s in enumerate((0.25, 0.5, 1.0)):
            ref = _gray(_resize(ref_rgb, s), dev)
            h, w = ref.shape[-2:]
            views = [_View(_gray(_resize(rgb, s), dev), _scaled(Ks, s), T) for rgb, Ks, T in sources]
            rays = _rays(_scaled(K, s), h, w, dev)
            win = cfg.window if s == 1 else max(3, cfg.window - 2)
            if level == 0:
                hyp = torch.linspace(1.0 / lo, 1.0 / hi, cfg.planes, device=dev)[:, None, None].expand(-1, h, w)
            else:
                inv = F.interpolate(inv[None, None], size=(h, w), mode="bilinear", align_corners=False)[0, 0]
                offs = (torch.linspace(-2.0, 2.0, 11, device=dev) if level == 1 else
                        torch.linspace(-1.5, 1.5, 7, device=dev)) * step
                step = float(offs[1] - offs[0])
                hyp = (inv[None] + offs[:, None, None]).clamp(min=0.5 / hi)
            costs = []
            stats = _ref_stats(ref, win)
            for chunk in torch.split(hyp, 16):
                d = 1.0 / chunk
                costs.append(_aggregate([_ncc_cost(ref, _warp(vw, rays, d), win, stats) for vw in views], best_of))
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
        second = F.interpolate(prev_second[None, None], size=(H, W), mode="bilinear", align_corners=False)[0, 0]
        ratio = (c_best / second.clamp(min=1e-6)).clamp(0, 1)
        conf = torch.exp(-c_best / cfg.cost_scale) * (1 - ratio).clamp(0, 1).sqrt()
        no_view = c_best >= 2.4  # no source view saw the pixel with texture
        out_of_range = F.interpolate(edge[None, None], size=(H, W), mode="nearest")[0, 0] > 0.5
        conf = conf.masked_fill(no_view | out_of_range, 0.0)
        depth = (1.0 / inv.clamp(min=1e-6)).masked_fill(no_view, float("nan"))
        return depth.cpu().numpy().astype(np.float32), conf.cpu().numpy().astype(np.float32)


def _shift(x: Any, dy: int, dx: int) -> Any:
    """``y[..., p] = x[..., p + (dy, dx)]`` for x [..., H, W], edges replicated."""
    import torch.nn.functional as F

    H, W = x.shape[-2:]
    p = max(abs(dy), abs(dx))
    xp = F.pad(x.reshape(-1, 1, H, W), (p, p, p, p), mode="replicate")
    return xp[..., p + dy:p + dy + H, p + dx:p + dx + W].reshape(*x.shape[:-2], H, W)


def patchmatch(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
               depth0: np.ndarray, cfg: SweepConfig, depth_range: tuple[float, float] | None = None,
               best_of: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slanted-window PatchMatch refinement of a depth map ``depth0`` [H, W] (m, NaN = unknown: random start).

    Per pixel a plane (depth, normal in the reference camera frame). The cost of a plane is 1 - NCC of a
    (2 * ``cfg.pm_half`` + 1)^2 window sampled every 2nd pixel and warped into each source by the plane's
    homography; views aggregate as the mean of the ``best_of`` lowest. ``cfg.pm_iterations`` rounds of
    propagation (the neighbours' planes at 1, 3 and 7 pixels in 4 directions) and random perturbation (depth
    +-10 %, normal, shrinking by half each round). Returns depth [H, W], cost [H, W] (2.5 = no textured view)
    and the cost of the same plane moved by ``cfg.pm_ambiguity_px`` pixels of parallax (nearer or farther,
    the lower) [H, W].
    """
    import torch
    import torch.nn.functional as F

    dev = _device(cfg.device)
    lo, hi = depth_range or (cfg.min_depth, cfg.max_depth)
    H, W = ref_rgb.shape[:2]
    gen = torch.Generator(device="cpu").manual_seed(0)

    def rand(*shape: int) -> Any:
        return torch.rand(shape, generator=gen).to(dev)

    def randn(*shape: int) -> Any:
        return torch.randn(shape, generator=gen).to(dev)

    with torch.no_grad():
        ref = _gray(ref_rgb, dev)[0, 0]
        rays = _rays(K, H, W, dev).permute(2, 0, 1)  # [3, H, W]
        half, stride = cfg.pm_half, 2
        offs = [(oy, ox) for oy in range(-half, half + 1, stride) for ox in range(-half, half + 1, stride)]
        S = len(offs)
        refp = torch.stack([_shift(ref, oy, ox) for oy, ox in offs])  # [S, H, W]
        # bilateral weights (colour similarity to the centre pixel): a window straddling a hand's edge matches
        # the hand, not the table texture behind it
        col = torch.from_numpy(ref_rgb.astype(np.float32) / 255.0).to(dev).permute(2, 0, 1)
        wts = torch.stack([torch.exp(-(_shift(col, oy, ox) - col).abs().sum(0) / cfg.pm_color_sigma)
                           for oy, ox in offs]) if cfg.pm_color_sigma > 0 else torch.ones_like(refp)
        wts = wts / wts.sum(0, keepdim=True)
        refp = refp - (wts * refp).sum(0)
        rn = (wts * refp * refp).sum(0).sqrt()
        refp = refp / rn.clamp(min=1e-6)
        textured = rn > 0.004
        # the window pixels' rays are the centre ray plus a constant offset (ox / fx, oy / fy, 0)
        ax = torch.tensor([ox / K[0, 0] for _, ox in offs], dtype=torch.float32, device=dev)[:, None, None]
        ay = torch.tensor([oy / K[1, 1] for oy, _ in offs], dtype=torch.float32, device=dev)[:, None, None]
        views = []
        for rgb, Ks, T in sources:
            R = torch.as_tensor(T[:3, :3], dtype=torch.float32, device=dev)
            Rr = torch.einsum("ij,jhw->ihw", R, rays)  # R @ ray, [3, H, W]
            views.append((_gray(rgb, dev), [float(v) for v in (Ks[0, 0], Ks[1, 1], Ks[0, 2], Ks[1, 2])], Rr,
                          [(float(R[i, 0]), float(R[i, 1])) for i in range(3)], [float(v) for v in T[:3, 3]]))

        def cost(D: Any, N: Any) -> Any:
            nr = (N * rays).sum(0)
            nrq = (nr[None] + N[0][None] * ax + N[1][None] * ay).clamp(max=-1e-4)
            z = (D * nr)[None] / nrq  # depth of the plane on each window ray, [S, H, W]
            cs = []
            for gray, (fx, fy, cx, cy), Rr, Rd, t in views:
                Xs = [z * (Rr[i][None] + Rd[i][0] * ax + Rd[i][1] * ay) + t[i] for i in range(3)]
                zs = Xs[2].clamp(min=1e-6)
                Hs, Ws = gray.shape[-2:]
                gu = (Xs[0] / zs * fx + cx) * (2.0 / (Ws - 1)) - 1
                gv = (Xs[1] / zs * fy + cy) * (2.0 / (Hs - 1)) - 1
                bad = ((gu.abs() > 1) | (gv.abs() > 1) | (Xs[2] <= 0)).any(0)
                grid = torch.stack([gu, gv], -1)
                smp = F.grid_sample(gray, grid.reshape(1, S * H, W, 2), mode="bilinear", padding_mode="zeros",
                                    align_corners=True).reshape(S, H, W)
                smp = smp - (wts * smp).sum(0)
                sn = (wts * smp * smp).sum(0).sqrt()
                c = 1 - ((wts * smp * refp).sum(0) / sn.clamp(min=1e-6)).clamp(-1, 1)
                cs.append(c.masked_fill(bad | (sn < 0.004) | ~textured, 2.5))
            if len(cs) == 1:
                return cs[0]
            c = torch.stack(cs)
            k = max(1, min(best_of, c.shape[0]))
            return torch.topk(c, k, dim=0, largest=False).values.mean(0)

        def face(N: Any) -> Any:  # unit normals pointing at the camera
            N = N / N.norm(dim=0, keepdim=True).clamp(min=1e-9)
            return N * torch.where((N * rays).sum(0) > 0, -1.0, 1.0)

        rnd = 1.0 / (1.0 / hi + rand(H, W) * (1.0 / lo - 1.0 / hi))
        d0 = torch.as_tensor(depth0, dtype=torch.float32, device=dev)
        D = torch.where(torch.isfinite(d0) & (d0 > 0), d0, rnd)
        N = face(-rays)
        C = cost(D, N)

        def consider(D2: Any, N2: Any) -> None:
            nonlocal D, N, C
            C2 = cost(D2, N2)
            b = C2 < C
            D, N, C = torch.where(b, D2, D), torch.where(b[None], N2, N), torch.where(b, C2, C)

        consider(rnd, face(-rays + 0.5 * randn(3, H, W)))
        for it in range(cfg.pm_iterations):
            for dist in cfg.pm_distances:
                for dy, dx in ((dist, 0), (-dist, 0), (0, dist), (0, -dist)):
                    Dq, Nq, rq_ = _shift(D, dy, dx), _shift(N, dy, dx), _shift(rays, dy, dx)
                    Dp = Dq * (Nq * rq_).sum(0) / (Nq * rays).sum(0).clamp(max=-1e-4)  # q's plane on p's ray
                    consider(torch.where((Dp > 0.8 * lo) & (Dp < 1.25 * hi), Dp, D), Nq)
            sc = 0.5 ** it
            dd = torch.exp((rand(H, W) * 2 - 1) * 0.1 * sc)
            consider(D * dd, N)
            consider(D, face(N + 0.6 * sc * randn(3, H, W)))
            consider(D * dd, face(N + 0.6 * sc * randn(3, H, W)))
        # ambiguity: the cost of the same plane moved along the rays by ~cfg.pm_ambiguity_px pixels of
        # parallax in the first source view; a flat cost (stripes along the epipolar lines, no texture) is
        # not a match however low it is
        _, (fx, fy, cx, cy), Rr, _, t = views[0]
        tt = torch.tensor(t, dtype=torch.float32, device=dev)[:, None, None]

        def uv(Z: Any) -> Any:
            Xs = Z[None] * Rr + tt
            return torch.stack([Xs[0] / Xs[2].clamp(min=1e-6) * fx, Xs[1] / Xs[2].clamp(min=1e-6) * fy])

        shift = (uv(D * 1.01) - uv(D)).norm(dim=0) / 0.01  # pixels per unit relative depth change
        delta = (cfg.pm_ambiguity_px / shift.clamp(min=1e-6)).clamp(0.002, 0.2)
        C_alt = torch.minimum(cost(D * (1 + delta), N), cost(D * (1 - delta), N))
        return (D.cpu().numpy().astype(np.float32), C.cpu().numpy().astype(np.float32),
                C_alt.cpu().numpy().astype(np.float32))


def mvs_depth(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
              cfg: SweepConfig, depth_range: tuple[float, float] | None = None, best_of: int | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Depth and confidence [0, 1]: the coarse-to-fine sweep, refined by PatchMatch when ``cfg.refine`` says so."""
    d, c = sweep_depth(ref_rgb, K, sources, cfg, depth_range, best_of)
    if cfg.refine != "patchmatch":
        return d, c
    bo = best_of or max(1, len(sources) // 2)
    d2, cost, alt = patchmatch(ref_rgb, K, sources, d, cfg, depth_range, bo)
    unique = np.sqrt(np.clip(1.0 - (cost + 0.02) / (alt + 0.02), 0.0, 1.0))  # + 0.02: equal costs near 0 are flat
    conf = (np.exp(-np.log(2.0) * cost / cfg.pm_cost_half) * unique).astype(np.float32)
    conf[cost >= 2.4] = 0.0
    d2 = np.where(cost >= 2.4, np.nan, d2).astype(np.float32)
    return d2, conf


def select_views(target: Any, cams: list[Any], max_angle_deg: float) -> list[Any]:
    """The cameras (not ``target``) whose optical axis is within ``max_angle_deg`` of the target's; at least
    the nearest one (by angle)."""
    def axis(c: Any) -> np.ndarray:
        return c.rig_pose[2, :3]  # the optical axis in rig coordinates (row 3 of R_cam_from_rig)

    others = [c for c in cams if c.name != target.name]
    ang = {c.name: float(np.degrees(np.arccos(np.clip(axis(c) @ axis(target), -1, 1)))) for c in others}
    near = [c for c in others if ang[c.name] <= max_angle_deg]
    return near or [min(others, key=lambda c: ang[c.name])]


def rig_mvs(session: Session, camera: str, frames: list[int], cfg: SweepConfig
            ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per timestep of the reference camera: plane sweep against the other calibrated cameras' matching frames.

    With ``cfg.consistency > 0`` the nearest other camera's depth is swept too, and reference pixels whose 3D
    point that camera sees at a different depth (relative difference > ``cfg.consistency``) get confidence 0.
    """
    from hoicap.capture.sync import match_frames
    from hoicap.reconstruct.points import consistency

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
    for i in frames:
        m = matches.get(i)
        if m is None:
            H, W = ref.height, ref.width
            yield np.full((H, W), np.nan, np.float32), np.zeros((H, W), np.float32)
            continue
        rgb = {c.name: session.rgb(c.name, m[c.name]) for c in [ref, *others]}

        def sweep_for(target: Any, rgb: dict[str, np.ndarray] = rgb) -> tuple[np.ndarray, np.ndarray]:
            srcs = [(rgb[c.name], c.intrinsics, c.rig_pose @ invert_pose(target.rig_pose))
                    for c in select_views(target, [ref, *others], cfg.max_view_angle_deg)]
            return mvs_depth(rgb[target.name], target.intrinsics, srcs, cfg)

        d, c = sweep_for(ref)
        if cfg.consistency > 0:
            d_n, c_n = sweep_for(nearest)
            d_n = np.where(c_n >= 0.1, d_n, np.nan)
            ok = consistency(d, ref.rig_pose, ref.intrinsics, [(d_n, nearest.rig_pose, nearest.intrinsics)],
                             cfg.consistency, require_seen=True)
            c = np.where(ok, c, 0.0).astype(np.float32)
        yield d, c


def video_mvs(session: Session, camera: str, frames: list[int], cam_from_world: np.ndarray, K: np.ndarray,
              cfg: SweepConfig, depth_ranges: list[tuple[float, float] | None] | None = None
              ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: plane sweep against ``cfg.neighbours`` posed temporal neighbours on each side (SfM poses)."""
    n = len(frames)
    posed = np.isfinite(cam_from_world[:, 0, 0])
    cam = session.camera(camera)
    for k in range(n):
        H, W = cam.height, cam.width
        nb = [j for j in range(max(0, k - cfg.neighbours), min(n, k + cfg.neighbours + 1)) if j != k and posed[j]]
        if not posed[k] or not nb:
            yield np.full((H, W), np.nan, np.float32), np.zeros((H, W), np.float32)
            continue
        srcs = [(session.rgb(camera, frames[j]), K, cam_from_world[j] @ invert_pose(cam_from_world[k])) for j in nb]
        rng = depth_ranges[k] if depth_ranges else None
        yield mvs_depth(session.rgb(camera, frames[k]), K, srcs, cfg, rng, best_of=len(srcs))
