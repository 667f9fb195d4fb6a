"""``hoicap env``'s report: package versions, devices, and the optional backends and weights each stage probes.

A stage registers its probes by exposing ``probes()`` in its package (``hoicap.reconstruct.probes``, ...): a
list of ``{name, used_by, available, where, enable}`` dicts, found without loading any model; a missing
backend comes with the exact command that would enable it. The report calls every stage's.
"""

from __future__ import annotations

import gc
import importlib
import importlib.metadata as md
import json
import os
import platform
import sys
from dataclasses import asdict, dataclass
from typing import Annotated, Any

import typer

from hoicap.env import hf_cache_dir, hoicap_weights_dir, native_stderr_silenced, torch_hub_dir

CORE_PACKAGES = ("numpy", "torch", "pycolmap", "open3d", "opencv-contrib-python-headless", "kornia", "depthai",
                 "scikit-image", "av", "fpsample")
IMPORT_NAMES = {"opencv-contrib-python-headless": "cv2", "scikit-image": "skimage"}

#: the stage packages whose ``probes()`` the report calls, in the order it lists them (a stage without one has
#: nothing optional to report)
STAGES = ("capture", "reconstruct", "condition", "evaluate", "generate")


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


def backend_report() -> list[Backend]:
    """Every optional backend and weight set, as each stage's ``probes()`` reports it (native log noise silenced)."""
    backends: list[Backend] = []
    seen: set[str] = set()
    for stage in STAGES:
        module = f"hoicap.{stage}"
        try:
            with native_stderr_silenced():
                probes = getattr(importlib.import_module(module), "probes", None)
                entries = probes() if probes is not None else []
                gc.collect()  # models a probe opened log on release: release them while silenced
        except Exception as e:  # noqa: BLE001 - a broken probe is itself worth reporting
            backends.append(Backend(f"{module} probes", stage, False, f"{type(e).__name__}: {e}",
                                    "reinstall hoicap (bash install.sh)"))
            continue
        for entry in entries:
            if entry["name"] in seen:
                continue
            seen.add(entry["name"])
            backends.append(Backend(entry["name"], entry.get("used_by") or stage,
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


def env_command(
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Versions, devices, and which optional backends and weights are available (with how to enable the rest)."""
    rep = report()
    if as_json:
        typer.echo(json.dumps(rep, indent=2))
        return
    typer.echo(f"hoicap {rep['hoicap']}  Python {rep['python']}  {rep['platform']}  CPUs: {rep['cpus']}")
    dev = rep["devices"]
    typer.echo(f"torch CUDA available: {'yes' if dev.get('torch_cuda') else 'no'}"
               + (f" ({', '.join(dev['cuda_devices'])})" if dev.get("cuda_devices") else ""))
    typer.echo("\npackages:")
    for name, e in rep["packages"].items():
        state = "ok" if e["imports"] else ("not installed" if e["version"] is None else f"FAILS: {e.get('error')}")
        typer.echo(f"  {name:32s} {e['version'] or '-':14s} {state}")
    typer.echo("\noptional backends and weights:")
    for b in rep["backends"]:
        typer.echo(f"  [{'yes' if b['available'] else ' no'}] {b['name']}  (used by: {b['used_by']})")
        if b["available"] and b["where"]:
            typer.echo(f"        found: {b['where']}")
        elif not b["available"]:
            if b["where"]:
                typer.echo(f"        note: {b['where']}")
            typer.echo(f"        enable: {b['enable']}")
    typer.echo("\ncaches searched: " + ", ".join(f"{k}={v}" for k, v in rep["caches"].items()))
