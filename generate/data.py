"""Training data for the generator: condition clips from synthetic sessions, and the in-memory clip tensors.

:func:`clip_from_synthetic` turns a synthetic session's GROUND-TRUTH surface points into a
:class:`~hoicap.formats.condition.ConditionClip` (with its reference PNG and RGB mp4 beside it), the way
``hoicap scan`` packages scanned points: every frame resampled to exactly 8,192 points (all real points, then
repeats drawn with replacement; farthest-point sampling when there are more), one normalisation per clip.
Point colours are the RGB pixel each point projects to (no visibility test: a hidden point takes the colour
of whatever covers it; the bundled model does not read colours).

:func:`load_clip_tensors` reads a clip for training and evaluation at the model's resolution: the video
resized with area averaging, a fixed random subset of the points, their projections into the image and the
hand/object mask made by splatting the projected condition points (the loss weight ``1 + mask``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.conventions import CONDITION_POINTS
from hoicap.errors import InputError, NotFoundError
from hoicap.formats.condition import ConditionClip
from hoicap.log import get_logger, progress

log = get_logger("generate")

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


def swap_name(a: tuple[str, int], b: tuple[str, int]) -> str:
    """``<presetA>_<seedA>_s<presetB>_<seedB>``: clip B's condition with the video of A's follow clip of B."""
    return f"{a[0]}_{a[1]:05d}_s{b[0]}_{b[1]:05d}"


def prepare_swaps(out_dir: str | Path, pairs: list[tuple[tuple[str, int], tuple[str, int]]]) -> list[Path]:
    """One training pair per ``(A, B)`` as the motion swap poses it, with its answer: **B's condition** (B's
    points, K and poses as B's clip has them, B's objects included), and as reference and video those of A's
    follow clip of B (A's frame 0, then A's hands on B's path, A's objects still; :func:`prepare_follow` first).
    B's clip (``<presetB>_<seedB>.npz``) and the follow clip must be in ``out_dir``; written as
    :func:`swap_name` (+ a copy of the follow clip's ``.png`` and ``.mp4``); done pairs are skipped."""
    import dataclasses
    import shutil

    out_dir = Path(out_dir)
    out: list[Path] = []
    for a, b in pairs:
        target = out_dir / f"{swap_name(a, b)}.npz"
        if not target.is_file():
            follow = out_dir / f"{follow_name(a, b)}.npz"
            cond = out_dir / f"{b[0]}_{b[1]:05d}.npz"
            for f in (follow, cond, follow.with_suffix(".png"), follow.with_suffix(".mp4")):
                if not f.is_file():
                    raise NotFoundError(f, "clip of the swap pair", "make the follow clips and B's clip first "
                                        "(python -m hoicap.generate.prepare ... --follow-seeds N)")
            clip = ConditionClip.read(cond)
            if clip.image_size != ConditionClip.read(follow).image_size:
                raise InputError(f"{cond} and {follow} have different image sizes")
            for suf in (".png", ".mp4"):
                tmp = target.with_suffix(suf + ".tmp")
                shutil.copyfile(follow.with_suffix(suf), tmp)
                tmp.replace(target.with_suffix(suf))
            provenance = {**clip.provenance, "swap": {"condition": cond.name, "video": follow.name}}
            dataclasses.replace(clip, reference_name=target.with_suffix(".png").name,
                                video_name=target.with_suffix(".mp4").name, provenance=provenance,
                                path=None).write(target)  # last: a pair that reads has its video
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
    from hoicap.condition.scan import ScanOptions, run_scan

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


#: the per-frame fields of :class:`ClipTensors` (and of a training batch), first axis = frame
PER_FRAME = ("video", "points", "labels", "uv", "mask")


@dataclass
class ClipTensors:
    """One clip at model resolution.

    video uint8 [T, h, w, 3]; points float32 [T, P, 3] (normalised); labels int64 [T, P];
    uv float32 [T, P, 2] projected pixel coordinates as fractions of the image (outside [0, 1) = off-image);
    mask float32 [T, h, w] in {0, 1} (projected hand/object points, dilated one pixel).
    ``latents``: a backend's precomputed encoding of the video (CogVideoX's latent cache: the video's and the
    reference's latents, torch [F', C, h', w'] each), or None; with it ``video`` may be a placeholder.
    """

    name: str
    video: np.ndarray
    points: np.ndarray
    labels: np.ndarray
    uv: np.ndarray
    mask: np.ndarray
    image_size: tuple[int, int]
    fps: float
    prompt: str
    latents: tuple[Any, Any] | None = None


def project_clip(clip: ConditionClip) -> np.ndarray:
    """Projected pixel coordinates of every condition point as fractions of the image, float32 [T, P, 2]."""
    from hoicap.geometry import project_points

    W, H = clip.image_size
    world = clip.world_points()
    out = np.empty(clip.points.shape[:2] + (2,), np.float32)
    for t in range(clip.num_frames):
        uv, z = project_points(clip.K, clip.cam_from_world[t], world[t])
        uv = (uv + 0.5) / np.array([W, H])  # pixel centres at integers: the image spans [-0.5, W - 0.5)
        uv[~(z > 1e-6)] = -1.0
        out[t] = uv
    return out


def splat_mask(uv: np.ndarray, labels: np.ndarray, size: tuple[int, int], dilate: int = 1) -> np.ndarray:
    """Hand/object mask float32 [T, h, w] from projected points (uv fractions, labels > 0), dilated."""
    import cv2

    w, h = size
    T = uv.shape[0]
    mask = np.zeros((T, h, w), np.uint8)
    for t in range(T):
        keep = (labels[t] > 0) & (uv[t, :, 0] >= 0) & (uv[t, :, 0] < 1) & (uv[t, :, 1] >= 0) & (uv[t, :, 1] < 1)
        x = (uv[t, keep, 0] * w).astype(int)
        y = (uv[t, keep, 1] * h).astype(int)
        mask[t, y, x] = 1
        if dilate:
            mask[t] = cv2.dilate(mask[t], np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8))
    return mask.astype(np.float32)


def resize_video(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize RGB uint8 frames [T, H, W, 3] to ``size = (w, h)`` with area averaging (bilinear when growing)."""
    import cv2

    w, h = size
    if frames.shape[1:3] == (h, w):
        return frames
    interp = cv2.INTER_AREA if w <= frames.shape[2] else cv2.INTER_LINEAR
    return np.stack([cv2.resize(f, (w, h), interpolation=interp) for f in frames])


def load_clip_tensors(path: str | Path, size: tuple[int, int], frames: int, points: int = 2048,
                      seed: int = 0, with_video: bool = True) -> ClipTensors:
    """Read a clip (and its video) at model resolution ``size = (w, h)``; keep ``points`` points per frame."""
    from hoicap.video import read_video

    clip = ConditionClip.read(path)
    if clip.num_frames < frames:
        raise InputError(f"{path}: has {clip.num_frames} frames, the generator needs {frames}; "
                         "make clips of 49 frames (hoicap scan --clip-frames 49)")
    uv_all = project_clip(clip)[:frames]
    labels_all = clip.labels[:frames]
    mask = splat_mask(uv_all, labels_all, size)
    rng = np.random.default_rng(seed)
    P = clip.points.shape[1]
    idx = np.sort(rng.choice(P, size=min(points, P), replace=False))
    video = np.zeros((frames, size[1], size[0], 3), np.uint8)
    if with_video:
        if clip.video is None or not clip.video.is_file():
            raise NotFoundError(clip.video or Path(path).with_suffix(".mp4"), "clip video",
                                "training needs the RGB mp4 beside the clip")
        v = read_video(clip.video)
        if len(v) < frames:
            raise InputError(f"{clip.video}: has {len(v)} frames, the clip needs {frames}")
        video = resize_video(v[:frames], size)
    return ClipTensors(name=Path(path).stem, video=video, points=clip.points[:frames, idx].astype(np.float32),
                       labels=labels_all[:, idx].astype(np.int64), uv=uv_all[:, idx], mask=mask,
                       image_size=clip.image_size, fps=clip.fps, prompt=clip.prompt)


def list_clips(data: str | Path) -> list[Path]:
    """Every ``*.npz`` condition clip under ``data`` (recursively), sorted."""
    data = Path(data)
    if not data.is_dir():
        raise NotFoundError(data, "training data folder", "give a folder of condition clips (.npz + .mp4)")
    clips = sorted(p for p in data.rglob("*.npz") if p.with_suffix(".mp4").is_file())
    if not clips:
        raise InputError(f"{data} holds no condition clips with their .mp4 beside them; make them with "
                         "`hoicap scan` or `python -m hoicap.generate.prepare`")
    return clips
