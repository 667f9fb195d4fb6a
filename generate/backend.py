"""The interface the trainer and the sampler share, and its bundled implementation.

A backend turns a batch of clips into flow-matching targets and predicts velocities:

* ``targets(batch) -> (x0, ctx, weight)``: the clean signal ``x0`` (tokens or latents), what conditions every
  step (the reference), and the per-element loss weight ``1 + mask``;
* ``condition(batch) -> cond``: the point condition on the model's token/latent grid (ControlNet side);
* ``velocity(x, t, ctx, cond=None, control_scale=1.0)``: the flow velocity ``eps - x0`` at ``x = (1-t) x0 + t eps``;
  ``cond=None`` is the base alone;
* ``decode(x0, ctx) -> frames`` [B, T, 3, H, W] in [-1, 1];
* ``base_parameters()`` / ``control_parameters()``: what trains in stage 1 / stage 2.

A batch is a dict of tensors: ``video`` [B, T, 3, H, W] in [-1, 1] (frame 0 the reference), ``points``
[B, T, P, 3] normalised, ``labels`` [B, T, P] int64, ``uv`` [B, T, P, 2] projections as fractions of the image,
``mask`` [B, T, H, W] in {0, 1}. The CogVideoX adapter (:mod:`hoicap.generate.cogvideox`) implements the same.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import numpy as np
import torch
from torch import nn

from hoicap.errors import InputError
from hoicap.generate.data import ClipTensors
from hoicap.generate.model import T_MIN, ControlledDiT, ModelConfig, patchify, patchify_ref, unpatchify


class Backend(Protocol):
    model: nn.Module

    def targets(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...

    def condition(self, batch: dict[str, torch.Tensor]) -> torch.Tensor: ...

    def velocity(self, x: torch.Tensor, t: torch.Tensor, ctx: torch.Tensor, cond: torch.Tensor | None = None,
                 control_scale: float = 1.0) -> torch.Tensor: ...

    def decode(self, x0: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor: ...

    def base_parameters(self) -> Iterator[nn.Parameter]: ...

    def control_parameters(self) -> Iterator[nn.Parameter]: ...


def resolve_device(name: str = "auto") -> torch.device:
    """``--device``: ``auto`` (CUDA when torch sees a GPU, else the CPU), ``cpu``, ``cuda`` or ``cuda:N``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit()):
        if not torch.cuda.is_available():
            raise InputError(f"--device {name}: torch sees no CUDA GPU here (a CPU build of torch, or no driver); "
                             "use --device cpu")
        if name != "cuda" and int(name[5:]) >= torch.cuda.device_count():
            raise InputError(f"--device {name}: torch sees {torch.cuda.device_count()} CUDA GPU(s)")
        return torch.device(name)
    raise InputError(f"--device must be auto, cpu, cuda or cuda:N, got {name!r}")


def to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    """Every tensor of a batch on ``device`` (no copy when it is already there)."""
    return {k: v.to(device) for k, v in batch.items()}


def collate(clips: list[ClipTensors], points: int | None = None, rng: np.random.Generator | None = None
            ) -> dict[str, torch.Tensor]:
    """Stack clips into a batch; ``points`` keeps a random subset of that many points per frame."""
    def pick(c: ClipTensors) -> np.ndarray:
        P = c.points.shape[1]
        if points is None or points >= P:
            return np.arange(P)
        return np.sort((rng or np.random.default_rng()).choice(P, points, replace=False))

    idx = [pick(c) for c in clips]
    video = torch.from_numpy(np.stack([c.video for c in clips])).permute(0, 1, 4, 2, 3).float() / 127.5 - 1.0
    return {
        "video": video,
        "points": torch.from_numpy(np.stack([c.points[:, i] for c, i in zip(clips, idx, strict=True)])).float(),
        "labels": torch.from_numpy(np.stack([c.labels[:, i] for c, i in zip(clips, idx, strict=True)])).long(),
        "uv": torch.from_numpy(np.stack([c.uv[:, i] for c, i in zip(clips, idx, strict=True)])).float(),
        "mask": torch.from_numpy(np.stack([c.mask for c in clips])).float(),
    }


class BundledBackend:
    """The bundled :class:`ControlledDiT` in pixel-tubelet space (see :mod:`hoicap.generate.model`)."""

    x0_loss = True  #: the model predicts x0; the trainer scores it in x0 space
    t_min = T_MIN  #: velocity = (x_t - x0) / max(t, t_min), so x0 = x_t - max(t, t_min) * velocity

    def __init__(self, model: ControlledDiT) -> None:
        self.model = model
        self.cfg: ModelConfig = model.cfg

    def targets(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        video = batch["video"]
        ref = video[:, 0]
        x0 = patchify(video - ref[:, None], self.cfg)
        mask = batch["mask"][:, :, None].expand(-1, -1, 3, -1, -1)
        weight = 1.0 + patchify(mask, self.cfg)
        return x0, patchify_ref(ref, self.cfg), weight

    def condition(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.model.control.condition_tokens(batch["points"], batch["labels"], batch["uv"])

    def velocity(self, x: torch.Tensor, t: torch.Tensor, ctx: torch.Tensor, cond: torch.Tensor | None = None,
                 control_scale: float = 1.0) -> torch.Tensor:
        return self.model.velocity(x, t, ctx, cond, control_scale)

    def decode(self, x0: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        B = x0.shape[0]
        p = self.cfg.patch
        _, h, w = self.cfg.grid
        ref = ctx.reshape(B, h, w, 3, p, p).permute(0, 3, 1, 4, 2, 5).reshape(B, 3, h * p, w * p)
        frames = unpatchify(x0, self.cfg) + ref[:, None]
        return torch.cat([ref[:, None], frames], dim=1).clamp(-1, 1)

    def base_parameters(self) -> Iterator[nn.Parameter]:
        return self.model.base.parameters()

    def control_parameters(self) -> Iterator[nn.Parameter]:
        return self.model.control.parameters()
