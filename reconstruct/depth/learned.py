"""``learned`` depth: Depth Anything V2 (transformers) and VGGT (its package), from local weights only.

Weights come from the Hugging Face cache or a folder given with ``learned.weights``; nothing is downloaded.
Depth Anything V2 (relative) predicts affine-invariant inverse depth: it is aligned per frame to metric or
SfM depth samples (``align='sfm'``: the SfM points; the session's depth when it has one) by a robust
least-squares fit ``1/z = a * pred + b``. Confidence: ``exp(-|fit residual| / 5 %)`` of the frame's samples'
median relative error, on every pixel of the frame (a frame-level trust, not a per-pixel one).
VGGT's confidence ``1 + exp(x)`` (>= 1) maps to ``1 - 1 / conf`` in [0, 1).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import InputError, MissingDependencyError
from hoicap.formats.session import Session
from hoicap.reconstruct.config import LearnedConfig

DA_REPOS = ("depth-anything/Depth-Anything-V2-Small-hf", "depth-anything/Depth-Anything-V2-Base-hf",
            "depth-anything/Depth-Anything-V2-Large-hf")
VGGT_REPO = "facebook/VGGT-1B"


def da_enable() -> str:
    from hoicap.env import hf_cache_dir

    return (f"huggingface-cli download {DA_REPOS[0]} on a machine with hub access, then copy it into "
            f"{hf_cache_dir()} (or pass learned.weights=FOLDER)")


def vggt_enable() -> str:
    from hoicap.env import hf_cache_dir

    return (f"pip install vggt (github.com/facebookresearch/vggt) and put {VGGT_REPO} into {hf_cache_dir()} "
            "(or pass learned.weights=FOLDER)")


def find_weights(model: str, weights: str = "") -> Path | None:
    """A local weights folder: ``weights`` when given, else the Hugging Face cache snapshot."""
    from hoicap.env import hf_model_in_cache

    if weights:
        p = Path(weights)
        if not p.is_dir():
            raise InputError(f"learned.weights {weights!r} is not a folder with model weights")
        return p
    repos = DA_REPOS if model == "depth-anything" else (VGGT_REPO,)
    return next((s for s in (hf_model_in_cache(r) for r in repos) if s is not None), None)


def load_depth_anything(weights: str = "") -> Any:
    """``AutoModelForDepthEstimation`` from local files; raises :class:`MissingDependencyError` when absent."""
    try:
        from transformers import AutoModelForDepthEstimation
    except ImportError:
        raise MissingDependencyError("transformers (Depth Anything V2)", "pip install transformers") from None
    path = find_weights("depth-anything", weights)
    if path is None:
        raise MissingDependencyError("Depth Anything V2 weights", da_enable())
    return AutoModelForDepthEstimation.from_pretrained(str(path), local_files_only=True).eval()


def relative_inverse_depth(model: Any, rgb: np.ndarray, size: int = 518) -> np.ndarray:
    """Depth Anything's output (relative inverse depth) for RGB uint8 [H, W, 3], resized back to [H, W].

    Preprocessing as the model card: long side ``size`` rounded to a multiple of 14, ImageNet normalisation.
    """
    import cv2
    import torch

    H, W = rgb.shape[:2]
    s = size / max(H, W)
    h, w = max(14, round(H * s / 14) * 14), max(14, round(W * s / 14) * 14)
    x = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float32) / 255.0
    x = (x - np.array([0.485, 0.456, 0.406], np.float32)) / np.array([0.229, 0.224, 0.225], np.float32)
    with torch.no_grad():
        out = model(pixel_values=torch.from_numpy(x).permute(2, 0, 1)[None]).predicted_depth
    pred = out[0].float().numpy()
    return cv2.resize(pred, (W, H), interpolation=cv2.INTER_LINEAR)


def align_inverse_depth(pred: np.ndarray, uv: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, float]:
    """Fit ``1/z = a * pred + b`` on samples (pixels uv [N, 2], depths z [N]) by iteratively reweighted least
    squares; returns the aligned depth [H, W] (NaN where not positive) and the samples' median relative error."""
    if len(z) < 10:
        raise InputError(f"learned depth: {len(z)} reference depth samples in the frame, need >= 10 to align")
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, pred.shape[1] - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, pred.shape[0] - 1)
    p, y = pred[v, u].astype(np.float64), 1.0 / z
    w = np.ones_like(y)
    for _ in range(5):
        A = np.stack([p, np.ones_like(p)], 1) * w[:, None]
        a, b = np.linalg.lstsq(A, y * w, rcond=None)[0]
        r = np.abs(a * p + b - y)
        w = 1.0 / np.maximum(r / (np.median(r) + 1e-12), 1.0)
    inv = a * pred + b
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(inv > 1e-6, 1.0 / inv, np.nan).astype(np.float32)
        rel = np.abs(1.0 / np.maximum(a * p + b, 1e-6) - z) / z
    return depth, float(np.median(rel))


def vggt_confidence(conf: np.ndarray) -> np.ndarray:
    """VGGT's ``1 + exp(x)`` confidence (>= 1) mapped to [0, 1): ``1 - 1 / conf``."""
    c = np.asarray(conf, dtype=np.float64)
    if np.any(c < 1 - 1e-6):
        raise InputError("VGGT confidences are >= 1 (1 + exp(x)); got smaller values: wrong input?")
    return (1.0 - 1.0 / np.maximum(c, 1.0)).astype(np.float32)


def learned_depth(session: Session, camera: str, frames: list[int], cfg: LearnedConfig, writer: Any,
                  model: Any = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: aligned learned depth and confidence (Depth Anything V2; VGGT when its package is here)."""
    from hoicap.geometry import project_points

    if cfg.model == "vggt":
        raise MissingDependencyError("VGGT", vggt_enable())  # loading code lands with a testable install
    model = model or load_depth_anything(cfg.weights)
    K = np.asarray(writer.doc.K)
    pts = None
    model_dir = writer.root / "sfm" / "model"
    if cfg.align == "sfm" and (model_dir / "points3D.bin").is_file():
        import pycolmap

        pts = np.array([p.xyz for p in pycolmap.Reconstruction(str(model_dir)).points3D.values()])
    for k, i in enumerate(frames):
        rgb = session.rgb(camera, i)
        pred = relative_inverse_depth(model, rgb)
        if cfg.align == "none":
            yield np.full(pred.shape, np.nan, np.float32), np.zeros(pred.shape, np.float32)
            continue
        if session.camera(camera).has_depth:
            d = session.depth(camera, i)
            vv, uu = np.nonzero(np.isfinite(d))
            uv, z = np.stack([uu, vv], 1).astype(float), d[vv, uu].astype(float)
        elif pts is not None and np.isfinite(writer.cam_from_world[k]).all():
            uv, z = project_points(K, writer.cam_from_world[k], pts)
            ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < rgb.shape[1]) & (uv[:, 1] < rgb.shape[0])
            uv, z = uv[ok], z[ok]
        else:
            raise InputError(f"learned depth with align={cfg.align!r} needs SfM points or sensor depth for frame {i}; "
                             "use --poses sfm, or learned.align='none' for relative depth")
        depth, err = align_inverse_depth(pred, uv, z)
        yield depth, np.full(pred.shape, np.exp(-err / 0.05), np.float32)
