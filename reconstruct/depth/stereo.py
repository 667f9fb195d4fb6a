"""Rectified two-view stereo (OpenCV semi-global matching) fused over source views: the fast CPU path of
``video-mvs`` (``depth.sweep.method='auto'`` or ``'sgbm'``) and, on request, ``rig-mvs`` (``'sgbm'``).

Per reference image and source view ``(rgb, K_src, src_from_ref)``: both images are rotated (homographies)
into a common rectified frame whose x axis is the baseline (the source on the right, rows aligned, one
focal length), cropped to the region of interest plus the disparity range; ``cv2.StereoSGBM`` gives the
left disparity (its own left-right check), refined by Lucas-Kanade sub-pixel steps (:func:`_refine`). Coarse
to fine: a pass at ``cfg.sgbm_coarse`` resolution over the whole image and swept depth range
(``min_depth .. max_depth``, or the caller's range) bounds the disparities of the full-resolution pass, which
runs only on the bounding box of ``region`` (the dilated masks). Outside ``region`` the coarse pass gives the
background (``cfg.background='coarse'``). Then: no confidence within ``sgbm_block`` px of a depth jump or a
hole (:func:`_edges`), and an edge-preserving mean of the confident depths (:func:`_smooth`).

Confidence in [0, 1]: a view votes for a pixel when it sees it and SGBM found a unique match that passes
its left-right check (``sgbm_lr_px`` pixels); votes agree when their disparity is within ``sgbm_agree_px``
of the median depth's; depth = the precision-weighted mean (weights ``(f B)^2``) of the agreeing votes;
confidence = ``(1 - 0.5 ^ n_agree) x n_agree / max(n_votes, 2)``. So 0.5 means two agreeing view pairs
and at most one contradicting (1 of 1: 0.25, 2 of 2: 0.75, 3 of 3: 0.875): one rectified pair alone is
not trusted, since a wrong match is consistent left to right and with the other camera's own sweep of the
same pair. A part that moved between video frames matches its neighbours at different depths and falls
below 0.5. A view whose baseline is over 1.5 x the shortest matches at 1/2 resolution (its disparity per
unit depth stays as large; its cost is 1/8).
"""

from __future__ import annotations

import math

import numpy as np

from hoicap.errors import InputError
from hoicap.reconstruct.config import SweepConfig
from hoicap.reconstruct.depth.resized import scale_K


def _rect_rotation(src_from_ref: np.ndarray) -> tuple[np.ndarray, float]:
    """rect_from_ref rotation [3, 3] (x along the baseline towards the source, z near both optical axes) and the
    baseline (m)."""
    R, t = src_from_ref[:3, :3], src_from_ref[:3, 3]
    b = -R.T @ t  # the source's centre in the reference frame
    B = float(np.linalg.norm(b))
    if B < 1e-9:
        raise InputError("sgbm stereo: a source view has the reference's centre (no baseline); use views that moved "
                         "or depth.sweep.method=sweep")
    e1 = b / B
    z = np.array([0.0, 0.0, 1.0]) + R[2, :]  # mean of the two optical axes (reference frame)
    e2 = np.cross(z, e1)
    if np.linalg.norm(e2) < 1e-6:
        raise InputError("sgbm stereo: the baseline is along the optical axis; no rectification exists")
    e2 /= np.linalg.norm(e2)
    return np.stack([e1, e2, np.cross(e1, e2)]), B


def _project(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ H.T
    return p[:, :2] / p[:, 2:3]


class _Pair:
    """One rectified reference/source pair at image scale ``s`` (1 = the given images)."""

    def __init__(self, ref: np.ndarray, K: np.ndarray, src: np.ndarray, K_src: np.ndarray,
                 src_from_ref: np.ndarray, s: float) -> None:
        self.Rr, self.B = _rect_rotation(src_from_ref)
        self.ref, self.src = _scaled_img(ref, s), _scaled_img(src, s)
        self.K, self.Ks = scale_K(K, s, s), scale_K(K_src, s, s)
        self.R = src_from_ref[:3, :3]
        self.f = float(self.K[0, 0] + self.K[1, 1]) / 2  # rectified focal length (pixels)

    def disparities(self, z_lo: float, z_hi: float) -> tuple[float, float]:
        return self.f * self.B / z_hi, self.f * self.B / z_lo

    def match(self, box: tuple[int, int, int, int], d_lo: float, d_hi: float, cfg: SweepConfig) -> np.ndarray:
        """Disparity (pixels, NaN = none: no unique match, or the left-right check failed) of the reference pixels
        of ``box`` (x0, y0, x1, y1 exclusive, at this scale), searched in ``[d_lo, d_hi]``: [h, w]."""
        import cv2

        x0, y0, x1, y1 = box
        h, w = y1 - y0, x1 - x0
        K0 = np.array([[self.f, 0, 0], [0, self.f, 0], [0, 0, 1.0]])  # rectified, principal point at 0
        H0 = K0 @ self.Rr @ np.linalg.inv(self.K)
        ys, xs = np.mgrid[y0:y1, x0:x1]
        uv = _project(H0, np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64))
        corners = _project(H0, np.array([[x0, y0], [x1 - 1, y0], [x0, y1 - 1], [x1 - 1, y1 - 1]], np.float64))
        lo = np.floor(corners.min(0)).astype(int)
        hi = np.ceil(corners.max(0)).astype(int)
        num = int(math.ceil(max(d_hi - d_lo, 1.0) / 16.0 + 1e-9)) * 16
        dmin = math.floor(d_lo)
        cw = min(int(hi[0] - lo[0] + 1), 4 * (self.ref.shape[1] + self.ref.shape[0]))  # rotation can stretch
        ch = min(int(hi[1] - lo[1] + 1), 4 * (self.ref.shape[1] + self.ref.shape[0]))
        W = cw + num + 1
        # canvas pixel (x, y) <-> rectified (x + ox, y + oy); the source canvas is shifted by dmin
        ox, oy = lo[0] - num - 1, lo[1]
        Tl = np.array([[1, 0, -ox], [0, 1, -oy], [0, 0, 1.0]])
        Tr = np.array([[1, 0, -ox + dmin], [0, 1, -oy], [0, 0, 1.0]])
        Hl = Tl @ H0
        Hr = Tr @ K0 @ self.Rr @ self.R.T @ np.linalg.inv(self.Ks)
        gl = cv2.warpPerspective(_grey(self.ref), Hl, (W, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        gr = cv2.warpPerspective(_grey(self.src), Hr, (W, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        bs = cfg.sgbm_block
        # the left-right check inside SGBM (the right view's disparities from the same costs: nearly free)
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num, blockSize=bs, P1=8 * bs * bs,
                                     P2=32 * bs * bs, disp12MaxDiff=cfg.sgbm_lr_px,
                                     uniquenessRatio=cfg.sgbm_uniqueness, speckleWindowSize=cfg.sgbm_speckle,
                                     speckleRange=2, preFilterCap=63,
                                     mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        dl = sgbm.compute(gl, gr).astype(np.float32) / 16.0
        dl[dl < 0] = np.nan
        if cfg.sgbm_refine > 0:
            dl = _refine(gl, gr, dl, cfg.sgbm_refine)
        # sample at the box pixels' rectified positions
        cx = (uv[:, 0] - ox).astype(np.float32).reshape(h, w)
        cy = (uv[:, 1] - oy).astype(np.float32).reshape(h, w)
        d = cv2.remap(dl, cx, cy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
        self._uv_rect = uv.reshape(h, w, 2)
        return (d + dmin).astype(np.float32)

    def depth(self, disp: np.ndarray) -> np.ndarray:
        """Reference-camera depth (m) of the last matched box's pixels from their rectified disparity."""
        # X_rect = z_r * (u_r / f, v_r / f, 1) with z_r = f B / d; the reference depth is row 3 of Rr^T X_rect
        u, v = self._uv_rect[..., 0] / self.f, self._uv_rect[..., 1] / self.f
        zr = self.f * self.B / np.where(disp > 0, disp, np.nan)
        r3 = self.Rr[:, 2]  # z_ref = (Rr^T X_rect)_z = r3 . X_rect
        return (zr * (r3[0] * u + r3[1] * v + r3[2])).astype(np.float32)


def _refine(gl: np.ndarray, gr: np.ndarray, disp: np.ndarray, rounds: int, window: int = 7) -> np.ndarray:
    """Sub-pixel refinement of a left disparity map (pixels, NaN = none) on a rectified pair of grey images: Lucas-
    Kanade steps on ``window`` x ``window`` patches, the right image warped by each pixel's own disparity (so a
    slanted surface's disparity gradient is kept). SGBM's disparities are biased by up to ~0.5 px on surfaces
    that the two views foreshorten differently (measured on the synthetic rig); this removes most of it."""
    import cv2

    L = gl.astype(np.float32)
    Rg = cv2.GaussianBlur(gr.astype(np.float32), (3, 3), 0.7)
    L = cv2.GaussianBlur(L, (3, 3), 0.7)
    gx = cv2.Sobel(Rg, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    h, w = L.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    d = disp.copy()
    valid = np.isfinite(d)
    k = (window, window)
    for _ in range(rounds):
        mx = xs - np.nan_to_num(d)
        Wr = cv2.remap(Rg, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        G = cv2.remap(gx, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        r = np.where(valid, L - Wr, 0.0).astype(np.float32)
        G = np.where(valid, G, 0.0).astype(np.float32)
        num = cv2.boxFilter(G * r, -1, k, normalize=False)
        den = cv2.boxFilter(G * G, -1, k, normalize=False)
        step = np.where(den > 1e-3 * window * window, -num / np.maximum(den, 1e-9), 0.0)
        d = np.where(valid, d + np.clip(step, -0.5, 0.5), np.nan).astype(np.float32)
    return d


def _grey(rgb: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


def _scaled_img(rgb: np.ndarray, s: float) -> np.ndarray:
    import cv2

    if s == 1:
        return rgb
    return cv2.resize(rgb, (max(1, round(rgb.shape[1] * s)), max(1, round(rgb.shape[0] * s))),
                      interpolation=cv2.INTER_AREA)


def _fuse(deps: list[np.ndarray], seen: list[np.ndarray], fb: list[float], cfg: SweepConfig
          ) -> tuple[np.ndarray, np.ndarray]:
    """Fuse per-view depths [V][h, w] (m, NaN = none) and in-view masks (bool) into depth and confidence (see the
    module docstring)."""
    Z = np.stack(deps)  # +inf: a vote that contradicts every depth (the colour check)
    ok = ~np.isnan(Z) & np.stack(seen)
    fbv = np.asarray(fb, np.float64)[:, None, None]
    with np.errstate(all="ignore"):
        Zm = np.where(ok & np.isfinite(Z), Z, np.nan)
        med = _nanmedian(Zm)
        agree = ok & (np.abs(fbv / Z - fbv / med[None]) <= cfg.sgbm_agree_px)  # disparity difference, pixels
        w = np.where(agree, fbv ** 2, 0.0)  # depth variance ~ (z^2 / (f B))^2: precision weights (f B)^2
        depth = (w * np.where(agree, Z, 0.0)).sum(0) / w.sum(0)
        n_agree = agree.sum(0)
        conf = (1.0 - 0.5 ** n_agree) * n_agree / np.maximum(ok.sum(0), 2)
    depth = np.where(n_agree > 0, depth, np.nan)
    return depth.astype(np.float32), np.clip(conf, 0.0, 1.0).astype(np.float32)


def _nanmedian(Z: np.ndarray) -> np.ndarray:
    """Median over axis 0 ignoring NaN (NaN where all are), without numpy's all-NaN warning."""
    if len(Z) == 1:
        return Z[0]
    s = np.sort(Z, axis=0)  # NaN last
    n = np.isfinite(Z).sum(0)
    lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(s, np.maximum(n // 2, 0)[None], 0)[0]
    return np.where(n > 0, (lo + hi) / 2, np.nan)


def _colour_ok(ref_rgb: np.ndarray, K: np.ndarray, box: tuple[int, int, int, int], z: np.ndarray,
               src_rgb: np.ndarray, K_src: np.ndarray, src_from_ref: np.ndarray, tol: float) -> np.ndarray:
    """Whether the box pixels' colour (RGB in [0, 1]) lies within ``tol`` (L1 over the channels) of the range of
    colours in the 3 x 3 neighbourhood of where depth ``z`` [h, w] (m) projects them in the source view: a thin
    foreground part (a finger) matched at the depth of the texture behind it lands on another colour there."""
    import cv2

    x0, y0, x1, y1 = box
    ys, xs = np.mgrid[y0:y1, x0:x1]
    X = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones(xs.shape)], -1) * z[..., None]
    Xs = X @ src_from_ref[:3, :3].T + src_from_ref[:3, 3]
    zs = np.where(Xs[..., 2] > 1e-6, Xs[..., 2], np.nan)
    mu = (Xs[..., 0] / zs * K_src[0, 0] + K_src[0, 2]).astype(np.float32)
    mv = (Xs[..., 1] / zs * K_src[1, 1] + K_src[1, 2]).astype(np.float32)
    src = src_rgb.astype(np.float32) / 255.0
    k = np.ones((3, 3), np.uint8)
    nan3 = (float("nan"),) * 3
    hi = cv2.remap(cv2.dilate(src, k), mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=nan3)
    lo = cv2.remap(cv2.erode(src, k), mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=nan3)
    ref = ref_rgb[y0:y1, x0:x1].astype(np.float32) / 255.0
    out = (np.maximum(ref - hi, 0) + np.maximum(lo - ref, 0)).sum(-1)
    return ~(out > tol)  # NaN (outside the source) is not a contradiction


def _smooth(depth: np.ndarray, conf: np.ndarray, radius: int, tol: float = 0.01) -> np.ndarray:
    """Edge-preserving mean of the confident depths (conf >= 0.5) within ``radius`` pixels that differ from
    the centre's by less than ``tol`` (relative): SGBM's disparities are quantised and pixel-locked; the mean
    over a surface patch is closer to it (pixels without confidence are unchanged)."""
    if radius <= 0:
        return depth
    h, w = depth.shape
    good = (conf >= 0.5) & np.isfinite(depth)
    z = np.where(good, depth, np.nan).astype(np.float64)
    pad = np.pad(z, radius, constant_values=np.nan)
    acc = np.zeros((h, w))
    cnt = np.zeros((h, w))
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            q = pad[radius + dy:radius + dy + h, radius + dx:radius + dx + w]
            m = np.abs(q - z) < tol * z  # False where either is NaN
            acc += np.where(m, q, 0.0)
            cnt += m
    return np.where(good & (cnt > 0), acc / np.maximum(cnt, 1), depth).astype(np.float32)


def _edges(depth: np.ndarray, tol: float, radius: int) -> np.ndarray:
    """Pixels within ``radius`` px of a depth discontinuity: the max / min of the depths in the
    ``2 radius + 1`` window exceeds ``1 + tol``, or a neighbouring pixel differs by more than ``tol / 3``
    (relative), or within 2 px of a pixel without depth. There SGBM's windows straddle a foreground edge and
    fatten it (bool, like ``depth``); a smooth slant (the table at a grazing angle) changes less than that; a
    textureless part (a hand) has no depth and the texture behind its edge would be given to it."""
    import cv2

    if tol <= 0:
        return np.zeros(depth.shape, bool)
    z = np.nan_to_num(depth, nan=0.0).astype(np.float32)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    hi = cv2.dilate(z, k)
    lo = cv2.erode(np.where(z > 0, z, np.float32(1e9)), k)
    jump = np.zeros(depth.shape, bool)
    with np.errstate(invalid="ignore"):
        jx = np.abs(z[:, 1:] - z[:, :-1]) > tol / 3 * np.fmin(z[:, 1:], z[:, :-1])
        jy = np.abs(z[1:] - z[:-1]) > tol / 3 * np.fmin(z[1:], z[:-1])
    jx &= (z[:, 1:] > 0) & (z[:, :-1] > 0)
    jy &= (z[1:] > 0) & (z[:-1] > 0)
    jump[:, 1:] |= jx
    jump[:, :-1] |= jx
    jump[1:] |= jy
    jump[:-1] |= jy
    holes = cv2.dilate((z <= 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # a textureless part's edge
    return (hi > lo * (1 + tol)) | (cv2.dilate(jump.astype(np.uint8), k) > 0) | holes


def _box(region: np.ndarray | None, shape: tuple[int, int], margin: int) -> tuple[int, int, int, int] | None:
    H, W = shape
    if region is None:
        return 0, 0, W, H
    ys, xs = np.nonzero(region)
    if len(ys) == 0:
        return None
    return (max(0, xs.min() - margin), max(0, ys.min() - margin), min(W, xs.max() + margin + 1),
            min(H, ys.max() + margin + 1))


def _seen_mask(pair: _Pair, box: tuple[int, int, int, int], depth_guess: float) -> np.ndarray:
    """Whether the source view sees the box pixels at all (their ray at ``depth_guess`` m lands in its image)."""
    x0, y0, x1, y1 = box
    ys, xs = np.mgrid[y0:y1, x0:x1]
    K = pair.K
    X = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs, float)], -1) * depth_guess
    # src_from_ref translation: t = -R b, b = baseline vector = Rr[0] * B
    t = -pair.R @ (pair.Rr[0] * pair.B)
    Xs = X @ pair.R.T + t
    z = Xs[..., 2]
    u = Xs[..., 0] / np.maximum(z, 1e-9) * pair.Ks[0, 0] + pair.Ks[0, 2]
    v = Xs[..., 1] / np.maximum(z, 1e-9) * pair.Ks[1, 1] + pair.Ks[1, 2]
    h, w = pair.src.shape[:2]
    return (z > 0) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)


def sgbm_depth(ref_rgb: np.ndarray, K: np.ndarray, sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
               cfg: SweepConfig, depth_range: tuple[float, float] | None = None,
               region: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (m, NaN = none) and confidence [0, 1] of the reference image [H, W, 3] (intrinsics K [3, 3]) from
    source views ``(rgb, K_src, src_from_ref [4, 4])`` by rectified SGBM, coarse to fine.

    ``region`` (bool [H, W], None = every pixel): where the full-resolution pass runs; outside it
    ``cfg.background`` decides ('coarse': the coarse pass's depth and confidence, upsampled; 'none': NaN, 0).
    """
    import cv2

    if not sources:
        raise InputError("sgbm stereo needs at least one source view besides the reference")
    H, W = ref_rgb.shape[:2]
    z_lo, z_hi = depth_range or (cfg.min_depth, cfg.max_depth)
    s = cfg.sgbm_coarse
    # coarse: every pixel, the whole depth range
    coarse = [_Pair(ref_rgb, K, rgb, Ks, T, s) for rgb, Ks, T in sources]
    hc, wc = coarse[0].ref.shape[:2]
    cbox = (0, 0, wc, hc)
    deps, seens = [], []
    for p in coarse:
        deps.append(p.depth(p.match(cbox, *p.disparities(z_lo, z_hi), cfg)))
        seens.append(_seen_mask(p, cbox, math.sqrt(z_lo * z_hi)))
    # the left-right and agreement tolerances are in pixels of the level's own resolution
    d_c, c_c = _fuse(deps, seens, [p.f * p.B for p in coarse], cfg)
    d_bg = cv2.resize(d_c, (W, H), interpolation=cv2.INTER_NEAREST)
    c_bg = cv2.resize(c_c, (W, H), interpolation=cv2.INTER_NEAREST)
    if s >= 1:
        box = None
        d_out, c_out = d_bg, c_bg
    else:
        box = _box(region, (H, W), cfg.sgbm_block + 2)
        d_out = d_bg.copy() if region is not None else np.full((H, W), np.nan, np.float32)
        c_out = c_bg.copy() if region is not None else np.zeros((H, W), np.float32)
    if box is not None:
        x0, y0, x1, y1 = box
        # the fine pass's depth range: the confident coarse depths in the region (2nd..98th percentile, widened
        # by 10 %); the whole range where the coarse pass found too few
        reg = region if region is not None else np.ones((H, W), bool)
        zc = d_bg[reg & np.isfinite(d_bg) & (c_bg >= 0.5)]
        if len(zc) >= 20:
            lo_f = max(z_lo, float(np.percentile(zc, 2)) / 1.1)
            hi_f = min(z_hi, float(np.percentile(zc, 98)) * 1.1)
        else:
            lo_f, hi_f = z_lo, z_hi
        # a view with a much longer baseline than the shortest matches at 1/2 resolution: its disparity per unit
        # of depth is still as large, and its cost (pixels x disparity range) is 1/8
        B = [float(np.linalg.norm(T[:3, 3])) for _, _, T in sources]
        deps, seens, fbs = [], [], []
        for (rgb, Ks, T), b in zip(sources, B, strict=True):
            sv = 1.0 if b <= 1.5 * min(B) else 0.5
            p = _Pair(ref_rgb, K, rgb, Ks, T, sv)
            bx = box if sv == 1 else (int(x0 * sv), int(y0 * sv), max(int(x0 * sv) + 1, math.ceil(x1 * sv)),
                                      max(int(y0 * sv) + 1, math.ceil(y1 * sv)))
            z = p.depth(p.match(bx, *p.disparities(lo_f, hi_f), cfg))
            sn = _seen_mask(p, bx, math.sqrt(lo_f * hi_f))
            if sv != 1:  # back to the box's pixels (nearest)
                iy = np.clip(((np.arange(y0, y1) + 0.5) * sv).astype(int) - bx[1], 0, z.shape[0] - 1)
                ix = np.clip(((np.arange(x0, x1) + 0.5) * sv).astype(int) - bx[0], 0, z.shape[1] - 1)
                z, sn = z[np.ix_(iy, ix)], sn[np.ix_(iy, ix)]
            if cfg.sgbm_colour > 0:  # a vote whose colour does not match the source contradicts, not abstains
                z = np.where(_colour_ok(ref_rgb, K, box, z, rgb, Ks, T, cfg.sgbm_colour), z, np.inf)
            deps.append(z)
            seens.append(sn)
            fbs.append(p.f * p.B)
        d_f, c_f = _fuse(deps, seens, fbs, cfg)
        c_f = np.where(_edges(d_f, cfg.sgbm_edge, cfg.sgbm_block), 0.0, c_f).astype(np.float32)
        d_f = _smooth(d_f, c_f, cfg.sgbm_smooth)
        if region is None:
            d_out[y0:y1, x0:x1], c_out[y0:y1, x0:x1] = d_f, c_f
        else:
            rb = region[y0:y1, x0:x1]
            d_out[y0:y1, x0:x1] = np.where(rb, d_f, d_out[y0:y1, x0:x1])
            c_out[y0:y1, x0:x1] = np.where(rb, c_f, c_out[y0:y1, x0:x1])
    if region is not None and cfg.background == "none":
        d_out, c_out = np.where(region, d_out, np.nan), np.where(region, c_out, 0.0)
    c_out = np.where(np.isfinite(d_out), c_out, 0.0)
    return d_out.astype(np.float32), c_out.astype(np.float32)
