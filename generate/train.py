"""Training: stage ``base`` (the I2V model alone) then stage ``control`` (ControlNet + point encoder, base frozen).

Objective (rectified flow): ``x_t = (1 - t) x0 + t eps`` with ``t`` logit-normal (a ``t_uniform`` fraction of
each batch uniform on [0, 1]), target velocity ``eps - x0``. In stage ``control`` a ``time_warp`` fraction of the
clips is replayed on another time line, video and condition alike (:func:`time_warp`), and a ``ref_shift``
fraction gets a reference from a later frame of the clip (:func:`shift_reference`).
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
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoicap import io as hio
from hoicap.config import as_dict
from hoicap.errors import InputError
from hoicap.generate.backend import Backend, collate, resolve_device, to_device
from hoicap.generate.data import PER_FRAME, ClipTensors
from hoicap.log import get_logger

log = get_logger("generate")

STAGES = ("base", "control")


@dataclass(frozen=True)
class TrainConfig:
    """One training stage."""

    stage: str = "base"  #: base or control
    steps: int = 100_000  #: optimiser steps at most
    minutes: float = 30.0  #: wall-clock budget of this run (a resumed run gets its own)
    batch: int = 4
    lr: float = 3e-4
    warmup: int = 50
    weight_decay: float = 0.0
    points: int = 1024  #: points per frame per training step (a random subset; sampling uses all 8192)
    t_uniform: float = 0.0  #: fraction of each batch whose flow time is uniform on [0, 1], the rest logit-normal
    ref_shift: float = 0.0  #: stage control: fraction of each batch whose reference is another frame of the clip
    time_warp: float = 0.0  #: stage control: fraction of each batch replayed on a random time line (same frame 0)
    save_every_s: float = 120.0
    seed: int = 0
    threads: int = 0  #: torch threads, 0 = torch's default
    device: str = "cpu"  #: auto, cpu, cuda or cuda:N (noise and batches are drawn on the CPU, so a seed means the same)
    keep_control: bool = False  #: stage control on a folder's trained base: keep the model's ControlNet (a fine-tune)

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise InputError(f"--stage must be one of {', '.join(STAGES)}, got {self.stage!r}")
        if self.batch < 1 or self.steps < 1 or self.lr <= 0 or self.minutes <= 0:
            raise InputError("--batch, --steps, --lr and --minutes must be positive")
        if not 0.0 <= self.t_uniform <= 1.0:
            raise InputError(f"--t-uniform must be in [0, 1], got {self.t_uniform}")
        if not 0.0 <= self.ref_shift <= 1.0:
            raise InputError(f"--ref-shift must be in [0, 1], got {self.ref_shift}")
        if not 0.0 <= self.time_warp <= 1.0:
            raise InputError(f"--time-warp must be in [0, 1], got {self.time_warp}")


def shift_reference(batch: dict[str, torch.Tensor], frac: float, rng: np.random.Generator
                    ) -> dict[str, torch.Tensor]:
    """Give a ``frac`` fraction of the batch's clips a reference that disagrees with their condition.

    The reference (frame 0 of ``video`` [B, T, 3, H, W]) of each picked clip is replaced by a random later frame
    of the same clip (static camera: same scene, hands and objects elsewhere); frames 1.., the targets, and the
    condition stay. Without it every training reference shows the hands where the condition's frame 0 puts
    them, and the ControlNet learns to keep the reference's hands; with it the hands must go where the points
    say (the motion-swap measure in docs/generate.md; 774 steps at 0.5 cost 2.6 dB of masked gain and did not
    help the swaps, so the shipped recipe leaves it at 0). Returns a new batch; the input is not changed.
    """
    if frac <= 0:
        return batch
    video = batch["video"].clone()
    B, T = video.shape[:2]
    for b in np.flatnonzero(rng.random(B) < frac):
        video[b, 0] = video[b, int(rng.integers(1, T))]
    return dict(batch, video=video)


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
        from hoicap.generate.model import T_MIN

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


def load_weights(model: torch.nn.Module, path: Path, strict: bool = True, prefix: str | None = None) -> None:
    """Load safetensors weights into ``model`` (never unpickles); ``prefix`` loads only the keys under it
    (``"base."``: a trained base into a model whose ControlNet has another shape)."""
    from safetensors.torch import load_file

    from hoicap.errors import FormatError

    try:
        sd = load_file(str(path))
    except Exception as e:  # SafetensorError, OSError
        raise FormatError(path, f"cannot be read as safetensors ({e})") from None
    if prefix is not None:
        model = model.get_submodule(prefix.rstrip("."))
        sd = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
    try:
        missing, unexpected = model.load_state_dict(sd, strict=False)
    except RuntimeError as e:  # a tensor of another shape
        first = str(e).split("\n\t")[1] if "\n\t" in str(e) else str(e)
        raise FormatError(path, f"does not fit the model ({first.strip()})") from None
    if strict and (missing or unexpected):
        raise FormatError(path, f"does not fit the model: missing {missing[:3]}, unexpected {unexpected[:3]}")


def train(backend: Backend, clips: list[ClipTensors], cfg: TrainConfig, out: str | Path,
          on_step: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """Run (or resume) one stage on ``clips``; returns the final state (step, losses, seconds)."""
    out = Path(out)
    if not clips:
        raise InputError("no training clips")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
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
            batch = shift_reference(batch, cfg.ref_shift, rng)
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


def export_weights(model: torch.nn.Module, cfg: Any, out_dir: str | Path, meta: dict[str, Any]) -> Path:
    """Write ``model.safetensors`` (float32) + ``config.json`` (model config and training record) into ``out_dir``."""
    from safetensors.torch import save_file

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().float().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = out_dir / ".model.safetensors.tmp"
    save_file(tensors, str(tmp))
    tmp.chmod(0o644)  # an ordinary, readable file (it ships in the wheel)
    tmp.replace(out_dir / "model.safetensors")
    hio.atomic_write_json(out_dir / "config.json", {"format": "hoicap.generator", "schema_version": 1,
                                                    "model": as_dict(cfg), "training": meta})
    return out_dir / "model.safetensors"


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
