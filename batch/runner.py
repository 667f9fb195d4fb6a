"""``hoicap batch scan``: every item through ``hoicap scan``'s own code, one Ray task each.

The driver finds the items, skips those a finished row of an earlier run still covers (same fingerprint),
and keeps at most as many tasks in flight as the cluster has slots for (``cpus_per_item`` CPUs each), so a
per-item timeout counts from the item's start and the driver's memory does not grow with the batch. A worker
that dies mid-item (killed, out of memory) is retried by Ray (``max_retries``); the scan it left resumes
(``hoicap scan`` is resumable and takes over the dead process's lock), so each item is written once. Any error
of an item ends that item only, with its one line in the table. See docs/batch.md.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from hoicap.batch import table
from hoicap.batch.items import PROMPT_SEP, Item, find_items, fingerprint
from hoicap.errors import HoicapError, InputError, MissingDependencyError
from hoicap.log import get_logger

log = get_logger("batch")
LOGS = Path(".batch") / "logs"
#: seconds between rewrites of the tables while the batch runs
TABLE_EVERY_S = 5.0
INSTALL = "pip install 'hoicap[batch]'"  # Ray and pyarrow


@dataclass(frozen=True)
class BatchConfig:
    """How a batch runs (the per-item scan options are separate: ``defaults`` of :func:`run_batch`)."""

    #: Ray address: None = a local Ray started for the run, sized to the machine; "auto" = the cluster this
    #: machine belongs to (``ray start``); "ray://host:10001" = a remote cluster through Ray Client
    address: str | None = None
    #: resources each item's task declares
    cpus_per_item: float = 1.0
    gpus_per_item: float = 0.0
    #: local Ray only: worker slots (default: CPUs // cpus_per_item)
    workers: int | None = None
    #: Ray retries of an item whose worker died (killed, out of memory); an item's own error is not retried
    max_retries: int = 2
    #: seconds an item may run before it is cancelled (its worker killed) and marked failed; 0 = no limit
    timeout_s: float = 7200.0
    #: rerun the items whose last attempt failed (without it they keep their failed row)
    retry_failed: bool = False

    def __post_init__(self) -> None:
        if self.cpus_per_item <= 0 or self.gpus_per_item < 0:
            raise InputError("--cpus-per-item must be > 0 and --gpus-per-item >= 0")
        if self.workers is not None and self.workers < 1:
            raise InputError(f"--workers must be >= 1, got {self.workers}")
        if self.max_retries < 0 or self.timeout_s < 0:
            raise InputError("--max-retries and --timeout must be >= 0")


@dataclass
class BatchResult:
    """What a batch run did: the items' latest rows and this run's counts."""

    out: Path
    rows: list[dict[str, Any]]
    ran: int = 0
    skipped: int = 0
    seconds: float = 0.0
    tables: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] != table.DONE]

    def lines(self) -> list[str]:
        done = len(self.rows) - len(self.failed)
        rate = f", {60 * self.ran / self.seconds:.1f} items/min" if self.ran and self.seconds else ""
        out = [f"batch: {self.out}", f"  {len(self.rows)} items: {done} done, {len(self.failed)} failed; this run "
               f"scanned {self.ran} in {self.seconds:.0f} s{rate}, kept {self.skipped} rows of earlier runs",
               "  table: " + ", ".join(str(p) for p in self.tables)]
        out += [f"  failed {r['id']}: {r['error']}" for r in self.failed]
        return out


# -- one item (runs in a Ray worker) ---------------------------------------------------------------
def scan_arguments(options: dict[str, Any]) -> dict[str, Any]:
    """An item's options -> keyword arguments of :func:`hoicap.pipeline.scan.run_scan` (raises InputError)."""
    from hoicap.capture.sources.files import parse_intrinsics
    from hoicap.condition.config import ConditionConfig
    from hoicap.config import parse_size
    from hoicap.pipeline.cli import RECONSTRUCT
    from hoicap.pipeline.options import ScanOptions

    o = dict(options)
    cond: dict[str, Any] = {}
    if "size" in o:
        cond["width"], cond["height"] = parse_size(o["size"], "size")
    for key, name in (("clip_frames", "frames"), ("clip_fps", "fps"), ("prompt", "prompt")):
        if key in o:
            cond[name] = o[key]
    if "clip_frames" in o or "stride" in o:
        cond["stride"] = o.get("stride", o.get("clip_frames"))
    prompts = tuple(p.strip() for p in str(o.get("object", "")).split(PROMPT_SEP) if p.strip())
    opts = {k: o[k] for k in ("masks", "objects", "hands", "mirrored", "report") if k in o}
    return {"reconstruct": {RECONSTRUCT.keys[k]: o[k] for k in ("depth", "poses", "fps", "max_frames") if k in o},
            "condition": ConditionConfig.from_dict(cond), "options": ScanOptions(prompts=prompts, **opts),
            "intrinsics": parse_intrinsics(o.get("intrinsics")), "input_fps": o.get("input_fps")}


def _item_logging(path: Path) -> logging.Handler:
    """The worker's hoicap log (and progress lines) into the item's log file, nowhere else."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    for name in ("", "progress"):
        lg = get_logger(name)
        for h in list(lg.handlers):
            lg.removeHandler(h)
        lg.addHandler(handler)
        lg.setLevel(logging.INFO)
        lg.propagate = False
    return handler


def scan_one(item: dict[str, Any], out: str, attempt: int) -> dict[str, Any]:
    """Scan one item into ``out/<id>`` and return its table row; its errors become the row's ``error``."""
    from hoicap.pipeline.scan import scan_item

    root = Path(out)
    handler = _item_logging(root / LOGS / f"{item['id']}.log")
    t0 = time.perf_counter()
    base = {"id": item["id"], "input": item["input"], "fingerprint": item["fingerprint"], "attempt": attempt,
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "output": str(root / item["id"]), "host": socket.gethostname()}
    try:
        res = scan_item(item["input"], root / item["id"], **scan_arguments(item["options"]),
                        overwrite=item["fresh"])
    finally:
        for name in ("", "progress"):
            get_logger(name).removeHandler(handler)
        handler.close()
    times = {f"seconds_{k}": v for k, v in res.seconds.items() if k in table.STAGES}
    s = res.summary
    if s is None:
        return table.row(**base, status=table.FAILED, error=res.error, seconds=round(time.perf_counter() - t0, 2),
                         **times)
    return table.row(**base, status=table.DONE, seconds=round(time.perf_counter() - t0, 2), **times,
                     frames=s.frames, posed=s.posed, frames_with_hands=s.frames_with_hands,
                     frames_with_objects=s.frames_with_objects, points_per_frame=s.points_per_frame,
                     clips=len(s.clips), flags=" | ".join(s.warnings))


# -- the driver --------------------------------------------------------------------------------------
def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise MissingDependencyError("Ray (hoicap batch runs on it)", INSTALL) from None
    return ray


def _check_reachable(address: str) -> None:
    """A ``host:port`` or ``ray://host:port`` address that nothing answers is one line at once (Ray itself would
    retry for minutes)."""
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--address {address!r}: give auto, HOST:PORT (the head's GCS port, 6379 by default) or "
                         "ray://HOST:10001 (Ray Client)")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as e:
        raise InputError(f"no Ray cluster answers at {address} ({e.strerror or e}); start one there with "
                         "`ray start --head`, or leave --address out for a local Ray") from None


def _start_ray(ray: Any, cfg: BatchConfig) -> None:
    if ray.is_initialized():
        return
    if cfg.address not in (None, "auto", "local"):
        _check_reachable(cfg.address)
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    if cfg.address is None:
        cpus = (cfg.workers * cfg.cpus_per_item) if cfg.workers else (os.cpu_count() or 1)
        kwargs.update(num_cpus=cpus, object_store_memory=256 << 20)
    try:
        ray.init(address=cfg.address, **kwargs)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise InputError(f"could not join the Ray cluster at {cfg.address!r}: {str(e).splitlines()[0]}; start one "
                         "with `ray start --head` or leave --address out for a local Ray") from None


def _slots(ray: Any, cfg: BatchConfig) -> int:
    res = ray.cluster_resources()
    n = int(res.get("CPU", 1) // cfg.cpus_per_item)
    if cfg.gpus_per_item:
        n = min(n, int(res.get("GPU", 0) // cfg.gpus_per_item))
        if n < 1:
            raise InputError(f"--gpus-per-item {cfg.gpus_per_item}: the Ray cluster has no GPU (resources: "
                             f"{res.get('GPU', 0)})")
    return max(1, n)


def _plan(items: list[Item], defaults: dict[str, Any], out: Path, latest: dict[str, dict[str, Any]],
          cfg: BatchConfig) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(items to run as task payloads, rows kept from earlier runs)."""
    todo, kept = [], []
    for it in items:
        fp = fingerprint(it, defaults)
        prev = latest.get(it.id)
        same = prev is not None and prev["fingerprint"] == fp
        if same and prev["status"] == table.DONE and (out / it.id / "manifest.json").is_file():
            kept.append(prev)
        elif same and prev["status"] != table.DONE and not cfg.retry_failed:
            kept.append(prev)
        else:
            # another input or options than the finished scan there: start that folder afresh
            fresh = prev is not None and not same and (out / it.id).exists()
            todo.append({"id": it.id, "input": it.input, "options": {**defaults, **it.options}, "fingerprint": fp,
                         "fresh": fresh, "origin": it.origin,
                         "attempt": 1 + ((prev["attempt"] or 0) if prev is not None and same else 0)})
    return todo, kept


def _check_options(todo: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Items whose options are wrong fail here, before any task (one line each); returns (valid, failed rows)."""
    ok, bad = [], []
    for p in todo:
        try:
            scan_arguments(p["options"])
        except HoicapError as e:
            bad.append(table.row(id=p["id"], input=p["input"], fingerprint=p["fingerprint"], status=table.FAILED,
                                 error=f"{p['origin']}: {e}", attempt=p["attempt"]))
        else:
            ok.append(p)
    return ok, bad


def _task_failure(e: Exception, timed_out: bool, cfg: BatchConfig) -> str:
    if timed_out:
        return f"timed out after {cfg.timeout_s:g} s (--timeout)"
    name = type(e).__name__
    if "WorkerCrashed" in name or "ActorDied" in name or "NodeDied" in name:
        return f"its worker died {cfg.max_retries + 1} times (killed or out of memory); see the item's log"
    if "OutOfMemory" in name:
        return "its worker ran out of memory (Ray killed it); give it more with --cpus-per-item"
    return f"{name}: {(str(e).strip().splitlines() or [''])[0]}"


class _Progress:
    """One bar over the items (done / failed / running, items per minute, time left); lines without a terminal."""

    def __init__(self, total: int, quiet: bool) -> None:
        from rich.console import Console

        from hoicap.log import _bar

        self.total, self.done, self.failed, self.t0 = total, 0, 0, time.perf_counter()
        self.bar = None
        if not quiet and Console(stderr=True).is_terminal and total:
            self.bar = _bar("batch", total, None)
            self.task = self.bar.add_task("batch", total=total)
            self.bar.start()

    def update(self, r: dict[str, Any] | None, running: int) -> None:
        if r is not None:
            self.done += r["status"] == table.DONE
            self.failed += r["status"] != table.DONE
            if r["status"] == table.DONE:
                log.info("%s: done in %.0f s (%s clips)", r["id"], r["seconds"] or 0, r["clips"])
            else:
                log.warning("%s: failed: %s", r["id"], r["error"])
        n = self.done + self.failed
        minutes = (time.perf_counter() - self.t0) / 60
        text = f"batch: {self.done} done, {self.failed} failed, {running} running" + (
            f", {n / minutes:.1f} items/min" if n and minutes > 0 else "")
        if self.bar is not None:
            self.bar.update(self.task, completed=n, description=text)
        elif r is not None:
            from hoicap.log import _line

            _line(text, n, self.total, (time.perf_counter() - self.t0) / max(n, 1))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _run_tasks(ray: Any, todo: list[dict[str, Any]], out: Path, cfg: BatchConfig, journal: table.Journal,
               on_row: Any, quiet: bool) -> None:
    remote = ray.remote(num_cpus=cfg.cpus_per_item, num_gpus=cfg.gpus_per_item, max_retries=cfg.max_retries,
                        retry_exceptions=False)(scan_one)
    slots = _slots(ray, cfg)
    bar = _Progress(len(todo), quiet)
    queue = list(reversed(todo))
    inflight: dict[Any, tuple[dict[str, Any], float]] = {}
    cancelled: set[Any] = set()
    try:
        while queue or inflight:
            while queue and len(inflight) < slots:
                p = queue.pop()
                ref = remote.remote({k: p[k] for k in ("id", "input", "options", "fingerprint", "fresh")}, str(out),
                                    p["attempt"])
                inflight[ref] = (p, time.monotonic())
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
            for ref in ready:
                p, _t = inflight.pop(ref)
                try:
                    r = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - Ray's task errors: the item fails, the batch goes on
                    r = table.row(id=p["id"], input=p["input"], fingerprint=p["fingerprint"], status=table.FAILED,
                                  error=_task_failure(e, ref in cancelled, cfg), attempt=p["attempt"])
                journal.append(r)
                on_row(r)
                bar.update(r, len(inflight))
            if cfg.timeout_s:
                now = time.monotonic()
                for ref, (_p, t) in inflight.items():
                    if ref not in cancelled and now - t > cfg.timeout_s:
                        ray.cancel(ref, force=True)
                        cancelled.add(ref)
    finally:
        bar.close()


def run_batch(inputs: str | Path, out: str | Path, defaults: dict[str, Any] | None = None,
              cfg: BatchConfig | None = None, quiet: bool = False) -> BatchResult:
    """Scan every item of ``inputs`` into ``out/<id>/`` on Ray; results in ``out/batch.parquet`` / ``.csv``.

    ``defaults``: scan options for every item (the manifest's columns override them per item,
    :data:`hoicap.batch.items.OPTION_TYPES`).
    """
    from hoicap.io import atomic_write_json
    from hoicap.outdir import KINDS, OutputLock, check_output

    cfg = cfg or BatchConfig()
    defaults = {k: v for k, v in (defaults or {}).items() if v is not None}
    items = find_items(inputs)
    out = check_output(Path(out), "batch", [i.input for i in items], allowed=(".batch",))
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        marker, fmt = KINDS["batch"]
        if not (out / marker).is_file():
            atomic_write_json(out / marker, {"format": fmt, "inputs": str(Path(inputs).resolve())})
        journal = table.Journal(out)
        latest = journal.latest()
        todo, kept = _plan(items, defaults, out, latest, cfg)
        todo, bad = _check_options(todo)
        rows = {r["id"]: r for r in kept + bad}
        for r in bad:
            journal.append(r)
        order = [i.id for i in items]
        state = {"written": 0.0}

        def on_row(r: dict[str, Any]) -> None:
            rows[r["id"]] = r
            if time.monotonic() - state["written"] > TABLE_EVERY_S:
                table.write_tables(out, [rows[i] for i in order if i in rows])
                state["written"] = time.monotonic()

        log.info("batch: %d items, %d to scan, %d done before%s", len(items), len(todo), len(kept) - sum(
            r["status"] != table.DONE for r in kept), f", {len(bad)} with bad options" if bad else "")
        if todo:
            ray = _ray()
            _start_ray(ray, cfg)
            _run_tasks(ray, todo, out, cfg, journal, on_row, quiet)
        final = [rows[i] for i in order if i in rows]
        tables = table.write_tables(out, final)
    return BatchResult(out, final, ran=len(todo), skipped=len(kept), seconds=time.perf_counter() - t0,
                       tables=tables)
