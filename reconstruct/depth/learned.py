"""``learned`` depth: Depth Anything V2 (transformers) and VGGT (its package), from local weights only.

Weights come from the Hugging Face cache or a folder given with ``learned.weights``; nothing is downloaded.
Depth Anything V2 (relative) predicts affine-invariant inverse depth: it is aligned per frame to metric or
SfM depth samples (``align='sfm'``: the SfM points; the session's depth when it has one) by a robust
least-squares fit ``1/z = a * pred + b``. Confidence: ``exp(-|fit residual| / 5 %)`` of the frame's samples'
median relative error, on every pixel of the frame (a frame-level trust, not a per-pixel one).
VGGT (``vggt.models.vggt.VGGT``, run on chunks of frames jointly, images resized as its
``load_and_preprocess_images``: width 518, height a multiple of 14, centre-cropped to 518) predicts depth up
to one scale per chunk: it is aligned to the sensor depth / SfM points by a robust median ratio. Its
confidence ``1 + exp(x)`` (>= 1) maps to ``1 - 1 / conf = sigmoid(x)`` in [0, 1) (``learned.confidence='map'``),
or to its percentile rank within the frame (``'percentile'``, as VGGT's own GLB export filters).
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


VGGT_INSTALL = "pip install git+https://github.com/facebookresearch/vggt"


def vggt_enable() -> str:
    from hoicap.env import hf_cache_dir

    return (f"{VGGT_INSTALL} (no PyPI release: `pip download vggt` finds none), then put {VGGT_REPO} into "
            f"{hf_cache_dir()} (`huggingface-cli download {VGGT_REPO}` on a machine with hub access) or pass "
            "learned.weights=FOLDER")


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


def vggt_confidence_percentile(conf: np.ndarray) -> np.ndarray:
    """VGGT's confidence [H, W] -> its rank within the frame in [0, 1] (0.5 = the frame's median)."""
    c = np.asarray(conf, dtype=np.float64)
    flat = c.ravel()
    order = np.argsort(flat, kind="stable")
    rank = np.empty(len(flat))
    rank[order] = np.arange(len(flat))
    return (rank / max(len(flat) - 1, 1)).reshape(c.shape).astype(np.float32)


def load_vggt(weights: str = "", device: str = "auto") -> Any:
    """``vggt.models.vggt.VGGT`` from a local folder or the Hugging Face cache (``config.json`` +
    ``model.safetensors`` as ``from_pretrained`` reads, or a bare ``model.pt`` state dict)."""
    try:
        from vggt.models.vggt import VGGT
    except ImportError:
        raise MissingDependencyError("VGGT (the vggt package)", vggt_enable()) from None
    path = find_weights("vggt", weights)
    if path is None:
        raise MissingDependencyError("VGGT weights", vggt_enable())
    if (path / "model.pt").is_file() and not (path / "config.json").is_file():
        import torch

        model = VGGT()
        model.load_state_dict(torch.load(path / "model.pt", map_location="cpu", weights_only=True))
    else:
        model = VGGT.from_pretrained(str(path), local_files_only=True)
    return model.eval().to(_torch_device(device))


def _torch_device(name: str) -> Any:
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("learned.device=cuda: torch sees no CUDA device here")
    return torch.device("cuda" if name in ("auto", "cuda") and torch.cuda.is_available() else "cpu")


def vggt_geometry(H: int, W: int, size: int = 518) -> tuple[int, int, int]:
    """(h, w, top): VGGT's input size for an [H, W] image (``load_and_preprocess_images``, mode 'crop': width
    ``size``, height scaled and rounded to a multiple of 14, centre-cropped to ``size``) and the crop's top row."""
    h = round(H * (size / W) / 14) * 14
    top = max(0, (h - size) // 2)
    return h, size, top


def vggt_preprocess(frames: list[np.ndarray], size: int = 518) -> Any:
    """RGB uint8 frames (one size) -> float tensor [S, 3, h, w] in [0, 1] as VGGT's loader makes them."""
    import cv2
    import torch

    H, W = frames[0].shape[:2]
    h, w, top = vggt_geometry(H, W, size)
    ims = [cv2.resize(f, (w, h), interpolation=cv2.INTER_CUBIC)[top:top + min(h, size)] for f in frames]
    return torch.from_numpy(np.stack(ims).astype(np.float32) / 255.0).permute(0, 3, 1, 2).contiguous()


def vggt_run(model: Any, frames: list[np.ndarray], device: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (VGGT's units) and raw confidence (1 + exp(x)) [S, H, W] of RGB frames at their own size: VGGT's
    ``depth`` [1, S, h, w, 1] and ``depth_conf`` [1, S, h, w] mapped back through the resize and crop (NaN /
    1 outside the crop)."""
    import cv2
    import torch

    H, W = frames[0].shape[:2]
    h, w, top = vggt_geometry(H, W)
    x = vggt_preprocess(frames)
    dev = device or next(iter(model.parameters())).device
    with torch.no_grad():
        if dev.type == "cuda":
            dtype = torch.bfloat16 if torch.cuda.get_device_capability(dev)[0] >= 8 else torch.float16
            with torch.autocast("cuda", dtype=dtype):
                pred = model(x.to(dev))
        else:
            pred = model(x.to(dev))
    depth = pred["depth"].float().cpu().numpy()[0, ..., 0]
    conf = pred["depth_conf"].float().cpu().numpy()[0]
    if depth.shape[1:] != (min(h, 518), w):
        raise InputError(f"VGGT returned depth of shape {depth.shape}, expected [S, {min(h, 518)}, {w}]")
    full_d = np.full((len(frames), h, w), np.nan, np.float32)
    full_c = np.ones((len(frames), h, w), np.float32)
    full_d[:, top:top + depth.shape[1]] = depth
    full_c[:, top:top + depth.shape[1]] = conf
    # nearest for the depth (no mixing across edges), linear for the confidence
    d = np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_NEAREST) for f in full_d])
    c = np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_LINEAR) for f in full_c])
    return d, np.maximum(c, 1.0)


def align_scale(pred: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """Scale ``s`` with ``z ~ s * pred`` for samples of a prediction and reference depths [N] (median of
    ratios, then the mean of those within 3 MADs) and the samples' median relative error after it."""
    p, z = np.asarray(pred, np.float64), np.asarray(z, np.float64)
    ok = np.isfinite(p) & (p > 0) & np.isfinite(z) & (z > 0)
    if ok.sum() < 10:
        raise InputError(f"learned depth: {int(ok.sum())} reference depth samples, need >= 10 to align the scale")
    r = z[ok] / p[ok]
    med = np.median(r)
    mad = np.median(np.abs(r - med)) + 1e-12
    s = float(np.mean(r[np.abs(r - med) <= 3 * mad]))
    return s, float(np.median(np.abs(s * p[ok] - z[ok]) / z[ok]))


def _reference_samples(session: Session, camera: str, i: int, k: int, writer: Any, pts: np.ndarray | None,
                       cfg: LearnedConfig, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Metric (sensor) or SfM depth samples (pixels uv [N, 2], depth z [N]) of scan frame k to align to."""
    from hoicap.geometry import project_points

    if session.camera(camera).has_depth:
        d = session.depth(camera, i)
        vv, uu = np.nonzero(np.isfinite(d))
        return np.stack([uu, vv], 1).astype(float), d[vv, uu].astype(float)
    if pts is not None and np.isfinite(writer.cam_from_world[k]).all():
        uv, z = project_points(np.asarray(writer.doc.K), writer.cam_from_world[k], pts)
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < shape[1]) & (uv[:, 1] < shape[0])
        return uv[ok], z[ok]
    raise InputError(f"learned depth with align={cfg.align!r} needs SfM points or sensor depth for frame {i}; "
                     "use --poses sfm, or learned.align='none' for relative depth")


def vggt_depth(session: Session, camera: str, frames: list[int], cfg: LearnedConfig, writer: Any,
               model: Any = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: VGGT depth (chunks of ``cfg.chunk`` frames run jointly), scale-aligned per chunk to the
    sensor depth / SfM points of its frames, and its confidence mapped to [0, 1] (``cfg.confidence``)."""
    model = model or load_vggt(cfg.weights, cfg.device)
    pts = _sfm_points(writer, cfg)
    for c0 in range(0, len(frames), cfg.chunk):
        ks = list(range(c0, min(len(frames), c0 + cfg.chunk)))
        rgbs = [session.rgb(camera, frames[k]) for k in ks]
        depth, conf = vggt_run(model, rgbs)
        if cfg.align == "none":
            s = np.nan  # relative depth only: no metric points
        else:
            p, z = [], []
            for j, k in enumerate(ks):
                uv, zk = _reference_samples(session, camera, frames[k], k, writer, pts, cfg, rgbs[0].shape[:2])
                u = np.clip(np.rint(uv[:, 0]).astype(int), 0, depth.shape[2] - 1)
                v = np.clip(np.rint(uv[:, 1]).astype(int), 0, depth.shape[1] - 1)
                p.append(depth[j][v, u])
                z.append(zk)
            s, _ = align_scale(np.concatenate(p), np.concatenate(z))
        for j in range(len(ks)):
            c01 = vggt_confidence(conf[j]) if cfg.confidence == "map" else vggt_confidence_percentile(conf[j])
            d = (depth[j] * s).astype(np.float32)
            yield d, np.where(np.isfinite(d), c01, 0.0).astype(np.float32)


def _sfm_points(writer: Any, cfg: LearnedConfig) -> np.ndarray | None:
    model_dir = writer.root / "sfm" / "model"
    if cfg.align == "sfm" and (model_dir / "points3D.bin").is_file():
        import pycolmap

        return np.array([p.xyz for p in pycolmap.Reconstruction(str(model_dir)).points3D.values()])
    return None


def learned_depth(session: Session, camera: str, frames: list[int], cfg: LearnedConfig, writer: Any,
                  model: Any = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: aligned learned depth and confidence (Depth Anything V2, or VGGT through its package)."""
    if cfg.model == "vggt":
        yield from vggt_depth(session, camera, frames, cfg, writer, model)
        return
    model = model or load_depth_anything(cfg.weights)
    pts = _sfm_points(writer, cfg)
    for k, i in enumerate(frames):
        rgb = session.rgb(camera, i)
        pred = relative_inverse_depth(model, rgb)
        if cfg.align == "none":
            yield np.full(pred.shape, np.nan, np.float32), np.zeros(pred.shape, np.float32)
            continue
        uv, z = _reference_samples(session, camera, i, k, writer, pts, cfg, rgb.shape[:2])
        depth, err = align_inverse_depth(pred, uv, z)
        yield depth, np.full(pred.shape, np.exp(-err / 0.05), np.float32)
