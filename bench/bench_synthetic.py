"""Benchmark: render the issue's reference capture (49 frames, 4 cameras, 320x240, RGB-D) several times.

    python bench/bench_synthetic.py [--repeats 3] [--workers N] [--out DIR]

Prints each run's wall-clock seconds, the median (the issue's budget: 20 s on the 2-core
development machine), and the ground-truth self-consistency numbers of the last capture.
Not a test: timings depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path


def _cpu_s() -> float:
    """User + system CPU seconds of this process and its finished children."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None, help="render processes (default: automatic)")
    ap.add_argument("--out", type=Path, default=None, help="where to render (default: a temporary folder)")
    args = ap.parse_args()

    import hoicap
    from hoicap.capture.synthetic import SyntheticConfig, record
    from hoicap.capture.synthetic.checks import consistency_report

    cfg = SyntheticConfig(scene="pour", cameras=4, frames=49, fps=20, width=320, height=240, depth=True, seed=7)
    root = args.out or Path(tempfile.mkdtemp(prefix="hoicap-bench-"))
    times = []
    for i in range(args.repeats):
        c0, t0 = _cpu_s(), time.perf_counter()
        out = record(cfg, root / "capture", overwrite=True, workers=args.workers)
        times.append(time.perf_counter() - t0)
        print(f"run {i + 1}: {times[-1]:.2f} s wall, {_cpu_s() - c0:.2f} s CPU (this process and its workers)")
    print(f"median: {statistics.median(times):.2f} s over {len(times)} runs "
          f"(49 frames x 4 cameras, 320x240 RGB-D; {os.cpu_count()} CPUs; budget 20 s)")
    for key, value in consistency_report(hoicap.load(out)).items():
        print(f"{key}: {value:.4g}")


if __name__ == "__main__":
    main()
