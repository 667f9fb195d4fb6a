"""The sampler: rectified-flow integration from noise (t = 1) to data (t = 0), for any backend.

Start from Gaussian noise at ``t = 1`` and take ``steps`` Euler steps of ``dx/dt = v`` on a uniform grid down
to ``t = 0`` (deterministic given ``seed``; the noise is drawn on the CPU, so a seed gives the same start on any
device). With a condition, ``v = v_base + G (v_controlled - v_base)``; ``G = 1`` is one controlled pass per step.
"""

from __future__ import annotations

import math

import torch

from hoicap.errors import InputError
from hoicap.generate.backend import Backend
from hoicap.log import progress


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
