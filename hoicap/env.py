"""Where hoicap finds weights (the Hugging Face and torch hub caches, ``HOICAP_WEIGHTS``), and silencing the
native log noise of C++ libraries. The stages use these; ``hoicap env``'s report is :mod:`hoicap.cli.env`.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path


def hf_cache_dir() -> Path:
    """The Hugging Face hub cache folder (``HF_HUB_CACHE``, ``HF_HOME/hub`` or ``~/.cache/huggingface/hub``)."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"])
    home = os.environ.get("HF_HOME") or os.path.join(os.path.expanduser("~"), ".cache", "huggingface")
    return Path(home) / "hub"


def torch_hub_dir() -> Path:
    """The torch hub folder (``TORCH_HOME/hub`` or ``~/.cache/torch/hub``)."""
    home = os.environ.get("TORCH_HOME") or os.path.join(os.path.expanduser("~"), ".cache", "torch")
    return Path(home) / "hub"


def hoicap_weights_dir() -> Path:
    """Where hoicap looks for user-provided weight files (``HOICAP_WEIGHTS`` or ``~/.cache/hoicap/weights``)."""
    return Path(os.environ.get("HOICAP_WEIGHTS") or Path.home() / ".cache" / "hoicap" / "weights")


def hf_model_in_cache(repo_id: str) -> Path | None:
    """The snapshot folder of ``repo_id`` in the HF cache, or None."""
    snaps = hf_cache_dir() / ("models--" + repo_id.replace("/", "--")) / "snapshots"
    if snaps.is_dir():
        for snap in sorted(snaps.iterdir()):
            if any(snap.glob("*.safetensors")) or any(snap.glob("*.bin")) or any(snap.glob("*.pt*")):
                return snap
    return None


@contextlib.contextmanager
def native_stderr_silenced() -> Iterator[None]:
    """Silence file descriptor 2 for the duration: C++ libraries such as MediaPipe/TFLite write absl/glog
    warnings there when they start, which environment variables do not silence. Python exceptions still
    propagate (and are printed after the descriptor is restored); without a real descriptor 2 it does nothing."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)
