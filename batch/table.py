"""The results of a batch: an append-only journal (the truth) and the tables made from it.

``OUT/.batch/journal.jsonl`` gets one line per finished attempt of an item, appended and flushed to disk as it
ends, so a driver killed at any moment loses at most the items still running. ``OUT/batch.parquet`` and
``OUT/batch.csv`` (one row per item: its latest attempt) are rewritten atomically from the journal as the run
goes and at its end; docs/batch.md lists the columns.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

from hoicap.io import atomic_write_bytes

JOURNAL = Path(".batch") / "journal.jsonl"
TABLE = "batch.parquet"
TABLE_CSV = "batch.csv"
STAGES = ("input", "masks", "reconstruct", "condition", "report")
#: the table's columns, in order (``seconds_<stage>``: that stage's wall time; ``flags``: the scan's warnings)
COLUMNS = ("id", "input", "fingerprint", "status", "error", "attempt", "started", "seconds",
           *(f"seconds_{s}" for s in STAGES), "frames", "posed", "frames_with_hands", "frames_with_objects",
           "points_per_frame", "clips", "flags", "output", "host")
#: column types (Parquet); the others are strings
_INT = {"attempt", "frames", "posed", "frames_with_hands", "frames_with_objects", "points_per_frame", "clips"}
_FLOAT = {"seconds", *(f"seconds_{s}" for s in STAGES)}
DONE, FAILED = "done", "failed"


def row(**values: Any) -> dict[str, Any]:
    """A table row with every column (missing ones None)."""
    unknown = set(values) - set(COLUMNS)
    if unknown:
        raise KeyError(f"unknown batch columns {sorted(unknown)}")
    return {c: values.get(c) for c in COLUMNS}


class Journal:
    """``OUT/.batch/journal.jsonl``: every finished attempt, one JSON line each, appended and fsynced."""

    def __init__(self, out: Path) -> None:
        self.path = Path(out) / JOURNAL
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def rows(self) -> list[dict[str, Any]]:
        """Every attempt in order; a torn last line (a driver killed mid-write) is ignored."""
        if not self.path.is_file():
            return []
        out = []
        for line in self.path.read_text().splitlines():
            try:
                out.append(row(**json.loads(line)))
            except (ValueError, KeyError, TypeError):
                continue
        return out

    def latest(self) -> dict[str, dict[str, Any]]:
        """The last attempt of each item id."""
        return {r["id"]: r for r in self.rows()}

    def append(self, r: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            if f.tell() and not self._ends_with_newline():
                f.write("\n")  # after a torn line
            f.write(json.dumps(r, default=str) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def _ends_with_newline(self) -> bool:
        with self.path.open("rb") as f:
            f.seek(-1, os.SEEK_END)
            return f.read(1) == b"\n"


def _cast(column: str, value: Any) -> Any:
    """A cell as its column's type (int, float or str); None (or CSV's empty cell) stays None."""
    if value is None or value == "":
        return None
    return int(value) if column in _INT else float(value) if column in _FLOAT else str(value)


def _typed(rows: list[dict[str, Any]]) -> dict[str, list[Any]]:
    return {c: [_cast(c, r.get(c)) for r in rows] for c in COLUMNS}


def write_tables(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """``batch.csv`` always, and ``batch.parquet`` when pyarrow is installed (atomically); returns the paths."""
    out = Path(out)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS))
    w.writeheader()
    for r in rows:
        w.writerow({c: "" if r.get(c) is None else r[c] for c in COLUMNS})
    atomic_write_bytes(out / TABLE_CSV, buf.getvalue().encode())
    written = [out / TABLE_CSV]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    cols = _typed(rows)
    types = {c: pa.int64() if c in _INT else pa.float64() if c in _FLOAT else pa.string() for c in COLUMNS}
    table = pa.table({c: pa.array(cols[c], type=types[c]) for c in COLUMNS})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(out / TABLE, sink.getvalue().to_pybytes())
    return [*written, out / TABLE]


def read_table(out: Path) -> list[dict[str, Any]]:
    """The rows of ``OUT/batch.parquet`` (else ``batch.csv``), typed as the journal's."""
    out = Path(out)
    if (out / TABLE).is_file():
        import pyarrow.parquet as pq

        return [row(**r) for r in pq.read_table(out / TABLE).to_pylist()]
    with (out / TABLE_CSV).open(newline="") as f:
        return [row(**{c: _cast(c, v) for c, v in r.items()}) for r in csv.DictReader(f)]
