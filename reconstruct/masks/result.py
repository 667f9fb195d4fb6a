"""MaskTrack: what the mask stage returns and writes (label maps, hand landmarks, quality)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import LABEL_LEFT_HAND, LABEL_RIGHT_HAND
from hoicap.errors import FormatError, InputError, NotFoundError
from hoicap.formats._check import check_declared, check_header, label_names_from_json, require

FORMAT = "hoicap.masks"
SCHEMA_VERSION = 1
QUALITY_FILE = "quality.json"
LANDMARKS_FILE = "landmarks.npz"


def empty_landmarks(num_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NaN landmark arrays: 2D px [F, 2, 21, 2], 3D m [F, 2, 21, 3], handedness score [F, 2]."""
    return (np.full((num_frames, 2, 21, 2), np.nan, np.float32), np.full((num_frames, 2, 21, 3), np.nan, np.float32),
            np.full((num_frames, 2), np.nan, np.float32))


@dataclass
class MaskTrack:
    """Per-frame label maps and hand landmarks of one camera.

    ``label_maps`` uint8 [F, H, W] (0 background, 1 left hand, 2 right hand, 3.. objects);
    ``landmarks_2d`` float32 [F, 2, 21, 2] pixels and ``landmarks_3d`` float32 [F, 2, 21, 3]
    (MediaPipe world landmarks, metres, origin at the hand's centre), hand index 0 = left,
    1 = right, NaN where absent; ``hand_scores`` float32 [F, 2] detector confidence (NaN = none);
    ``quality`` one dict per frame ``{label: {"area", "iou_prev", "flags"}}``.
    """

    label_maps: np.ndarray
    label_names: dict[int, str]
    frame_names: list[str]
    landmarks_2d: np.ndarray
    landmarks_3d: np.ndarray
    hand_scores: np.ndarray
    quality: list[dict[int, dict[str, Any]]] = field(default_factory=list)
    #: backend, resolved config, what was chosen automatically and why, timings
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        F = len(self.frame_names)
        if self.label_maps.dtype != np.uint8 or self.label_maps.ndim != 3 or len(self.label_maps) != F:
            raise ValueError(f"label_maps must be uint8 [F={F}, H, W], got {self.label_maps.dtype} "
                             f"{self.label_maps.shape}")
        for name, arr, shape in (("landmarks_2d", self.landmarks_2d, (F, 2, 21, 2)),
                                 ("landmarks_3d", self.landmarks_3d, (F, 2, 21, 3)),
                                 ("hand_scores", self.hand_scores, (F, 2))):
            if arr.shape != shape:
                raise ValueError(f"{name} must be {list(shape)}, got {arr.shape}")

    def __len__(self) -> int:
        return len(self.frame_names)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.label_maps.shape[2]), int(self.label_maps.shape[1])

    def labels(self, i: int) -> np.ndarray:
        """Label map uint8 [H, W] of frame ``i`` (0 background, 1 left hand, 2 right hand, 3.. objects)."""
        if not 0 <= i < len(self):
            raise InputError(f"frame {i} is out of range: the mask track has {len(self)} frames (0..{len(self) - 1})")
        return self.label_maps[i]

    def hands_present(self) -> np.ndarray:
        """bool [F, 2]: whether the left (0) / right (1) hand has landmarks in each frame."""
        return ~np.isnan(self.landmarks_2d[:, :, 0, 0])

    def flagged_frames(self) -> dict[int, list[str]]:
        """{frame index: reasons} of the frames with a quality flag."""
        out: dict[int, list[str]] = {}
        for i, q in enumerate(self.quality):
            reasons = [f"{self.label_names.get(k, k)}: {flag}" for k, v in q.items() for flag in v.get("flags", [])]
            if reasons:
                out[i] = reasons
        return out

    # -- files ------------------------------------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        """Write ``<frame>.png`` label maps, ``landmarks.npz`` and ``quality.json`` (last) atomically."""
        root = Path(folder)
        root.mkdir(parents=True, exist_ok=True)
        for name, m in zip(self.frame_names, self.label_maps, strict=True):
            hio.write_gray(root / f"{name}.png", m)
        hio.atomic_save_npz(root / LANDMARKS_FILE, {"landmarks_2d": self.landmarks_2d,
                                                   "landmarks_3d": self.landmarks_3d,
                                                   "hand_scores": self.hand_scores})
        doc = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "image_size": list(self.size),
               "frame_names": self.frame_names, "label_names": {str(k): v for k, v in self.label_names.items()},
               "flagged": {self.frame_names[i]: r for i, r in self.flagged_frames().items()},
               "quality": [{str(k): v for k, v in q.items()} for q in self.quality], "info": self.info}
        hio.atomic_write_json(root / QUALITY_FILE, doc)
        return root

    @classmethod
    def load(cls, folder: str | Path) -> MaskTrack:
        """Read what :meth:`save` wrote."""
        root = Path(folder)
        qfile = root / QUALITY_FILE
        if not qfile.is_file():
            raise NotFoundError(qfile, "mask track", "is this a folder written by `hoicap masks`?")
        doc = hio.read_json(qfile)
        check_header(qfile, doc, FORMAT, SCHEMA_VERSION)
        names = require(qfile, doc, "frame_names", list)
        size = require(qfile, doc, "image_size", list)
        if len(size) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
            raise FormatError(qfile, f"expected [width, height] > 0, got {size}", "image_size")
        W, H = size
        label_names = label_names_from_json(qfile, require(qfile, doc, "label_names", dict))
        quality_doc = doc.get("quality", [])
        if not isinstance(quality_doc, list) or not all(isinstance(q, dict) for q in quality_doc):
            raise FormatError(qfile, "expected a list of {label: {area, iou_prev, flags}}, one per frame", "quality")
        try:
            quality = [{int(k): v for k, v in q.items()} for q in quality_doc]
        except ValueError:
            raise FormatError(qfile, "labels must be integers", "quality") from None
        if not all(isinstance(v, dict) and isinstance(v.get("flags", []), list) for q in quality for v in q.values()):
            raise FormatError(qfile, "expected {label: {area, iou_prev, flags: [...]}} per frame", "quality")
        info = doc.get("info", {})
        if not isinstance(info, dict):
            raise FormatError(qfile, f"expected an object, got {type(info).__name__}", "info")
        maps = []  # grown frame by frame: memory follows the files there are, not the size the JSON declares
        for i, n in enumerate(names):
            path = hio.inside(root, f"{n}.png" if isinstance(n, str) else n, f"frame_names.{i}", qfile)
            m = hio.read_gray(path)
            if m.shape != (H, W) or m.dtype != np.uint8:
                raise FormatError(path, f"expected uint8 [{H}, {W}], got {m.dtype} {list(m.shape)}")
            maps.append(m)
        lm = root / LANDMARKS_FILE
        if not lm.is_file():
            raise NotFoundError(lm, "hand landmarks")
        F = len(names)
        arrays = hio.load_npz(lm, check=lambda members: check_declared(lm, members, {
            "landmarks_2d": ((F, 2, 21, 2), None), "landmarks_3d": ((F, 2, 21, 3), None),
            "hand_scores": ((F, 2), None)}))
        maps_arr = np.stack(maps) if maps else np.zeros((0, H, W), np.uint8)
        try:
            return cls(maps_arr, label_names, names, arrays["landmarks_2d"], arrays["landmarks_3d"],
                       arrays["hand_scores"], quality, info)
        except ValueError as e:
            raise FormatError(qfile, str(e)) from None

    def write_to_scan(self, writer: Any, stage: str | None = "masks") -> None:
        """Write the label maps, label names and flags into a :class:`~hoicap.formats.scan.ScanWriter`.

        The scan's frames must be this track's frames (same count and image size). With ``stage``, the
        stage's record (config, flagged frames, tracking seconds) is written too; a stage the caller started
        before tracking (status ``running``) keeps its start time.
        """
        names = writer.doc.frame_names
        if len(names) != len(self):
            raise InputError(f"the scan has {len(names)} frames, the mask track {len(self)}; "
                             "make the masks from the scan's own frames")
        if tuple(writer.doc.image_size) != self.size:
            raise InputError(f"the scan's images are {writer.doc.image_size[0]}x{writer.doc.image_size[1]}, the "
                             f"masks {self.size[0]}x{self.size[1]}")
        if stage:
            rec = writer.doc.stages.get(stage)
            if rec is not None and rec.status == "running":  # the caller started it before tracking: keep the start
                rec.config, rec.inputs = self.info.get("config", {}), self.info.get("inputs", {})
            else:
                writer.start_stage(stage, self.info.get("config", {}), self.info.get("inputs", {}))
        writer.set_label_names(self.label_names)
        for i in range(len(self)):
            writer.write_mask(i, self.label_maps[i])
        flagged = self.flagged_frames()
        for i, reasons in flagged.items():
            for r in reasons:
                writer.flag(i, f"masks: {r}")
        if stage:
            seconds = {"seconds": self.info["seconds"]} if "seconds" in self.info else {}
            writer.finish_stage(stage, {"flagged_frames": len(flagged), **seconds, **self.summary()})
        else:
            writer.save()

    def summary(self) -> dict[str, Any]:
        """Counts for logs and manifests: frames, labels with their per-frame coverage, hands detected."""
        present = self.hands_present()
        cover = {self.label_names[k]: int(np.count_nonzero((self.label_maps == k).any(axis=(1, 2))))
                 for k in sorted(self.label_names)}
        return {"frames": len(self), "frames_with_label": cover,
                "landmark_frames": {"left_hand": int(present[:, 0].sum()), "right_hand": int(present[:, 1].sum())},
                "flagged_frames": len(self.flagged_frames())}


HAND_INDEX = {LABEL_LEFT_HAND: 0, LABEL_RIGHT_HAND: 1}
