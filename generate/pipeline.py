"""The generation pipeline: a reference frame and a condition clip in, a video out.

:func:`generate_video` (``hoicap generate``) = the size/aspect policy (:func:`prepare_inputs`), a model
(:func:`hoicap.generate.checkpoint.load_bundled`, or the CogVideoX adapter), the sampler
(:func:`hoicap.generate.scheduler.sample`) and the video written back at the reference's size.

Size and aspect policy: the bundled model works at 96x64 (3:2). The reference and the condition's
``image_size`` must have the same aspect ratio (1 % tolerance): a different aspect means another camera or
crop, and the condition's projected points would land in the wrong place, so it is refused with the sizes in
the message. Both are then centre-cropped to 3:2 (the condition's projections move with the crop), the
reference is resized to 96x64 with area averaging, and the generated video is resized back to the crop at the
reference's resolution (bicubic). A 3:2 reference (720x480, 144x96, ...) is not cropped at all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoicap.errors import InputError, NotFoundError
from hoicap.generate.backend import BundledBackend, collate, resolve_device, to_device
from hoicap.generate.checkpoint import WEIGHTS_DIR, bundled_weights_path, load_bundled
from hoicap.generate.config import refuse_options
from hoicap.generate.data import ClipTensors, project_clip
from hoicap.generate.model import ControlledDiT
from hoicap.generate.scheduler import sample
from hoicap.log import get_logger

log = get_logger("generate")

ASPECT_TOLERANCE = 0.01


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


def _to_uint8(frames: torch.Tensor) -> np.ndarray:
    """Decoded frames [T, 3, H, W] in [-1, 1] -> uint8 [T, H, W, 3]."""
    return ((frames.cpu().permute(0, 2, 3, 1).numpy() + 1) * 127.5).round().clip(0, 255).astype(np.uint8)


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
    x0_like, ctx, _ = backend.targets(to_device(collate([dummy]), device))
    cond = backend.condition(to_device(collate([clip]), device)) if clip is not None else None
    x0 = sample(backend, ctx, tuple(x0_like.shape), cond, steps=steps, guidance=guidance, seed=seed,
                show_progress=show_progress, control_scale=control_scale, eta=eta)
    return _to_uint8(backend.decode(x0, ctx)[0])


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
    return _to_uint8(backend.decode(x0, ctx)[0])


def _cogvideox_frames(ref: Path, condition: Path | None, dev: torch.device, use_condition: bool,
                      cogvideox: str | Path | None, controlnet: str | Path | None, dtype: str, prompt: str | None,
                      **sampling: Any) -> tuple[Prepared, tuple[int, int], np.ndarray]:
    """:func:`generate_video`'s CogVideoX path: the prepared inputs, the model size and the frames."""
    from hoicap.generate.cogvideox import build_backend, resolve_dtype

    if use_condition and controlnet is None:
        raise InputError("--backend cogvideox needs --controlnet DIR (written by `hoicap train generator "
                         "--backend cogvideox --export DIR`), or --no-condition for CogVideoX alone")
    be, geo = build_backend(cogvideox, controlnet if use_condition else None, num_blocks=1,  # 1: unused
                            dtype=resolve_dtype(dtype, dev))
    be.model.to(dev)
    prep = prepare_inputs(ref, condition, geo, use_condition)
    text = prompt if prompt is not None else (prep.clip.prompt if prep.clip is not None else "")
    return prep, (geo.width, geo.height), generate_frames_cogvideox(be, prep.ref, prep.clip, text, **sampling)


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
    refuse_options(backend, {"bundled": {"--weights": weights is not None},
                             "cogvideox": {"--controlnet": controlnet is not None, "--cogvideox": cogvideox is not None,
                                           "--prompt": prompt is not None, "--dtype": dtype != "auto"}})
    if threads:
        torch.set_num_threads(threads)
    dev = resolve_device(device)  # a bad --device fails before the weights load
    ref, condition = Path(ref), Path(condition) if condition else None
    sampling = {"steps": steps, "seed": seed, "guidance": guidance}
    t0 = time.monotonic()
    if backend == "bundled":
        model = (model or load_bundled(weights)).to(dev)
        prep = prepare_inputs(ref, condition, model.cfg, use_condition)
        size = (model.cfg.width, model.cfg.height)
        frames = generate_frames(model, prep.ref, prep.clip, **sampling)
    else:
        prep, size, frames = _cogvideox_frames(ref, condition, dev, use_condition, cogvideox, controlnet, dtype,
                                               prompt, **sampling)
    log.info("generated %d frames in %.1f s, loading included (%s, %s, %s)", len(frames), time.monotonic() - t0,
             backend, "conditioned" if prep.clip is not None else "base alone", dev)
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
