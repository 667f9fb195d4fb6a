"""Training: stage ``base`` (the I2V model alone) then stage ``control`` (ControlNet + point encoder, base frozen).

Objective (rectified flow): ``x_t = (1 - t) x0 + t eps`` with ``t`` logit-normal (a ``t_uniform`` fraction of
each batch uniform on [0, 1]), target velocity ``eps - x0``. In stage ``control`` a ``time_warp`` fraction of the
clips is replayed on another time line, video and condition alike (:func:`time_warp`).
A backend with ``x0_loss = True`` (the bundled x-predicting model) is scored in x0 space: the velocity error
times ``min(t, 0.05..)``, i.e. the error of ``x_t - t v``; CogVideoX (v-prediction) in velocity space. The
squared error is weighted per element by ``1 + mask`` in stage ``control`` (mask = projected hand/object
condition points) and by 1 in stage ``base``. AdamW, constant learning rate after a short warm-up, gradient
clipping at 1.

Checkpoints (resumable, in ``OUT``): ``{stage}.safetensors`` (all model weights; a backend with a
``checkpoint_prefix``, CogVideoX: only the weights under it, the ControlNet), ``{stage}_optim.pt`` (the
optimiser state, read back with ``torch.load(weights_only=True)``), ``{stage}_state.json`` (step, loss
history, config) and ``loss_{stage}.png``. Training stops at ``steps`` or when ``minutes`` run out, whichever
comes first, and saves.

Drivers (what ``hoicap train generator`` calls, with one :class:`~hoicap.generate.config.TrainConfig`):
:func:`train_bundled` (load the clips, base then control, export the weights) and :func:`train_cogvideox`
(a ControlNet around the frozen CogVideoX-5B-I2V).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoicap import io as hio
from hoicap.config import as_dict
from hoicap.errors import InputError
from hoicap.generate.backend import Backend, BundledBackend, collate, resolve_device, to_device
from hoicap.generate.checkpoint import export_weights, load_bundled, load_weights
from hoicap.generate.config import STAGES, TrainConfig
from hoicap.generate.data import PER_FRAME, ClipTensors, list_clips, load_clip_tensors
from hoicap.generate.model import T_MIN, ControlledDiT, ModelConfig
from hoicap.log import get_logger, progress

log = get_logger("generate")

WARP_SPEEDS = (0.0, 0.5, 1.0, 1.5, 2.0, -1.0)  #: frames of the clip per output frame, one per segment
WARP_SEGMENTS = 4


def random_time_warp(frames: int, rng: np.random.Generator, segments: int = WARP_SEGMENTS) -> np.ndarray:
    """A random time line through a clip of ``frames`` frames: source frame indices long [frames], index 0 = 0.

    The output frames are cut into ``segments`` equal runs; each plays the clip at a speed drawn from
    :data:`WARP_SPEEDS` (0 holds, 2 skips every other frame, -1 plays backwards), clipped to the clip's ends.
    """
    n = frames - 1
    seg = np.minimum(np.arange(n) * segments // max(n, 1), segments - 1)
    speed = rng.choice(WARP_SPEEDS, size=segments)[seg]
    pos = np.zeros(frames)
    for i in range(n):
        pos[i + 1] = np.clip(pos[i] + speed[i], 0, n)
    return np.floor(pos + 1e-9).astype(np.int64)


def time_warp(batch: dict[str, torch.Tensor], frac: float, rng: np.random.Generator,
              warps: list[np.ndarray] | None = None) -> dict[str, torch.Tensor]:
    """Replay a ``frac`` fraction of the batch's clips on a random time line (:func:`random_time_warp`): every
    per-frame tensor (``video``, ``points``, ``labels``, ``uv``, ``mask``, all [B, T, ...]) is re-indexed by the
    same source frames, so the targets stay exact and frame 0, the reference, is unchanged.

    Why: every synthetic clip of a preset plays the same script (phase times jittered by 2.5 %), so the
    reference alone says what the hands do when, and the ControlNet can lower the loss without reading the
    condition's motion. A warped clip starts from the same reference and moves on another time line (holds,
    faster, backwards) that only the condition tells. ``warps`` (one index array or None per clip) overrides
    the draw. Returns a new batch; the input is not changed.
    """
    B, T = batch["video"].shape[:2]
    if warps is None:
        if frac <= 0:
            return batch
        warps = [random_time_warp(T, rng) if rng.random() < frac else None for _ in range(B)]
    if all(w is None for w in warps):
        return batch
    out = {k: v.clone() for k, v in batch.items()}
    for b, w in enumerate(warps):
        if w is None:
            continue
        idx = torch.as_tensor(w, dtype=torch.long)
        if idx.shape != (T,) or int(idx[0]) != 0 or int(idx.min()) < 0 or int(idx.max()) >= T:
            raise ValueError(f"a time warp needs {T} source frames in 0..{T - 1}, starting at 0")
        for k in PER_FRAME:
            out[k][b] = batch[k][b, idx.to(batch[k].device)]
    return out


def flow_loss(backend: Backend, batch: dict[str, torch.Tensor], stage: str, gen: torch.Generator,
              t_uniform: float = 0.0) -> torch.Tensor:
    """The weighted flow-matching loss of one batch; a ``t_uniform`` fraction of it has t ~ U(0, 1) (the
    high-noise end, where sampling lays out the video, is rare under the logit-normal)."""
    x0, ctx, weight = backend.targets(batch)
    B = x0.shape[0]
    t = torch.sigmoid(torch.randn(B, generator=gen))
    if t_uniform > 0:
        u = torch.rand(B, generator=gen)
        t = torch.where(torch.rand(B, generator=gen) < t_uniform, u, t)
    eps = torch.randn(x0.shape, generator=gen).to(x0.device)  # drawn on the CPU: one seed, one noise, any device
    t = t.to(x0.device)
    tt = t.reshape(B, *([1] * (x0.dim() - 1)))
    xt = (1 - tt) * x0 + tt * eps
    cond = backend.condition(batch) if stage == "control" else None
    v = backend.velocity(xt, t, ctx, cond)
    w = weight if stage == "control" else torch.ones_like(weight)
    err = (v - (eps - x0)) ** 2
    if getattr(backend, "x0_loss", False):
        err = err * tt.clamp(min=T_MIN) ** 2
    return (err * w).sum() / w.sum()


def _trainable(backend: Backend, stage: str) -> list[torch.nn.Parameter]:
    for p in backend.model.parameters():
        p.requires_grad_(False)
    params = list(backend.base_parameters() if stage == "base" else backend.control_parameters())
    for p in params:
        p.requires_grad_(True)
    return params


def plot_losses(path: Path, losses: list[float], title: str) -> None:
    """Loss curve (raw and a running mean) as PNG, written atomically."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    y = np.asarray(losses)
    ax.plot(y, lw=0.5, alpha=0.4, label="batch")
    if len(y) >= 10:
        k = max(5, len(y) // 30)
        ax.plot(np.arange(k - 1, len(y)), np.convolve(y, np.ones(k) / k, mode="valid"), lw=1.5, label=f"mean {k}")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("flow loss")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    hio.atomic_write_bytes(path, buf.getvalue())


def save_checkpoint(out: Path, stage: str, backend: Backend, opt: torch.optim.Optimizer, state: dict[str, Any]
                    ) -> None:
    from safetensors.torch import save_file

    out.mkdir(parents=True, exist_ok=True)
    prefix = getattr(backend, "checkpoint_prefix", None)  # a frozen multi-GB base is not saved every 2 minutes
    tensors = {k: v.detach().cpu().contiguous() for k, v in backend.model.state_dict().items()
               if prefix is None or k.startswith(prefix)}
    tmp = out / f".{stage}.safetensors.tmp"
    save_file(tensors, str(tmp))
    tmp.replace(out / f"{stage}.safetensors")
    tmp = out / f".{stage}_optim.pt.tmp"
    torch.save(opt.state_dict(), tmp)
    tmp.replace(out / f"{stage}_optim.pt")
    hio.atomic_write_json(out / f"{stage}_state.json", state)
    plot_losses(out / f"loss_{stage}.png", state["losses"], f"stage {stage}: {state['step']} steps")


def _start(backend: Backend, cfg: TrainConfig, out: Path
           ) -> tuple[dict[str, Any], list[torch.nn.Parameter], torch.optim.Optimizer, torch.device]:
    """The state, trainable parameters, optimiser and device of a stage: resumed from ``out``'s checkpoint, or new
    (stage control on ``out``'s trained base: that base, the ControlNet re-copied from it unless
    ``keep_control``)."""
    stage = cfg.stage
    state: dict[str, Any] = {"stage": stage, "step": 0, "losses": [], "seconds": 0.0, "config": as_dict(cfg)}
    ckpt = out / f"{stage}.safetensors"
    if stage == "control" and not ckpt.is_file():
        base_ckpt = out / "base.safetensors"
        if base_ckpt.is_file():
            load_weights(backend.model, base_ckpt, prefix="base.")
            if cfg.keep_control:
                log.info("stage control starts from the base in %s and the ControlNet it was given", base_ckpt)
            else:
                log.info("stage control starts from %s (ControlNet re-copied from the trained base)", base_ckpt)
                if hasattr(backend.model, "reset_control"):
                    backend.model.reset_control()
    device = resolve_device(cfg.device)
    backend.model.to(device)
    params = _trainable(backend, stage)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.99))
    if ckpt.is_file():
        load_weights(backend.model, ckpt, prefix=getattr(backend, "checkpoint_prefix", None))
        params = _trainable(backend, stage)
        opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.99))
        opt.load_state_dict(torch.load(out / f"{stage}_optim.pt", weights_only=True, map_location=device))
        state = hio.read_json(out / f"{stage}_state.json")
        log.info("resuming stage %s at step %d", stage, state["step"])
    return state, params, opt, device


def train(backend: Backend, clips: list[ClipTensors], cfg: TrainConfig, out: str | Path,
          on_step: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """Run (or resume) one stage on ``clips``; returns the final state (step, losses, seconds)."""
    out = Path(out)
    if not clips:
        raise InputError("no training clips")
    if cfg.stage not in STAGES:
        raise InputError(f"train runs one stage ({', '.join(STAGES)}); --stage both is train_bundled's")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    stage = cfg.stage
    state, params, opt, device = _start(backend, cfg, out)
    rng = np.random.default_rng(cfg.seed + state["step"])
    gen = torch.Generator().manual_seed(cfg.seed * 7919 + state["step"])
    backend.model.train()
    start = last_save = time.monotonic()
    seconds0, step0 = state["seconds"], state["step"]
    while state["step"] < cfg.steps and time.monotonic() - start < cfg.minutes * 60:
        step = state["step"]
        for g in opt.param_groups:
            g["lr"] = cfg.lr * min(1.0, (step + 1) / cfg.warmup)
        pick = rng.choice(len(clips), size=cfg.batch, replace=len(clips) < cfg.batch)
        batch = collate([clips[i] for i in pick], cfg.points, rng)
        if stage == "control":
            batch = time_warp(batch, cfg.time_warp, rng)
        batch = to_device(batch, device)
        if hasattr(backend, "extend_batch"):  # what the backend needs beyond the clips' tensors (CogVideoX: T5 text)
            batch = backend.extend_batch(batch, [clips[i] for i in pick])
        loss = flow_loss(backend, batch, stage, gen, cfg.t_uniform)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        state["step"] = step + 1
        state["losses"].append(float(loss.detach()))
        state["seconds"] = seconds0 + time.monotonic() - start
        if on_step:
            on_step(state["step"], state["losses"][-1])
        if step % 25 == 0:
            log.info("stage %s step %d loss %.4f (%.1f s/step)", stage, step, state["losses"][-1],
                     (time.monotonic() - start) / max(1, state["step"] - step0))
        if time.monotonic() - last_save > cfg.save_every_s:
            save_checkpoint(out, stage, backend, opt, state)
            last_save = time.monotonic()
    save_checkpoint(out, stage, backend, opt, state)
    backend.model.eval()
    log.info("stage %s: %d steps, %.0f s, last-50 mean loss %.4f", stage, state["step"], state["seconds"],
             float(np.mean(state["losses"][-50:])))
    return state


def state_summary(out: Path) -> dict[str, Any]:
    """Steps, seconds and final mean loss of each finished stage in a training folder."""
    summary = {}
    for stage in STAGES:
        f = out / f"{stage}_state.json"
        if f.is_file():
            s = json.loads(f.read_text())
            summary[stage] = {"steps": s["step"], "seconds": round(s["seconds"], 1),
                              "loss_last50": round(float(np.mean(s["losses"][-50:])), 5)}
    return summary


def _load_clips(paths: list[Path], size: tuple[int, int], frames: int, points: int) -> list[ClipTensors]:
    """Condition clips at model size ``(w, h)``, ``max(points, 2048)`` points kept per frame."""
    return [load_clip_tensors(p, size, frames, points=max(points, 2048), seed=i)
            for i, p in enumerate(progress(paths, "loading clips"))]


def train_bundled(data: str | Path, output: str | Path, config: TrainConfig, *, init: str | Path | None = None,
                  export: str | Path | None = None, max_clips: int | None = None,
                  model_cfg: ModelConfig | None = None) -> dict[str, Any]:
    """``hoicap train generator``: load the clips in ``data``, run ``config``'s stage(s) in ``output``,
    optionally export the weights to ``export``; returns :func:`state_summary`.

    ``init``: a weights folder (model.safetensors + config.json, e.g. the bundled ``generate/weights``) the model
    starts from, with its config, when the training folder holds no checkpoint of the stage yet (a fine-tune; a
    folder that holds one resumes it). Stage base then fine-tunes its base; stage control fine-tunes its
    ControlNet, on the folder's trained base when there is one (``both``: the base, then the ControlNet on it),
    where a run without ``init`` re-copies the ControlNet from that base. ``model_cfg``: the size of a new model
    (default: the shipped one's)."""
    resolve_device(config.device)  # a bad --device fails before the clips load
    if config.threads:
        torch.set_num_threads(config.threads)
    output = Path(output)
    start = load_bundled(init) if init is not None else None
    if start is not None and model_cfg is not None and model_cfg != start.cfg:
        raise InputError(f"--init {init} holds a model of another config than the one asked for")
    cfg = start.cfg if start is not None else (model_cfg or ModelConfig())
    clips = _load_clips(list_clips(data)[:max_clips], (cfg.width, cfg.height), cfg.frames, config.points)
    log.info("training on %d clips from %s", len(clips), data)
    torch.manual_seed(config.seed)
    backend = BundledBackend(start.train() if start is not None else ControlledDiT(cfg))
    stages = STAGES if config.stage == "both" else (config.stage,)
    for s in stages:
        train(backend, clips, dataclasses.replace(config, stage=s, minutes=config.minutes / len(stages),
                                                  keep_control=start is not None), output)
    summary = state_summary(output)
    if export is not None:
        if "control" not in summary:
            raise InputError("--export needs a trained control stage in the training folder")
        export_weights(backend.model, cfg, export, {"data": str(data), "clips": len(clips), "stages": summary,
                                                    **({"init": str(init)} if init is not None else {})})
    return summary


def train_cogvideox(data: str | Path, output: str | Path, config: TrainConfig, *,
                    cogvideox: str | Path | None = None, blocks: int | None = 18, dtype: str = "auto",
                    cache_latents: bool = True, export: str | Path | None = None,
                    max_clips: int | None = None) -> dict[str, Any]:
    """``hoicap train generator --backend cogvideox``: train (or resume) a ControlNet of ``blocks`` copied blocks
    around the frozen CogVideoX-5B-I2V in the diffusers folder ``cogvideox`` on the condition clips in ``data``
    (loaded at the model's 720x480, 49 frames), with the bundled model's trainer; ``export`` gets
    ``controlnet.safetensors`` + ``controlnet.json`` for ``hoicap generate --backend cogvideox --controlnet``.
    ``cache_latents``: encode each clip's video once into ``output/latents/`` (reused on resume) and keep only
    the latents in memory (:func:`hoicap.generate.cogvideox.load_clips_latent_cached`)."""
    from hoicap.generate.cogvideox import build_backend, load_clips_latent_cached, resolve_dtype, save_control

    if config.stage == "base":
        raise InputError("--backend cogvideox trains the ControlNet only (--stage control): CogVideoX's base is "
                         "pretrained and stays frozen")
    if cache_latents and config.time_warp > 0:
        raise InputError("--time-warp replays the clips' videos, which cached latents cannot: add "
                         "--no-cache-latents (the videos then stay in memory, ~120 MB per clip)")
    dev = resolve_device(config.device)
    if config.threads:
        torch.set_num_threads(config.threads)
    paths = list_clips(data)[:max_clips]
    torch.manual_seed(config.seed)
    backend, geo = build_backend(cogvideox, None, num_blocks=blocks, dtype=resolve_dtype(dtype, dev))
    if cache_latents:
        backend.vae.to(dev)  # the encoding runs where the model will
        clips = load_clips_latent_cached(backend, paths, geo, Path(output) / "latents",
                                         points=max(config.points, 2048), seed=config.seed)
    else:
        clips = _load_clips(paths, (geo.width, geo.height), geo.frames, config.points)
    log.info("training a CogVideoX ControlNet (%s blocks) on %d clips from %s at %dx%d", blocks or "all",
             len(clips), data, geo.width, geo.height)
    train(backend, clips, dataclasses.replace(config, stage="control", device=str(dev)), output)
    if export is not None:
        save_control(backend.control, export)
    return state_summary(Path(output))
