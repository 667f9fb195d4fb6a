"""What a generator run is configured by, without torch (the CLI imports it to write its defaults once):
:class:`TrainConfig`, the backends and their training defaults, and the check that an option fits its backend."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hoicap.errors import InputError

BACKENDS = ("bundled", "cogvideox")  #: ``--backend`` of ``hoicap generate`` and ``hoicap train generator``
STAGES = ("base", "control")  #: training stages, in order
#: what differs from :class:`TrainConfig`'s defaults (the bundled model's) per ``--backend``
BACKEND_DEFAULTS: dict[str, dict[str, Any]] = {"bundled": {}, "cogvideox": {"batch": 1, "lr": 1e-5}}


@dataclass(frozen=True)
class TrainConfig:
    """A training run: one stage (``base``, ``control``) or ``both`` (:func:`train_bundled`: base, then control
    on it, ``minutes`` split evenly). The defaults are the bundled model's and ``hoicap train generator``'s."""

    stage: str = "base"  #: base, control, or both (train_bundled only)
    steps: int = 100_000  #: optimiser steps at most (per stage, counted across resumes)
    minutes: float = 30.0  #: wall-clock budget of this run (a resumed run gets its own)
    batch: int = 4  #: clips per step
    lr: float = 3e-4  #: AdamW learning rate (constant after the warm-up)
    warmup: int = 50  #: linear warm-up steps
    weight_decay: float = 0.0
    points: int = 1024  #: points per frame per training step (a random subset; sampling uses all 8192)
    t_uniform: float = 0.0  #: fraction of each batch whose flow time is uniform on [0, 1], the rest logit-normal
    time_warp: float = 0.0  #: stage control: fraction of each batch replayed on a random time line (same frame 0)
    save_every_s: float = 120.0  #: checkpoint interval, seconds
    seed: int = 0  #: seed of batches and noise
    threads: int = 0  #: torch threads, 0 = torch's default
    device: str = "cpu"  #: auto, cpu, cuda or cuda:N (noise and batches are drawn on the CPU, so a seed means the same)
    keep_control: bool = False  #: stage control on a folder's trained base: keep the model's ControlNet (a fine-tune)

    def __post_init__(self) -> None:
        if self.stage not in (*STAGES, "both"):
            raise InputError(f"--stage must be one of {', '.join(STAGES)} or both, got {self.stage!r}")
        if self.batch < 1 or self.steps < 1 or self.lr <= 0 or self.minutes <= 0:
            raise InputError("--batch, --steps, --lr and --minutes must be positive")
        if not 0.0 <= self.t_uniform <= 1.0:
            raise InputError(f"--t-uniform must be in [0, 1], got {self.t_uniform}")
        if not 0.0 <= self.time_warp <= 1.0:
            raise InputError(f"--time-warp must be in [0, 1], got {self.time_warp}")

    @classmethod
    def for_backend(cls, backend: str, **given: Any) -> TrainConfig:
        """The config of a ``backend``'s run: ``given`` fields, a ``None`` one taking the backend's default."""
        return cls(**{**BACKEND_DEFAULTS[backend], **{k: v for k, v in given.items() if v is not None}})


BACKENDS = ("bundled", "cogvideox")  #: ``--backend`` of ``hoicap generate`` and ``hoicap train generator``


def refuse_options(backend: str, only: dict[str, dict[str, bool]], error: type[Exception] = InputError) -> None:
    """Check ``--backend`` and that no option of another backend was given: ``only[b][name]`` is true when the
    option ``name`` of backend ``b`` was given. Raises ``error`` (one line) naming them."""
    if backend not in BACKENDS:
        raise error(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    for other, options in only.items():
        given = [name for name, on in options.items() if on]
        if other != backend and given:
            verb = "is an option" if len(given) == 1 else "are options"
            raise error(f"{', '.join(given)} {verb} of --backend {other}, not of --backend {backend}")
