"""Finding clips in ``--pred`` / ``--gt`` / ``--masks`` folders, pairing them by name, and reading their frames.

Layout (``docs/evaluate.md``):

* a clip is a video file ``NAME.<ext>`` (any FFmpeg-readable container: .mp4 .mov .mkv .avi .webm .m4v) or a
  folder ``NAME/`` of image frames (.png .jpg .jpeg, sorted by file name, e.g. ``000000.png``);
* a mask clip is a folder ``NAME/`` of 8-bit label maps (0 = background, > 0 = hand/object; the masked region
  is ``label > 0``), one per frame, sorted by file name. The scan stage writes per-clip mask folders named
  like the clip; :data:`MASK_LAYOUTS` lists the relative places a mask folder is looked for, so other
  producers can register theirs (e.g. ``{name}/masks``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoicap import io as hio
from hoicap.errors import FormatError, InputError, NotFoundError

VIDEO_EXTS = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
#: Relative places of a clip's mask folder under ``--masks``, tried in order ({name} = clip name).
MASK_LAYOUTS: list[str] = ["{name}", "{name}/masks", "{name}/labels"]


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS)


def _read_image(path: Path, mode: str) -> np.ndarray:
    from PIL import Image

    hio.image_size(path)  # the header's size is checked before anything is decoded
    try:
        with Image.open(path) as im:
            if mode == "RGB":
                return np.asarray(im.convert("RGB"))
            a = np.asarray(im)
    except Exception as e:  # noqa: BLE001 - OSError, SyntaxError, ValueError, struct.error from a corrupt file
        raise FormatError(path, f"cannot be read as an image ({type(e).__name__}: {e})") from None
    if a.ndim == 3:  # a label map saved as RGB(A): any non-zero channel counts
        a = a[..., :3].max(axis=2)
    return a


@dataclass(frozen=True)
class Clip:
    """One clip on disk: a video file or a folder of frames."""

    name: str
    path: Path

    @property
    def is_video(self) -> bool:
        return self.path.is_file()

    def frames(self) -> Iterator[np.ndarray]:
        """RGB uint8 ``[H, W, 3]`` frames in order, decoded one at a time."""
        if self.is_video:
            from hoicap.video import VideoReader

            for _, f in VideoReader(self.path).frames():
                yield f
        else:
            for p in _image_files(self.path):
                yield _read_image(p, "RGB")

    def read(self) -> np.ndarray:
        """All frames ``[T, H, W, 3]`` uint8."""
        frames = list(self.frames())
        if not frames:
            raise FormatError(self.path, "holds no frames")
        shapes = {f.shape for f in frames}
        if len(shapes) > 1:
            raise FormatError(self.path, f"frames have different sizes: {sorted(shapes)}")
        return np.stack(frames)


@dataclass(frozen=True)
class MaskClip:
    """A clip's ground-truth masks: a folder of label maps, one per frame."""

    name: str
    path: Path

    def count(self) -> int:
        """Number of mask images (one per frame)."""
        return len(_image_files(self.path))

    def frames(self) -> Iterator[np.ndarray]:
        """Bool ``[H, W]`` masks in order (True inside the hand/object region, label > 0), read one at a time."""
        files = _image_files(self.path)
        if not files:
            raise FormatError(self.path, "holds no mask images (expected NAME/000000.png label maps)")
        for p in files:
            yield _read_image(p, "L") > 0

    def read(self) -> np.ndarray:
        """Bool ``[T, H, W]``: True inside the hand/object region (label > 0)."""
        masks = list(self.frames())
        shapes = {m.shape for m in masks}
        if len(shapes) > 1:
            raise FormatError(self.path, f"masks have different sizes: {sorted(shapes)}")
        return np.stack(masks)


def discover_clips(root: str | Path, what: str = "clip folder") -> dict[str, Clip]:
    """All clips directly under ``root`` by name (hidden entries ignored)."""
    root = Path(root)
    if not root.is_dir():
        raise NotFoundError(root, what)
    clips: dict[str, Clip] = {}
    for p in sorted(root.iterdir()):
        if p.name.startswith("."):
            continue
        if p.is_file() and p.suffix.lower() in VIDEO_EXTS:
            name = p.stem
        elif p.is_dir() and _image_files(p):
            name = p.name
        else:
            continue
        if name in clips:
            raise InputError(f"{root}: clip '{name}' exists twice ({clips[name].path.name} and {p.name}); keep one")
        clips[name] = Clip(name, p)
    if not clips:
        raise InputError(f"{root} holds no clips (expected NAME.mp4 videos or NAME/000000.png frame folders)")
    return clips


def _names(names: list[str], limit: int = 10) -> str:
    s = ", ".join(names[:limit])
    return s + (f" ... ({len(names) - limit} more)" if len(names) > limit else "")


def pair_clips(pred_root: str | Path, gt_root: str | Path) -> list[tuple[str, Clip, Clip]]:
    """``(name, pred, gt)`` for every clip name present in both folders; any unpaired name is an error."""
    pred, gt = discover_clips(pred_root, "--pred folder"), discover_clips(gt_root, "--gt folder")
    only_pred = sorted(set(pred) - set(gt))
    only_gt = sorted(set(gt) - set(pred))
    if only_pred or only_gt:
        parts = []
        if only_pred:
            parts.append(f"only in --pred: {_names(only_pred)}")
        if only_gt:
            parts.append(f"only in --gt: {_names(only_gt)}")
        raise InputError(f"generated and ground-truth clips do not pair by name ({'; '.join(parts)}); "
                         "rename them or remove the extra clips")
    return [(n, pred[n], gt[n]) for n in sorted(pred)]


def find_masks(masks_root: str | Path, name: str) -> MaskClip:
    """The mask folder of clip ``name`` under ``masks_root`` (see :data:`MASK_LAYOUTS`)."""
    root = Path(masks_root)
    for layout in MASK_LAYOUTS:
        p = root / layout.format(name=name)
        if p.is_dir() and _image_files(p):
            return MaskClip(name, p)
    raise InputError(f"no masks for clip '{name}' under {root} (looked for "
                     f"{', '.join(layout.format(name=name) + '/' for layout in MASK_LAYOUTS)}); "
                     "add NAME/000000.png label maps or drop --masks")
