"""``hoicap batch dataset OUT -o DATA``: a batch's condition clips gathered into a training set.

Each finished item's clips (``OUT/<id>/conditions/clip_NNN.{npz,mp4,png}``) go to ``DATA/<split>/<id>/``, the
split chosen per item from a hash of its id, so the clips of one video never land in two splits and a rerun
(or a grown batch) keeps every item's split. ``DATA/index.json`` lists the items, their splits and clips;
``hoicap train generator --data DATA/train`` trains on the training split.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from typing import Any

from hoicap.batch import table
from hoicap.errors import InputError, NotFoundError
from hoicap.log import get_logger

log = get_logger("batch")
INDEX = "index.json"
SPLITS = ("train", "val", "test")
CLIP_SUFFIXES = (".npz", ".mp4", ".png")


def split_of(item_id: str, val: float, test: float) -> str:
    """The split of an item: a uniform number from the SHA-256 of its id, cut at ``test`` and ``test + val``."""
    u = int.from_bytes(hashlib.sha256(item_id.encode()).digest()[:8], "big") / 2**64
    return "test" if u < test else "val" if u < test + val else "train"


def _link(src: Path, dst: Path) -> None:
    """A hard link where the file system allows (no copy of the videos), else a copy."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _clips(scan: Path) -> list[Path]:
    """The condition clips of one scan whose reference and video are there too."""
    return [p for p in sorted((scan / "conditions").glob("clip_*.npz"))
            if all(p.with_suffix(s).is_file() for s in CLIP_SUFFIXES)]


def build_dataset(batch: str | Path, data: str | Path, val: float = 0.1, test: float = 0.1,
                  overwrite: bool = False) -> dict[str, Any]:
    """Gather the done items' clips of the batch folder ``batch`` into ``data``; returns the index."""
    from hoicap.io import atomic_directory, atomic_write_json

    batch, data = Path(batch), Path(data)
    if not (batch / table.TABLE_CSV).is_file() and not (batch / table.TABLE).is_file():
        raise NotFoundError(batch / table.TABLE_CSV, "batch table", "give the -o folder of a `hoicap batch scan`")
    if not (0 <= val < 1 and 0 <= test < 1 and val + test < 1):
        raise InputError(f"--val {val} and --test {test} must be fractions in [0, 1) that leave a training split")
    if data.exists() and any(data.iterdir()):
        if not (data / INDEX).is_file():
            raise InputError(f"{data} is not empty and is not a hoicap dataset; choose another output (-o)")
        if not overwrite:
            raise InputError(f"{data} already holds a dataset; pass --overwrite to rebuild it")
    rows = table.read_table(batch)
    items, skipped = [], []
    with atomic_directory(data) as tmp:
        for r in rows:
            clips = _clips(batch / r["id"]) if r["status"] == table.DONE else []
            if not clips:
                why = "no condition clip" if r["status"] == table.DONE else f"failed: {r['error']}"
                skipped.append({"id": r["id"], "why": why})
                continue
            split = split_of(r["id"], val, test)
            names = []
            for clip in clips:
                for s in CLIP_SUFFIXES:
                    _link(clip.with_suffix(s), tmp / split / r["id"] / clip.with_suffix(s).name)
                names.append(clip.stem)
            items.append({"id": r["id"], "input": r["input"], "split": split, "clips": names})
        counts = {s: {"items": sum(i["split"] == s for i in items),
                      "clips": sum(len(i["clips"]) for i in items if i["split"] == s)} for s in SPLITS}
        index = {"format": "hoicap.dataset", "version": 1, "batch": str(batch.resolve()), "fractions":
                 {"val": val, "test": test}, "splits": counts, "items": items, "skipped": skipped}
        atomic_write_json(tmp / INDEX, index)
    log.info("dataset %s: %s; %d items left out", data, ", ".join(f"{s} {c['items']} items / {c['clips']} clips"
                                                                 for s, c in counts.items()), len(skipped))
    return index
