"""The bundled generator's weights on disk: ``model.safetensors`` (float32) + ``config.json``.

``config.json`` (format ``hoicap.generator``, schema 1): ``model``, the :class:`~hoicap.generate.model.ModelConfig`
fields (what loading reads), and ``training``, the training record written by ``--export`` (provenance only,
never read back: the clip count, the stages' steps, seconds and last losses, ``data``: where the training clips
were on the machine that trained, ``init``: the weights a fine-tune started from). The shipped folder,
``generate/weights/``, is what :func:`load_bundled` loads by default. Weights are read with safetensors only
(never unpickled).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from hoicap import io as hio
from hoicap.config import as_dict, from_dict
from hoicap.errors import FormatError, NotFoundError
from hoicap.generate.model import ControlledDiT, ModelConfig

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
FORMAT = "hoicap.generator"


def bundled_weights_path() -> Path:
    """The shipped ``model.safetensors``."""
    return WEIGHTS_DIR / "model.safetensors"


def load_weights(model: torch.nn.Module, path: Path, strict: bool = True, prefix: str | None = None) -> None:
    """Load safetensors weights into ``model`` (never unpickles); ``prefix`` loads only the keys under it
    (``"base."``: a trained base into a model whose ControlNet has another shape)."""
    from safetensors.torch import load_file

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


def _model_config(doc: dict[str, Any], cfg_file: Path) -> ModelConfig:
    """The ``model`` section of a config.json as a :class:`ModelConfig` (older layouts read too)."""
    model_doc = dict(doc["model"])
    model_doc.setdefault("dense_sub", 0)  # weights from before the dense layout existed
    if model_doc.pop("warp_prior", False):
        raise FormatError(cfg_file, "was trained with the warp prior, an experiment that is no longer in hoicap "
                          "(research/generate/README.md; git history before its removal has the code)", "model")
    model_doc.pop("warp_dilate", None)  # written (unused) beside warp_prior = false while the experiment existed
    return from_dict(ModelConfig, model_doc, "model.")


def load_bundled(weights: str | Path | None = None) -> ControlledDiT:
    """The bundled generator (or the one in ``weights``: a folder with model.safetensors + config.json), in
    eval mode, on the CPU."""
    folder = Path(weights) if weights is not None else WEIGHTS_DIR
    cfg_file, w_file = folder / "config.json", folder / "model.safetensors"
    for f in (cfg_file, w_file):
        if not f.is_file():
            raise NotFoundError(f, "generator weights", "train them with `hoicap train generator --export DIR` "
                                "or reinstall hoicap (the wheel ships generate/weights)")
    doc = hio.read_json(cfg_file)
    if doc.get("format") != FORMAT:
        raise FormatError(cfg_file, f"expected format {FORMAT!r}, got {doc.get('format')!r}", "format")
    model = ControlledDiT(_model_config(doc, cfg_file))
    load_weights(model, w_file)
    return model.eval()


def export_weights(model: torch.nn.Module, cfg: Any, out_dir: str | Path, meta: dict[str, Any]) -> Path:
    """Write ``model.safetensors`` (float32) + ``config.json`` (model config and the training record ``meta``)
    into ``out_dir``; returns the weights' path."""
    from safetensors.torch import save_file

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().float().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = out_dir / ".model.safetensors.tmp"
    save_file(tensors, str(tmp))
    tmp.chmod(0o644)  # an ordinary, readable file (it ships in the wheel)
    tmp.replace(out_dir / "model.safetensors")
    hio.atomic_write_json(out_dir / "config.json", {"format": FORMAT, "schema_version": 1,
                                                    "model": as_dict(cfg), "training": meta})
    return out_dir / "model.safetensors"
