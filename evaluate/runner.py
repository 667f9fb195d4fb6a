"""The evaluation engine: a streaming accumulator over clip pairs (``update`` one clip, ``compute`` at the end).

Only one clip pair (and its masks) is in memory at a time; distribution metrics keep running feature sums
(:class:`~hoicap.evaluate.metrics.frechet.FeatureStats`), per-clip metrics keep one number per clip and the
per-frame PSNR curve.

Masked-region policy (printed in every report): pixels outside the ground-truth mask (label > 0) are set to
0 in both the generated and the ground-truth frame, then every metric runs on the zeroed frames. L1 and PSNR
average over the masked pixels only; frames whose GT mask is empty are left out of the masked per-frame
metrics (and temporal windows touching them); FID/FVD/CLIP-FID use every zeroed frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

from hoicap.errors import InputError
from hoicap.evaluate.metrics import features as fn
from hoicap.evaluate.metrics.frechet import FeatureStats, frechet_from_stats
from hoicap.evaluate.metrics.pixel import l1, psnr
from hoicap.evaluate.metrics.temporal import ST_SSIM_WINDOW, gmsd_t_frames, ssim_and_st_ssim
from hoicap.log import get_logger

log = get_logger("evaluate")

METRICS = ("l1", "psnr", "ssim", "lpips", "clipscore", "st_ssim", "gmsd_t", "fid", "fvd", "clip_fid")
PER_CLIP = ("l1", "psnr", "ssim", "lpips", "clipscore", "st_ssim", "gmsd_t")
DISTRIBUTION = ("fid", "fvd", "clip_fid")
HIGHER_IS_BETTER = {"l1": False, "psnr": True, "ssim": True, "lpips": False, "clipscore": True, "st_ssim": True,
                    "gmsd_t": False, "fid": False, "fvd": False, "clip_fid": False}
EQUATIONS = {"l1": "1", "psnr": "2-3", "ssim": "4-5", "lpips": "6", "clipscore": "7-8", "st_ssim": "9-10",
             "gmsd_t": "11-13", "fid": "14", "fvd": "15", "clip_fid": "16"}
NETWORK = {"lpips": "lpips", "clipscore": "clip", "clip_fid": "clip", "fid": "inception", "fvd": "i3d"}
REGIONS = ("full", "masked")

#: Below these sample counts the Fréchet distances are biased (upwards) and unstable: a warning is issued.
MIN_SAMPLES = {"fid": 2048, "fvd": 256, "clip_fid": 512}
MASKED_POLICY = ("pixels outside the ground-truth mask (label > 0) are zeroed in both videos; every metric runs on "
                 "the zeroed frames; L1 and PSNR average over the masked pixels only; frames with an empty GT mask "
                 "are excluded from the masked per-frame and temporal metrics; FID/FVD/CLIP-FID use all zeroed frames")


def parse_metrics(spec: Iterable[str] | str | None) -> tuple[str, ...]:
    """``"psnr,ssim"`` / ``["psnr", "fid"]`` / None (all) -> validated metric names in canonical order."""
    if spec is None:
        return METRICS
    items = [spec] if isinstance(spec, str) else list(spec)
    names = {s.strip().lower().replace("-", "_") for item in items for s in item.split(",") if s.strip()}
    names = {"gmsd_t" if n in ("gmsd", "gmsd_temporal") else n for n in names}
    unknown = sorted(names - set(METRICS))
    if unknown:
        raise InputError(f"unknown metric(s) {', '.join(unknown)}; choose from {', '.join(METRICS)}")
    if not names:
        raise InputError(f"no metrics given; choose from {', '.join(METRICS)}")
    return tuple(m for m in METRICS if m in names)


def resolve_device(device: str | torch.device | None) -> torch.device:
    if device is None or str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        d = torch.device(device)
    except RuntimeError:
        raise InputError(f"unknown device '{device}'; use auto, cpu or cuda[:N]") from None
    if d.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device '{device}' requested but torch sees no CUDA GPU; use --device cpu")
    return d


def _nanmean(x: torch.Tensor) -> float:
    x = x[torch.isfinite(x)]
    return float(x.mean()) if x.numel() else math.nan


class Evaluator:
    """Streaming evaluation of generated vs ground-truth clips.

    Example:
        >>> ev = Evaluator(["psnr", "ssim"])
        >>> v = np.zeros((4, 16, 16, 3), np.uint8)
        >>> ev.update("a", v, v)
        >>> ev.compute()["aggregate"]["full"]["psnr"]
        100.0
    """

    def __init__(self, metrics: Iterable[str] | str | None = None, device: str | torch.device | None = "cpu",
                 network_paths: dict[str, str] | None = None, chunk: int = 8) -> None:
        self.metrics = parse_metrics(metrics)
        self.device = resolve_device(device)
        self.chunk = chunk
        self._paths = network_paths or {}
        self._nets: dict[str, Any] = {}
        self.unavailable: dict[str, dict[str, str]] = {}
        for m in self.metrics:
            if m in NETWORK:
                loc = fn.locate(NETWORK[m], self._paths.get(NETWORK[m]))
                if not loc.available:
                    self.unavailable[m] = {"network": loc.source, "enable": loc.enable}
        self.active = tuple(m for m in self.metrics if m not in self.unavailable)
        self.per_clip: dict[str, dict[str, Any]] = {}
        self.per_frame_psnr: dict[str, dict[str, list[float]]] = {r: {} for r in REGIONS}
        self.stats = {r: {m: (FeatureStats(), FeatureStats()) for m in DISTRIBUTION} for r in REGIONS}
        self.frames = 0
        self.size: tuple[int, int] | None = None

    # -- networks ------------------------------------------------------------------------------------------
    def _net(self, key: str) -> Any:
        if key not in self._nets:
            cls = {"inception": fn.InceptionFeatures, "i3d": fn.I3DFeatures, "lpips": fn.LPIPSAlex,
                   "clip": fn.CLIPImageFeatures}[key]
            self._nets[key] = cls(self._paths.get(key), device=self.device)
        return self._nets[key]

    def _batched(self, key: str, *videos: torch.Tensor) -> torch.Tensor:
        net = self._net(key)
        out = [net(*(v[s:s + self.chunk] for v in videos)) for s in range(0, videos[0].shape[0], self.chunk)]
        return torch.cat(out).double().cpu()

    # -- one clip ------------------------------------------------------------------------------------------
    def update(self, name: str, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Add one clip pair: ``pred``, ``gt`` uint8 ``[T, H, W, 3]``; ``mask`` bool ``[T, H, W]`` (GT region)."""
        if name in self.per_clip:
            raise InputError(f"clip '{name}' was added twice")
        if pred.shape != gt.shape or pred.ndim != 4 or pred.shape[-1] != 3:
            raise InputError(f"clip '{name}': pred {pred.shape} and gt {gt.shape} must both be [T, H, W, 3]")
        T = gt.shape[0]
        if mask is not None and mask.shape != gt.shape[:3]:
            raise InputError(f"clip '{name}': masks are {mask.shape} but frames are {gt.shape[:3]}")
        p = torch.from_numpy(np.ascontiguousarray(pred)).to(self.device).permute(0, 3, 1, 2).float()
        g = torch.from_numpy(np.ascontiguousarray(gt)).to(self.device).permute(0, 3, 1, 2).float()
        entry: dict[str, Any] = {"frames": T}
        entry["full"] = self._region("full", name, p, g, None)
        if mask is not None:
            mt = torch.from_numpy(np.ascontiguousarray(mask)).to(self.device).unsqueeze(1)
            entry["masked"] = self._region("masked", name, p * mt, g * mt, mt)
            entry["masked_frames"] = int(mt.flatten(1).any(1).sum())
        self.per_clip[name] = entry
        self.frames += T

    def _region(self, region: str, name: str, p: torch.Tensor, g: torch.Tensor, m: torch.Tensor | None) -> dict:
        T = g.shape[0]
        valid = torch.ones(T, dtype=torch.bool) if m is None else m.flatten(1).any(1).cpu()
        out: dict[str, float] = {}
        act = self.active
        if "l1" in act:
            out["l1"] = _nanmean(l1(p, g, m).cpu()[valid])
        if "psnr" in act:
            curve = psnr(p, g, m).cpu()
            out["psnr"] = _nanmean(curve[valid])
            self.per_frame_psnr[region][name] = [float(v) if ok else math.nan
                                                 for v, ok in zip(curve, valid, strict=True)]
        if "ssim" in act or "st_ssim" in act:
            if T < ST_SSIM_WINDOW and "st_ssim" in act:
                raise InputError(f"clip '{name}' has {T} frames; ST-SSIM needs at least {ST_SSIM_WINDOW}")
            per_frame, per_block = ssim_and_st_ssim(p, g, chunk=self.chunk)
            if "ssim" in act:
                out["ssim"] = _nanmean(per_frame.cpu()[valid])
            if "st_ssim" in act:
                w = ST_SSIM_WINDOW
                bvalid = torch.stack([valid[k:k + T - w + 1] for k in range(w)]).all(0)
                out["st_ssim"] = _nanmean(per_block.cpu()[bvalid])
        if "gmsd_t" in act:
            v = gmsd_t_frames(p, g).cpu()[valid[1:] & valid[:-1]]
            out["gmsd_t"] = math.sqrt(float(v.mean())) if v.numel() else math.nan
        if "lpips" in act:
            out["lpips"] = _nanmean(self._batched("lpips", p, g)[valid])
        if "clipscore" in act or "clip_fid" in act:
            ep, eg = self._batched("clip", p), self._batched("clip", g)
            if "clipscore" in act:
                out["clipscore"] = _nanmean(torch.nn.functional.cosine_similarity(ep, eg, dim=1)[valid])
            if "clip_fid" in act:
                self.stats[region]["clip_fid"][0].update(ep.numpy())
                self.stats[region]["clip_fid"][1].update(eg.numpy())
        if "fid" in act:
            self.stats[region]["fid"][0].update(self._batched("inception", p).numpy())
            self.stats[region]["fid"][1].update(self._batched("inception", g).numpy())
        if "fvd" in act:
            n = T // fn.FVD_CLIP_LEN
            if n == 0:
                log.warning("clip '%s' has %d frames, fewer than one %d-frame FVD segment; it adds nothing to FVD",
                            name, T, fn.FVD_CLIP_LEN)
            else:
                L = n * fn.FVD_CLIP_LEN
                net = self._net("i3d")
                for src, k in ((p, 0), (g, 1)):
                    seg = src[:L].reshape(n, fn.FVD_CLIP_LEN, *src.shape[1:])
                    feats = torch.cat([net(seg[s:s + 4]) for s in range(0, n, 4)]).double().cpu().numpy()
                    self.stats[region]["fvd"][k].update(feats)
        return out

    # -- results -------------------------------------------------------------------------------------------
    def compute(self) -> dict[str, Any]:
        """Aggregates, per-clip values, counts, feature-network identities, preprocessing and warnings."""
        if not self.per_clip:
            raise InputError("no clips were evaluated")
        regions = [r for r in REGIONS if any(r in e for e in self.per_clip.values())]
        warnings: list[str] = []
        aggregate: dict[str, dict[str, float | None]] = {}
        counts: dict[str, Any] = {"clips": len(self.per_clip), "frames": self.frames}
        for r in regions:
            agg: dict[str, float | None] = {}
            for m in self.metrics:
                if m in self.unavailable:
                    agg[m] = None
                elif m in PER_CLIP:
                    vals = [e[r][m] for e in self.per_clip.values() if r in e and math.isfinite(e[r].get(m, math.nan))]
                    agg[m] = float(np.mean(vals)) if vals else None
                else:
                    a, b = self.stats[r][m]
                    counts.setdefault(f"{m}_samples", a.count)
                    if a.count < 2:
                        agg[m] = None
                        warnings.append(f"{r} {m}: {a.count} samples, need at least 2; not computed")
                        continue
                    agg[m] = frechet_from_stats(a, b)
                    if a.count < MIN_SAMPLES[m]:
                        what = "clips (16-frame segments)" if m == "fvd" else "frames"
                        warnings.append(f"{r} {m.upper()}: only {a.count} {what}, fewer than {MIN_SAMPLES[m]}; "
                                        "the value is biased upwards and unstable; compare only runs with equal counts")
            aggregate[r] = agg
        if "masked" in regions:
            counts["masked_clips"] = sum(1 for e in self.per_clip.values() if "masked" in e)
            counts["masked_frames"] = sum(e.get("masked_frames", 0) for e in self.per_clip.values())
        for m, u in self.unavailable.items():
            warnings.append(f"{m}: unavailable ({u['network']} not found); enable with `{u['enable']}`")
        for w in dict.fromkeys(warnings):
            log.warning(w)
        return {
            "aggregate": aggregate,
            "metrics": list(self.metrics),
            "higher_is_better": {m: HIGHER_IS_BETTER[m] for m in self.metrics},
            "equations": {m: EQUATIONS[m] for m in self.metrics},
            "unavailable": self.unavailable,
            "counts": counts,
            "per_clip": self.per_clip,
            "per_frame_psnr": {r: self.per_frame_psnr[r] for r in regions},
            "feature_networks": {k: n.identity() for k, n in self._nets.items()},
            "preprocessing": {
                "pixel": "RGB uint8 frames as decoded; L1/PSNR on 0-255 (PSNR of identical frames capped at 100 dB)",
                "ssim": "per frame and channel, Gaussian 11x11 sigma 1.5, K1 0.01, K2 0.03, valid windows only",
                "st_ssim": f"window {ST_SSIM_WINDOW} frames (uniform) x 11x11 Gaussian",
                "gmsd_t": "BT.601 luma, Prewitt/3 spatial + backward temporal difference, c = 170",
                "fvd_segments": f"non-overlapping {fn.FVD_CLIP_LEN}-frame segments from frame 0; remainder dropped",
                "aggregate": "per-clip metrics: mean over frames, then mean over clips",
                "device": str(self.device),
            },
            "masked_policy": MASKED_POLICY if "masked" in regions else None,
            "warnings": list(dict.fromkeys(warnings)),
        }


RESIZE_POLICIES = ("none", "pred-to-gt")


def _resize_to(video: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    t = torch.from_numpy(video).permute(0, 3, 1, 2).float()
    t = torch.nn.functional.interpolate(t, size=hw, mode="bilinear", align_corners=False, antialias=True)
    return t.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()


def evaluate_dirs(pred: str, gt: str, masks: str | None = None, metrics: Iterable[str] | str | None = None,
                  device: str | torch.device | None = "auto", resize: str = "none",
                  network_paths: dict[str, str] | None = None) -> dict[str, Any]:
    """Pair the clips of two folders by name and evaluate them (one clip pair in memory at a time).

    ``resize``: ``none`` (a size mismatch is an error) or ``pred-to-gt`` (generated frames are resized to the
    ground-truth size, bilinear with antialiasing). A frame-count mismatch is always an error.
    """
    from hoicap.evaluate.pairing import find_masks, pair_clips
    from hoicap.log import progress

    if resize not in RESIZE_POLICIES:
        raise InputError(f"--resize must be one of {', '.join(RESIZE_POLICIES)}, got '{resize}'")
    pairs = pair_clips(pred, gt)
    mask_clips = {n: find_masks(masks, n) for n, _, _ in pairs} if masks else {}
    ev = Evaluator(metrics, device, network_paths)
    log.info("evaluate: %d clip pairs, metrics %s, device %s, resize %s, masks %s", len(pairs),
             ",".join(ev.metrics), ev.device, resize, masks or "none")
    resized = 0
    for name, pc, gc in progress(pairs, "evaluating", total=len(pairs)):
        g = gc.read()
        p = pc.read()
        if p.shape[0] != g.shape[0]:
            raise InputError(f"clip '{name}': {p.shape[0]} generated frames but {g.shape[0]} ground-truth frames; "
                             "generate the same number of frames as the ground truth")
        if p.shape[1:3] != g.shape[1:3]:
            if resize == "none":
                raise InputError(f"clip '{name}': generated frames are {p.shape[2]}x{p.shape[1]} but ground truth "
                                 f"is {g.shape[2]}x{g.shape[1]}; pass --resize pred-to-gt to resize them")
            p = _resize_to(p, g.shape[1:3])
            resized += 1
        m = None
        if name in mask_clips:
            m = mask_clips[name].read()
            if m.shape != g.shape[:3]:
                raise InputError(f"clip '{name}': masks {mask_clips[name].path} are {m.shape} (T, H, W) but "
                                 f"ground-truth frames are {g.shape[:3]}; give one mask per frame at the GT size")
        ev.update(name, p, g, m)
    result = ev.compute()
    result["preprocessing"]["resize"] = resize
    result["counts"]["resized_clips"] = resized
    return result
