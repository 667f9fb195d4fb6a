"""Per-frame label maps for the points stage: ``labels_for_frame(i) -> uint8 [H, W] | None``.

The mask stage (``reconstruct/masks``) writes ``SCAN/masks/<frame>.png``; the points stage only needs
the small interface :class:`LabelSource`, so any tool's masks can be plugged in:

* :class:`NoLabels` (``--masks none``): every point gets label 0;
* :class:`FolderLabels` (``--masks PATH``): ``PATH/<frame>.png`` label maps (a scan folder's ``masks/`` too),
  label names from ``PATH/labels.json`` or the scan manifest;
* :class:`GroundTruthLabels` (``--masks gt``): a synthetic session's ground-truth masks. **Ground truth, for
  evaluation only**: it measures reconstruction without mask errors; a real scan uses the mask stage.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from hoicap import io as hio
from hoicap.conventions import HAND_LABELS
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.formats._check import label_names_from_json
from hoicap.formats.session import Session


@runtime_checkable
class LabelSource(Protocol):
    """Label maps of the scan's frames (0 background, 1 left hand, 2 right hand, 3.. objects)."""

    #: names of the labels other than 0
    label_names: dict[int, str]
    #: what the labels are, for the manifest (e.g. ``{"kind": "gt"}``)
    description: dict[str, str]

    def labels_for_frame(self, i: int) -> np.ndarray | None:
        """uint8 [H, W] label map of scan frame ``i``, or None when that frame has none."""
        ...


class NoLabels:
    """No masks: every point is background (label 0)."""

    label_names: dict[int, str] = {}
    description = {"kind": "none"}

    def labels_for_frame(self, i: int) -> np.ndarray | None:
        return None


class GroundTruthLabels:
    """A synthetic session's ground-truth masks (for evaluation, never for a real scan)."""

    def __init__(self, session: Session, camera: str, session_frames: list[int]) -> None:
        gt = session.gt
        if gt is None:
            raise InputError(f"--masks gt needs a synthetic session with ground truth; {session.root} has no gt/ "
                             "(use the mask stage's masks, a folder of label maps, or --masks none)")
        self.gt, self.camera, self.frames = gt, camera, list(session_frames)
        self.label_names = dict(gt.label_names)
        self.description = {"kind": "gt", "note": "synthetic ground-truth masks, for evaluation only"}

    def labels_for_frame(self, i: int) -> np.ndarray | None:
        return self.gt.masks(self.camera, self.frames[i]).astype(np.uint8)


def _label_names(path: Path, field: str | None) -> dict[int, str]:
    """``{label: name}`` from a JSON file (the whole document, or its ``field``), checked."""
    doc = hio.read_json(path)
    if field is not None:
        if not isinstance(doc, dict):
            raise FormatError(path, f"expected a JSON object, got {type(doc).__name__}")
        doc = doc.get(field, {})
    return label_names_from_json(path, doc, field or "labels")


class FolderLabels:
    """``<folder>/<frame_name>.png`` label maps (or a scan folder's ``masks/``)."""

    def __init__(self, folder: str | Path, frame_names: list[str], size: tuple[int, int]) -> None:
        root = Path(folder)
        if not root.exists():
            raise NotFoundError(root, "mask folder", "give a folder of <frame>.png label maps, 'gt' or 'none'")
        names: dict[int, str] = {}
        if (root / "manifest.json").is_file():  # a scan folder written by the mask stage
            names = _label_names(root / "manifest.json", "label_names")
            root = root / "masks"
        elif (root / "quality.json").is_file():  # a folder written by `hoicap masks` (MaskTrack.save)
            names = _label_names(root / "quality.json", "label_names")
        elif (root / "labels.json").is_file():
            names = _label_names(root / "labels.json", None)
        self.root, self.frame_names, self.size = root, frame_names, size
        self.label_names = names or dict(HAND_LABELS)
        if not names:  # a bare folder of label maps: name every label it uses up front
            found: set[int] = set()
            for name in frame_names:
                path = root / f"{name}.png"
                if path.is_file():
                    found |= set(np.unique(hio.read_gray(path)).tolist())
            self.label_names.update({k: f"label_{k}" for k in sorted(found - {0} - set(self.label_names))})
        self.description = {"kind": "folder", "path": str(root)}

    def labels_for_frame(self, i: int) -> np.ndarray | None:
        path = self.root / f"{self.frame_names[i]}.png"
        if not path.is_file():
            return None
        m = hio.read_gray(path)
        W, H = self.size
        if m.dtype != np.uint8 or m.shape != (H, W):
            raise FormatError(path, f"label map must be uint8 [{H}, {W}], got {m.dtype} {m.shape}")
        unknown = sorted(set(np.unique(m).tolist()) - {0} - set(self.label_names))
        if unknown:
            self.label_names.update({k: f"label_{k}" for k in unknown})
        return m


def open_labels(spec: str, session: Session, camera: str, session_frames: list[int], frame_names: list[str],
                size: tuple[int, int]) -> LabelSource:
    """The label source named by ``--masks``: 'none', 'gt' or a path."""
    if spec in ("", "none"):
        return NoLabels()
    if spec == "gt":
        return GroundTruthLabels(session, camera, session_frames)
    return FolderLabels(spec, frame_names, size)
