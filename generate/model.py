"""The bundled generator: a small image-to-video diffusion transformer, a point encoder and a ControlNet.

Video space (no autoencoder, a fixed patchification):
    49 RGB frames at 96x64 in [-1, 1]. Frame 0 is the reference. The diffused signal is the *difference*
    of frames 1..48 from the reference, cut into tubelets of 8 frames x 8x8 pixels (``tpatch``, ``patch``): a
    latent grid of 6 x 8 x 12 tokens with 1,536 values each (8 * 8 * 8 * 3). CogVideoX's VAE also keeps its
    first frame apart (and compresses time by 4), so the grids of the two scales have the same layout.

Base (:class:`VideoDiT`): tokens = Linear([noisy tubelet, reference patch]) + learned space/time position;
``depth`` blocks of factorised attention (spatial within a latent frame, temporal along each grid cell) and an
MLP, all modulated by the flow-matching time (adaLN-zero); a zero-initialised output layer predicts the clean
tubelets ``x0`` (x-prediction: a 1,536-value tubelet cannot pass a 128-wide model as noise, but its clean
content can, as in Li & He 2025, "Back to Basics: Let Denoising Generative Models Denoise"); the flow velocity
is ``(x_t - x0) / max(t, 0.05)``. At initialisation ``x0 = 0``: every frame is the reference.

Point encoder (:class:`PointEncoder`, 3DShape2VecSet style): per point Fourier features of xyz plus a label
embedding; ``queries`` learnable latents cross-attend to the frame's points, then self-attention: tokens per
frame [T, Q, C]. :func:`grid_resample` puts them onto the latent grid: each grid cell starts from the mean
embedding of the points that project into it (using the clip's K and cam_from_world) plus its position, and
cross-attends to the point tokens of the frames its tubelet spans. :func:`dense_layout` adds where the points
are inside each cell: a ``dense_sub`` x ``dense_sub`` map per source frame (and for the reference) of learned
per-point channels and occupancy, so a token knows which of its pixels a hand covers in each of its frames.

ControlNet (:class:`ControlNet`): trainable copies of the base's input layer and first ``control_blocks``
blocks; the resampled point tokens enter through a zero-initialised linear; after copy ``i`` a zero-initialised
linear adds its output to the base's hidden state after block ``i``. At initialisation the controlled model
is exactly the base.

Shapes: ``x`` [B, N, D] tokens in grid order (frame-major, then row, then column), N = F' * h' * w'.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the bundled model (the defaults are the shipped weights)."""

    width: int = 96  #: frame width in pixels
    height: int = 64  #: frame height in pixels
    frames: int = 49  #: frames per clip, the first is the reference
    patch: int = 8  #: spatial patch (pixels)
    tpatch: int = 8  #: frames per tubelet
    dim: int = 128  #: transformer width
    depth: int = 4  #: base blocks
    heads: int = 4
    mlp_ratio: float = 3.0
    control_blocks: int = 2  #: base blocks copied into the ControlNet (the first N)
    point_dim: int = 64  #: point-encoder width
    point_queries: int = 32  #: latent queries per frame
    point_fourier: int = 6  #: Fourier octaves per coordinate
    point_layers: int = 1  #: self-attention layers after the cross-attention
    max_labels: int = 16  #: label ids 0..max_labels-1 (higher ids are clipped)
    dense_sub: int = 4  #: dense layout: sub-cells per token side (0 = off), each patch/dense_sub pixels
    dense_dim: int = 8  #: dense layout: learned per-point channels splatted into the sub-cells

    def __post_init__(self) -> None:
        from hoicap.errors import InputError

        if self.dense_sub and self.patch % self.dense_sub:
            raise InputError(f"patch {self.patch} must divide by dense_sub {self.dense_sub}")

        if (self.frames - 1) % self.tpatch or self.width % self.patch or self.height % self.patch:
            raise InputError(f"frames-1 must divide by tpatch and the size by patch, got {self.frames} frames "
                             f"{self.width}x{self.height}, patch {self.patch}, tpatch {self.tpatch}")
        if self.control_blocks > self.depth or self.dim % self.heads:
            raise InputError("control_blocks must be <= depth and dim divisible by heads")

    @property
    def grid(self) -> tuple[int, int, int]:
        """Latent grid (frames, rows, columns)."""
        return (self.frames - 1) // self.tpatch, self.height // self.patch, self.width // self.patch

    @property
    def token_dim(self) -> int:
        return self.tpatch * self.patch * self.patch * 3

    @property
    def ref_dim(self) -> int:
        return self.patch * self.patch * 3


# -- patchification -------------------------------------------------------------------------------------------
def patchify(video: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Frames 1.. of ``video`` [B, T, C, H, W] -> tokens [B, N, tpatch*C*p*p] (C = 3 for RGB)."""
    B, C = video.shape[0], video.shape[2]
    f, h, w = cfg.grid
    p, q = cfg.patch, cfg.tpatch
    x = video[:, 1:1 + f * q].reshape(B, f, q, C, h, p, w, p)
    return x.permute(0, 1, 4, 6, 2, 3, 5, 7).reshape(B, f * h * w, q * C * p * p)


def unpatchify(tokens: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Inverse of :func:`patchify`: tokens [B, N, D] -> frames [B, T-1, 3, H, W]."""
    B = tokens.shape[0]
    f, h, w = cfg.grid
    p, q = cfg.patch, cfg.tpatch
    x = tokens.reshape(B, f, h, w, q, 3, p, p).permute(0, 1, 4, 5, 2, 6, 3, 7)
    return x.reshape(B, f * q, 3, h * p, w * p)


def patchify_ref(ref: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Reference frame [B, 3, H, W] -> patches [B, h*w, p*p*3]."""
    B = ref.shape[0]
    _, h, w = cfg.grid
    p = cfg.patch
    return ref.reshape(B, 3, h, p, w, p).permute(0, 2, 4, 1, 3, 5).reshape(B, h * w, 3 * p * p)


# -- building blocks --------------------------------------------------------------------------------------------
def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of flow times t in [0, 1] (scaled by 1000), [B] -> [B, dim]."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * 1000.0 * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class Attention(nn.Module):
    """Multi-head attention; ``kv=None`` is self-attention."""

    def __init__(self, dim: int, heads: int, kv_dim: int | None = None) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(kv_dim or dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, kv: torch.Tensor | None = None) -> torch.Tensor:
        B, N, C = x.shape
        kv = x if kv is None else kv
        q = self.q(x).reshape(B, N, self.heads, -1).transpose(1, 2)
        k, v = self.kv(kv).reshape(B, kv.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.out(y.transpose(1, 2).reshape(B, N, C))


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale[:, None]) + shift[:, None]


class Block(nn.Module):
    """Spatial attention, temporal attention, MLP; each pre-norm with adaLN-zero from the time embedding."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.dim
        self.grid = cfg.grid
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.norm3 = nn.LayerNorm(d, elementwise_affine=False)
        self.spatial = Attention(d, cfg.heads)
        self.temporal = Attention(d, cfg.heads)
        hidden = int(d * cfg.mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(d, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, d))
        self.ada = nn.Linear(d, 9 * d)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        B, N, D = x.shape
        f, h, w = self.grid
        s1, c1, g1, s2, c2, g2, s3, c3, g3 = self.ada(F.silu(c)).chunk(9, dim=-1)
        y = _modulate(self.norm1(x), s1, c1).reshape(B * f, h * w, D)
        x = x + g1[:, None] * self.spatial(y).reshape(B, N, D)
        y = _modulate(self.norm2(x), s2, c2).reshape(B, f, h * w, D).transpose(1, 2).reshape(B * h * w, f, D)
        y = self.temporal(y).reshape(B, h * w, f, D).transpose(1, 2).reshape(B, N, D)
        x = x + g2[:, None] * y
        return x + g3[:, None] * self.mlp(_modulate(self.norm3(x), s3, c3))


class Embed(nn.Module):
    """Noisy tubelets + reference patches + position -> tokens; time -> conditioning vector."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        f, h, w = cfg.grid
        self.cfg = cfg
        self.proj = nn.Linear(cfg.token_dim + cfg.ref_dim, cfg.dim)
        self.pos_space = nn.Parameter(torch.randn(1, 1, h * w, cfg.dim) * 0.02)
        self.pos_time = nn.Parameter(torch.randn(1, f, 1, cfg.dim) * 0.02)
        self.time = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.SiLU(), nn.Linear(cfg.dim, cfg.dim))

    def forward(self, x: torch.Tensor, t: torch.Tensor, ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, N, _ = x.shape
        f, h, w = self.cfg.grid
        r = ref[:, None].expand(B, f, h * w, ref.shape[-1]).reshape(B, N, -1)
        tok = self.proj(torch.cat([x, r], dim=-1)) + (self.pos_space + self.pos_time).reshape(1, N, -1)
        return tok, self.time(timestep_embedding(t, self.cfg.dim))


class VideoDiT(nn.Module):
    """The base image-to-video model: velocity of the flow from reference-relative video to noise."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = Embed(cfg)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.norm_out = nn.LayerNorm(cfg.dim, elementwise_affine=False)
        self.ada_out = nn.Linear(cfg.dim, 2 * cfg.dim)
        self.out = nn.Linear(cfg.dim, cfg.token_dim)
        for m in (self.ada_out, self.out):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, ref: torch.Tensor,
                residuals: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Predicted clean tokens ``x0`` from ``x`` [B, N, token_dim] noisy tokens, ``t`` [B], ``ref``
        [B, h*w, ref_dim]; ``residuals`` from a ControlNet are added after the first ``len(residuals)`` blocks."""
        h, c = self.embed(x, t, ref)
        for i, block in enumerate(self.blocks):
            h = block(h, c)
            if residuals is not None and i < len(residuals):
                h = h + residuals[i]
        shift, scale = self.ada_out(F.silu(c)).chunk(2, dim=-1)
        return self.out(_modulate(self.norm_out(h), shift, scale))


# -- points -------------------------------------------------------------------------------------------------------
def fourier_features(xyz: torch.Tensor, octaves: int) -> torch.Tensor:
    """[..., 3] in the unit sphere -> [..., 3 + 6 * octaves]: xyz, sin and cos of 2^k * pi * xyz."""
    freqs = (2.0 ** torch.arange(octaves, device=xyz.device, dtype=xyz.dtype)) * math.pi
    a = (xyz[..., None] * freqs).flatten(-2)
    return torch.cat([xyz, torch.sin(a), torch.cos(a)], dim=-1)


class PointEncoder(nn.Module):
    """Per-frame point sets [B, T, P, 3] + labels [B, T, P] -> point embeddings and latent tokens [B, T, Q, C].

    ``cfg`` is any config with ``point_dim``, ``point_queries``, ``point_fourier``, ``point_layers`` and
    ``max_labels`` (:class:`ModelConfig`, or the CogVideoX adapter's).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.point_dim
        self.cfg = cfg
        self.point_in = nn.Linear(3 + 6 * cfg.point_fourier, c)
        self.label = nn.Embedding(cfg.max_labels, c)
        self.queries = nn.Parameter(torch.randn(cfg.point_queries, c) * 0.02)
        self.norm_q = nn.LayerNorm(c)
        self.norm_p = nn.LayerNorm(c)
        self.cross = Attention(c, 4)
        self.mlp = nn.Sequential(nn.LayerNorm(c), nn.Linear(c, 2 * c), nn.GELU(), nn.Linear(2 * c, c))
        self.self_layers = nn.ModuleList(nn.ModuleDict({
            "norm": nn.LayerNorm(c), "attn": Attention(c, 4),
            "mlp": nn.Sequential(nn.LayerNorm(c), nn.Linear(c, 2 * c), nn.GELU(), nn.Linear(2 * c, c))})
            for _ in range(cfg.point_layers))

    def embed_points(self, xyz: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Per-point embeddings [..., P, C]; labels 0 (unused) points are masked out by the callers."""
        lab = labels.clamp(0, self.cfg.max_labels - 1)
        return self.point_in(fourier_features(xyz, self.cfg.point_fourier)) + self.label(lab)

    def forward(self, xyz: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, T, P, _ = xyz.shape
        e = self.embed_points(xyz, labels)
        q = self.queries[None].expand(B * T, -1, -1)
        z = q + self.cross(self.norm_q(q), self.norm_p(e.reshape(B * T, P, -1)))
        z = z + self.mlp(z)
        for layer in self.self_layers:
            z = z + layer["attn"](layer["norm"](z))
            z = z + layer["mlp"](z)
        return e, z.reshape(B, T, self.cfg.point_queries, -1)


def tubelet_frames(frames: int, tpatch: int, first_alone: bool) -> torch.Tensor:
    """Source frames of every latent frame, long [f, tpatch].

    ``first_alone=False`` (the bundled grid): frames 1.. in tubelets of ``tpatch``, frame 0 (the reference) is
    not on the grid. ``first_alone=True`` (CogVideoX's causal VAE): latent frame 0 is frame 0 (repeated to fill
    the row), latent frame k >= 1 holds frames ``tpatch*(k-1)+1 .. tpatch*k``.
    """
    rows = []
    if first_alone:
        rows.append([0] * tpatch)
    for g in range((frames - 1) // tpatch):
        rows.append(list(range(1 + g * tpatch, 1 + (g + 1) * tpatch)))
    return torch.tensor(rows, dtype=torch.long)


def splat_to_grid(values: torch.Tensor, uv: torch.Tensor, valid: torch.Tensor, grid: tuple[int, int, int],
                  frame_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of per-point ``values`` [B, T, P, C] over the grid cells their projections ``uv`` [B, T, P, 2]
    (fractions of the image) fall in; source frame ``frame_index[g, j]`` goes to latent frame ``g``.

    Returns means [B, f*h*w, C] and point counts [B, f*h*w]. Points with ``valid`` false or off-image count
    nowhere.
    """
    B, T, P, C = values.shape
    f, h, w = grid
    src = frame_index.reshape(-1).to(values.device)
    v, uv, valid = values[:, src], uv[:, src], valid[:, src]
    ok = valid & (uv[..., 0] >= 0) & (uv[..., 0] < 1) & (uv[..., 1] >= 0) & (uv[..., 1] < 1)
    col = (uv[..., 0] * w).long().clamp(0, w - 1)
    row = (uv[..., 1] * h).long().clamp(0, h - 1)
    frame = torch.arange(f, device=values.device).repeat_interleave(frame_index.shape[1])[None, :, None]
    cell = (frame * h + row) * w + col  # [B, f*tp, P]
    return _scatter_mean(v, cell, ok, f * h * w)


def _scatter_mean(values: torch.Tensor, cell: torch.Tensor, ok: torch.Tensor, n: int
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of ``values`` [B, ..., C] over the cells ``cell`` [B, ...] (0..n-1) of the entries where ``ok``;
    returns means [B, n, C] (0 where empty) and counts [B, n]."""
    B, C = values.shape[0], values.shape[-1]
    cell = torch.where(ok, cell, torch.full_like(cell, n))  # a dump cell for the others
    flat = (cell + torch.arange(B, device=values.device).reshape(B, *[1] * (cell.dim() - 1)) * (n + 1)).reshape(-1)
    sums = torch.zeros(B * (n + 1), C, device=values.device, dtype=values.dtype)
    sums.index_add_(0, flat, values.reshape(-1, C))
    counts = torch.zeros(B * (n + 1), device=values.device, dtype=values.dtype)
    counts.index_add_(0, flat, torch.ones_like(flat, dtype=values.dtype))
    sums = sums.reshape(B, n + 1, C)[:, :-1]
    counts = counts.reshape(B, n + 1)[:, :-1]
    return sums / counts.clamp(min=1)[..., None], counts


class GridResampler(nn.Module):
    """Point tokens [B, T, Q, C] -> condition tokens on the latent grid [B, N, C]."""

    def __init__(self, point_dim: int, grid: tuple[int, int, int], frame_index: torch.Tensor, heads: int = 4
                 ) -> None:
        super().__init__()
        f, h, w = grid
        if frame_index.shape[0] != f:
            raise ValueError(f"frame_index has {frame_index.shape[0]} rows, the grid {f} frames")
        self.grid = grid
        self.register_buffer("frame_index", frame_index, persistent=False)
        self.cell_in = nn.Linear(point_dim + 1, point_dim)
        self.pos = nn.Parameter(torch.randn(1, f, h * w, point_dim) * 0.02)
        self.norm_q = nn.LayerNorm(point_dim)
        self.norm_kv = nn.LayerNorm(point_dim)
        self.attn = Attention(point_dim, heads)
        self.mlp = nn.Sequential(nn.LayerNorm(point_dim), nn.Linear(point_dim, 2 * point_dim), nn.GELU(),
                                 nn.Linear(2 * point_dim, point_dim))

    def forward(self, point_emb: torch.Tensor, tokens: torch.Tensor, uv: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:
        B, T, Q, C = tokens.shape
        f, h, w = self.grid
        mean, counts = splat_to_grid(point_emb, uv, valid, self.grid, self.frame_index)
        q = self.cell_in(torch.cat([mean, torch.log1p(counts)[..., None]], dim=-1))
        q = (q.reshape(B, f, h * w, C) + self.pos).reshape(B * f, h * w, C)
        kv = tokens[:, self.frame_index.reshape(-1)].reshape(B * f, -1, C)
        q = q + self.attn(self.norm_q(q), self.norm_kv(kv))
        q = q + self.mlp(q)
        return q.reshape(B, f * h * w, C)


def dense_layout(values: torch.Tensor, uv: torch.Tensor, valid: torch.Tensor, grid: tuple[int, int, int],
                 frame_index: torch.Tensor, sub: int) -> torch.Tensor:
    """Where the points are, at sub-token resolution: per latent cell, for each source frame of its tubelet and
    for the reference (frame 0), a ``sub`` x ``sub`` map of the mean of ``values`` [B, T, P, C] over the points
    projecting (``uv`` [B, T, P, 2], fractions of the image) into each sub-cell, plus an occupancy flag.

    Returns [B, f*h*w, (tpatch + 1) * sub * sub * (C + 1)], laid out (frame, sub-row, sub-column, channel).
    The mean and the flag do not depend on how many points a frame has (training keeps 1,024 of 8,192).
    """
    B, T, P, C = values.shape
    f, h, w = grid
    H, W = h * sub, w * sub
    ok = valid & (uv[..., 0] >= 0) & (uv[..., 0] < 1) & (uv[..., 1] >= 0) & (uv[..., 1] < 1)
    col = (uv[..., 0] * W).long().clamp(0, W - 1)
    row = (uv[..., 1] * H).long().clamp(0, H - 1)
    frame = torch.arange(T, device=values.device)[None, :, None]
    mean, counts = _scatter_mean(values, (frame * H + row) * W + col, ok, T * H * W)
    dense = torch.cat([mean, (counts[..., None] > 0).to(values.dtype)], dim=-1)
    dense = dense.reshape(B, T, h, sub, w, sub, C + 1)
    ref = torch.zeros(f, 1, dtype=torch.long, device=frame_index.device)
    src = torch.cat([frame_index, ref], dim=1).to(values.device)  # [f, tpatch + 1]
    x = dense[:, src.reshape(-1)].reshape(B, f, src.shape[1], h, sub, w, sub, C + 1)
    return x.permute(0, 1, 3, 5, 2, 4, 6, 7).reshape(B, f * h * w, -1)


def grid_resample(resampler: GridResampler, point_emb: torch.Tensor, tokens: torch.Tensor, uv: torch.Tensor,
                  valid: torch.Tensor) -> torch.Tensor:
    """Functional alias of :class:`GridResampler` (the grid is the resampler's)."""
    return resampler(point_emb, tokens, uv, valid)


class DenseLayout(nn.Module):
    """Learned per-point channels (a linear map of the point embeddings) laid out by :func:`dense_layout`."""

    def __init__(self, point_dim: int, channels: int, sub: int, tpatch: int) -> None:
        super().__init__()
        self.sub = sub
        self.feat = nn.Linear(point_dim, channels) if sub else None
        self.out_dim = (tpatch + 1) * sub * sub * (channels + 1) if sub else 0

    def forward(self, point_emb: torch.Tensor, uv: torch.Tensor, valid: torch.Tensor, grid: tuple[int, int, int],
                frame_index: torch.Tensor) -> torch.Tensor:
        if self.feat is None:
            return point_emb.new_zeros(point_emb.shape[0], grid[0] * grid[1] * grid[2], 0)
        return dense_layout(self.feat(point_emb), uv, valid, grid, frame_index, self.sub)


class ControlNet(nn.Module):
    """Trainable copies of the base's embedding and first N blocks, zero-initialised in and out projections."""

    def __init__(self, base: VideoDiT, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = copy.deepcopy(base.embed)
        self.blocks = nn.ModuleList(copy.deepcopy(base.blocks[i]) for i in range(cfg.control_blocks))
        self.points = PointEncoder(cfg)
        self.resample = GridResampler(cfg.point_dim, cfg.grid, tubelet_frames(cfg.frames, cfg.tpatch, False))
        self.dense = DenseLayout(cfg.point_dim, cfg.dense_dim, cfg.dense_sub, cfg.tpatch)
        self.cond_in = nn.Linear(cfg.point_dim + self.dense.out_dim, cfg.dim)
        self.outs = nn.ModuleList(nn.Linear(cfg.dim, cfg.dim) for _ in range(cfg.control_blocks))
        for m in [self.cond_in, *self.outs]:
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def condition_tokens(self, xyz: torch.Tensor, labels: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """Points [B, T, P, 3], labels [B, T, P], projections [B, T, P, 2] -> grid tokens
        [B, N, point_dim + dense out_dim]: the resampled point tokens and the dense layout."""
        emb, tokens = self.points(xyz, labels)
        valid = labels > 0
        grid = self.resample(emb, tokens, uv, valid)
        return torch.cat([grid, self.dense(emb, uv, valid, self.cfg.grid, self.resample.frame_index)], dim=-1)

    def forward(self, x: torch.Tensor, t: torch.Tensor, ref: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        h, c = self.embed(x, t, ref)
        h = h + self.cond_in(cond)
        out = []
        for block, proj in zip(self.blocks, self.outs, strict=True):
            h = block(h, c)
            out.append(proj(h))
        return out


T_MIN = 0.05  #: velocity = (x_t - x0) / max(t, T_MIN)


class ControlledDiT(nn.Module):
    """Base + ControlNet: the bundled generator. ``velocity(..., cond=None)`` runs the base alone."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.base = VideoDiT(cfg)
        self.control = ControlNet(self.base, cfg)

    def reset_control(self) -> None:
        """Re-copy the ControlNet from the (trained) base, zero projections: start of stage 2."""
        self.control = ControlNet(self.base, self.cfg)

    def velocity(self, x: torch.Tensor, t: torch.Tensor, ref: torch.Tensor, cond: torch.Tensor | None = None,
                 control_scale: float = 1.0) -> torch.Tensor:
        res = None
        if cond is not None:
            res = [r * control_scale for r in self.control(x, t, ref, cond)]
        x0 = self.base(x, t, ref, res)
        return (x - x0) / t.clamp(min=T_MIN).reshape(-1, 1, 1)
