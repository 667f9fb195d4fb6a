"""DaS-style tracking videos: points coloured by where they sit in the first frame's camera, splatted per frame.

Diffusion as Shader (DaS) conditions its video model on a "tracking video": every tracked 3D point keeps one
colour for the whole clip, the colour being its normalised ``(u, v, depth)`` in the first frame, and is drawn
at its position in each frame. hoicap's per-frame points have **no track identity across frames** (each frame
is its own sample of the hand and object surfaces), so the honest analogue used here is: a point of frame
``t`` is coloured by projecting its world position into the **first frame's camera**,

    colour = (u0 / W, v0 / H, (1/z0 - 1/z_far) / (1/z_near - 1/z_far))      (each clipped to [0, 1])

where ``(u0, v0, z0)`` is the point in camera 0 and ``z_near``, ``z_far`` are the nearest and farthest
in-front-of-camera-0 depth of all real points of the clip (one normalisation per clip, so a world position
has the same colour in every frame; a point behind camera 0 has no first-frame pixel and is drawn white). A
surface that stays put keeps its colour; a moving hand changes colour as it moves through camera 0's frustum
(DaS's tracked points would keep theirs: that identity is what hoicap's points do not have). The point is
then drawn in its own frame's camera as a disc of ``point_radius_px``, nearest point on top (a z-buffer over
the splats: the same as drawing far first and near last), on black.
Label 0 (unused padding of a condition clip) is skipped.
"""

from __future__ import annotations

import numpy as np

from hoicap.errors import InputError


def _disc_offsets(radius: int) -> np.ndarray:
    """Integer pixel offsets [M, 2] (du, dv) of a disc of ``radius`` px (radius 0 = the pixel itself)."""
    r = int(radius)
    du, dv = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
    keep = du**2 + dv**2 <= r * r
    return np.stack([du[keep], dv[keep]], axis=1)


def _to_cam(cam_from_world: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    return xyz @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]


def first_frame_colors(points_world: np.ndarray, valid: np.ndarray, K: np.ndarray, cam_from_world0: np.ndarray,
                       image_size: tuple[int, int]) -> np.ndarray:
    """Colours float64 [T, P, 3] in [0, 1] of world points [T, P, 3]: (u/W, v/H, normalised 1/z) in camera 0.

    ``valid`` [T, P] bool marks the real points; only they set the clip's inverse-depth range.
    """
    W, H = image_size
    T, P, _ = points_world.shape
    pc = _to_cam(cam_from_world0, points_world.reshape(-1, 3))
    z = pc[:, 2]
    front = z > 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / z + K[0, 2]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2]
        inv = np.where(front, 1.0 / z, 0.0)
    ref = valid.reshape(-1) & front
    lo, hi = (float(inv[ref].min()), float(inv[ref].max())) if ref.any() else (0.0, 1.0)
    blue = (inv - lo) / (hi - lo) if hi > lo else np.ones_like(inv)
    rgb = np.clip(np.nan_to_num(np.stack([u / W, v / H, blue], axis=1), nan=0.0), 0.0, 1.0)
    rgb[~front] = 1.0  # no pixel in camera 0: white (documented)
    return rgb.reshape(T, P, 3)


def tracking_frames(points_world: np.ndarray, labels: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray,
                    image_size: tuple[int, int], point_radius_px: int = 2) -> np.ndarray:
    """Render a DaS-style tracking video of per-frame world points.

    Shapes: ``points_world`` float [T, P, 3] (m, world frame), ``labels`` uint8 [T, P] (0 = unused, skipped),
    ``K`` [3, 3] pixels of ``image_size = (W, H)``, ``cam_from_world`` [T, 4, 4] (OpenCV axes). Returns uint8
    [T, H, W, 3]: black background, each real point a disc of ``point_radius_px`` px coloured by its
    first-frame-camera (u/W, v/H, 1/z) (see the module docstring), the nearest point winning each pixel.
    Pixel centres are at integer coordinates (OpenCV): a point projecting to (u, v) fills pixel
    ``(round(u), round(v))`` and its disc.
    """
    pts = np.asarray(points_world, dtype=np.float64)
    labels = np.asarray(labels)
    K = np.asarray(K, dtype=np.float64)
    poses = np.asarray(cam_from_world, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise InputError(f"points_world must be [T, P, 3], got {pts.shape}")
    T, P, _ = pts.shape
    if labels.shape != (T, P):
        raise InputError(f"labels must be [T, P] = [{T}, {P}], got {labels.shape}")
    if K.shape != (3, 3):
        raise InputError(f"K must be [3, 3], got {K.shape}")
    if poses.shape != (T, 4, 4) or not np.all(np.isfinite(poses)):
        raise InputError(f"cam_from_world must be finite [T, 4, 4] = [{T}, 4, 4], got {poses.shape}")
    W, H = int(image_size[0]), int(image_size[1])
    if W <= 0 or H <= 0:
        raise InputError(f"image_size must be (width, height) > 0, got {image_size}")
    if point_radius_px < 0:
        raise InputError(f"point_radius_px must be >= 0, got {point_radius_px}")
    valid = (labels != 0) & np.all(np.isfinite(pts), axis=2)
    pts = np.where(valid[..., None], pts, 0.0)
    colors = np.rint(first_frame_colors(pts, valid, K, poses[0], (W, H)) * 255).astype(np.uint8)
    offsets = _disc_offsets(point_radius_px)
    out = np.zeros((T, H, W, 3), dtype=np.uint8)
    for t in range(T):
        keep = valid[t]
        pc = _to_cam(poses[t], pts[t][keep])
        col = colors[t][keep]
        z = pc[:, 2]
        front = z > 1e-9
        pc, z, col = pc[front], z[front], col[front]
        if not len(z):
            continue
        u = np.rint(K[0, 0] * pc[:, 0] / z + K[0, 2]).astype(np.int64)
        v = np.rint(K[1, 1] * pc[:, 1] / z + K[1, 2]).astype(np.int64)
        uu = (u[:, None] + offsets[None, :, 0]).ravel()
        vv = (v[:, None] + offsets[None, :, 1]).ravel()
        zz = np.repeat(z, len(offsets))
        idx = np.repeat(np.arange(len(z)), len(offsets))
        inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        pix, zz, idx = (vv * W + uu)[inside], zz[inside], idx[inside]
        order = np.lexsort((zz, pix))  # by pixel, then nearest first
        pix, idx = pix[order], idx[order]
        first = np.ones(len(pix), dtype=bool)
        first[1:] = pix[1:] != pix[:-1]
        frame = out[t].reshape(-1, 3)
        frame[pix[first]] = col[idx[first]]
    return out
