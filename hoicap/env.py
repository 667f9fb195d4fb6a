"""What this installation can do: package versions, devices, optional backends and weights.

Each optional backend is probed without loading any model; a missing one comes
with the exact command that would enable it. ``hoicap env`` prints this.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import importlib.metadata as md
import importlib.util
import os
import platform
import sys
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

CORE_PACKAGES = ("numpy", "torch", "pycolmap", "open3d", "opencv-contrib-python-headless", "kornia", "depthai",
                 "scikit-image", "av", "fpsample")
IMPORT_NAMES = {"opencv-contrib-python-headless": "cv2", "scikit-image": "skimage"}


@dataclass
class Backend:
    """An optional model or backend: whether it is usable here, and how to enable it."""

    name: str
    used_by: str
    available: bool
    where: str = ""
    enable: str = ""


def _version(dist: str) -> str | None:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return None


def package_report() -> dict[str, dict[str, Any]]:
    """Version of each core package and whether it imports (open3d needs libusb, for example)."""
    os.environ.setdefault("DEPTHAI_LEVEL", "error")  # depthai warns about USB at import in containers
    out: dict[str, dict[str, Any]] = {}
    for dist in CORE_PACKAGES:
        version = _version(dist)
        entry: dict[str, Any] = {"version": version, "imports": False}
        if version is not None:
            try:
                importlib.import_module(IMPORT_NAMES.get(dist, dist))
                entry["imports"] = True
            except Exception as e:  # noqa: BLE001 - any import failure is reported, e.g. missing libusb
                entry["error"] = f"{type(e).__name__}: {e}".splitlines()[0]
        out[dist] = entry
    return out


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


#: the stages' own probes, each returning [{name, used_by, available, where, enable}, ...]
STAGE_PROBES = (
    ("hoicap.reconstruct", "backends_status"),
    ("hoicap.reconstruct.masks", "backends_status"),
    ("hoicap.evaluate", "feature_networks_status"),
    ("hoicap.generate.pipeline", "backends_status"),
)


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


def backend_report() -> list[Backend]:
    """Every optional backend and weight set, as each stage probes it (native log noise silenced)."""
    backends: list[Backend] = []
    seen: set[str] = set()
    for module, func in STAGE_PROBES:
        try:
            with native_stderr_silenced():
                entries = getattr(importlib.import_module(module), func)()
                gc.collect()  # models a probe opened log on release: release them while silenced
        except Exception as e:  # noqa: BLE001 - a broken probe is itself worth reporting
            backends.append(Backend(f"{module} probes", module, False, f"{type(e).__name__}: {e}",
                                    "reinstall hoicap (bash install.sh)"))
            continue
        for entry in entries:
            if entry["name"] in seen:
                continue
            seen.add(entry["name"])
            backends.append(Backend(entry["name"], entry.get("used_by") or module.rsplit(".", 1)[-1],
                                    bool(entry["available"]), str(entry.get("where") or ""),
                                    str(entry.get("enable") or "")))
    return backends


def device_report() -> dict[str, Any]:
    try:
        import torch

        cuda = bool(torch.cuda.is_available())
        return {"torch_cuda": cuda, "cuda_devices": [torch.cuda.get_device_name(i) for i in
                                                     range(torch.cuda.device_count())] if cuda else [],
                "torch_threads": torch.get_num_threads()}
    except Exception as e:  # noqa: BLE001
        return {"torch_cuda": False, "error": str(e)}


def report() -> dict[str, Any]:
    """Everything ``hoicap env`` prints, as a dict."""
    from hoicap import __version__

    return {
        "hoicap": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "packages": package_report(),
        "devices": device_report(),
        "backends": [asdict(b) for b in backend_report()],
        "caches": {"huggingface": str(hf_cache_dir()), "torch_hub": str(torch_hub_dir()),
                   "hoicap_weights": str(hoicap_weights_dir())},
    }
