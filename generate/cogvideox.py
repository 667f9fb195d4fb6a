"""The same point-cloud ControlNet around diffusers' ``CogVideoXTransformer3DModel`` (CogVideoX-5B-I2V).

:class:`CogVideoXControlNet` copies the base's patch embedding, time embedding and its first ``num_blocks``
transformer blocks (DaS copies 18; ``None`` copies all), adds the point encoder and the grid resampler of the
bundled model (point tokens resampled onto the latent token grid: 13 latent frames, frame 0 alone, then 4
frames each, 30x45 tokens at 720x480), a zero-initialised input linear for the condition and one
zero-initialised linear per copied block whose output is added to the base's video tokens after the same block.
The base stays frozen; at initialisation the controlled output is exactly the base's.

:class:`CogVideoXBackend` puts it behind the flow-matching interface of :mod:`hoicap.generate.backend`, so the
trainer and the sampler are the bundled model's. CogVideoX is a v-prediction DDPM; a flow state
``x = (1 - s) x0 + s eps`` is the DDPM state ``c x`` with ``c = 1 / sqrt((1 - s)^2 + s^2)`` at the (continuous)
DDPM time whose ``sigma / (alpha + sigma)`` equals ``s`` (read off the scheduler's ``alphas_cumprod``), and the
predicted ``v`` converts to the flow velocity ``eps - x0 = (sigma x + alpha v) - (alpha x - sigma v)``. The clip's
prompt reaches the model as T5 embeddings (``encoder_hidden_states``; :func:`encode_prompt` with the folder's
text encoder).

diffusers is imported only when the adapter is used (``pip install 'hoicap[cogvideox]'``).
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hoicap.errors import FormatError, MissingDependencyError, NotFoundError
from hoicap.generate.model import DenseLayout, GridResampler, PointEncoder, tubelet_frames
from hoicap.log import get_logger, progress

log = get_logger("generate")

HF_REPO = "THUDM/CogVideoX-5b-I2V"


def _diffusers() -> Any:
    try:
        import diffusers
    except ImportError:
        raise MissingDependencyError("the CogVideoX adapter (diffusers)", "pip install 'hoicap[cogvideox]' "
                                     "(diffusers, transformers, accelerate, sentencepiece)") from None
    return diffusers


def find_cogvideox() -> Path | None:
    """A local CogVideoX-5B-I2V folder (diffusers layout): ``$HOICAP_COGVIDEOX`` or the Hugging Face cache."""
    env = os.environ.get("HOICAP_COGVIDEOX")
    if env and (Path(env) / "transformer").is_dir():
        return Path(env)
    hub = Path(os.environ.get("HF_HUB_CACHE") or Path(os.environ.get("HF_HOME", Path.home() / ".cache" /
                                                                     "huggingface")) / "hub")
    snaps = hub / ("models--" + HF_REPO.replace("/", "--")) / "snapshots"
    if snaps.is_dir():
        for snap in sorted(snaps.iterdir(), reverse=True):
            if (snap / "transformer" / "config.json").is_file():
                return snap
    return None


@dataclass(frozen=True)
class CogControlConfig:
    """The ControlNet around CogVideoX: blocks copied and the point encoder's size."""

    num_blocks: int | None = 18  #: first N base blocks copied (None = all)
    point_dim: int = 256
    point_queries: int = 64
    point_fourier: int = 6
    point_layers: int = 2
    max_labels: int = 16
    frames: int = 49  #: video frames (the latent grid has (frames - 1) / 4 + 1 frames)
    temporal_compression: int = 4
    dense_sub: int = 2  #: dense layout sub-cells per latent token side (0 = off), as the bundled model's
    dense_dim: int = 8  #: learned per-point channels of the dense layout


def _block_io(base: nn.Module) -> tuple[int, int]:
    c = base.config
    return c.num_attention_heads * c.attention_head_dim, c.num_layers


class CogVideoXControlNet(nn.Module):
    """Trainable copies of a CogVideoX transformer's embeddings and first blocks, fed by point tokens."""

    def __init__(self, base: nn.Module, cfg: CogControlConfig, latent_hw: tuple[int, int]) -> None:
        super().__init__()
        inner, layers = _block_io(base)
        n = layers if cfg.num_blocks is None else cfg.num_blocks
        if not 1 <= n <= layers:
            raise ValueError(f"num_blocks must be 1..{layers}, got {n}")
        if base.config.patch_size_t is not None:
            raise ValueError("CogVideoX 1.5 (temporal patches) is not supported; use CogVideoX-5b-I2V (1.0)")
        self.cfg = cfg
        p = base.config.patch_size
        f = (cfg.frames - 1) // cfg.temporal_compression + 1
        self.grid = (f, latent_hw[0] // p, latent_hw[1] // p)
        self.patch_embed = copy.deepcopy(base.patch_embed)
        self.time_proj = copy.deepcopy(base.time_proj)
        self.time_embedding = copy.deepcopy(base.time_embedding)
        self.ofs_proj = copy.deepcopy(base.ofs_proj)
        self.ofs_embedding = copy.deepcopy(base.ofs_embedding)
        self.blocks = nn.ModuleList(copy.deepcopy(base.transformer_blocks[i]) for i in range(n))
        self.points = PointEncoder(cfg)  # type: ignore[arg-type]
        self.resample = GridResampler(cfg.point_dim, self.grid,
                                      tubelet_frames(cfg.frames, cfg.temporal_compression, True))
        self.dense = DenseLayout(cfg.point_dim, cfg.dense_dim, cfg.dense_sub, cfg.temporal_compression)
        self.cond_in = nn.Linear(cfg.point_dim + self.dense.out_dim, inner)
        self.outs = nn.ModuleList(nn.Linear(inner, inner) for _ in range(n))
        for m in [self.cond_in, *self.outs]:
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)
        for prm in self.parameters():
            prm.requires_grad_(True)

    def condition_tokens(self, xyz: torch.Tensor, labels: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        emb, tokens = self.points(xyz, labels)
        valid = labels > 0
        grid = self.resample(emb, tokens, uv, valid)
        return torch.cat([grid, self.dense(emb, uv, valid, self.grid, self.resample.frame_index)], dim=-1)

    def forward(self, hidden_states: torch.Tensor, encoder_hidden_states: torch.Tensor, timestep: torch.Tensor,
                cond: torch.Tensor, ofs: torch.Tensor | None = None,
                image_rotary_emb: tuple[torch.Tensor, torch.Tensor] | None = None) -> list[torch.Tensor]:
        emb = _time_embedding(self, timestep, ofs, hidden_states.dtype)
        h = self.patch_embed(encoder_hidden_states, hidden_states)
        L = encoder_hidden_states.shape[1]
        enc, h = h[:, :L], h[:, L:]
        # the new layers (point encoder, cond_in, outs) stay float32 when the copied blocks are bfloat16
        h = h + self.cond_in(cond.to(self.cond_in.weight.dtype)).to(h.dtype)
        out = []
        for block, proj in zip(self.blocks, self.outs, strict=True):
            h, enc = block(hidden_states=h, encoder_hidden_states=enc, temb=emb, image_rotary_emb=image_rotary_emb)
            out.append(proj(h.to(proj.weight.dtype)).to(h.dtype))
        return out


def _time_embedding(m: Any, timestep: torch.Tensor, ofs: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor:
    emb = m.time_embedding(m.time_proj(timestep).to(dtype), None)
    if m.ofs_embedding is not None:
        emb = emb + m.ofs_embedding(m.ofs_proj(ofs).to(dtype))
    return emb


def base_forward(base: nn.Module, hidden_states: torch.Tensor, encoder_hidden_states: torch.Tensor,
                 timestep: torch.Tensor, ofs: torch.Tensor | None = None,
                 image_rotary_emb: tuple[torch.Tensor, torch.Tensor] | None = None,
                 residuals: list[torch.Tensor] | None = None) -> torch.Tensor:
    """``CogVideoXTransformer3DModel.forward`` (CogVideoX 1.0 layout) with ControlNet residuals added to the video
    tokens after the first ``len(residuals)`` blocks; with ``residuals=None`` it computes what the base does."""
    B, F, _, H, W = hidden_states.shape
    emb = _time_embedding(base, timestep, ofs, hidden_states.dtype)
    h = base.embedding_dropout(base.patch_embed(encoder_hidden_states, hidden_states))
    L = encoder_hidden_states.shape[1]
    enc, h = h[:, :L], h[:, L:]
    for i, block in enumerate(base.transformer_blocks):
        h, enc = block(hidden_states=h, encoder_hidden_states=enc, temb=emb, image_rotary_emb=image_rotary_emb)
        if residuals is not None and i < len(residuals):
            h = h + residuals[i]
    h = base.proj_out(base.norm_out(base.norm_final(h), temb=emb))
    p = base.config.patch_size
    out = h.reshape(B, F, H // p, W // p, -1, p, p)
    return out.permute(0, 1, 4, 2, 5, 3, 6).flatten(5, 6).flatten(3, 4)


def rotary_embedding(base: nn.Module, latent_hw: tuple[int, int], latent_frames: int
                     ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The 3D rotary embedding CogVideoX's pipeline computes (None when the model uses sinusoidal positions)."""
    c = base.config
    if not c.use_rotary_positional_embeddings:
        return None
    from diffusers.models.embeddings import get_3d_rotary_pos_embed

    gh, gw = latent_hw[0] // c.patch_size, latent_hw[1] // c.patch_size
    crops = _crop_region((gh, gw), c.sample_width // c.patch_size, c.sample_height // c.patch_size)
    return get_3d_rotary_pos_embed(embed_dim=c.attention_head_dim, crops_coords=crops, grid_size=(gh, gw),
                                   temporal_size=latent_frames)


def _crop_region(src: tuple[int, int], tw: int, th: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """CogVideoX pipeline's ``get_resize_crop_region_for_grid`` (importing the pipeline would import transformers)."""
    h, w = src
    if h / w > th / tw:
        rh, rw = th, int(round(th / h * w))
    else:
        rw, rh = tw, int(round(tw / w * h))
    top, left = int(round((th - rh) / 2.0)), int(round((tw - rw) / 2.0))
    return (top, left), (top + rh, left + rw)


def ddpm_alphas_cumprod(scheduler_config: dict[str, Any] | None = None) -> torch.Tensor:
    """``alphas_cumprod`` [1000] of CogVideoX's DDIM scheduler config (scaled-linear betas, zero-SNR rescale)."""
    cfg = {"num_train_timesteps": 1000, "beta_start": 0.00085, "beta_end": 0.012, "rescale_betas_zero_snr": True,
           "snr_shift_scale": 1.0, **(scheduler_config or {})}
    n = cfg["num_train_timesteps"]
    betas = torch.linspace(cfg["beta_start"] ** 0.5, cfg["beta_end"] ** 0.5, n, dtype=torch.float64) ** 2
    ac = torch.cumprod(1.0 - betas, 0)
    ac = ac / (cfg["snr_shift_scale"] + (1 - cfg["snr_shift_scale"]) * ac)
    if cfg["rescale_betas_zero_snr"]:
        s = ac.sqrt()
        s0, sT = s[0].clone(), s[-1].clone()
        s = (s - sT) * s0 / (s0 - sT)
        ac = s ** 2
    return ac


class FlowToVPrediction:
    """Maps flow times ``s`` in [0, 1] to continuous DDPM timesteps and v-predictions to flow velocities."""

    def __init__(self, alphas_cumprod: torch.Tensor) -> None:
        a = alphas_cumprod.sqrt()
        sg = (1 - alphas_cumprod).sqrt()
        self.ratio = (sg / (a + sg)).float().numpy()  # increasing in t: 0 .. 1

    def timestep(self, s: torch.Tensor) -> torch.Tensor:
        t = np.interp(s.detach().cpu().double().numpy(), self.ratio, np.arange(len(self.ratio)))
        return torch.as_tensor(t, dtype=torch.float32, device=s.device)

    @staticmethod
    def coefficients(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        c = 1.0 / torch.sqrt((1 - s) ** 2 + s ** 2)
        return c, c * (1 - s), c * s  # scale, alpha, sigma


class CogVideoXBackend:
    """The flow-matching backend (see :mod:`hoicap.generate.backend`) for CogVideoX + ControlNet.

    ``batch`` must hold ``latents`` [B, F, C, h, w] (the VAE's, scaled) and ``image_latents`` (the reference's,
    padded with zeros to F frames, as the pipeline makes them) or ``video`` with ``vae`` given; ``text``
    [B, L, D] T5 embeddings of the prompt (or ``encode_text`` given: :meth:`extend_batch` adds them from the
    clips' prompts); and the point fields of the bundled batch. Only the ControlNet is checkpointed by
    :func:`hoicap.generate.train.train` (``checkpoint_prefix``): the frozen base stays in its diffusers folder.
    """

    checkpoint_prefix = "control."

    def __init__(self, base: nn.Module, control: CogVideoXControlNet, vae: Any = None,
                 scheduler_config: dict[str, Any] | None = None,
                 encode_text: Callable[[str], torch.Tensor] | None = None) -> None:
        self.base = base.eval()
        self.control = control
        self.vae = vae
        self.encode_text = encode_text
        self._text: dict[str, torch.Tensor] = {}
        modules: dict[str, nn.Module] = {"base": base, "control": control}
        if isinstance(vae, nn.Module):
            modules["vae"] = vae  # moves with the model (train's --device); not checkpointed (checkpoint_prefix)
        self.model = nn.ModuleDict(modules)
        self.map = FlowToVPrediction(ddpm_alphas_cumprod(scheduler_config))
        for p in self.base.parameters():
            p.requires_grad_(False)

    def targets(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, Any], torch.Tensor]:
        if "latents" in batch:
            x0, img = batch["latents"], batch["image_latents"]
        else:
            x0, img = self._encode(batch["video"])
        f, h, w = self.control.grid
        mask = batch.get("mask")
        if mask is None:
            weight = torch.ones_like(x0)
        else:  # per latent frame: the max over its source frames, area-resized to the latent grid
            idx = self.control.resample.frame_index
            m = mask[:, idx.reshape(-1)].reshape(mask.shape[0], f, -1, *mask.shape[-2:]).amax(2)
            m = nn.functional.adaptive_max_pool2d(m, x0.shape[-2:])
            weight = 1.0 + m[:, :, None].expand_as(x0)
        latent_frames, latent_hw = x0.shape[1], x0.shape[-2:]
        ctx = {"image_latents": img, "text": batch["text"], "ofs": batch.get("ofs"),
               "rotary": rotary_embedding(self.base, tuple(latent_hw), latent_frames)}
        return x0, ctx, weight

    def extend_batch(self, batch: dict[str, torch.Tensor], clips: list[Any]) -> dict[str, torch.Tensor]:
        """Add ``text`` [B, L, D], the prompt embeddings of the batch's clips (each prompt encoded once), and
        ``latents`` / ``image_latents`` when every clip carries cached ones (:func:`load_clips_latent_cached`)."""
        if "text" in batch:
            return batch
        if self.encode_text is None:
            raise MissingDependencyError("training CogVideoX on condition clips (their prompts need T5)",
                                         "CogVideoXBackend(..., encode_text=...), e.g. encode_prompt with "
                                         "load_cogvideox(folder)'s tokenizer and text encoder")
        for c in clips:
            if c.prompt not in self._text:
                self._text[c.prompt] = self.encode_text(c.prompt).reshape(-1, self.base.config.text_embed_dim)
        device = batch["points"].device
        out = dict(batch, text=torch.stack([self._text[c.prompt] for c in clips]).to(device))
        if "latents" not in batch and clips and all(c.latents is not None for c in clips):  # the latent cache
            out["latents"] = torch.stack([c.latents[0] for c in clips]).to(device, torch.float32)
            out["image_latents"] = torch.stack([c.latents[1] for c in clips]).to(device, torch.float32)
        return out

    def _vae_encode(self, video: torch.Tensor, mode: bool = False, generator: torch.Generator | None = None
                    ) -> torch.Tensor:
        """Scaled latents [B, F', C, h, w] (float32, on ``video``'s device) of ``video`` [B, F, 3, H, W] in [-1, 1];
        ``mode``: the posterior's mode (deterministic) instead of a sample (what training draws, from
        ``generator`` when given)."""
        vae = self.vae
        if vae is None:
            raise MissingDependencyError("encoding videos for CogVideoX", "a VAE (load_cogvideox(folder))")
        p = next(vae.parameters())
        with torch.no_grad():
            dist = vae.encode(video.permute(0, 2, 1, 3, 4).to(p.device, p.dtype)).latent_dist
            lat = (dist.mode() if mode else dist.sample(generator=generator)) * vae.config.scaling_factor
        return lat.permute(0, 2, 1, 3, 4).to(video.device, torch.float32)  # [B, F', C, h, w]

    def _encode(self, video: torch.Tensor, generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """The video's latents and the image latents (the reference's, padded with zeros), [B, F', C, h, w]."""
        lat = self._vae_encode(video, generator=generator)
        img = self._vae_encode(video[:, :1], generator=generator)
        pad = torch.zeros_like(lat[:, 1:])
        return lat, torch.cat([img, pad], dim=1)

    def context(self, ref: torch.Tensor, text: torch.Tensor) -> tuple[dict[str, Any], tuple[int, ...]]:
        """What sampling needs from a reference ``ref`` [B, 3, H, W] in [-1, 1] and prompt embeddings ``text``
        [B, L, D]: the context of :meth:`velocity` (the reference's latent, its posterior mode, padded with zeros as
        the pipeline does) and the latent shape [B, F', C, h, w] to sample."""
        img = self._vae_encode(ref[:, None], mode=True)
        f = self.control.grid[0]
        image_latents = torch.cat([img, torch.zeros(img.shape[0], f - 1, *img.shape[2:], device=img.device)], dim=1)
        ctx = {"image_latents": image_latents, "text": text.to(ref.device), "ofs": None,
               "rotary": rotary_embedding(self.base, tuple(img.shape[-2:]), f)}
        return ctx, tuple(image_latents.shape)

    def condition(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.control.condition_tokens(batch["points"], batch["labels"], batch["uv"])

    def velocity(self, x: torch.Tensor, t: torch.Tensor, ctx: dict[str, Any], cond: torch.Tensor | None = None,
                 control_scale: float = 1.0) -> torch.Tensor:
        scale, alpha, sigma = (c.reshape(-1, 1, 1, 1, 1).to(x.dtype) for c in self.map.coefficients(t))
        xd = scale * x
        dt = next(self.base.parameters()).dtype  # a bfloat16 model computes in bfloat16; the flow stays float32
        inp = torch.cat([xd, ctx["image_latents"].to(x.dtype)], dim=2).to(dt)
        text = ctx["text"].to(dt)
        tau = self.map.timestep(t)
        ofs = ctx.get("ofs")
        if ofs is None and self.base.ofs_embedding is not None:
            ofs = x.new_full((x.shape[0],), 2.0)
        res = None
        if cond is not None:
            res = [r * control_scale for r in self.control(inp, text, tau, cond, ofs, ctx["rotary"])]
        v = base_forward(self.base, inp, text, tau, ofs, ctx["rotary"], res).to(x.dtype)
        return (sigma * xd + alpha * v) - (alpha * xd - sigma * v)

    def decode(self, x0: torch.Tensor, ctx: dict[str, Any]) -> torch.Tensor:
        if self.vae is None:
            raise MissingDependencyError("decoding CogVideoX latents", "a VAE (load_cogvideox(folder))")
        p = next(self.vae.parameters())
        with torch.no_grad():
            z = (x0.permute(0, 2, 1, 3, 4) / self.vae.config.scaling_factor).to(p.device, p.dtype)
            frames = self.vae.decode(z).sample
        return frames.permute(0, 2, 1, 3, 4).to(x0.device, torch.float32).clamp(-1, 1)

    def base_parameters(self) -> Iterator[nn.Parameter]:
        return self.base.parameters()

    def control_parameters(self) -> Iterator[nn.Parameter]:
        return self.control.parameters()


def save_control(control: CogVideoXControlNet, folder: str | Path) -> Path:
    """``controlnet.safetensors`` + ``controlnet.json`` (the config and latent grid) in ``folder``."""
    from dataclasses import asdict

    from safetensors.torch import save_file

    from hoicap import io as hio

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / ".controlnet.safetensors.tmp"
    save_file({k: v.detach().cpu().contiguous() for k, v in control.state_dict().items()}, str(tmp))
    tmp.replace(folder / "controlnet.safetensors")
    f, h, w = control.grid
    p = int(control.patch_embed.patch_size)
    hio.atomic_write_json(folder / "controlnet.json", {"format": "hoicap.cogvideox-controlnet", "schema_version": 1,
                                                       "config": asdict(control.cfg), "latent_hw": [h * p, w * p]})
    return folder / "controlnet.safetensors"


def load_control(base: nn.Module, folder: str | Path) -> CogVideoXControlNet:
    """Rebuild a ControlNet around ``base`` and load its weights (safetensors, never unpickling)."""
    from safetensors.torch import load_file

    from hoicap import io as hio
    from hoicap.config import from_dict

    folder = Path(folder)
    meta_file = folder / "controlnet.json"
    if not meta_file.is_file():
        raise NotFoundError(meta_file, "CogVideoX ControlNet config")
    meta = hio.read_json(meta_file)
    if meta.get("format") != "hoicap.cogvideox-controlnet":
        raise FormatError(meta_file, f"expected 'hoicap.cogvideox-controlnet', got {meta.get('format')!r}", "format")
    control = CogVideoXControlNet(base, from_dict(CogControlConfig, meta["config"], "config."),
                                  tuple(meta["latent_hw"]))
    try:
        missing, unexpected = control.load_state_dict(load_file(str(folder / "controlnet.safetensors")),
                                                      strict=False)
    except RuntimeError as e:  # shapes that do not fit: another base or latent grid
        detail = str(e).splitlines()[1].strip() if len(str(e).splitlines()) > 1 else str(e)
        raise FormatError(folder / "controlnet.safetensors", f"does not fit this CogVideoX base: {detail}") from None
    if missing or unexpected:
        raise FormatError(folder / "controlnet.safetensors", f"does not fit: missing {missing[:3]}, "
                          f"unexpected {unexpected[:3]}")
    return control


def load_cogvideox(folder: str | Path | None = None, dtype: torch.dtype = torch.bfloat16) -> dict[str, Any]:
    """Transformer, VAE, tokenizer, text encoder and scheduler config from a local diffusers folder."""
    diffusers = _diffusers()
    folder = Path(folder) if folder is not None else find_cogvideox()
    if folder is None or not (folder / "transformer").is_dir():
        raise NotFoundError(folder or Path(HF_REPO), "CogVideoX-5B-I2V (diffusers layout)",
                            f"huggingface-cli download {HF_REPO}, or set HOICAP_COGVIDEOX")
    from transformers import AutoTokenizer, T5EncoderModel

    from hoicap import io as hio

    # without accelerate diffusers loads the plain way anyway; saying so spares a warning on every load
    lean = {"low_cpu_mem_usage": importlib.util.find_spec("accelerate") is not None}
    return {
        "transformer": diffusers.CogVideoXTransformer3DModel.from_pretrained(folder / "transformer", torch_dtype=dtype,
                                                                              **lean),
        "vae": diffusers.AutoencoderKLCogVideoX.from_pretrained(folder / "vae", torch_dtype=dtype, **lean),
        "tokenizer": AutoTokenizer.from_pretrained(folder / "tokenizer"),
        "text_encoder": T5EncoderModel.from_pretrained(folder / "text_encoder", torch_dtype=dtype),
        "scheduler_config": hio.read_json(folder / "scheduler" / "scheduler_config.json"),
    }


def encode_prompt(tokenizer: Any, text_encoder: Any, prompt: str, max_length: int = 226) -> torch.Tensor:
    """T5 embeddings [1, max_length, 4096] of the clip's prompt, as CogVideoX's pipeline makes them."""
    ids = tokenizer([prompt], padding="max_length", max_length=max_length, truncation=True,
                    add_special_tokens=True, return_tensors="pt").input_ids
    with torch.no_grad():
        return text_encoder(ids.to(text_encoder.device))[0]


@dataclass(frozen=True)
class CogGeometry:
    """What a CogVideoX folder generates: ``width`` x ``height`` pixels (720x480 for CogVideoX-5b-I2V), ``frames``
    frames (49), from ``latent_hw`` latents (60x90) ``temporal_compression`` frames per latent frame (4)."""

    width: int
    height: int
    frames: int
    latent_hw: tuple[int, int]
    temporal_compression: int


def geometry(base: nn.Module, vae: Any) -> CogGeometry:
    """The pixel and frame size of ``base`` (its ``sample_*`` config) through ``vae``'s spatial compression."""
    c = base.config
    s = 2 ** (len(vae.config.block_out_channels) - 1)
    return CogGeometry(int(c.sample_width * s), int(c.sample_height * s), int(c.sample_frames),
                       (int(c.sample_height), int(c.sample_width)), int(vae.config.temporal_compression_ratio))


DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def resolve_dtype(name: str, device: torch.device) -> torch.dtype:
    """``--dtype``: ``auto`` (bfloat16 on a GPU, float32 on the CPU), ``float32`` or ``bfloat16``."""
    from hoicap.errors import InputError

    if name == "auto":
        return torch.bfloat16 if device.type == "cuda" else torch.float32
    if name not in DTYPES:
        raise InputError(f"--dtype must be auto, float32 or bfloat16, got {name!r}")
    return DTYPES[name]


def build_backend(folder: str | Path | None = None, controlnet: str | Path | None = None, *,
                  num_blocks: int | None = 18, dtype: torch.dtype = torch.float32
                  ) -> tuple[CogVideoXBackend, CogGeometry]:
    """A :class:`CogVideoXBackend` from a local diffusers folder (``None``: :func:`find_cogvideox`) with the
    ControlNet saved in ``controlnet`` (:func:`save_control`) or, without one, a new zero-initialised one copying
    the first ``num_blocks`` blocks. The frozen base, its VAE and T5 are in ``dtype``; the ControlNet's new layers
    (point encoder, resampler, zero projections) stay float32. Prompts are encoded by the folder's T5 at the
    base's ``max_text_seq_length`` (226)."""
    m = load_cogvideox(folder, dtype)
    base, vae = m["transformer"], m["vae"]
    geo = geometry(base, vae)
    if controlnet is not None:
        control = load_control(base, controlnet)
        if control.grid[0] != (geo.frames - 1) // geo.temporal_compression + 1 or \
                tuple(g * base.config.patch_size for g in control.grid[1:]) != geo.latent_hw:
            raise FormatError(Path(controlnet) / "controlnet.json", f"was trained for another latent grid "
                              f"{control.grid} than this CogVideoX folder's ({geo.frames} frames, "
                              f"{geo.latent_hw[1]}x{geo.latent_hw[0]} latents)", "latent_hw")
    else:
        control = CogVideoXControlNet(base, CogControlConfig(num_blocks=num_blocks, frames=geo.frames,
                                                             temporal_compression=geo.temporal_compression),
                                      geo.latent_hw)
    tok, te = m["tokenizer"], m["text_encoder"]
    length = int(base.config.max_text_seq_length)

    def encode_text(prompt: str) -> torch.Tensor:
        return encode_prompt(tok, te, prompt, max_length=length).float()

    backend = CogVideoXBackend(base, control, vae=vae, scheduler_config=m["scheduler_config"],
                               encode_text=encode_text)
    return backend, geo


LATENT_CACHE_VERSION = 1  #: bump when the cached encoding changes


def _latent_key(path: Path, geo: CogGeometry, vae: Any, seed: int) -> str:
    """What a cached encoding of ``path`` depends on (the clip's and its video's size and mtime, the geometry,
    the VAE's config, the sample's seed), as one JSON string."""
    import hashlib
    import json

    from hoicap.formats.condition import ConditionClip

    video_name = ConditionClip.read_meta(path).get("video")  # the meta alone: the arrays are read once, after
    files = [f for f in (path, path.parent / video_name if video_name else None) if f is not None and f.is_file()]
    vae_cfg = json.dumps(dict(vae.config), sort_keys=True, default=str)
    return json.dumps({"version": LATENT_CACHE_VERSION, "clip": str(path.resolve()),
                       "files": [[f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in files],
                       "geometry": [geo.width, geo.height, geo.frames, *geo.latent_hw],
                       "vae": hashlib.sha256(vae_cfg.encode()).hexdigest()[:16], "seed": seed}, sort_keys=True)


def load_clips_latent_cached(backend: CogVideoXBackend, paths: list[Path], geo: CogGeometry,
                             cache_dir: str | Path | None, points: int = 2048, seed: int = 0) -> list[Any]:
    """Training clips for CogVideoX whose videos are VAE-encoded **once** (the latent cache).

    Each clip's video (at ``geo``'s size) is encoded into its latents and the reference's image latents (one
    posterior sample, seeded by ``seed`` + a hash of the clip's path, as CogVideoX fine-tuning scripts
    precompute them), written to ``cache_dir/<stem>_<path hash>.safetensors`` (atomically, with the key of
    :func:`_latent_key`; a clip whose key still matches is read back instead of encoded) and kept as
    ``ClipTensors.latents``; the video becomes a placeholder [T, 1, 1, 3] and the mask is max-pooled to the
    latent grid (the loss weight is unchanged: :meth:`CogVideoXBackend.targets` pools it the same way). About
    6 MB per clip instead of ~120 MB at 720x480. Time warps and shifted references need the video: train those
    with the cache off."""
    import dataclasses

    from safetensors import safe_open
    from safetensors.torch import save_file

    from hoicap.generate.data import load_clip_tensors

    cache = Path(cache_dir) if cache_dir is not None else None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
    out, encoded = [], 0
    for i, p in enumerate(progress(paths, "latent cache")):
        tag = hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:12]  # the file and the sample: per clip, not
        clip_seed = seed + int(tag[:7], 16)  # per position, so adding clips re-encodes nothing else
        key = _latent_key(p, geo, backend.vae, clip_seed)
        f = cache / f"{p.stem}_{tag}.safetensors" if cache is not None else None
        lat = None
        if f is not None and f.is_file():
            try:
                with safe_open(str(f), framework="pt") as fh:
                    if (fh.metadata() or {}).get("key") == key:
                        lat = {k: fh.get_tensor(k) for k in ("latents", "image_latents")}
            except Exception:  # noqa: BLE001 - a broken cache file is encoded again (lat stays None)
                pass
        c = load_clip_tensors(p, (geo.width, geo.height), geo.frames, points=points, seed=i, with_video=lat is None)
        if lat is None:
            video = torch.from_numpy(c.video).permute(0, 3, 1, 2).float()[None] / 127.5 - 1.0
            x0, img = backend._encode(video, generator=torch.Generator().manual_seed(clip_seed))
            lat = {"latents": x0[0].contiguous(), "image_latents": img[0].contiguous()}
            encoded += 1
            if f is not None:
                tmp = f.with_name(f".{f.name}.tmp")
                save_file(lat, str(tmp), metadata={"key": key})
                tmp.replace(f)
        mask = nn.functional.adaptive_max_pool2d(torch.from_numpy(c.mask)[None], geo.latent_hw)[0].numpy()
        out.append(dataclasses.replace(c, video=np.zeros((geo.frames, 1, 1, 3), np.uint8), mask=mask,
                                       latents=(lat["latents"], lat["image_latents"])))
    log.info("latent cache: %d clips encoded, %d read back from %s", encoded, len(paths) - encoded, cache)
    return out
