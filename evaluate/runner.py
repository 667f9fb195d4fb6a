"""The evaluation engine: a streaming accumulator over clip pairs (``update`` one clip, ``compute`` at the end).

Frames stream through in windows (``window`` = 64 frames by default; :meth:`Evaluator.update_stream`), so memory
is bounded by a window, not by the clip length: the temporal metrics carry their last frames between windows,
FVD its incomplete 16-frame segment; distribution metrics keep running feature sums
(:class:`~hoicap.evaluate.metrics.frechet.FeatureStats`), per-clip metrics one float per frame until the clip ends,
then one number per clip and the per-frame PSNR curve.

Masked-region policy (printed in every report): pixels outside the ground-truth mask (label > 0) are set to
0 in both the generated and the ground-truth frame, then every metric runs on the zeroed frames. L1 and PSNR
average over the masked pixels only; frames whose GT mask is empty are left out of the masked per-frame
metrics (and temporal windows touching them); FID/FVD/CLIP-FID use every zeroed frame.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np
import torch

from hoicap.errors import FormatError, InputError
from hoicap.evaluate.metrics import features as fn
from hoicap.evaluate.metrics.frechet import FeatureStats, frechet_from_stats
from hoicap.evaluate.metrics.pixel import l1, psnr
from hoicap.evaluate.metrics.temporal import ST_SSIM_WINDOW, GmsdStream, SsimStream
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
                 network_paths: dict[str, str] | None = None, chunk: int = 8, window: int = 64) -> None:
        if window < 1 or chunk < 1:
            raise InputError(f"window ({window}) and chunk ({chunk}) must be at least 1 frame")
        self.metrics = parse_metrics(metrics)
        self.device = resolve_device(device)
        self.chunk = chunk
        self.window = window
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
        """Add one clip pair held in memory: ``pred``, ``gt`` uint8 ``[T, H, W, 3]``; ``mask`` bool ``[T, H, W]``.

        The arrays go through :meth:`update_stream` in windows of ``window`` frames.
        """
        if pred.shape != gt.shape or pred.ndim != 4 or pred.shape[-1] != 3:
            raise InputError(f"clip '{name}': pred {pred.shape} and gt {gt.shape} must both be [T, H, W, 3]")
        if mask is not None and mask.shape != gt.shape[:3]:
            raise InputError(f"clip '{name}': masks are {mask.shape} but frames are {gt.shape[:3]}")
        w = self.window
        self.update_stream(name, ((pred[s:s + w], gt[s:s + w], None if mask is None else mask[s:s + w])
                                  for s in range(0, gt.shape[0], w)))

    def update_stream(self, name: str, windows: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray | None]]) -> None:
        """Add one clip pair as consecutive windows of frames, so only one window is in memory at a time.

        Each window is ``(pred, gt, mask)``: uint8 ``[t, H, W, 3]`` twice and bool ``[t, H, W]`` or None (the
        same for every window). The values equal those of the whole clip at once: temporal metrics carry
        their last frames over, FVD its incomplete 16-frame segment, distribution metrics running sums.
        """
        if name in self.per_clip:
            raise InputError(f"clip '{name}' was added twice")
        regions: dict[str, _RegionStream] = {"full": _RegionStream(self, "full")}
        T = 0
        has_mask: bool | None = None
        for pred, gt, mask in windows:
            if pred.shape != gt.shape or pred.ndim != 4 or pred.shape[-1] != 3:
                raise InputError(f"clip '{name}': pred {pred.shape} and gt {gt.shape} must both be [T, H, W, 3]")
            if mask is not None and mask.shape != gt.shape[:3]:
                raise InputError(f"clip '{name}': masks are {mask.shape} but frames are {gt.shape[:3]}")
            if has_mask is not None and has_mask != (mask is not None):
                raise InputError(f"clip '{name}': masks were given for some frames only; give one per frame")
            has_mask = mask is not None
            p = torch.from_numpy(np.ascontiguousarray(pred)).to(self.device).permute(0, 3, 1, 2).float()
            g = torch.from_numpy(np.ascontiguousarray(gt)).to(self.device).permute(0, 3, 1, 2).float()
            regions["full"].update(p, g, None)
            if mask is not None:
                mt = torch.from_numpy(np.ascontiguousarray(mask)).to(self.device).unsqueeze(1)
                regions.setdefault("masked", _RegionStream(self, "masked")).update(p * mt, g * mt, mt)
            T += gt.shape[0]
        if T == 0:
            raise InputError(f"clip '{name}' holds no frames")
        entry: dict[str, Any] = {"frames": T}
        for r, acc in regions.items():
            entry[r] = acc.finish(name)
        if "masked" in regions:
            entry["masked_frames"] = int(regions["masked"].valid().sum())
        self.per_clip[name] = entry
        self.frames += T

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


class _RegionStream:
    """One clip's running state for one region (full or masked): per-frame values and the carried frames."""

    def __init__(self, ev: Evaluator, region: str) -> None:
        self.ev, self.region = ev, region
        self.vals: dict[str, list[torch.Tensor]] = {k: [] for k in ("valid", "l1", "psnr", "ssim", "block", "gmsd",
                                                                    "lpips", "clipscore")}
        self.ssim = SsimStream(chunk=ev.chunk)
        self.gmsd = GmsdStream()
        self.fvd_carry: tuple[torch.Tensor, torch.Tensor] | None = None  # frames of an incomplete FVD segment

    def valid(self) -> torch.Tensor:
        return torch.cat(self.vals["valid"])

    def update(self, p: torch.Tensor, g: torch.Tensor, m: torch.Tensor | None) -> None:
        """The next frames ``[t, 3, H, W]`` float (0-255) of both videos, mask ``[t, 1, H, W]`` bool or None."""
        ev, act, v = self.ev, self.ev.active, self.vals
        v["valid"].append(torch.ones(g.shape[0], dtype=torch.bool) if m is None else m.flatten(1).any(1).cpu())
        if "l1" in act:
            v["l1"].append(l1(p, g, m).cpu())
        if "psnr" in act:
            v["psnr"].append(psnr(p, g, m).cpu())
        if "ssim" in act or "st_ssim" in act:
            per_frame, per_block = self.ssim.update(p, g)
            v["ssim"].append(per_frame)
            v["block"].append(per_block)
        if "gmsd_t" in act:
            v["gmsd"].append(self.gmsd.update(p, g))
        if "lpips" in act:
            v["lpips"].append(ev._batched("lpips", p, g))
        stats = ev.stats[self.region]
        if "clipscore" in act or "clip_fid" in act:
            ep, eg = ev._batched("clip", p), ev._batched("clip", g)
            if "clipscore" in act:
                v["clipscore"].append(torch.nn.functional.cosine_similarity(ep, eg, dim=1))
            if "clip_fid" in act:
                stats["clip_fid"][0].update(ep.numpy())
                stats["clip_fid"][1].update(eg.numpy())
        if "fid" in act:
            stats["fid"][0].update(ev._batched("inception", p).numpy())
            stats["fid"][1].update(ev._batched("inception", g).numpy())
        if "fvd" in act:
            self._fvd(p, g)

    def _fvd(self, p: torch.Tensor, g: torch.Tensor) -> None:
        """I3D features of the non-overlapping 16-frame segments these frames complete (4 segments per batch)."""
        if self.fvd_carry is not None:
            p, g = torch.cat([self.fvd_carry[0], p]), torch.cat([self.fvd_carry[1], g])
        L = fn.FVD_CLIP_LEN
        n = p.shape[0] // L
        self.fvd_carry = (p[n * L:], g[n * L:]) if p.shape[0] > n * L else None
        if n == 0:
            return
        net = self.ev._net("i3d")
        for src, k in ((p, 0), (g, 1)):
            seg = src[:n * L].reshape(n, L, *src.shape[1:])
            feats = torch.cat([net(seg[s:s + 4]) for s in range(0, n, 4)]).double().cpu().numpy()
            self.ev.stats[self.region]["fvd"][k].update(feats)

    def finish(self, name: str) -> dict[str, float]:
        """The clip's values for this region (frames with an empty mask left out, as the masked policy says)."""
        act, v = self.ev.active, self.vals
        valid = self.valid()
        T = valid.numel()
        out: dict[str, float] = {}
        if "l1" in act:
            out["l1"] = _nanmean(torch.cat(v["l1"])[valid])
        if "psnr" in act:
            curve = torch.cat(v["psnr"])
            out["psnr"] = _nanmean(curve[valid])
            self.ev.per_frame_psnr[self.region][name] = [float(x) if ok else math.nan
                                                         for x, ok in zip(curve, valid, strict=True)]
        if "ssim" in act or "st_ssim" in act:
            if T < ST_SSIM_WINDOW and "st_ssim" in act:
                raise InputError(f"clip '{name}' has {T} frames; ST-SSIM needs at least {ST_SSIM_WINDOW}")
            if "ssim" in act:
                out["ssim"] = _nanmean(torch.cat(v["ssim"])[valid])
            if "st_ssim" in act:
                w = ST_SSIM_WINDOW
                bvalid = torch.stack([valid[k:k + T - w + 1] for k in range(w)]).all(0)
                out["st_ssim"] = _nanmean(torch.cat(v["block"])[bvalid])
        if "gmsd_t" in act:
            if T < 2:
                raise InputError(f"clip '{name}' has {T} frame; GMSD-T needs at least 2")
            g = torch.cat(v["gmsd"])[valid[1:] & valid[:-1]]
            out["gmsd_t"] = math.sqrt(float(g.mean())) if g.numel() else math.nan
        if "lpips" in act:
            out["lpips"] = _nanmean(torch.cat(v["lpips"])[valid])
        if "clipscore" in act:
            out["clipscore"] = _nanmean(torch.cat(v["clipscore"])[valid])
        if "fvd" in act and T < fn.FVD_CLIP_LEN:
            log.warning("clip '%s' has %d frames, fewer than one %d-frame FVD segment; it adds nothing to FVD",
                        name, T, fn.FVD_CLIP_LEN)
        return out


RESIZE_POLICIES = ("none", "pred-to-gt")


def _resize_to(video: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    t = torch.from_numpy(video).permute(0, 3, 1, 2).float()
    t = torch.nn.functional.interpolate(t, size=hw, mode="bilinear", align_corners=False, antialias=True)
    return t.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()


def _clip_windows(name: str, pc: Any, gc: Any, mc: Any | None, resize: str, window: int,
                  resized: list[str]) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """Decode a clip pair (and its masks) ``window`` frames at a time, checking counts and sizes as it goes."""
    gi, pi = gc.frames(), pc.frames()
    mi = mc.frames() if mc is not None else None
    t = 0
    size: dict[str, tuple[int, ...]] = {}
    buf: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
    for g, p in itertools.zip_longest(gi, pi):
        if g is None or p is None:
            n_g = t + (g is not None) + sum(1 for _ in gi)
            n_p = t + (p is not None) + sum(1 for _ in pi)
            raise InputError(f"clip '{name}': {n_p} generated frames but {n_g} ground-truth frames; "
                             "generate the same number of frames as the ground truth")
        for what, f, clip in (("g", g, gc), ("p", p, pc)):
            if size.setdefault(what, f.shape) != f.shape:
                raise FormatError(clip.path, f"frame {t} is {f.shape[1]}x{f.shape[0]} but frame 0 is "
                                  f"{size[what][1]}x{size[what][0]}; every frame of a clip must have one size")
        if p.shape != g.shape:
            if resize == "none":
                raise InputError(f"clip '{name}': generated frames are {p.shape[1]}x{p.shape[0]} but ground truth "
                                 f"is {g.shape[1]}x{g.shape[0]}; pass --resize pred-to-gt to resize them")
            if not resized or resized[-1] != name:
                resized.append(name)
        m = None
        if mi is not None:
            m = next(mi, None)
            if m is None or m.shape != g.shape[:2]:
                n_m = mc.count()
                hw = g.shape[:2] if m is None else m.shape
                n_g = t + 1 + sum(1 for _ in gi)
                raise InputError(f"clip '{name}': masks {mc.path} are {(n_m, *hw)} (T, H, W) but ground-truth "
                                 f"frames are {(n_g, *g.shape[:2])}; give one mask per frame at the GT size")
        buf.append((p, g, m))
        t += 1
        if len(buf) == window:
            yield _stack(buf, resize)
            buf = []
    if mi is not None and next(mi, None) is not None:
        raise InputError(f"clip '{name}': masks {mc.path} are {(mc.count(), *size['g'][:2])} (T, H, W) but "
                         f"ground-truth frames are {(t, *size['g'][:2])}; give one mask per frame at the GT size")
    if t == 0:
        raise FormatError(gc.path, "holds no frames")
    if buf:
        yield _stack(buf, resize)


def _stack(buf: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]],
           resize: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    g = np.stack([b[1] for b in buf])
    p = np.stack([b[0] for b in buf])
    if p.shape != g.shape:
        p = _resize_to(p, g.shape[1:3])
    return p, g, None if buf[0][2] is None else np.stack([b[2] for b in buf])


#: allocations of at least this many bytes get their own mapping (glibc), returned to the system when freed
MMAP_THRESHOLD = 1 << 20


def release_freed_memory() -> bool:
    """Make glibc serve allocations of >= :data:`MMAP_THRESHOLD` bytes by ``mmap``, so a freed frame window goes
    back to the system at once. Without it, glibc's adaptive threshold keeps freed window-sized buffers in its
    heap, fragmented, and the process grew by ~0.35 GB a minute over a long clip although nothing was kept.
    Returns whether it took effect (False on a C library without ``mallopt``)."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(-3, MMAP_THRESHOLD))  # -3: M_MMAP_THRESHOLD (also turns the adaptive one off)
    except (OSError, AttributeError):
        return False


def evaluate_dirs(pred: str, gt: str, masks: str | None = None, metrics: Iterable[str] | str | None = None,
                  device: str | torch.device | None = "auto", resize: str = "none",
                  network_paths: dict[str, str] | None = None, window: int = 64) -> dict[str, Any]:
    """Pair the clips of two folders by name and evaluate them, streaming: frames are decoded ``window`` at a
    time, so memory is bounded by a window of frames (and the feature networks), not by the clip length.

    ``resize``: ``none`` (a size mismatch is an error) or ``pred-to-gt`` (generated frames are resized to the
    ground-truth size, bilinear with antialiasing). A frame-count mismatch is always an error.
    """
    from hoicap.evaluate.pairing import find_masks, pair_clips
    from hoicap.log import progress

    if resize not in RESIZE_POLICIES:
        raise InputError(f"--resize must be one of {', '.join(RESIZE_POLICIES)}, got '{resize}'")
    pairs = pair_clips(pred, gt)
    mask_clips = {n: find_masks(masks, n) for n, _, _ in pairs} if masks else {}
    release_freed_memory()
    ev = Evaluator(metrics, device, network_paths, window=window)
    log.info("evaluate: %d clip pairs, metrics %s, device %s, resize %s, masks %s", len(pairs),
             ",".join(ev.metrics), ev.device, resize, masks or "none")
    resized: list[str] = []
    for name, pc, gc in progress(pairs, "evaluating", total=len(pairs)):
        ev.update_stream(name, _clip_windows(name, pc, gc, mask_clips.get(name), resize, window, resized))
    result = ev.compute()
    result["preprocessing"]["resize"] = resize
    result["counts"]["resized_clips"] = len(resized)
    return result
