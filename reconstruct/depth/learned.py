"""``learned`` depth: Depth Anything V2 and Depth Pro (transformers), and VGGT (its package).

Weights come from a folder (``learned.weights``), the Hugging Face cache, or are fetched into the cache on first
use when online (``huggingface_hub.snapshot_download``, its progress bars; ``learned.repo`` picks the repository);
``learned.offline`` / ``--offline`` or ``HF_HUB_OFFLINE=1`` never try, and a missing model is then one line
naming the command that gets it (:func:`fetch_weights`). :func:`model_entries` is what ``hoicap env`` lists.
Depth Anything V2 (relative) predicts affine-invariant inverse depth: one map ``1/z = a p + b`` for the whole
clip (the metric variants, ``depth_estimation_type='metric'``, predict metres: ``z = a p``) is fitted to the
scan's metric clues (hand-lift hands, SfM points, sensor depth;
:mod:`hoicap.reconstruct.depth.metric_fit`). Confidence, per pixel: ``exp(-ln2 x sqrt(e^2 + u^2) / 0.07)``, e
the frame's median relative clue residual, u the map's standard error at the pixel's value, 0 within 2 px of
a relative depth jump above 5 % (where the network's output blurs a hand into the table behind it).
Depth Pro (``DepthProForDepthEstimation``, :func:`depth_pro_run`) predicts metric depth and the horizontal field
of view: its depth is kind 'metric' (a scale-only fit to the clues, as the Depth Anything metric variants) with
the same confidence (it has no confidence output); its focal length per frame is recorded per clip
(:func:`focal_record`) and compared with the scan's K.
VGGT (``vggt.models.vggt.VGGT``, run on chunks of frames jointly, images resized as its
``load_and_preprocess_images``: width 518, height a multiple of 14, centre-cropped to 518) predicts depth up
to one scale per chunk: each chunk's scale is fitted to its frames' metric clues as Depth Anything's map. Its
confidence ``1 + exp(x)`` (>= 1) maps to ``1 - 1 / conf = sigmoid(x)`` in [0, 1) (``learned.confidence='map'``),
or to its percentile rank within the frame (``'percentile'``, as VGGT's own GLB export filters).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import InputError, MissingDependencyError
from hoicap.formats.session import Session
from hoicap.log import get_logger
from hoicap.reconstruct.config import LearnedConfig, MetricFitConfig

log = get_logger("reconstruct")

DA_REPOS = ("depth-anything/Depth-Anything-V2-Small-hf", "depth-anything/Depth-Anything-V2-Base-hf",
            "depth-anything/Depth-Anything-V2-Large-hf")
VGGT_REPO = "facebook/VGGT-1B"
DEPTH_PRO_REPO = "apple/DepthPro-hf"
#: the known hub repositories of each ``learned.model`` (the first is the default)
MODEL_REPOS = {"depth-anything": DA_REPOS, "depth-pro": (DEPTH_PRO_REPO,), "vggt": (VGGT_REPO,)}
#: each transformers model's name in messages
HF_MODELS = {"depth-anything": "Depth Anything V2", "depth-pro": "Depth Pro"}


def da_enable(repo: str = DA_REPOS[0]) -> str:
    from hoicap.env import hf_cache_dir

    return (f"hf download {repo} (hoicap fetches it by itself on first use when online and not --offline), or "
            f"copy a snapshot into {hf_cache_dir()} or pass learned.weights=FOLDER")


def hub_offline(offline: bool = False) -> bool:
    """Whether the model hub must not be tried: ``offline`` (``--offline`` / ``learned.offline``) or
    ``HF_HUB_OFFLINE`` set to 1 / true / yes / on (read now, not at import)."""
    return offline or os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def fetch_weights(repo: str, what: str, enable: str, offline: bool = False) -> Path:
    """The HF cache snapshot of ``repo``; fetched first with ``huggingface_hub.snapshot_download`` (its progress
    bars, the cache as usual: ``HF_HUB_CACHE`` / ``HF_HOME``, ``HF_ENDPOINT``) when absent, unless offline.
    Raises :class:`MissingDependencyError` naming ``enable`` (one line) when it is absent and cannot be fetched."""
    from hoicap.env import hf_cache_dir, hf_model_in_cache

    snap = hf_model_in_cache(repo)
    if snap is not None:
        return snap
    if hub_offline(offline):
        raise MissingDependencyError(f"{what} ({repo}; offline: not fetched)", enable)
    try:
        from huggingface_hub import snapshot_download
    except ImportError:
        raise MissingDependencyError(f"{what} (fetching needs huggingface_hub)", "pip install huggingface_hub"
                                     ) from None
    log.info("fetching %s from the model hub into %s (first use)", repo, hf_cache_dir())
    try:
        path = snapshot_download(repo, cache_dir=str(hf_cache_dir()), endpoint=os.environ.get("HF_ENDPOINT") or None,
                                 etag_timeout=10)
    except Exception as e:  # noqa: BLE001 - the hub's errors (network, HTTP, missing repo) are one line for the user
        reason = " ".join(str(e).split())[:160]
        raise MissingDependencyError(f"{what} ({repo}: fetching failed: {type(e).__name__}: {reason})", enable
                                     ) from None
    return Path(path)


VGGT_INSTALL = "pip install git+https://github.com/facebookresearch/vggt"


def vggt_enable() -> str:
    from hoicap.env import hf_cache_dir

    return (f"{VGGT_INSTALL} (no PyPI release: `pip download vggt` finds none); weights: `hf download {VGGT_REPO}` "
            f"(fetched by itself on first use when online and not --offline), a snapshot in {hf_cache_dir()} or "
            "learned.weights=FOLDER")


def find_weights(model: str, weights: str = "", repo: str = "") -> Path | None:
    """A local weights folder: ``weights`` when given, else the Hugging Face cache snapshot (of ``repo``, or of
    any of the model's known repositories)."""
    from hoicap.env import hf_model_in_cache

    if weights:
        p = Path(weights)
        if not p.is_dir():
            raise InputError(f"learned.weights {weights!r} is not a folder with model weights")
        return p
    repos = (repo,) if repo else MODEL_REPOS[model]
    return next((s for s in (hf_model_in_cache(r) for r in repos) if s is not None), None)


def weights_path(model: str, weights: str = "", repo: str = "", offline: bool = False) -> Path:
    """Where the weights are: ``weights``, the cache, or fetched now (:func:`fetch_weights`)."""
    path = find_weights(model, weights, repo)
    if path is not None:
        return path
    if model in HF_MODELS:
        repo = repo or MODEL_REPOS[model][0]
        return fetch_weights(repo, f"{HF_MODELS[model]} weights", da_enable(repo), offline)
    return fetch_weights(repo or VGGT_REPO, "VGGT weights", vggt_enable(), offline)


def present(cfg: LearnedConfig) -> Path | None:
    """The weights of ``cfg.model`` when they are here (folder or cache) and its package imports, else None:
    what makes ``--depth auto`` choose learned depth."""
    import importlib.util

    pkg = "transformers" if cfg.model in HF_MODELS else "vggt"
    if importlib.util.find_spec(pkg) is None:
        return None
    try:
        return find_weights(cfg.model, cfg.weights, cfg.repo)
    except InputError:
        return None


def model_entries() -> list[dict[str, Any]]:
    """What ``hoicap env`` lists per learned model: ``{name, used_by, available, where, enable}``; ``where`` says
    present (the folder), fetchable (the repository, on first use) or not (offline), ``enable`` how to get it."""
    import importlib.util

    has_hub = importlib.util.find_spec("huggingface_hub") is not None
    offline = hub_offline()
    out = []
    for name, model, repo, pkg, install, enable in (
            ("learned: Depth Anything V2", "depth-anything", DA_REPOS[0], "transformers", "pip install transformers",
             da_enable()),
            ("learned: Depth Pro", "depth-pro", DEPTH_PRO_REPO, "transformers", "pip install transformers",
             da_enable(DEPTH_PRO_REPO)),
            ("learned: VGGT", "vggt", VGGT_REPO, "vggt", VGGT_INSTALL, vggt_enable())):
        has_pkg = importlib.util.find_spec(pkg) is not None
        w = find_weights(model)
        if w is not None:
            where = f"present: {w}"
        elif offline:
            where = "absent; offline (HF_HUB_OFFLINE): never fetched"
        elif has_hub:
            where = f"absent; fetchable: {repo} into the HF cache on first use (needs hub access)"
        else:
            where = "absent; not fetchable (pip install huggingface_hub)"
        if not has_pkg:
            where += f"; {pkg} not installed"
        out.append({"name": name, "used_by": f"reconstruct --depth learned (learned.model={model})",
                    "available": has_pkg and w is not None, "where": where,
                    "enable": "" if has_pkg and w is not None else
                    (f"{install}; " if not has_pkg and install not in enable else "") + enable})
    return out


def load_depth_anything(weights: str = "", repo: str = "", offline: bool = False, device: str = "auto",
                        model: str = "depth-anything") -> Any:
    """``AutoModelForDepthEstimation`` of ``model`` ('depth-anything' or 'depth-pro') from a folder or the HF
    cache, fetched on first use when online (:func:`weights_path`), on ``device`` ('auto': CUDA when present);
    raises :class:`MissingDependencyError` when absent and not fetchable, :class:`InputError` when the folder
    holds another model."""
    try:
        from transformers import AutoModelForDepthEstimation
    except ImportError:
        raise MissingDependencyError(f"transformers ({HF_MODELS[model]})", "pip install transformers") from None
    path = weights_path(model, weights, repo, offline)
    net = AutoModelForDepthEstimation.from_pretrained(str(path), local_files_only=True)
    if (net.config.model_type == "depth_pro") != (model == "depth-pro"):
        raise InputError(f"learned.model={model}: the weights in {path} are a {net.config.model_type!r} model")
    return net.eval().to(_torch_device(device))


def load_depth_pro(weights: str = "", repo: str = "", offline: bool = False, device: str = "auto") -> Any:
    """``DepthProForDepthEstimation`` (default ``apple/DepthPro-hf``) as :func:`load_depth_anything` loads."""
    return load_depth_anything(weights, repo, offline, device, model="depth-pro")


def output_kind(model: Any) -> str:
    """What a Depth Anything checkpoint predicts: 'inverse-relative' (the relative variants: affine-invariant
    inverse depth) or 'metric' (the Metric-Indoor / Metric-Outdoor variants, ``depth_estimation_type='metric'``:
    depth in metres up to ``max_depth``)."""
    cfg = getattr(model, "config", None)
    return "metric" if getattr(cfg, "depth_estimation_type", "relative") == "metric" else "inverse-relative"


def relative_inverse_depth(model: Any, rgb: np.ndarray, size: int = 518) -> np.ndarray:
    """Depth Anything's output (relative inverse depth; metric depth for the metric variants,
    :func:`output_kind`) for RGB uint8 [H, W, 3], resized back to [H, W].

    Preprocessing as the model card: long side ``size`` rounded to a multiple of 14, ImageNet normalisation.
    """
    import cv2
    import torch

    H, W = rgb.shape[:2]
    s = size / max(H, W)
    h, w = max(14, round(H * s / 14) * 14), max(14, round(W * s / 14) * 14)
    x = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float32) / 255.0
    x = (x - np.array([0.485, 0.456, 0.406], np.float32)) / np.array([0.229, 0.224, 0.225], np.float32)
    dev = next(iter(model.parameters())).device
    with torch.no_grad():
        out = model(pixel_values=torch.from_numpy(x).permute(2, 0, 1)[None].to(dev)).predicted_depth
    pred = out[0].float().cpu().numpy()
    return cv2.resize(pred, (W, H), interpolation=cv2.INTER_LINEAR)


def depth_pro_input_size(model: Any) -> int:
    """Depth Pro's square input side (px): ``patch_size / min(scaled_images_ratios)`` of its config (1536 for
    ``apple/DepthPro-hf``, its image processor's size: the smallest scale is one 384 px patch)."""
    cfg = model.config
    return round(cfg.patch_size / min(cfg.scaled_images_ratios))


def fov_to_focal(fov_deg: float, width: int) -> float:
    """Focal length (px) at image width ``width`` (px) of a horizontal field of view (degrees):
    ``0.5 W / tan(fov / 2)``; NaN when the field of view is not in (0, 180)."""
    if not np.isfinite(fov_deg) or not 0.0 < fov_deg < 180.0:
        return float("nan")
    return float(0.5 * width / np.tan(np.deg2rad(fov_deg) / 2.0))


def depth_pro_run(model: Any, rgb: np.ndarray, fx_fallback: float = float("nan")) -> tuple[np.ndarray, float]:
    """Depth Pro's metric depth (m) [H, W] and focal length (px at width W; NaN without a field of view in
    (0, 180) degrees) of RGB uint8 [H, W, 3], as its image processor and ``post_process_depth_estimation``:
    normalised to [-1, 1] (mean = std = 0.5) and then resized (bilinear) to its square input; its canonical
    inverse depth p times W / f, resized back to [H, W] (bilinear) and inverted: ``z = f / (W p)``, W p / f
    clamped to [1e-4, 1e4]. Without a valid field of view f is ``fx_fallback`` (px at W: the scan's K, as
    Depth Pro's ``infer(f_px=...)``)."""
    import torch
    import torch.nn.functional as F

    H, W = rgb.shape[:2]
    S = depth_pro_input_size(model)
    x = (torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0 - 0.5) / 0.5
    x = F.interpolate(x, size=(S, S), mode="bilinear", align_corners=False)
    with torch.no_grad():
        out = model(pixel_values=x.to(next(iter(model.parameters())).device))
    fov = out.field_of_view
    f = fov_to_focal(float(fov.flatten()[0]) if fov is not None else float("nan"), W)
    inv = out.predicted_depth[:1, None].float().cpu() * (W / (f if np.isfinite(f) else fx_fallback))
    inv = F.interpolate(inv, size=(H, W), mode="bilinear", align_corners=False)[0, 0]
    return (1.0 / inv.clamp(1e-4, 1e4)).numpy().astype(np.float32), f


def focal_record(focals: list[float], fx_k: float, width: int, tol: float) -> dict[str, Any]:
    """Depth Pro's focal lengths (px at ``width``, one per frame, NaN = none) per clip: the median over the
    frames, their spread (median absolute deviation / median; 10th and 90th percentiles) and the relative
    difference to the scan's K ``fx_k`` (px at ``width``); logs a warning naming ``--intrinsics`` when it is
    above ``tol``. K itself is not changed."""
    f = np.asarray(focals, dtype=np.float64)
    ok = f[np.isfinite(f)]
    rec: dict[str, Any] = {"source": "Depth Pro's field of view: f = 0.5 W / tan(fov / 2)", "width_px": width,
                           "frames": len(f), "valid_frames": len(ok), "K_fx_px": round(float(fx_k), 2),
                           "tolerance_rel": tol}
    if not len(ok):
        return {**rec, "why": "no frame's field of view was in (0, 180) degrees: the depth used K's fx"}
    med = float(np.median(ok))
    diff = med / fx_k - 1.0
    rec.update(fx_px_median=round(med, 2), fx_px_p10_p90=[round(float(np.percentile(ok, q)), 2) for q in (10, 90)],
               spread_rel=round(float(np.median(np.abs(ok - med)) / med), 4), difference_rel=round(diff, 4),
               agrees=bool(abs(diff) <= tol))
    if not rec["agrees"]:
        log.warning("Depth Pro's focal length %.1f px (median of %d frames) differs from the scan's K fx %.1f px "
                    "by %+.0f %% (tolerance %.0f %%): check the camera's intrinsics (--intrinsics fx,fy,cx,cy); "
                    "K is kept", med, len(ok), fx_k, 100 * diff, 100 * tol)
    return rec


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


def load_vggt(weights: str = "", device: str = "auto", offline: bool = False) -> Any:
    """``vggt.models.vggt.VGGT`` from a local folder or the Hugging Face cache (``config.json`` +
    ``model.safetensors`` as ``from_pretrained`` reads, or a bare ``model.pt`` state dict)."""
    try:
        from vggt.models.vggt import VGGT
    except ImportError:
        raise MissingDependencyError("VGGT (the vggt package)", vggt_enable()) from None
    path = weights_path("vggt", weights, offline=offline)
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


def vggt_depth(session: Session, camera: str, frames: list[int], cfg: LearnedConfig, writer: Any,
               model: Any = None, labels: Any = None, fit_cfg: MetricFitConfig | None = None,
               info: dict[str, Any] | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: VGGT depth (chunks of ``cfg.chunk`` frames run jointly; each chunk has its own scale), one
    scale per chunk fitted to the chunk's metric clues (:mod:`hoicap.reconstruct.depth.metric_fit`, kind
    'relative'; per chunk in ``info['metric_fit']['chunks']``), and its confidence mapped to [0, 1]
    (``cfg.confidence``)."""
    from dataclasses import replace as dc_replace

    from hoicap.reconstruct.depth.metric_fit import fit_clip, scan_clues
    from hoicap.reconstruct.labels import NoLabels

    model = model or load_vggt(cfg.weights, cfg.device, cfg.offline)
    fit_cfg = fit_cfg or MetricFitConfig()
    clues, why = ([], {}) if cfg.align == "none" else scan_clues(
        session, camera, frames, writer, labels if labels is not None else NoLabels(), fit_cfg)
    ts = session.timestamps_ns(camera)[frames]
    t_s = (ts - ts[0]) / 1e9
    chunks = []
    for c0 in range(0, len(frames), cfg.chunk):
        ks = list(range(c0, min(len(frames), c0 + cfg.chunk)))
        depth, conf = vggt_run(model, [session.rgb(camera, frames[k]) for k in ks])
        if cfg.align == "none":
            depth = depth * np.nan  # relative depth only: no metric points
        else:
            mine = [dc_replace(c, k=c.k - c0) for c in clues if c0 <= c.k < c0 + len(ks)]
            fit = fit_clip(lambda j, d=depth: d[j], mine, len(ks), "relative", fit_cfg, t_s[ks])
            depth = np.stack([fit.apply(j, depth[j]) for j in range(len(ks))])
            chunks.append({"frames": [c0, ks[-1]], "a": fit.a, "residual_median_rel": fit.info.get(
                "residual_median_rel"), "units": fit.info.get("units"), "clues": fit.info["clues"]})
        for j in range(len(ks)):
            c01 = vggt_confidence(conf[j]) if cfg.confidence == "map" else vggt_confidence_percentile(conf[j])
            yield depth[j], np.where(np.isfinite(depth[j]), c01, 0.0).astype(np.float32)
    if info is not None and chunks:
        info["metric_fit"] = {"kind": "relative", "model": "scale", "map": "z = a p, one a per chunk",
                              "chunks": chunks, **({"missing_clues": why} if why else {})}


def learned_depth(session: Session, camera: str, frames: list[int], cfg: LearnedConfig, writer: Any,
                  model: Any = None, labels: Any = None, fit_cfg: MetricFitConfig | None = None,
                  info: dict[str, Any] | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per frame: learned depth and confidence (Depth Anything V2 or Depth Pro, or VGGT through its package).

    Depth Anything (affine-invariant inverse depth; metres for its metric variants) or Depth Pro (metres) runs
    on every frame first; one map per clip is then fitted to the scan's metric clues
    (:mod:`hoicap.reconstruct.depth.metric_fit`, ``fit_cfg``; ``labels``: the scan's label source, for the
    hand-lift clue), recorded in ``info['metric_fit']``; Depth Pro's focal lengths in ``info['focal']``
    (:func:`focal_record`). The model's values are held in memory meanwhile (float32, 4 bytes per pixel and
    frame)."""
    if cfg.model == "vggt":
        yield from vggt_depth(session, camera, frames, cfg, writer, model, labels, fit_cfg, info)
        return
    from hoicap.log import progress
    from hoicap.reconstruct.depth.metric_fit import Scene, fit_clip, scan_clues, static_camera
    from hoicap.reconstruct.labels import NoLabels

    model = model or load_depth_anything(cfg.weights, cfg.repo, cfg.offline, cfg.device, cfg.model)
    K = np.asarray(writer.doc.K, dtype=np.float64)

    def predict(i: int) -> tuple[np.ndarray, float]:  # the model's values [H, W], Depth Pro's focal (px at W)
        rgb = session.rgb(camera, i)
        if cfg.model != "depth-pro":
            return relative_inverse_depth(model, rgb), float("nan")
        return depth_pro_run(model, rgb, K[0, 0] * rgb.shape[1] / writer.doc.image_size[0])
    if cfg.align == "none":
        for i in frames:
            pred = predict(i)[0]
            yield np.full(pred.shape, np.nan, np.float32), np.zeros(pred.shape, np.float32)
        return
    fit_cfg = fit_cfg or MetricFitConfig()
    kind = "metric" if cfg.model == "depth-pro" else output_kind(model)
    out = [predict(i) for i in progress(frames, HF_MODELS[cfg.model], total=len(frames))]
    preds = [p for p, _ in out]
    if cfg.model == "depth-pro":
        W = preds[0].shape[1]
        focal = focal_record([f for _, f in out], K[0, 0] * W / writer.doc.image_size[0], W, cfg.focal_tol)
        if info is not None:
            info["focal"] = focal
    labels = labels if labels is not None else NoLabels()
    clues, why = scan_clues(session, camera, frames, writer, labels, fit_cfg)
    ts = session.timestamps_ns(camera)[frames]
    scene = Scene(labels.labels_for_frame, dict(labels.label_names), np.asarray(writer.doc.K),
                  static=static_camera(writer.cam_from_world))
    fit = fit_clip(lambda k: preds[k], clues, len(frames), kind, fit_cfg, (ts - ts[0]) / 1e9, scene)
    why = {**why, **fit.info.pop("missing_clues", {})}
    if info is not None:
        info["metric_fit"] = {**fit.info, **({"missing_clues": why} if why else {})}
    for k in range(len(frames)):
        d = fit.apply(k, preds[k])
        yield d, fit.confidence(k, d, fit_cfg, preds[k])


# -- tests and benchmarks: no real weights are reachable here ------------------------------------------------
def save_tiny_depth_anything(path: Path, seed: int = 4, **config: Any) -> Path:
    """Save a 137k-parameter random-config Depth Anything into ``path`` as a downloaded checkpoint is laid out
    (config.json + model.safetensors; ``config``: more DepthAnythingConfig fields, e.g.
    ``depth_estimation_type='metric'``). Its random weights come from ``seed`` (the same in any process, the
    global torch RNG untouched; of seeds 0..5, two gave 0 (the final ReLU) on over half of the pour scene's
    pixels, which no fit can use, and the unseeded pipeline test failed 2 of 3 runs; seed 4: 13 %). It
    exercises the loading, fetching and plumbing, not the accuracy."""
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    bb = Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=2, intermediate_size=64,
                      patch_size=14, image_size=56, out_features=["stage1", "stage2", "stage3", "stage4"],
                      reshape_hidden_states=False)
    cfg = DepthAnythingConfig(backbone_config=bb, reassemble_hidden_size=32, neck_hidden_sizes=[8, 16, 32, 32],
                              fusion_hidden_size=16, head_hidden_size=8, **config)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = DepthAnythingForDepthEstimation(cfg)
    model.save_pretrained(path)
    return Path(path)


def save_tiny_depth_pro(path: Path, fov_deg: float = 60.0, inverse_depth: float = 0.5, seed: int = 0) -> Path:
    """Save a ~100k-parameter random-config Depth Pro (128 px input, field-of-view head) into ``path`` as a
    downloaded checkpoint is laid out (config.json + model.safetensors). Its field of view is ``fov_deg``
    (degrees) for any image (the head's last layer: zero weights, that bias); its canonical inverse depth is
    ``inverse_depth`` plus the random layers' output (the last layer's bias; its weights scaled so that the
    random part stays small); the random weights from ``seed`` (global torch RNG untouched). Plumbing, not
    accuracy."""
    import torch
    from transformers import DepthProConfig, DepthProForDepthEstimation

    sub = {"model_type": "dinov2", "hidden_size": 16, "num_hidden_layers": 2, "num_attention_heads": 2,
           "intermediate_size": 32, "patch_size": 8, "image_size": 32}
    cfg = DepthProConfig(patch_size=32, fusion_hidden_size=16, intermediate_hook_ids=[1, 0],
                         intermediate_feature_dims=[8, 8], scaled_images_feature_dims=[16, 16, 8],
                         merge_padding_value=1, use_fov_model=True, num_fov_head_layers=1,
                         image_model_config=dict(sub), patch_model_config=dict(sub), fov_model_config=dict(sub))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = DepthProForDepthEstimation(cfg)
    with torch.no_grad():
        last = model.fov_model.head.layers[-1]
        last.weight.zero_()
        last.bias.fill_(fov_deg)
        out = model.head.layers[-2]  # the last conv before the final ReLU: a positive inverse depth
        out.weight.mul_(0.0005 * inverse_depth / max(float(out.weight.abs().max()), 1e-12))
        out.bias.fill_(inverse_depth)
    model.save_pretrained(path)
    return Path(path)
