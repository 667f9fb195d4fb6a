"""Sampling (rectified-flow Euler), the bundled weights, the size/aspect policy and the train driver.

Sampling: start from Gaussian noise at ``t = 1`` and take ``steps`` Euler steps of ``dx/dt = v`` on a uniform
grid down to ``t = 0`` (deterministic given ``seed``). With a condition, ``v = v_base + G (v_controlled -
v_base)``; ``G = 1`` is one controlled pass per step.

Size and aspect policy: the bundled model works at 96x64 (3:2). The reference and the condition's
``image_size`` must have the same aspect ratio (1 % tolerance): a different aspect means another camera or
crop, and the condition's projected points would land in the wrong place, so it is refused with the sizes in
the message. Both are then centre-cropped to 3:2 (the condition's projections move with the crop), the
reference is resized to 96x64 with area averaging, and the generated video is resized back to the crop at the
reference's resolution (bicubic). A 3:2 reference (720x480, 144x96, ...) is not cropped at all.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.generate.backend import Backend, BundledBackend, collate, resolve_device, to_device
from hoicap.generate.data import ClipTensors, list_clips, load_clip_tensors, project_clip
from hoicap.generate.model import ControlledDiT, ModelConfig
from hoicap.log import get_logger, progress

log = get_logger("generate")

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
BACKENDS = ("bundled", "cogvideox")  #: ``--backend`` of ``hoicap generate`` and ``hoicap train generator``
ASPECT_TOLERANCE = 0.01


def bundled_weights_path() -> Path:
    return WEIGHTS_DIR / "model.safetensors"


def load_bundled(weights: str | Path | None = None) -> ControlledDiT:
    """The bundled generator (or the one in ``weights``: a folder with model.safetensors + config.json)."""
    from hoicap import io as hio
    from hoicap.config import from_dict
    from hoicap.generate.train import load_weights

    folder = Path(weights) if weights is not None else WEIGHTS_DIR
    cfg_file, w_file = folder / "config.json", folder / "model.safetensors"
    for f in (cfg_file, w_file):
        if not f.is_file():
            raise NotFoundError(f, "generator weights", "train them with `hoicap train generator --export DIR` "
                                "or reinstall hoicap (the wheel ships generate/weights)")
    doc = hio.read_json(cfg_file)
    if doc.get("format") != "hoicap.generator":
        raise FormatError(cfg_file, f"expected format 'hoicap.generator', got {doc.get('format')!r}", "format")
    model_doc = dict(doc["model"])
    model_doc.setdefault("dense_sub", 0)  # weights from before the dense layout existed
    model = ControlledDiT(from_dict(ModelConfig, model_doc, "model."))
    load_weights(model, w_file)
    return model.eval()


@torch.no_grad()
def sample(backend: Backend, ctx: torch.Tensor, shape: tuple[int, ...], cond: torch.Tensor | None = None,
           steps: int = 20, guidance: float = 1.0, seed: int = 0, show_progress: bool = True,
           control_scale: float = 1.0, eta: float = 0.0) -> torch.Tensor:
    """Integration of the flow from noise (t = 1) to data (t = 0); returns ``x0`` of ``shape``.

    ``eta = 0``: Euler steps of the velocity (below the backend's ``t_min``, where the bundled model's velocity
    is ``(x - x0) / t_min``, from its clean estimate instead, so that the last step lands on it). ``eta > 0``:
    each step goes to ``t'`` as
    ``(1 - t') x0_hat + t' (sqrt(1 - eta^2) eps_hat + eta z)`` with fresh noise ``z`` (DDIM's eta for the flow;
    ``eta = 1`` re-noises the current clean estimate entirely). ``control_scale`` multiplies the ControlNet's
    injections (1: as trained)."""
    if steps < 1:
        raise InputError(f"--steps must be at least 1, got {steps}")
    if not 0.0 <= eta <= 1.0:
        raise InputError(f"--eta must be in [0, 1], got {eta}")
    gen = torch.Generator().manual_seed(seed)
    device = next(backend.model.parameters()).device
    x = torch.randn(shape, generator=gen).to(device)  # drawn on the CPU: one seed, one noise, any device
    grid = torch.linspace(1.0, 0.0, steps + 1)
    ts, tf = grid.to(device), grid.tolist()
    t_min = float(getattr(backend, "t_min", 0.0))  # the backend's floor on t in x0 = x - t v
    B = shape[0]
    it = range(steps)
    for i in progress(it, "sampling", total=steps) if show_progress else it:
        t = ts[i].expand(B)
        if cond is None:
            v = backend.velocity(x, t, ctx)
        elif guidance == 1.0:
            v = backend.velocity(x, t, ctx, cond, control_scale)
        else:
            vb = backend.velocity(x, t, ctx)
            v = vb + guidance * (backend.velocity(x, t, ctx, cond, control_scale) - vb)
        tc, tn = tf[i], tf[i + 1]
        if eta == 0.0 and tc >= t_min * (1 - 1e-6):  # Euler: exact for this step (t_min: float32 grid)
            x = x + (ts[i + 1] - ts[i]) * v
            continue
        x0 = x - max(tc, t_min) * v  # below t_min an Euler step would stop short of x0: step from x0 instead
        if tn == 0.0:
            x = x0
            continue
        eps = (x - (1.0 - tc) * x0) / tc
        if eta > 0.0:
            eps = math.sqrt(1.0 - eta * eta) * eps + eta * torch.randn(shape, generator=gen).to(device)
        x = (1.0 - tn) * x0 + tn * eps
    return x


def _aspect(size: tuple[int, int]) -> float:
    return size[0] / size[1]


def crop_box(size: tuple[int, int], aspect: float) -> tuple[int, int, int, int]:
    """Centred crop (x0, y0, w, h) of an image ``size = (W, H)`` to ``aspect`` (w / h)."""
    W, H = size
    if abs(_aspect(size) / aspect - 1) <= ASPECT_TOLERANCE:
        return 0, 0, W, H
    if W / H > aspect:
        w = int(round(H * aspect))
        return (W - w) // 2, 0, w, H
    h = int(round(W / aspect))
    return 0, (H - h) // 2, W, h


@dataclass
class Prepared:
    """A reference and its condition at model resolution, and what to undo on save."""

    clip: ClipTensors | None
    ref: np.ndarray  #: uint8 [h, w, 3] at model size
    out_size: tuple[int, int]  #: (w, h) of the saved video
    fps: float


def prepare_inputs(ref_path: Path, condition: Path | None, cfg: Any, use_condition: bool = True
                   ) -> Prepared:
    """Apply the size/aspect policy (module docstring) to a reference image and its condition clip; ``cfg``
    gives the model's ``width``, ``height`` and ``frames`` (a :class:`ModelConfig` or a CogVideoX geometry)."""
    import cv2

    from hoicap import io as hio
    from hoicap.formats.condition import ConditionClip

    if not ref_path.is_file():
        raise NotFoundError(ref_path, "reference frame")
    ref = hio.read_rgb(ref_path)
    H, W = ref.shape[:2]
    model_aspect = cfg.width / cfg.height
    clip_t: ClipTensors | None = None
    fps = 20.0
    if use_condition:
        if condition is None:
            condition = ref_path.with_suffix(".npz")
            if not condition.is_file():
                raise InputError(f"no --condition given and no {condition.name} beside {ref_path}; give "
                                 "--condition CLIP.npz, or --no-condition for the base model alone")
        clip = ConditionClip.read(condition)
        csize = tuple(int(v) for v in clip.image_size)
        if abs(_aspect((W, H)) / _aspect(csize) - 1) > ASPECT_TOLERANCE:
            raise InputError(f"the reference is {W}x{H} but the condition was made for {csize[0]}x{csize[1]} "
                             "(another aspect ratio, so its points would land in the wrong place); give the "
                             "clip's own reference frame or one of the same aspect")
        fps = clip.fps
        x0, y0, cw, ch = crop_box(csize, model_aspect)
        uv = project_clip(clip)[:cfg.frames]
        uv[..., 0] = (uv[..., 0] * csize[0] - x0) / cw
        uv[..., 1] = (uv[..., 1] * csize[1] - y0) / ch
        pts = clip.points[:cfg.frames]
        if len(pts) < cfg.frames:
            raise InputError(f"{condition}: has {len(pts)} frames, the generator needs {cfg.frames}")
        clip_t = ClipTensors(name=condition.stem, video=np.zeros((cfg.frames, cfg.height, cfg.width, 3), np.uint8),
                             points=pts.astype(np.float32), labels=clip.labels[:cfg.frames].astype(np.int64),
                             uv=uv.astype(np.float32), mask=np.zeros((cfg.frames, cfg.height, cfg.width), np.float32),
                             image_size=csize, fps=clip.fps, prompt=clip.prompt)
    x0, y0, cw, ch = crop_box((W, H), model_aspect)
    if (cw, ch) != (W, H):
        log.info("reference %dx%d is not 3:2: centre-cropped to %dx%d", W, H, cw, ch)
    crop = ref[y0:y0 + ch, x0:x0 + cw]
    small = cv2.resize(crop, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA if cw >= cfg.width
                       else cv2.INTER_LINEAR)
    return Prepared(clip=clip_t, ref=small, out_size=(cw, ch), fps=fps)


def generate_frames(model: ControlledDiT, ref: np.ndarray, clip: ClipTensors | None, steps: int = 20,
                    seed: int = 0, guidance: float = 1.0, show_progress: bool = True, control_scale: float = 1.0,
                    eta: float = 0.0) -> np.ndarray:
    """Frames uint8 [T, h, w, 3] at model size from a model-size reference and (optional) condition."""
    cfg = model.cfg
    backend = BundledBackend(model)
    video = np.zeros((cfg.frames, cfg.height, cfg.width, 3), np.uint8)
    video[0] = ref
    dummy = ClipTensors(name="ref", video=video, points=np.zeros((cfg.frames, 1, 3), np.float32),
                        labels=np.zeros((cfg.frames, 1), np.int64), uv=np.zeros((cfg.frames, 1, 2), np.float32),
                        mask=np.zeros((cfg.frames, cfg.height, cfg.width), np.float32), image_size=(cfg.width,
                        cfg.height), fps=20.0, prompt="")
    device = next(model.parameters()).device
    batch = to_device(collate([dummy]), device)
    x0_like, ctx, _ = backend.targets(batch)
    cond = None
    if clip is not None:  # the condition is read with the reference as its frame 0 (the warp prior moves it)
        cond = backend.condition(to_device(collate([dataclasses.replace(clip, video=video)]), device))
    x0 = sample(backend, ctx, tuple(x0_like.shape), cond, steps=steps, guidance=guidance, seed=seed,
                show_progress=show_progress, control_scale=control_scale, eta=eta)
    frames = backend.decode(x0, ctx)[0].cpu()
    return ((frames.permute(0, 2, 3, 1).numpy() + 1) * 127.5).round().clip(0, 255).astype(np.uint8)


def generate_frames_cogvideox(backend: Any, ref: np.ndarray, clip: ClipTensors | None, prompt: str,
                              steps: int = 20, seed: int = 0, guidance: float = 1.0, show_progress: bool = True
                              ) -> np.ndarray:
    """Frames uint8 [T, H, W, 3] from a :class:`~hoicap.generate.cogvideox.CogVideoXBackend`, a reference at its
    size and an optional condition, with the same sampler as the bundled model (the first frame is decoded too)."""
    device = next(backend.model.parameters()).device
    r = torch.from_numpy(np.ascontiguousarray(ref)).permute(2, 0, 1)[None].float().to(device) / 127.5 - 1.0
    ctx, shape = backend.context(r, backend.encode_text(prompt))
    cond = backend.condition(to_device(collate([clip]), device)) if clip is not None else None
    x0 = sample(backend, ctx, shape, cond, steps=steps, guidance=guidance, seed=seed, show_progress=show_progress)
    frames = backend.decode(x0, ctx)[0].cpu()
    return ((frames.permute(0, 2, 3, 1).numpy() + 1) * 127.5).round().clip(0, 255).astype(np.uint8)


def generate_video(ref: str | Path, output: str | Path, condition: str | Path | None = None, steps: int = 20,
                   seed: int = 0, guidance: float = 1.0, use_condition: bool = True,
                   weights: str | Path | None = None, fps: float | None = None, threads: int = 0,
                   model: ControlledDiT | None = None, device: str = "cpu", backend: str = "bundled",
                   cogvideox: str | Path | None = None, controlnet: str | Path | None = None,
                   dtype: str = "auto", prompt: str | None = None) -> Path:
    """``hoicap generate``: write the generated video at the reference's (cropped) size; returns its path.

    ``backend="cogvideox"`` runs CogVideoX-5B-I2V from the diffusers folder ``cogvideox`` (default: found by
    :func:`~hoicap.generate.cogvideox.find_cogvideox`) with the ControlNet in ``controlnet`` (a folder written by
    ``hoicap train generator --backend cogvideox --export``), in ``dtype``, prompted with ``prompt`` (default:
    the condition clip's); ``weights`` and ``model`` are the bundled model's."""
    import cv2

    from hoicap.video import write_video

    output = Path(output)
    if output.suffix.lower() != ".mp4":
        raise InputError(f"-o must name an .mp4 file, got {output.name}")
    if backend not in BACKENDS:
        raise InputError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if threads:
        torch.set_num_threads(threads)
    dev = resolve_device(device)  # a bad --device fails before the weights load
    ref, condition = Path(ref), Path(condition) if condition else None
    if backend == "bundled":
        if controlnet is not None or cogvideox is not None or prompt is not None or dtype != "auto":
            raise InputError("--controlnet, --cogvideox, --prompt and --dtype are options of --backend cogvideox")
        model = (model or load_bundled(weights)).to(dev)
        prep = prepare_inputs(ref, condition, model.cfg, use_condition)
        size = (model.cfg.width, model.cfg.height)
        t0 = time.monotonic()
        frames = generate_frames(model, prep.ref, prep.clip, steps=steps, seed=seed, guidance=guidance)
    else:
        from hoicap.generate.cogvideox import build_backend, resolve_dtype

        if weights is not None:
            raise InputError("--weights names bundled-model weights; --backend cogvideox takes --controlnet")
        if use_condition and controlnet is None:
            raise InputError("--backend cogvideox needs --controlnet DIR (written by `hoicap train generator "
                             "--backend cogvideox --export DIR`), or --no-condition for CogVideoX alone")
        be, geo = build_backend(cogvideox, controlnet if use_condition else None, num_blocks=1,  # 1: unused
                                dtype=resolve_dtype(dtype, dev))
        be.model.to(dev)
        prep = prepare_inputs(ref, condition, geo, use_condition)
        size = (geo.width, geo.height)
        text = prompt if prompt is not None else (prep.clip.prompt if prep.clip is not None else "")
        t0 = time.monotonic()
        frames = generate_frames_cogvideox(be, prep.ref, prep.clip, text, steps=steps, seed=seed,
                                           guidance=guidance)
    log.info("generated %d frames in %.1f s (%s, %s, %s)", len(frames), time.monotonic() - t0, backend,
             "conditioned" if prep.clip is not None else "base alone", dev)
    w, h = prep.out_size
    if (w, h) != size:
        frames = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_CUBIC) for f in frames])
    write_video(output, frames, fps or prep.fps)
    return output


def generator_status() -> dict[str, Any]:
    """What ``hoicap env`` shows: which generator backends can run here."""
    import importlib.util

    from hoicap.generate.cogvideox import find_cogvideox

    w = bundled_weights_path()
    bundled: dict[str, Any] = {"available": w.is_file() and (WEIGHTS_DIR / "config.json").is_file(),
                               "path": str(w)}
    if bundled["available"]:
        bundled["size_mb"] = round(w.stat().st_size / 1e6, 2)
    else:
        bundled["enable"] = "hoicap train generator --data DIR -o RUN --export " + str(WEIGHTS_DIR)
    has_diffusers = importlib.util.find_spec("diffusers") is not None
    folder = find_cogvideox()
    cog: dict[str, Any] = {"diffusers": has_diffusers, "weights": str(folder) if folder else None,
                           "available": bool(has_diffusers and folder)}
    if not has_diffusers:
        cog["enable"] = "pip install 'hoicap[cogvideox]'"
    elif folder is None:
        cog["enable"] = ("huggingface-cli download THUDM/CogVideoX-5b-I2V (into the Hugging Face cache), or set "
                         "HOICAP_COGVIDEOX to a local diffusers folder")
    return {"bundled": bundled, "cogvideox": cog}


def backends_status() -> list[dict[str, Any]]:
    """:func:`generator_status` as ``hoicap env`` lists backends: name, used_by, available, where, enable."""
    st = generator_status()
    b, c = st["bundled"], st["cogvideox"]
    return [
        {"name": "bundled generator weights", "used_by": "generate", "available": b["available"],
         "where": b["path"] + (f" ({b['size_mb']} MB)" if "size_mb" in b else ""), "enable": b.get("enable", "")},
        {"name": "CogVideoX-5B-I2V (diffusers)", "used_by": "generate (adapter)", "available": c["available"],
         "where": c["weights"] or ("diffusers installed" if c["diffusers"] else ""), "enable": c.get("enable", "")},
    ]


def train_bundled(data: str | Path, output: str | Path, *, stage: str = "both", minutes: float = 30.0,
                  steps: int = 100_000, batch: int = 4, lr: float = 3e-4, points: int = 1024, threads: int = 1,
                  seed: int = 0, max_clips: int | None = None, export: str | Path | None = None,
                  model_cfg: ModelConfig | None = None, t_uniform: float = 0.0,
                  ref_shift: float = 0.0, time_warp: float = 0.0, device: str = "cpu",
                  init: str | Path | None = None, control_blocks: int | None = None,
                  warp_prior: bool | None = None) -> dict[str, Any]:
    """``hoicap train generator``: load the clips, run the stage(s), optionally export the weights.

    ``init``: a weights folder (model.safetensors + config.json, e.g. the bundled ``generate/weights``) the model
    starts from, with its config, when the training folder holds no checkpoint of the stage yet (a fine-tune; a
    folder that holds one resumes it). Stage base then fine-tunes its base; stage control fine-tunes its
    ControlNet, on the folder's trained base when there is one (``--stage both``: the base, then the ControlNet
    on it), where a run without ``init`` re-copies the ControlNet from that base. ``control_blocks``: with
    ``init``, grow its ControlNet to that many copied blocks (:meth:`ControlledDiT.grown`: the new ones start as
    copies of the base's with zero projections); without, the new model's. ``warp_prior``: the ControlNet also
    reads the reference moved along the points (:func:`~hoicap.generate.model.warp_prior`); with ``init`` its
    input linear starts at zero."""
    from hoicap.generate.train import TrainConfig, export_weights, state_summary, train

    if stage not in ("base", "control", "both"):
        raise InputError(f"--stage must be base, control or both, got {stage!r}")
    resolve_device(device)  # a bad --device fails before the clips load
    if threads:
        torch.set_num_threads(threads)
    output = Path(output)
    start = load_bundled(init) if init is not None else None
    if start is not None and model_cfg is not None and model_cfg != start.cfg:
        raise InputError(f"--init {init} holds a model of another config than the one asked for")
    if start is not None and (control_blocks is not None or warp_prior is not None):
        start = start.grown(control_blocks, warp_prior)
    cfg = start.cfg if start is not None else (model_cfg or ModelConfig())
    if start is None and control_blocks is not None:
        cfg = dataclasses.replace(cfg, control_blocks=control_blocks)
    if start is None and warp_prior is not None:
        cfg = dataclasses.replace(cfg, warp_prior=warp_prior)
    paths = list_clips(data)[:max_clips]
    clips = [load_clip_tensors(p, (cfg.width, cfg.height), cfg.frames, points=max(points, 2048), seed=i)
             for i, p in enumerate(progress(paths, "loading clips"))]
    log.info("training on %d clips from %s", len(clips), data)
    torch.manual_seed(seed)
    model = start.train() if start is not None else ControlledDiT(cfg)
    backend = BundledBackend(model)
    stages = ("base", "control") if stage == "both" else (stage,)
    for s in stages:
        tc = TrainConfig(stage=s, steps=steps, minutes=minutes / len(stages), batch=batch, lr=lr, points=points,
                         seed=seed, t_uniform=t_uniform, ref_shift=ref_shift, time_warp=time_warp,
                         device=device, keep_control=start is not None)
        train(backend, clips, tc, output)
    summary = state_summary(output)
    if export is not None:
        if "control" not in summary:
            raise InputError("--export needs a trained control stage in the training folder")
        export_weights(model, cfg, export, {"data": str(data), "clips": len(clips), "stages": summary,
                                            **({"init": str(init)} if init is not None else {})})
    return summary


def train_cogvideox(data: str | Path, output: str | Path, *, cogvideox: str | Path | None = None,
                    blocks: int | None = 18, stage: str = "control", minutes: float = 30.0, steps: int = 100_000,
                    batch: int = 1, lr: float = 1e-5, points: int = 1024, threads: int = 1, seed: int = 0,
                    max_clips: int | None = None, export: str | Path | None = None, t_uniform: float = 0.0,
                    ref_shift: float = 0.0, time_warp: float = 0.0, device: str = "auto", dtype: str = "auto",
                    cache_latents: bool = True) -> dict[str, Any]:
    """``hoicap train generator --backend cogvideox``: train (or resume) a ControlNet of ``blocks`` copied blocks
    around the frozen CogVideoX-5B-I2V in the diffusers folder ``cogvideox`` on the condition clips in ``data``
    (loaded at the model's 720x480, 49 frames), with the bundled model's trainer; ``export`` gets
    ``controlnet.safetensors`` + ``controlnet.json`` for ``hoicap generate --backend cogvideox --controlnet``.
    ``cache_latents``: encode each clip's video once into ``output/latents/`` (reused on resume) and keep only
    the latents in memory (:func:`hoicap.generate.cogvideox.load_clips_latent_cached`)."""
    from hoicap.generate.cogvideox import build_backend, load_clips_latent_cached, resolve_dtype, save_control
    from hoicap.generate.train import TrainConfig, state_summary, train

    if stage == "base":
        raise InputError("--backend cogvideox trains the ControlNet only (--stage control): CogVideoX's base is "
                         "pretrained and stays frozen")
    if stage not in ("control", "both"):
        raise InputError(f"--stage must be control (or both) with --backend cogvideox, got {stage!r}")
    if cache_latents and (time_warp > 0 or ref_shift > 0):
        raise InputError("--time-warp and --ref-shift replay or shift the clips' videos, which cached latents "
                         "cannot: add --no-cache-latents (the videos then stay in memory, ~120 MB per clip)")
    dev = resolve_device(device)
    if threads:
        torch.set_num_threads(threads)
    paths = list_clips(data)[:max_clips]
    torch.manual_seed(seed)
    backend, geo = build_backend(cogvideox, None, num_blocks=blocks, dtype=resolve_dtype(dtype, dev))
    if cache_latents:
        backend.vae.to(dev)  # the encoding runs where the model will
        clips = load_clips_latent_cached(backend, paths, geo, Path(output) / "latents", points=max(points, 2048),
                                         seed=seed)
    else:
        clips = [load_clip_tensors(p, (geo.width, geo.height), geo.frames, points=max(points, 2048), seed=i)
                 for i, p in enumerate(progress(paths, "loading clips"))]
    log.info("training a CogVideoX ControlNet (%s blocks) on %d clips from %s at %dx%d", blocks or "all",
             len(clips), data, geo.width, geo.height)
    tc = TrainConfig(stage="control", steps=steps, minutes=minutes, batch=batch, lr=lr, points=points, seed=seed,
                     t_uniform=t_uniform, ref_shift=ref_shift, time_warp=time_warp, device=str(dev))
    train(backend, clips, tc, output)
    if export is not None:
        save_control(backend.control, export)
    return state_summary(Path(output))
