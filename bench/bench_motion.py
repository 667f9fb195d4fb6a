"""Static / moving / partly moving camera from the frames (``camera_motion``): decision, evidence and seconds on the
shared real clips and on synthetic cameras with known motion, against the motion check SfM made before (the
keyframe selector's accumulated KLT motion, ``select_keyframes``: "the camera does not move" when under 5 px),
in the same run.

    python bench/bench_motion.py [--repeats 3] [--sfm-baseline] [--out results.json]

Rows: the clip, its truth, hoicap's decision with its evidence, the median seconds of ``camera_motion`` over
``--repeats`` runs on frames already decoded (the decision itself) and once including decoding the video, and the
old check's accumulated motion and verdict with its seconds. ``--sfm-baseline`` also times the old path to its
end on the static real clips: ``sfm_poses`` until it refuses (minutes). Wall-clock seconds on a shared machine:
compare rows of one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
if not REAL.is_dir():  # the repository may sit in a worktree beside shared/
    REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"


class RealFrames:
    """A video's frames for the benchmark: the frames ``camera_motion`` samples decoded once and kept (the
    decision timed alone), the rest decoded on demand (forward)."""

    def __init__(self, path: Path) -> None:
        from hoicap.reconstruct.poses.motion import MotionConfig
        from hoicap.video import VideoReader

        self.reader = VideoReader(path)
        self.n = len(self.reader.timestamps_ns())
        try:
            self.reader.frame(self.n - 1)
        except Exception:  # noqa: BLE001 - a container that declares one frame more than it decodes (teddy)
            self.n -= 1
        idx = sorted(set(np.linspace(0, self.n - 1, min(self.n, MotionConfig().samples)).round().astype(int)))
        self.kept = {int(k): self.reader.frame(int(k)) for k in idx}

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k: int) -> np.ndarray:
        return self.kept[k] if k in self.kept else self.reader.frame(k)


def synthetic_frames(kind: str, frames: int = 40, size: tuple[int, int] = (640, 360), seed: int = 101
                     ) -> tuple[list[np.ndarray], str]:
    """Rendered frames of a static, handheld or partly moving (handheld, held still from 40 %) camera; seed 101 is
    used by no test."""
    from hoicap.capture.synthetic.config import SyntheticConfig
    from hoicap.capture.synthetic.recorder import RenderContext

    cfg = SyntheticConfig(scene="pour", camera_path="static" if kind == "static" else "handheld", frames=frames,
                          width=size[0], height=size[1], seed=seed, shadows=False)
    ctx = RenderContext(cfg)
    truth = kind
    if kind == "partly moving":
        stop = int(0.4 * frames)
        c = ctx.cfw[0].copy()
        c[stop:] = c[stop]
        ctx.cfw[0] = c
        truth = f"partly moving (static {stop}-{frames - 1})"
    return [ctx.render_frame(f)["views"]["cam0"]["rgb"] for f in range(frames)], truth


def old_check(frames: Any, video: Path | None) -> dict[str, Any]:
    """What SfM decided before: the keyframe selector's accumulated motion over every frame, refused under 5 px
    (a video's frames decoded as it reads them)."""
    from hoicap.reconstruct.frames import select_keyframes
    from hoicap.video import VideoReader

    if video is not None:
        frames = _Decoded(VideoReader(video), len(frames))

    t = time.perf_counter()
    _, info = select_keyframes(lambda k: frames[k], len(frames), 80)
    n = len(frames)
    refused = info["motion_px"] < 0.5 * max(n - 1, 1) and info["motion_px"] < 5.0
    return {"motion_px": info["motion_px"], "verdict": "static (refused)" if refused else "moving (SfM runs)",
            "seconds": round(time.perf_counter() - t, 3)}


class _Decoded:
    def __init__(self, reader: Any, n: int) -> None:
        self.reader, self.n = reader, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k: int) -> np.ndarray:
        return self.reader.frame(k)


def sfm_baseline(path: Path) -> dict[str, Any]:
    """The old path on a video to its end: SfM (shared intrinsics) until it refuses or poses the frames."""
    from hoicap.capture.record import record
    from hoicap.capture.sources.files import FileSource
    from hoicap.formats.session import Session
    from hoicap.reconstruct.config import FramesConfig, SfmConfig
    from hoicap.reconstruct.poses import PoseRefusal
    from hoicap.reconstruct.poses.sfm import sfm_poses

    with tempfile.TemporaryDirectory() as tmp:
        record(FileSource(path), Path(tmp) / "s", handle_signals=False)
        s = Session.read(Path(tmp) / "s")
        n = s.num_frames("cam0") - 1  # teddy's container declares one frame more than it decodes
        t = time.perf_counter()
        try:
            res = sfm_poses(s, "cam0", list(range(n)), Path(tmp) / "sfm", SfmConfig(intrinsics="shared"),
                            FramesConfig())
            out = f"posed {int(np.isfinite(res.cam_from_world[:, 0, 0]).sum())} of {n}"
        except PoseRefusal as e:
            out = "refused: " + str(e).split(";")[0]
        return {"seconds": round(time.perf_counter() - t, 1), "result": out}


def bench(name: str, truth: str, frames: Any, repeats: int, video: Path | None) -> dict[str, Any]:
    from hoicap.reconstruct.poses.motion import camera_motion

    times, m = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        m = camera_motion(lambda k: frames[k], len(frames))
        times.append(time.perf_counter() - t)
    assert m is not None
    row: dict[str, Any] = {"clip": name, "truth": truth, "size": list(frames[0].shape[1::-1]), "frames": len(frames),
                           "decision": m.decision, "segments": m.segments,
                           "evidence": {k: v for k, v in m.evidence.items() if k != "per_pair"},
                           "seconds_median": round(statistics.median(times), 3),
                           "seconds_per_sample": round(statistics.median(times) / m.evidence["sampled"], 4)}
    if video is not None:  # decoding included: the sampled frames read from the file, forward
        from hoicap.video import VideoReader

        r = VideoReader(video)
        t = time.perf_counter()
        camera_motion(r.frame, len(frames))
        row["seconds_with_decoding"] = round(time.perf_counter() - t, 3)
    row["old_check"] = old_check(frames, video)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sfm-baseline", action="store_true")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    rows = []
    for kind in ("static", "moving", "partly moving"):
        frames, truth = synthetic_frames(kind)
        rows.append(bench(f"synthetic {kind}", truth, frames, args.repeats, None))
    clips = {"02_cups": ("hoi-video/02_cups.mp4", "static"), "03_blocks": ("hoi-video/03_blocks.mp4", "static"),
             "teddy": ("handheld/teddy.mp4", "moving")}
    for name, (rel, truth) in clips.items():
        path = REAL / rel
        if not path.is_file():
            print(f"{path} is absent: skipped")
            continue
        row = bench(name, truth, RealFrames(path), args.repeats, path)
        if args.sfm_baseline and truth == "static":
            row["old_sfm"] = sfm_baseline(path)
        rows.append(row)
    print(f"{'clip':<26}{'truth':<34}{'decision':<15}{'still':>7}{'motion px':>10}{'s/sample':>9}"
          f"{'s (+decode)':>12}  old check")
    for r in rows:
        e = r["evidence"]
        dec = f"{r['seconds_median']:.2f}" + (f" ({r['seconds_with_decoding']:.2f})" if "seconds_with_decoding" in r
                                              else "")
        print(f"{r['clip']:<26}{r['truth']:<34}{r['decision']:<15}{e['still_fraction_median']:>7.2f}"
              f"{e['motion_px_median']:>10.3f}{r['seconds_per_sample']:>9.4f}{dec:>12}  "
              f"{r['old_check']['verdict']} ({r['old_check']['motion_px']} px, {r['old_check']['seconds']} s)"
              + (f"; old SfM: {r['old_sfm']['result']} after {r['old_sfm']['seconds']} s" if "old_sfm" in r else ""))
    doc = {"rows": rows, "machine": platform.processor() or platform.machine(), "repeats": args.repeats}
    print(json.dumps(doc, default=str))
    if args.out:
        args.out.write_text(json.dumps(doc, indent=1, default=str))


if __name__ == "__main__":
    main()
