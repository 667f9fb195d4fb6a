"""What the reconstruct stage can use here: ``backends_status()`` for ``hoicap env`` (probes, loads no model)."""

from __future__ import annotations

import importlib.util
from typing import Any


def _version(module: str) -> str:
    try:
        return str(getattr(__import__(module), "__version__", "?"))
    except Exception:  # noqa: BLE001 - a broken install is reported as unavailable
        return ""


def backends_status() -> list[dict[str, Any]]:
    """Per backend: name, used_by, available, where (what was found), enable (the command that enables it)."""
    out: list[dict[str, Any]] = []

    def add(name: str, used_by: str, available: bool, where: str = "", enable: str = "") -> None:
        out.append({"name": name, "used_by": used_by, "available": bool(available), "where": where,
                    "enable": "" if available else enable})

    v = _version("pycolmap")
    add("sfm", "reconstruct --poses sfm (pycolmap SIFT; no CUDA in the wheels)", bool(v), f"pycolmap {v}" if v else "",
        "pip install pycolmap")
    v = _version("open3d")
    add("rgbd-odometry", "reconstruct --poses rgbd-odometry (Open3D)", bool(v), f"open3d {v}" if v else "",
        "pip install open3d")
    tv, kv = _version("torch"), _version("kornia")
    dev = ""
    if tv:
        import torch

        dev = "cuda" if torch.cuda.is_available() else "cpu"
    add("plane-sweep", "reconstruct --depth rig-mvs / video-mvs", bool(tv and kv),
        f"torch {tv}, kornia {kv}, device {dev}" if tv and kv else "", "pip install torch kornia")
    from hoicap.reconstruct.depth.handlift import MEDIAPIPE_ENABLE

    if importlib.util.find_spec("mediapipe") is None:
        add("hand-lift", "reconstruct --depth hand-lift (MediaPipe hand landmarks + PnP)", False, "", MEDIAPIPE_ENABLE)
    else:
        try:
            from hoicap.reconstruct.depth.handlift import mediapipe_detector

            mediapipe_detector()
            add("hand-lift", "reconstruct --depth hand-lift (MediaPipe hand landmarks + PnP)", True,
                f"mediapipe {_version('mediapipe')}")
        except Exception as e:  # noqa: BLE001
            add("hand-lift", "reconstruct --depth hand-lift (MediaPipe hand landmarks + PnP)", False,
                f"mediapipe {_version('mediapipe')} is installed but does not run ({type(e).__name__})",
                MEDIAPIPE_ENABLE)
    from hoicap.reconstruct.depth.learned import model_entries

    out.extend(model_entries())
    return out
