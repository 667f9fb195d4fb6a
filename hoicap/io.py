"""Atomic file writes and the image encodings used by every on-disk format.

A writer never leaves a half-written file under its final name: it writes to a
temporary file in the same folder, flushes it to disk and renames it over the
target (``os.replace`` is atomic on POSIX and Windows).

Image conventions on disk:

* RGB: 8-bit PNG (or JPEG for real captures), RGB channel order in memory.
* depth: 16-bit PNG, millimetres, 0 = no measurement.
* confidence: 8-bit PNG, ``value / 255`` in [0, 1]; 0 = no measurement.
* label maps: 8-bit PNG, 0 background, 1 left hand, 2 right hand, 3.. objects.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from hoicap.errors import FormatError, NotFoundError

DEPTH_SCALE_MM = 1000.0  # depth PNG value per metre
CONF_SCALE = 255.0  # confidence PNG value for confidence 1.0


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give: mkstemp's 0600 would hide files on shared storage


@contextlib.contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """Open ``path`` for binary writing so that it appears complete or not at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fchmod(f.fileno(), _FILE_MODE)
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """Build a folder in a temporary sibling, then put it in place of ``path`` (replacing an old one).

    A crash or error leaves ``path`` as it was (the partial folder is removed); the new folder gets ordinary
    permissions (``0777 & ~umask``), not mkdtemp's private 0700.
    """
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        replace_directory(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_directory(new: str | Path, path: str | Path) -> None:
    """Put the folder ``new`` in place of ``path`` (its sibling): the old one is renamed aside, the new one in,
    then the old one removed: ``path`` is never a mix of the two (a crash between the renames leaves the old one in
    a hidden ``.NAME.*.old`` sibling)."""
    import shutil

    new, path = Path(new), Path(path)
    old = None
    if path.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
        os.replace(path, old / path.name)
    os.replace(new, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path) as f:
        f.write(data)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps_json(obj: Any) -> str:
    """Deterministic, human-readable JSON (sorted keys are not used: field order is meaningful)."""
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=False) + "\n"


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` atomically."""
    atomic_write_bytes(path, dumps_json(obj).encode())


def read_json(path: str | Path) -> Any:
    """Read a JSON file, raising :class:`FormatError` for truncated or invalid JSON."""
    path = Path(path)
    if not path.is_file():
        raise NotFoundError(path, "file")
    check_file_size(path, MAX_JSON_BYTES, "JSON file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise FormatError(path, f"not valid JSON ({e}); the file is truncated or corrupt") from None


# -- paths and sizes read from files (issue 24) -----------------------------------------------------
#: largest image a reader decodes (width * height): 8192 x 8192, checked from the header before decoding
MAX_IMAGE_PIXELS = 8192 * 8192
#: largest JSON file a reader parses (bytes)
MAX_JSON_BYTES = 64 * 2**20
#: largest text index (a session's frames.csv) a reader parses (bytes): about 1.5 million frames
MAX_INDEX_BYTES = 64 * 2**20
#: largest array a reader takes from an .npz, and all of one file's arrays together (bytes, uncompressed,
#: as the .npy headers inside the zip declare them)
MAX_NPZ_BYTES = 1 * 2**30


def inside(root: str | Path, rel: Any, field: str, file: str | Path | None = None, resolve: bool = True) -> Path:
    """``root / rel``, refused unless it lies inside ``root`` (and is not ``root`` itself).

    ``rel`` is a path read from a file (a stream folder, a frame file, a clip's reference); it must be a
    non-empty relative path that stays inside ``root``: no absolute path, no ``..`` climbing out, and
    (``resolve``) no symlink leading out. ``resolve=False`` checks the text alone (no file system access, for
    checking thousands of index entries at once). Raises :class:`FormatError` naming ``file`` (default
    ``root``) and ``field``.
    """
    where = Path(file) if file is not None else Path(root)
    if not isinstance(rel, str) or not rel or "\x00" in rel:
        raise FormatError(where, f"expected a relative path, got {rel!r}", field)
    if os.path.isabs(rel):
        raise FormatError(where, f"path {rel!r} is absolute; paths must be relative to {root} and stay inside it",
                          field)
    if resolve:
        base = os.path.realpath(root)
        target = os.path.realpath(os.path.join(base, rel))
        out = not target.startswith(base.rstrip(os.sep) + os.sep)
    else:
        target = os.path.normpath(rel)
        out = target == os.curdir or target == os.pardir or target.startswith(os.pardir + os.sep)
    if out:
        raise FormatError(where, f"path {rel!r} leads to {target}, not inside {root}; paths must stay inside it",
                          field)
    return Path(root) / rel


def check_file_size(path: str | Path, limit: int, what: str) -> None:
    """Refuse a file larger than ``limit`` bytes before it is read (:class:`FormatError`)."""
    size = os.path.getsize(path)
    if size > limit:
        raise FormatError(path, f"is {size / 2**20:.1f} MiB, more than the {limit / 2**20:.0f} MiB a {what} may hold "
                          "(not a hoicap file, or corrupt)")


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) from an image file's header, refused above :data:`MAX_IMAGE_PIXELS`; nothing decoded."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:  # lazy: reads the header only
                w, h = im.size
    except Image.DecompressionBombError:
        w, h = -1, -1
    except UnidentifiedImageError:
        raise FormatError(path, "cannot be decoded as an image (truncated or not an image file)") from None
    except Exception as e:  # noqa: BLE001 - OSError, SyntaxError, struct.error, EOFError from a corrupt header
        raise FormatError(path, f"cannot be decoded as an image ({type(e).__name__}: {e}; truncated or not an "
                          "image file)") from None
    if w < 0 or w * h > MAX_IMAGE_PIXELS:
        size = "more pixels than PIL allows" if w < 0 else f"{w}x{h}"
        raise FormatError(path, f"declares {size}, more than the {MAX_IMAGE_PIXELS} pixels (8192x8192) an image "
                          "may have; corrupt, or resize it")
    return w, h


def npz_members(path: str | Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """``{name: (shape, dtype)}`` of an .npz's arrays, from the .npy headers inside the zip (nothing decompressed
    beyond them). Refuses members whose header disagrees with the zip's size for them and arrays over
    :data:`MAX_NPZ_BYTES` together (:class:`FormatError`); pickled (object) arrays are listed, never loaded."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise NotFoundError(path, "file")
    out: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    total = 0
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                              else np.lib.format.read_array_header_2_0)(f)
                    shape, _, dtype = header
                    offset = f.tell()
                out[name] = (tuple(int(s) for s in shape), dtype)
                if dtype.hasobject:  # pickled: never loaded (np.load refuses it without allow_pickle)
                    continue
                nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
                if nbytes != info.file_size - offset:
                    raise FormatError(path, f"declares shape {tuple(shape)} {dtype} ({nbytes} bytes) but holds "
                                      f"{info.file_size - offset} bytes; truncated or corrupt", name)
                total += nbytes
                if total > MAX_NPZ_BYTES:
                    raise FormatError(path, f"declares {total / 2**20:.0f} MiB of arrays, more than the "
                                      f"{MAX_NPZ_BYTES / 2**20:.0f} MiB a hoicap .npz may hold; corrupt", name)
    except FormatError:
        raise
    except Exception as e:  # noqa: BLE001 - BadZipFile, ValueError (bad header), EOFError, zlib.error, OSError
        raise FormatError(path, f"cannot be read as .npz ({type(e).__name__}: {e}); truncated or corrupt") from None
    return out


def load_npz(path: str | Path, names: Sequence[str] | None = None,
             check: Callable[[dict[str, tuple[tuple[int, ...], np.dtype]]], None] | None = None,
             ) -> dict[str, np.ndarray]:
    """The arrays of an .npz (only ``names`` when given), headers checked first by :func:`npz_members`.

    ``check``, called with those headers before anything is decompressed, may refuse declared shapes (e.g.
    :func:`hoicap.formats._check.check_declared`). Never unpickles; a truncated, corrupt or oversized file
    raises :class:`FormatError` naming it.
    """
    path = Path(path)
    members = npz_members(path)
    if check is not None:
        check(members)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in members if names is None or k in names}
    except Exception as e:  # noqa: BLE001 - BadZipFile, EOFError, ValueError, zlib.error
        raise FormatError(path, f"cannot be read as .npz ({type(e).__name__}: {e}); truncated or corrupt") from None


def atomic_save_npz(path: str | Path, arrays: Mapping[str, np.ndarray], compress: bool = True,
                    level: int | None = None) -> None:
    """Save arrays to an ``.npz`` atomically; ``level``: the deflate level 1..9 (None: numpy's default, 6;
    1 is ~2.5x faster for ~3 % larger point files). Readable by ``np.load`` either way."""
    buf = io.BytesIO()
    if compress and level is not None:
        import zipfile

        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as z:
            for key, value in arrays.items():
                with z.open(f"{key}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)
    else:
        (np.savez_compressed if compress else np.savez)(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _imencode(path: Path, image: np.ndarray) -> bytes:
    import cv2

    ext = path.suffix.lower()
    # PNG level 3: ~2.6x faster than 6 for ~4% larger files (per-frame writes dominate capture CPU)
    params = [cv2.IMWRITE_PNG_COMPRESSION, 3] if ext == ".png" else [cv2.IMWRITE_JPEG_QUALITY, 95]
    ok, data = cv2.imencode(ext, image, params)
    if not ok:
        raise ValueError(f"could not encode {path.name} as {ext}")
    return data.tobytes()


def write_rgb(path: str | Path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image [H, W, 3] (PNG or JPEG by suffix), atomically."""
    path = Path(path)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"RGB image must be uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    atomic_write_bytes(path, _imencode(path, np.ascontiguousarray(rgb[..., ::-1])))


def write_gray(path: str | Path, image: np.ndarray) -> None:
    """Write a single-channel uint8 or uint16 PNG [H, W], atomically."""
    path = Path(path)
    if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"gray image must be uint8/uint16 [H, W], got {image.dtype} {image.shape}")
    atomic_write_bytes(path, _imencode(path, np.ascontiguousarray(image)))


def _imread(path: Path, flags: int) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise NotFoundError(path, "image")
    image_size(path)  # the header's size is checked before anything is decoded
    image = cv2.imread(str(path), flags)
    if image is None:
        raise FormatError(path, "cannot be decoded as an image (truncated or not an image file)")
    return image


def check_jpeg_complete(path: str | Path) -> None:
    """Refuse a JPEG file cut off before its end-of-image marker (OpenCV would decode it with grey garbage rows).

    The last scan (``FF DA``) must be followed by the end-of-image marker (``FF D9``); neither occurs inside
    entropy-coded data, and an EXIF thumbnail's markers come before the main image's scan.
    """
    path = Path(path)
    with open(path, "rb") as f:
        if f.read(3) != b"\xff\xd8\xff":
            return
        f.seek(0)
        data = f.read()
    if data.rfind(b"\xff\xd9") < max(data.rfind(b"\xff\xda"), 0) or b"\xff\xda" not in data:
        raise FormatError(path, "JPEG is truncated (no end-of-image marker after its last scan); the frame was "
                          "cut off while it was written: record it again or remove the frame")


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as RGB uint8 [H, W, 3] (a truncated JPEG is a :class:`FormatError`)."""
    import cv2

    if Path(path).is_file():
        check_jpeg_complete(path)  # before decoding: libjpeg would print its own warning and return garbage rows
    image = _imread(Path(path), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(image[..., ::-1])


def read_gray(path: str | Path) -> np.ndarray:
    """Read a single-channel PNG unchanged (uint8 or uint16) [H, W]."""
    import cv2

    image = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if image.ndim != 2:
        raise FormatError(path, f"expected a single-channel image, got shape {image.shape}")
    return image


def depth_to_png(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres (float, NaN/<=0 = none) [H, W] -> uint16 millimetres (0 = none)."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    mm = np.rint(d * DEPTH_SCALE_MM)
    mm[(mm < 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def depth_from_png(depth_mm: np.ndarray, scale: float = DEPTH_SCALE_MM) -> np.ndarray:
    """uint16 depth PNG (``scale`` values per metre) -> float32 metres with NaN for no measurement."""
    d = depth_mm.astype(np.float32) / np.float32(scale)
    d[depth_mm == 0] = np.nan
    return d


def confidence_to_png(conf: np.ndarray) -> np.ndarray:
    """Confidence in [0, 1] [H, W] -> uint8 (``round(255 c)``)."""
    c = np.clip(np.nan_to_num(np.asarray(conf, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return np.rint(c * CONF_SCALE).astype(np.uint8)


def confidence_from_png(conf_u8: np.ndarray) -> np.ndarray:
    """uint8 confidence PNG -> float32 in [0, 1]."""
    return conf_u8.astype(np.float32) / np.float32(CONF_SCALE)
