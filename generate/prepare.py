"""The dataset recipes and ``python -m hoicap.generate.prepare OUT``: the condition clips the bundled weights were
trained on.

:func:`clip_from_synthetic` turns a synthetic session's GROUND-TRUTH surface points into a
:class:`~hoicap.formats.condition.ConditionClip` (with its reference PNG and RGB mp4 beside it), the way
``hoicap scan`` packages scanned points: every frame resampled to exactly 8,192 points (all real points, then
repeats drawn with replacement; farthest-point sampling when there are more), one normalisation per clip.
Point colours are the RGB pixel each point projects to (no visibility test: a hidden point takes the colour
of whatever covers it; the bundled model does not read colours). :func:`prepare_scans` makes clips with
``hoicap scan`` itself.

Training: presets lift, pour, slide, bimanual with seeds 0..N-1 (ground-truth points), plus ``--scan-seeds``
clips of the same presets (seeds 1000..) made by ``hoicap scan`` from RGB-D captures (``train/scan_*``), plus
``--motion-variants K`` more clips of each of the first ``--motion-seeds`` seeds: the same scene and frame 0,
for odd k the held object taken elsewhere, for even k no grasp and the hands wandering over the table
(``<preset>_<seed>_m<k>.npz``), so that a reference does not tell the motion. :func:`prepare_follow` makes
*follow* clips (a scene moving its hands as a clip of another preset does, from the scene's own frame 0: what
another clip's condition should do to a reference), which ``bench/bench_generate.py --follow-gt`` scores
motion swaps against (training on them was tried and dropped: research/generate/README.md).
Evaluation: seeds 9000.. of the same presets (never seen in training) and the whole ``handover`` preset
(left out of training entirely); ``eval_variants/`` holds their motion variants 1..K (``--eval-motion-variants``,
by default ``--motion-variants``) for ``bench/bench_generate.py --variants``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hoicap.conventions import CONDITION_POINTS
from hoicap.errors import InputError
from hoicap.formats.condition import ConditionClip
from hoicap.log import progress

TRAIN_PRESETS = ("lift", "pour", "slide", "bimanual")
HELD_OUT_PRESET = "handover"


def resample_points(xyz: np.ndarray, labels: np.ndarray, n: int, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray, int]:
    """Exactly ``n`` points from ``xyz`` [N, 3]: all real ones plus repeats (N < n) or farthest-point (N > n)."""
    N = len(xyz)
    if N == 0:
        return np.zeros((n, 3), np.float64), np.zeros(n, np.uint8), 0
    if N >= n:
        import fpsample

        idx = np.asarray(fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(xyz, np.float32), n, h=5),
                         dtype=np.int64)
    else:
        idx = np.concatenate([rng.permutation(N), rng.integers(0, N, n - N)])
    return xyz[idx], labels[idx], N


def clip_from_synthetic(session_dir: str | Path, out_npz: str | Path, *, seed: int = 0,
                        reference: np.ndarray | None = None) -> Path:
    """Write ``out_npz`` (+ ``.png`` reference and ``.mp4`` video) from a synthetic session's ground truth;
    ``reference`` (uint8 [H, W, 3]) replaces frame 0 of the video and the reference (the points keep theirs)."""
    from hoicap import io as hio
    from hoicap.formats.session import Session
    from hoicap.geometry import project_points
    from hoicap.video import write_video

    session = Session.read(session_dir)
    gt = session.gt
    cam = session.camera()
    if gt is None:
        raise InputError(f"{session_dir} has no gt/ folder; training clips need a synthetic session")
    rng = np.random.default_rng(seed)
    T = session.num_frames()
    K = gt.K(cam.name)
    cfw = gt.cam_from_world(cam.name)
    frames = np.stack([session.rgb(cam.name, i) for i in range(T)])
    H, W = frames.shape[1:3]
    pts, labs, cols, n_real = [], [], [], []
    for i in range(T):
        xyz, lab = gt.points(i)
        p, lb, n = resample_points(np.asarray(xyz, np.float64), np.asarray(lab, np.uint8), CONDITION_POINTS, rng)
        uv, _ = project_points(K, cfw[i], p)
        u = np.clip(np.rint(uv[:, 0]), 0, W - 1).astype(int)
        v = np.clip(np.rint(uv[:, 1]), 0, H - 1).astype(int)
        pts.append(p)
        labs.append(lb)
        cols.append(frames[i][v, u])
        n_real.append(n)
    out_npz = Path(out_npz)
    names = {int(k): v for k, v in gt.label_names.items()}
    clip = ConditionClip.from_world(
        np.stack(pts), labels=np.stack(labs), colors=np.stack(cols).astype(np.uint8),
        n_real=np.asarray(n_real, np.int32), K=K, cam_from_world=cfw, image_size=(W, H),
        fps=float(cam.fps or 20.0), timestamps_ns=session.timestamps_ns(cam.name), prompt=session.take.task,
        label_names=names, params={"points": "ground truth", "resample": "repeat / bucket fps", "seed": seed},
        provenance={"input": str(session_dir), "stage": "hoicap.generate.data.clip_from_synthetic"},
        reference_name=out_npz.with_suffix(".png").name, video_name=out_npz.with_suffix(".mp4").name)
    if reference is not None:
        if reference.shape != frames[0].shape:
            raise InputError(f"the reference is {reference.shape}, the session's frames {frames[0].shape}")
        frames[0] = reference
    hio.write_rgb(out_npz.with_suffix(".png"), frames[0])
    write_video(out_npz.with_suffix(".mp4"), frames, clip.fps)
    clip.write(out_npz)  # last: a clip that reads has its reference and video
    return out_npz


def prepare_synthetic(out_dir: str | Path, presets: tuple[str, ...], seeds: range | list[int], *,
                      frames: int = 49, size: str = "144x96", cache_dir: str | Path | None = None,
                      motions: tuple[int, ...] = (0,)) -> list[Path]:
    """Render (cached) synthetic sessions for every preset, seed and motion variant and write one clip each into
    ``out_dir``: ``<preset>_<seed>.npz`` (motion 0, the preset's script) and ``<preset>_<seed>_m<k>.npz``
    (variant k: the same scene and frame 0, the held object taken elsewhere; see
    :mod:`hoicap.capture.synthetic.presets`)."""
    from hoicap.capture.synthetic.cache import cached_capture

    out_dir = Path(out_dir)
    out: list[Path] = []
    jobs = [(p, s, m) for p in presets for s in seeds for m in motions]
    for preset, seed, motion in progress(jobs, "synthetic clips"):
        target = out_dir / (f"{preset}_{seed:05d}.npz" if motion == 0 else f"{preset}_{seed:05d}_m{motion}.npz")
        if not target.is_file():
            session = cached_capture(preset, cache_dir=cache_dir, frames=frames, size=size, seed=seed, motion=motion)
            clip_from_synthetic(session, target, seed=seed)
        out.append(target)
    return out


def follow_name(a: tuple[str, int], b: tuple[str, int]) -> str:
    """``<presetA>_<seedA>_f<presetB>_<seedB>``: clip A's scene with clip B's hand motion."""
    return f"{a[0]}_{a[1]:05d}_f{b[0]}_{b[1]:05d}"


def prepare_follow(out_dir: str | Path, pairs: list[tuple[tuple[str, int], tuple[str, int]]], *,
                   frames: int = 49, size: str = "144x96", cache_dir: str | Path | None = None) -> list[Path]:
    """One clip per pair ``(A, B)`` of (preset, seed): A's scene rendered with B's hand motion (the synthetic
    ``follow`` variant: A's hands where B's are in the image, B's grasps, A's objects still), its condition
    those ground-truth points, and its reference and frame 0 **A's own frame 0** (hands where A has them).

    So the clip is what "A's reference given another clip's condition" should produce: the hands leave the
    reference's place for the condition's at frame 1 (at once when B's hands start elsewhere). Written as
    :func:`follow_name`; done clips are skipped."""
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.formats.session import Session

    out_dir = Path(out_dir)
    out: list[Path] = []
    for a, b in progress(pairs, "follow clips"):
        target = out_dir / f"{follow_name(a, b)}.npz"
        if not target.is_file():
            own = Session.read(cached_capture(a[0], cache_dir=cache_dir, frames=frames, size=size, seed=a[1]))
            session = cached_capture(a[0], cache_dir=cache_dir, frames=frames, size=size, seed=a[1],
                                     follow=f"{b[0]}:{b[1]}")
            clip_from_synthetic(session, target, seed=a[1], reference=own.rgb(own.camera().name, 0))
        out.append(target)
    return out


def prepare_scans(out_dir: str | Path, presets: tuple[str, ...], seeds: range | list[int], *,
                  frames: int = 49, size: str = "288x192", clip_size: tuple[int, int] = (144, 96),
                  cache_dir: str | Path | None = None, work_dir: str | Path | None = None) -> list[Path]:
    """Clips made by ``hoicap scan`` itself: for every preset and seed a static RGB-D synthetic capture
    (``size``) is scanned (sensor depth, the classical mask tracker from first-frame GT box prompts, hands
    prompted) and its clip, reference and video are copied to ``out_dir/scan_<preset>_<seed>/``.

    These carry what real scans carry and ground-truth clips do not: depth noise and holes, mask errors
    (points of the table on a hand, a hand's points missing), the confidence filter. Done scans are skipped.
    """
    import shutil
    import tempfile

    import hoicap
    from hoicap.capture.synthetic.cache import cached_capture
    from hoicap.condition.gt_eval import gt_box_prompts
    from hoicap.pipeline.options import ScanOptions
    from hoicap.pipeline.scan import run_scan

    out_dir = Path(out_dir)
    work = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="hoicap-scans-"))
    out: list[Path] = []
    for preset, seed in progress([(p, s) for p in presets for s in seeds], "scanned clips"):
        target = out_dir / f"scan_{preset}_{seed:05d}"
        done = sorted(target.glob("clip_*.npz"))
        if not done:
            session = cached_capture(preset, cache_dir=cache_dir, frames=frames, size=size, seed=seed, depth=True)
            scan = work / f"{preset}_{seed:05d}"
            run_scan(session, scan, overwrite=True,
                     condition={"frames": frames, "stride": frames, "width": clip_size[0], "height": clip_size[1],
                                "maps": False},
                     options=ScanOptions(prompts=tuple(gt_box_prompts(hoicap.load(session))), hands="prompt",
                                         objects="prompt", report=False))
            tmp = target.with_name(target.name + ".part")
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            for f in (scan / "conditions").glob("clip_*"):
                shutil.copy2(f, tmp / f.name)
            tmp.rename(target)  # atomic: a folder that exists is complete
            shutil.rmtree(scan, ignore_errors=True)
            done = sorted(target.glob("clip_*.npz"))
        out.extend(done)
    if work_dir is None:
        shutil.rmtree(work, ignore_errors=True)
    return out


EVAL_SEED0 = 9000
SCAN_SEED0 = 1000


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("out", type=Path, help="folder; train/ and eval/ are made in it")
    ap.add_argument("--train-seeds", type=int, default=60, help="seeds per training preset")
    ap.add_argument("--eval-seeds", type=int, default=3, help="held-out seeds per preset (and of handover)")
    ap.add_argument("--scan-seeds", type=int, default=10, help="scanned training clips per training preset")
    ap.add_argument("--motion-variants", type=int, default=0,
                    help="motion variants (k = 1..K) per varied seed, in train/ and eval_variants/ (0: the data of "
                         "the shipped weights' first 6,610 control steps; their last phase: 2 with --motion-seeds 48)")
    ap.add_argument("--motion-seeds", type=int, default=30, help="training seeds (0..N-1) that get motion variants")
    ap.add_argument("--eval-motion-variants", type=int, default=None,
                    help="motion variants 1..K of every held-out clip in eval_variants/ (default: --motion-variants)")
    ap.add_argument("--size", default="144x96", help="render size WxH (3:2)")
    ap.add_argument("--cache", type=Path, default=None, help="synthetic capture cache folder")
    ap.add_argument("--only", choices=("train", "eval", "both"), default="both")
    a = ap.parse_args(argv)
    if a.only in ("eval", "both"):
        seeds = list(range(EVAL_SEED0, EVAL_SEED0 + a.eval_seeds))
        prepare_synthetic(a.out / "eval", TRAIN_PRESETS, seeds, size=a.size, cache_dir=a.cache)
        handover_seeds = list(range(EVAL_SEED0, EVAL_SEED0 + 2 * a.eval_seeds))
        prepare_synthetic(a.out / "eval", (HELD_OUT_PRESET,), handover_seeds, size=a.size, cache_dir=a.cache)
        k_eval = a.motion_variants if a.eval_motion_variants is None else a.eval_motion_variants
        if k_eval > 0:
            motions = tuple(range(1, k_eval + 1))
            prepare_synthetic(a.out / "eval_variants", TRAIN_PRESETS, seeds, size=a.size, cache_dir=a.cache,
                              motions=motions)
            prepare_synthetic(a.out / "eval_variants", (HELD_OUT_PRESET,), handover_seeds, size=a.size,
                              cache_dir=a.cache, motions=motions)
    if a.only in ("train", "both"):
        prepare_synthetic(a.out / "train", TRAIN_PRESETS, range(a.train_seeds), size=a.size, cache_dir=a.cache)
        if a.motion_variants > 0 and a.motion_seeds > 0:
            prepare_synthetic(a.out / "train", TRAIN_PRESETS, range(min(a.motion_seeds, a.train_seeds)), size=a.size,
                              cache_dir=a.cache, motions=tuple(range(1, a.motion_variants + 1)))
        prepare_scans(a.out / "train", TRAIN_PRESETS, range(SCAN_SEED0, SCAN_SEED0 + a.scan_seeds),
                      cache_dir=a.cache)


if __name__ == "__main__":
    main()
