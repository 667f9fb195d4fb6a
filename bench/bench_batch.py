"""hoicap batch on a local Ray: throughput of 1 vs 2 workers, Ray's overhead per item against a plain loop of
``hoicap scan`` calls, and a large batch of tiny items (the table complete, resumable after the driver is
killed, the driver's memory flat).

    python bench/bench_batch.py throughput --items 8
    python bench/bench_batch.py scale --items 1000 --kill-after 60

Items are the bundled fixture ``fixtures/pour_rgbd_1cam`` (12 RGB-D frames, 128x96) with its first-frame prompts;
each item gets its own task text, so each has its own fingerprint. Run on a quiet machine; quote the medians.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "pour_rgbd_1cam"
PROMPTS = "right_hand:0,35,20,61@0|mug:92,53,108,74@0"


def manifest(path: Path, n: int, frames: int, clip_frames: int) -> Path:
    rows = [f'{FIXTURE},item{i:05d},"{PROMPTS}",prompt,{frames},{clip_frames},{clip_frames},96x64,task {i},false\n'
            for i in range(n)]
    path.write_text("input,id,object,hands,max_frames,clip_frames,stride,size,prompt,report\n" + "".join(rows))
    return path


def hoicap(*args: str, log: Path | None = None) -> subprocess.Popen:
    """``hoicap ARGS`` in a subprocess; its output into ``log`` (``.out`` / ``.err``: a pipe nobody reads
    would fill and block the driver), else discarded."""
    out = open(log.with_suffix(".out"), "w") if log else subprocess.DEVNULL  # noqa: SIM115 - closed with the run
    err = open(log.with_suffix(".err"), "w") if log else subprocess.DEVNULL  # noqa: SIM115
    return subprocess.Popen([sys.executable, "-m", "hoicap.cli.main", *args], stdout=out, stderr=err, text=True)


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def run_batch(items: Path, out: Path, workers: int, kill_after: float | None = None) -> dict:
    """One ``hoicap batch scan`` run; its wall time, the driver's RSS samples (MB), killed or not."""
    t = time.perf_counter()
    log = out.parent / f"{out.name}-{time.monotonic_ns()}.log"
    proc = hoicap("batch", "scan", str(items), "-o", str(out), "--workers", str(workers), "--quiet", log=log)
    samples: list[float] = []
    killed = False
    while proc.poll() is None:
        if (m := rss_mb(proc.pid)):
            samples.append(m)
        if kill_after is not None and time.perf_counter() - t > kill_after:
            proc.send_signal(signal.SIGKILL)
            killed = True
            break
        time.sleep(0.5)
    proc.wait()
    return {"seconds": time.perf_counter() - t, "rss_mb": samples, "killed": killed, "rc": proc.returncode,
            "stdout": log.with_suffix(".out").read_text(), "stderr": log.with_suffix(".err").read_text()}


def throughput(n: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        items = manifest(tmp / "items.csv", n, 12, 8)
        res = {}
        for workers in (1, 2):
            r = run_batch(items, tmp / f"out{workers}", workers)
            assert r["rc"] == 0, r["stdout"]
            res[workers] = r["seconds"]
            print(f"{workers} worker(s): {n} items in {r['seconds']:.1f} s = {60 * n / r['seconds']:.2f} items/min",
                  flush=True)
        loop = []
        for i in range(n):
            t = time.perf_counter()
            p = hoicap("scan", str(FIXTURE), "-o", str(tmp / f"loop{i}"), "--hands", "prompt",
                       *[a for pr in PROMPTS.split("|") for a in ("--object", pr)], "--max-frames", "12",
                       "--clip-frames", "8", "--stride", "8", "--size", "96x64", "--prompt", f"task {i}",
                       "--no-report")
            p.wait()
            loop.append(time.perf_counter() - t)
        print(f"plain loop of hoicap scan: {sum(loop):.1f} s, median {statistics.median(loop):.2f} s per item")
        print(f"speed-up 2 vs 1 worker: {res[1] / res[2]:.2f}x; Ray's overhead per item (1 worker vs the loop): "
              f"{(res[1] - sum(loop)) / n:+.2f} s")


def scale(n: int, kill_after: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        items = manifest(tmp / "items.csv", n, 3, 3)
        out = tmp / "out"
        first = run_batch(items, out, 2, kill_after=kill_after)
        journal = out / ".batch" / "journal.jsonl"
        done_at_kill = len(journal.read_text().splitlines()) if journal.is_file() else 0
        if not first["killed"]:
            print(f"the first run ended by itself (rc {first['rc']}) before the kill: {first['stderr'][-500:]}")
        print(f"driver killed after {first['seconds']:.0f} s with {done_at_kill} of {n} items in the journal; its RSS "
              f"{min(first['rss_mb']):.0f}..{max(first['rss_mb']):.0f} MB", flush=True)
        second = run_batch(items, out, 2)
        rows = [json.loads(line) for line in journal.read_text().splitlines()]
        ids = [r["id"] for r in rows]
        rss = first["rss_mb"] if len(first["rss_mb"]) > len(second["rss_mb"]) else second["rss_mb"]
        q = max(1, len(rss) // 4)
        print(f"resumed: {second['seconds']:.0f} s, rc {second['rc']}; journal {len(rows)} attempts of {len(set(ids))} "
              f"items ({sum(r['status'] == 'done' for r in rows)} done); items written twice: "
              f"{len(ids) - len(set(ids))}")
        print(f"driver RSS (MB, the longer run, {len(rss)} samples at 2 Hz): first quarter median "
              f"{statistics.median(rss[:q]):.0f}, last quarter median "
              f"{statistics.median(rss[-q:]):.0f}, max {max(rss):.0f}")
        print(f"throughput while resumed: {60 * (n - done_at_kill) / second['seconds']:.1f} items/min")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("throughput", "scale"))
    ap.add_argument("--items", type=int, default=None)
    ap.add_argument("--kill-after", type=float, default=60.0)
    a = ap.parse_args()
    if a.what == "throughput":
        throughput(a.items or 8)
    else:
        scale(a.items or 1000, a.kill_after)


if __name__ == "__main__":
    main()
