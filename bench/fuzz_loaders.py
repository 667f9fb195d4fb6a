"""Fuzz every loader with mutated copies of valid files (a measurement, not a test; issue 24).

Builds the corpus of tests/spine/fuzz.py (a session with depth, confidence, IMU, poses, a video camera and
ground truth; a scan with points, masks, depth and a condition clip; a clip with its reference and video; a
mask folder; evaluate's --pred/--gt/--masks folders), then runs ``--cases`` seeded cases, each a copy of one
input with 1-3 mutations (truncation, bit flips, edited JSON fields and CSV cells, declared shapes in .npy
headers with and without matching zip sizes, image headers, a file swapped for a symlink out of the folder),
read by every reader of that input in a worker under a 2 GB address-space limit, killed after 10 s. Prints the
count, the outcomes (overall and per input kind), the failures and the time; exits 1 on any failure.

``--overhead``: instead, the cost of the checks on the common path: ``hoicap.io.read_rgb`` of a 640x480 PNG
(header checked, then decoded) against the bare OpenCV decode it wraps, interleaved in one process (medians of
300), and one ``hoicap.io.inside`` (symlinks resolved).

Usage: ``python bench/fuzz_loaders.py [--cases 10000] [--seed 0] [--workers 2] [--json out.json] [--overhead]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "spine"))
import fuzz  # noqa: E402


def overhead() -> None:
    import statistics

    import cv2
    import numpy as np

    from hoicap import io as hio

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "f.png"
        hio.write_rgb(path, np.random.default_rng(0).integers(0, 256, (480, 640, 3)).astype(np.uint8))
        bare, checked, inside = [], [], []
        for _ in range(300):
            t = time.perf_counter()
            np.ascontiguousarray(cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1])
            bare.append(time.perf_counter() - t)
            t = time.perf_counter()
            hio.read_rgb(path)
            checked.append(time.perf_counter() - t)
            t = time.perf_counter()
            hio.inside(d, "f.png", "rgb")
            inside.append(time.perf_counter() - t)
    b, c = statistics.median(bare), statistics.median(checked)
    print(json.dumps({"bare_decode_ms": round(b * 1e3, 3), "read_rgb_ms": round(c * 1e3, 3),
                      "ratio": round(c / b, 3), "inside_us": round(statistics.median(inside) * 1e6, 1)}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="worker processes (cases are split between them)")
    ap.add_argument("--json", type=Path, help="write the full report (every failure) here")
    ap.add_argument("--overhead", action="store_true", help="time the checks on the common path instead")
    args = ap.parse_args()
    if args.overhead:
        overhead()
        return 0
    with tempfile.TemporaryDirectory(prefix="hoicap-fuzz-corpus-") as d:
        t0 = time.perf_counter()
        corpus = fuzz.build_corpus(Path(d) / "corpus")
        build_s = time.perf_counter() - t0
        n = args.workers
        chunks = [(k * args.cases // n, (k + 1) * args.cases // n) for k in range(n)]
        t0 = time.perf_counter()
        with ThreadPoolExecutor(n) as pool:
            parts = list(pool.map(lambda c: fuzz.fuzz(corpus, c[1] - c[0], args.seed, c[0]), chunks))
        seconds = time.perf_counter() - t0
    outcomes: dict[str, int] = {}
    by_kind: dict[str, dict[str, int]] = {k: {} for k in fuzz.KINDS}
    for p in parts:
        for o, c in p["outcomes"].items():
            outcomes[o] = outcomes.get(o, 0) + c
        for k, counts in p["by_kind"].items():
            for o, c in counts.items():
                by_kind[k][o] = by_kind[k].get(o, 0) + c
    failures = [f for p in parts for f in p["failures"]]
    rep = {"cases": sum(p["cases"] for p in parts), "seed": args.seed, "workers": n, "outcomes": outcomes,
           "by_kind": by_kind, "failures": len(failures), "seconds": round(seconds, 1),
           "ms_per_case": round(1000 * seconds * n / max(1, sum(p["cases"] for p in parts)), 1),
           "corpus_build_s": round(build_s, 1)}
    print(json.dumps(rep, indent=2))
    for f in failures[:30]:
        print(f"case {f['case']} ({f['kind']}): {f['outcome']}: {f.get('mutations')}: {f['message']}")
    if args.json:
        args.json.write_text(json.dumps({**rep, "failures": failures}, indent=2))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
