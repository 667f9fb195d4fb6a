"""``import``: masks made by another tool, as per-frame label maps or SAMURAI-style per-object folders.

Accepted layouts of ``options.path``:

* ``<frame>.png`` label maps (uint8, 0 background, 1 left hand, 2 right hand, 3.. objects), one per frame,
  named by frame index (``000000.png`` or ``0.png``) in frame order;
* one folder per object, ``<name>/<frame>.png`` binary masks (any non-zero value is the object);
  the folder names ``left_hand`` / ``right_hand`` become labels 1 / 2, others 3.. in sorted order.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.errors import InputError, NotFoundError
from hoicap.reconstruct.masks.backends.base import Clip, MaskBackend, register
from hoicap.reconstruct.masks.prompts import HAND_NAMES, Prompt
from hoicap.reconstruct.masks.result import empty_landmarks

_IMG = re.compile(r"^(\d+)\.(png|PNG)$")


def _frame_files(folder: Path, n: int) -> list[Path]:
    files = {int(m.group(1)): folder / f for f in sorted(p.name for p in folder.iterdir())
             if (m := _IMG.match(f))}
    missing = [i for i in range(n) if i not in files]
    if missing:
        shown = ", ".join(str(i) for i in missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise InputError(f"{folder}: masks of {len(missing)} of {n} frames are missing (frames {shown}); "
                         "give one <frame>.png per frame (000000.png ...), named by frame index")
    return [files[i] for i in range(n)]


def _read(path: Path, width: int, height: int) -> np.ndarray:
    m = hio.read_gray(path)
    if m.shape != (height, width):
        raise InputError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, the frames are {width}x{height}; "
                         "export the masks at the video's resolution")
    return m


@register
class ImportBackend(MaskBackend):
    name = "import"
    default_conf: dict[str, Any] = {"path": None}
    required_inputs = ("path",)

    def run(self, clip: Clip, prompts: list[Prompt]) -> dict[str, Any]:
        root = Path(str(self.options["path"]))
        if not root.is_dir():
            raise NotFoundError(root, "mask folder")
        n, W, H = clip.num_frames, clip.width, clip.height
        subdirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        maps = np.zeros((n, H, W), np.uint8)
        names: dict[int, str] = {}
        if subdirs:
            label = FIRST_OBJECT_LABEL
            for d in subdirs:
                k = HAND_NAMES.get(d.name)
                if k is None:
                    k, label = label, label + 1
                names[k] = d.name
                for i, f in enumerate(_frame_files(d, n)):
                    m = _read(f, W, H)
                    maps[i][(m > 0) & (maps[i] == 0)] = k
            layout = "per-object folders"
        else:
            for i, f in enumerate(_frame_files(root, n)):
                m = _read(f, W, H)
                if m.dtype != np.uint8:
                    raise InputError(f"{f}: label maps must be 8-bit, got {m.dtype}")
                maps[i] = m
            for k in np.unique(maps):
                if k:
                    names[int(k)] = HAND_LABELS.get(int(k), f"object_{int(k) - FIRST_OBJECT_LABEL + 1}")
            layout = "label maps"
        l2, l3, sc = empty_landmarks(n)
        return {"label_maps": maps, "label_names": names, "landmarks_2d": l2, "landmarks_3d": l3,
                "hand_scores": sc, "info": {"imported": str(root), "layout": layout}}
