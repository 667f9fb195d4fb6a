"""What a batch is made of: items found in a folder, a text list or a CSV/Parquet manifest, each with its options.

An item is one input (a video, an image folder, an RGB-D folder or a session) and the ``hoicap scan`` options
that apply to it: the command line's, overridden by the manifest's columns for that row. Its id names its scan
folder (``OUT/<id>/``); its fingerprint (the input's content identity, the options and the hoicap version, not
its path or name) says whether a finished row of an earlier run still holds.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hoicap.capture.sources.files import VIDEO_EXTS  # the videos an INPUTS folder's items are (others ignored)
from hoicap.errors import InputError, NotFoundError

#: per-item options a manifest may set (its other columns are an error), with their types; see docs/batch.md
OPTION_TYPES: dict[str, type] = {
    "object": str, "intrinsics": str, "prompt": str, "depth": str, "poses": str, "masks": str, "objects": str,
    "hands": str, "mirrored": bool, "max_frames": int, "fps": float, "input_fps": float, "clip_frames": int,
    "clip_fps": float, "stride": int, "size": str, "report": bool,
}
#: separator of several prompts in a manifest's ``object`` cell (``;`` is used inside point prompts)
PROMPT_SEP = "|"
_ID_CHARS = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class Item:
    """One input of a batch and its options (only those that differ from ``hoicap scan``'s defaults)."""

    id: str
    input: str
    options: dict[str, Any] = field(default_factory=dict)
    #: where it came from (the manifest file and row), for messages
    origin: str = ""


def _id_from(path: Path) -> str:
    stem = path.stem if path.is_file() or path.suffix.lower() in VIDEO_EXTS else path.name
    return _ID_CHARS.sub("_", stem).strip("._") or "item"


def _cast(name: str, value: Any, where: str) -> Any:
    kind = OPTION_TYPES[name]
    if kind is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in ("1", "true", "yes"):
            return True
        if text in ("0", "false", "no"):
            return False
        raise InputError(f"{where}: column {name!r} must be true or false, got {value!r}")
    try:
        return kind(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: column {name!r} must be a{'n' if kind is int else ''} {kind.__name__}, "
                         f"got {value!r}") from None


def _rows_of_table(path: Path) -> list[dict[str, Any]]:
    if path.suffix.lower() == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise InputError(f"{path}: reading a Parquet manifest needs pyarrow (pip install 'hoicap[batch]'); "
                             "or give a CSV") from None
        return pq.read_table(path).to_pylist()
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _from_table(path: Path) -> list[Item]:
    rows = _rows_of_table(path)
    if not rows:
        raise InputError(f"{path}: the manifest has no rows; give one row per input with an 'input' column")
    is_csv = path.suffix.lower() == ".csv"
    first = 2 if is_csv else 1
    for n, r in enumerate(rows, first):
        if is_csv and (None in r or None in r.values()):  # csv.DictReader's marks of a ragged row
            raise InputError(f"{path} row {n}: {'more' if None in r else 'fewer'} cells than the header has "
                             'columns; quote a cell that holds commas (a prompt: "mug:10,20,30,40@0")')
    columns = set(rows[0])
    if "input" not in columns:
        raise InputError(f"{path}: the manifest needs an 'input' column (the video / folder of each item); "
                         f"it has {', '.join(sorted(columns))}")
    unknown = sorted(columns - {"input", "id"} - set(OPTION_TYPES))
    if unknown:
        raise InputError(f"{path}: unknown column{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; known: "
                         f"input, id, {', '.join(OPTION_TYPES)}")
    items = []
    for n, row in enumerate(rows, first):
        where = f"{path} row {n}"
        if not row.get("input"):
            raise InputError(f"{where}: the 'input' cell is empty")
        src = Path(str(row["input"])).expanduser()
        src = src if src.is_absolute() else path.parent / src
        opts = {k: _cast(k, v, where) for k, v in row.items() if k in OPTION_TYPES and v not in (None, "")}
        ident = str(row.get("id") or "") or _id_from(src)
        items.append(Item(id=_ID_CHARS.sub("_", ident), input=str(src), options=opts, origin=where))
    return items


def _from_list(path: Path) -> list[Item]:
    items = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        src = Path(text).expanduser()
        src = src if src.is_absolute() else path.parent / src
        items.append(Item(id=_id_from(src), input=str(src), origin=f"{path} line {n}"))
    if not items:
        raise InputError(f"{path}: the list names no input; give one path per line (# starts a comment)")
    return items


def _from_folder(path: Path) -> list[Item]:
    items = []
    for p in sorted(path.iterdir()):
        if p.name.startswith(".") or (p.is_file() and p.suffix.lower() not in VIDEO_EXTS):
            continue
        items.append(Item(id=_id_from(p), input=str(p), origin=str(path)))
    if not items:
        raise InputError(f"{path} holds no video ({', '.join(sorted(VIDEO_EXTS))}) and no folder to scan; give a "
                         "folder of inputs, a text file of paths or a CSV/Parquet manifest")
    return items


def _unique_ids(items: list[Item]) -> list[Item]:
    """Ids made unique (``name``, ``name-2``, ...); the same input twice with the same options is an error (its
    scan would be written twice)."""
    import json

    seen: dict[str, str] = {}
    taken: set[str] = set()
    out = []
    for it in items:
        key = json.dumps([str(Path(it.input).resolve()), it.options], sort_keys=True, default=str)
        if key in seen:
            raise InputError(f"{it.origin}: {it.input} is listed twice with the same options (as {seen[key]!r} "
                             "too); list each input once")
        ident, n = it.id, 1
        while ident in taken:
            n += 1
            ident = f"{it.id}-{n}"
        taken.add(ident)
        seen[key] = ident
        out.append(Item(id=ident, input=it.input, options=it.options, origin=it.origin))
    return out


def find_items(inputs: str | Path) -> list[Item]:
    """The items of ``inputs``: a folder (each video and subfolder in it), a text file of paths (``.txt`` or
    ``.list``, one per line), or a manifest (``.csv``/``.parquet``: an ``input`` column, optional ``id`` and
    per-item option columns, :data:`OPTION_TYPES`). Relative paths are taken from the list's folder."""
    path = Path(inputs).expanduser()
    if not path.exists():
        raise NotFoundError(path, "batch inputs", "give a folder of videos, a text file of paths or a CSV/Parquet "
                            "manifest")
    if path.is_dir():
        items = _from_folder(path)
    elif path.suffix.lower() in (".csv", ".parquet"):
        items = _from_table(path)
    elif path.suffix.lower() in (".txt", ".list", ""):
        items = _from_list(path)
    else:
        raise InputError(f"{path}: batch inputs must be a folder, a text file of paths (.txt) or a manifest "
                         f"(.csv, .parquet), not {path.suffix!r}")
    return _unique_ids(items)


def fingerprint(item: Item, defaults: dict[str, Any]) -> str:
    """The item's identity for reruns: its input's content (sizes, mtimes, hashes of small files; not its path),
    the options it is scanned with (the command line's merged with its own) and the hoicap version."""
    import hoicap
    from hoicap.outdir import digest, path_identity

    try:
        ident = path_identity(item.input)
    except OSError:  # missing or unreadable: the item fails with its own error when it runs
        ident = {"missing": item.input}
    ident.pop("path", None)
    return digest({"input": ident, "options": {**defaults, **item.options}, "hoicap": hoicap.__version__})
