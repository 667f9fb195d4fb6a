"""Benchmark of the bundled generator on held-out synthetic clips: the numbers in docs/generate.md.

The measures are :mod:`hoicap.evaluate.metrics.motion` (hand positions, distances, frame scores); this script
generates the videos, tracks their hands with the mask stage and tabulates.

    python bench/bench_generate.py --data /tmp/gen/eval [--weights DIR] [--steps 20] [--json out.json]

``--data`` holds condition clips made by ``python -m hoicap.generate.prepare`` (seeds never used in training
and the whole ``handover`` preset). For every clip the bench generates the video conditioned and with
``--no-condition`` (same seed), plus the trivial baseline "the reference frozen for 48 frames", and scores
frames 1..48 (frame 0 is the given reference) at the model's 96x64 against the ground-truth video
area-resized to 96x64, with hoicap.evaluate's metrics:

* full frame: PSNR, SSIM (per frame and channel, averaged);
* masked region: pixels outside the GROUND-TRUTH hand/object mask (the synthetic session's gt/masks, resized
  nearest) zeroed in both videos, PSNR over the masked pixels (docs/evaluate.md's policy).

Motion swap: clip A's reference with clip B's condition, on two sets of pairs. ``motion_swap`` (motion
transfer): B's hands start where A's do (frame-0 hand centroids at most ``--swap-start-px``, 6 px of 96x64,
apart; such pairs exist across presets, e.g. handover / pour, lift / slide) and B is the farthest such clip
over frames 8..48; the ``--swaps`` pairs farthest apart are used. ``motion_swap_far``: B is the held-out clip
whose hand trajectory is farthest from A's whatever its start (the hands must jump from the reference's
place at frame 1; clips of one preset and other seeds move their hands almost alike). Hand positions in the
generated frames come from a documented proxy, not from the mask stage (its MediaPipe hand detector was not
tried on 96x64 frames, where a hand is about 10 pixels; colour and template proxies were tried and failed on
the textured synthetic scenes, whose boxes have skin-like colours): the centroid of the pixels that changed
from the reference by more than 30 (RGB distance, 0-255). The proxy is checked on the ground-truth videos
(its error against the GT hand-point projections is reported). Per frame (8..48) the distance from that
centroid to the centroid of B's projected hand points (the condition) and to A's (the original motion) is
measured in pixels of 96x64; the condition controls the motion when the first is the smaller. A second,
detector-free measure: the mean change from the reference inside B's projected hand region (minus A's)
against inside A's (minus B's), for the generated video and, as the check, for A's ground truth.

Mask-stage measure (issue 8; ``--mask-stage``, the default; ``--no-mask-stage`` skips it): hand positions from
hoicap's classical mask tracker (``hoicap.reconstruct.masks.track_clip``, prompt path: ``hands.detector =
prompt``, ``objects.mode = prompt``, default refinement; MediaPipe does not fire on the rendered hands). Each
video is upscaled x3 (bicubic, 96x64 -> 288x192; x2 and x4 were within 1 px on the GT check, GrabCut
refinement instead of the joint colour refinement was worse), its frame 0 set to the reference itself (the
decoded frame 0 is close to it, not equal), and tracked from box prompts on frame 0 around every instance of
the reference's ground-truth mask (hands, labels 1 and 2, and the objects: an object the tracker knows keeps
its pixels from the hands; hands only was ~1.4 px worse on the GT check). The reference is A's frame 0, so
the prompts are A's, for the swap too. At this size the tracker's own segmentation of a box prompt
(GrabCut in the box) mostly comes back empty or a sliver (IoU < 0.3 for most hands of the held-out clips),
and then the hand is never tracked; so by default (``--mask-prompt mask``) the frame-0 segmentation of each
prompt is replaced by the ground-truth mask it was drawn around (a patch of
``ClassicalTracker._prompt_mask`` for the call; propagation, refinement and re-detection are the tracker's
own), ``--mask-prompt box`` leaves it to GrabCut. Per frame the centroid of all tracked hand pixels
(labels 1 and 2 together, in pixels of 96x64; NaN when no hand pixel) is compared with the centroid of the
projected hand points of both hands together (``hand_centroids_from_points``), like the proxy, over frames
8..48; per hand matching was not used, since a generated hand that follows the other hand's condition would
count as wrong. Reported: per swap pair the mean and median (over frames) distance of the tracked hands to
B's points and to A's, the fraction of frames closer to B, and over the pairs the means, the medians and the
number of pairs closer to B. Its error floor: the same tracker on A's ground-truth video at 96x64 (upscaled
the same way) against A's points (``mask_error_on_gt_px``; part of it is not the tracker's: the centroid of
the visible hand pixels is not that of all the hand's surface points, ``gt_mask_vs_points_px`` gives that
part, from the ground-truth masks). And per clip, without a swap: tracked hands of the conditioned and the
``--no-condition`` generated videos against the clip's own projected hand points (``mask_cond_px`` vs
``mask_none_px``; the GT floor is ``mask_gt_px``): the condition controls the hands when the first is
smaller. ``mask_motion_*_px``: how far the tracked hands move from their frame-0 position (mean over frames
8..48; for the swap, ``condition_points_motion_px`` is that of B's projected hand points), which tells a generated
video whose hands stay where the reference has them from one whose hands move. About 1 s of tracking per
video.

Swaps scored against a ground-truth video (``--follow-gt DIR``): for each swap pair the *follow* clip of A
and B (:func:`hoicap.generate.prepare.prepare_follow`, rendered on demand at A's clip size into DIR: A's
scene, A's hands where B's are in the image with B's grasps, A's objects still, frame 0 A's own) is what the
swap should produce. The swap's video, the video from A's own condition, from no condition and the reference
frozen are scored against it over frames 1..48: full-frame PSNR/SSIM and ``follow_psnr_hands_*``, the PSNR over
the pixels that are hand in the follow GT or in A's GT (where the hands should be and where they should have
left); the swap follows B's hands when it beats A's own condition there. The mask stage run on the follow GT
itself (``follow_gt_mask_*``, prompts from A's frame 0 as for the swap) says how often the tracker can tell the
right answer at all. B's object points have no GT (B's
objects are not in A's scene); the follow GT keeps A's objects where they are.

Foreign motions with a ground-truth video: the clip's own reference A, another motion's condition, scored
against that motion's video. ``motion_warp`` (``--no-warps`` skips it): A replayed on a fixed time line
(:data:`BENCH_WARPS`: ``hold_then_fast`` holds frame 0 for 12 frames, then plays at double speed and holds the
last frame; ``back_and_forth`` plays to frame 24 and back to frame 0), video and condition alike
(:func:`warp_tensors`): only the condition says the hands wait, hurry or return. ``motion_variant``
(``--variants DIR``): for every ``<clip>_m<k>.npz`` in DIR whose ``<clip>`` is in ``--data``, the synthetic
motion variant k of A's capture (``SyntheticConfig.motion``: the same scene and frame 0; odd k takes the held
object elsewhere, even k grasps nothing and wanders the hands over the table; ``python -m
hoicap.generate.prepare --motion-variants K`` writes them to ``eval_variants/``; reported per preset group and
per kind, ``destination`` and ``wander``). The other
motion's condition is generated from A's reference and scored against the other motion's GT video (full-frame
PSNR/SSIM, masked PSNR over its GT masks), beside the video generated from A's own condition scored against the
same GT (``*_own``: what a model that ignores the condition's motion gets). Mask stage: tracked hands of the
other-condition video against the other motion's projected hand points and against A's (frames 8..48; closer to
the other's = the condition's motion is followed).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from hoicap.conventions import CONDITION_POINTS
from hoicap.evaluate.metrics.motion import (
    change_centroids,
    change_energy,
    distances_to,
    frame_scores,
    hand_centroids_from_points,
    hand_motion,
    mask_centroids,
    nanstat,
)

MASK_SCALE = 3  # the mask stage tracks the 96x64 videos upscaled this many times (bicubic)
MASK_MIN_PIXELS = 4  # an instance smaller than this on frame 0 (upscaled pixels) gets no prompt


def _warp_hold_then_fast(frames: int) -> np.ndarray:
    i = np.arange(frames)
    return np.clip(2 * (i - 12), 0, frames - 1)


def _warp_back_and_forth(frames: int) -> np.ndarray:
    i = np.arange(frames)
    half = (frames - 1) // 2
    return np.where(i <= half, i, 2 * half - i).clip(0, frames - 1)


#: fixed time lines of the ``motion_warp`` measure: source frame per output frame, frame 0 -> 0
BENCH_WARPS = {"hold_then_fast": _warp_hold_then_fast, "back_and_forth": _warp_back_and_forth}


def warp_tensors(c, warp: np.ndarray):
    """A ClipTensors replayed on ``warp`` (source frame indices [T]): video, points, labels, uv and mask alike."""
    from dataclasses import replace

    from hoicap.generate.data import PER_FRAME

    return replace(c, name=f"{c.name}@warp", **{k: getattr(c, k)[warp] for k in PER_FRAME})


def clip_gt(clip_path: Path):
    """The GroundTruth of the clip's synthetic session (its provenance's input)."""
    from hoicap.formats.condition import ConditionClip
    from hoicap.formats.gt import GroundTruth

    clip = ConditionClip.read(clip_path)
    return GroundTruth.read(Path(clip.provenance["input"]) / "gt")


def gt_masks(clip_path: Path, size: tuple[int, int], frames: int) -> np.ndarray:
    """GT label maps of the clip's synthetic session, resized nearest to ``size``: uint8 [T, h, w]."""
    import cv2

    gt = clip_gt(clip_path)
    cam = gt.camera_names[0]
    return np.stack([cv2.resize(gt.masks(cam, i), size, interpolation=cv2.INTER_NEAREST) for i in range(frames)])


def reference_prompts(clip_path: Path, size: tuple[int, int], scale: int = MASK_SCALE) -> tuple[list, dict]:
    """Box prompts on frame 0 around every ground-truth instance (hands and objects) of the clip's frame 0, in
    pixels of ``size`` x ``scale``, and {prompt name: the GT mask [h, w] bool it was drawn around}."""
    from hoicap.reconstruct.masks.prompts import prompt_from_mask

    w, h = size
    g0 = gt_masks(clip_path, (w * scale, h * scale), 1)[0]
    prompts, masks = [], {}
    for k, name in sorted(clip_gt(clip_path).label_names.items()):
        m = g0 == k
        if k > 0 and m.sum() >= MASK_MIN_PIXELS:
            prompts.append(prompt_from_mask(name, m, 0))
            masks[name] = m
    return prompts, masks


@contextmanager
def gt_anchors(masks: dict[str, np.ndarray] | None):
    """While active, the classical tracker's segmentation of a frame-0 prompt named in ``masks`` is that mask
    (instead of GrabCut in the box, which fails on the upscaled 96x64 frames); ``None``: no change."""
    from hoicap.reconstruct.masks.classical import ClassicalTracker

    if masks is None:
        yield
        return
    orig = ClassicalTracker._prompt_mask

    def prompt_mask(self, clip, p, forbid):
        m = masks.get(p.name)
        if p.frame == 0 and m is not None and m.shape == (clip.frames.h, clip.frames.w):
            return m.copy()
        return orig(self, clip, p, forbid)

    ClassicalTracker._prompt_mask = prompt_mask
    try:
        yield
    finally:
        ClassicalTracker._prompt_mask = orig


def tracked_hand_centroids(video: np.ndarray, ref: np.ndarray, prompts: list, anchors: dict | None,
                           scale: int = MASK_SCALE) -> np.ndarray:
    """Mask-stage hand positions: ``video`` (uint8 [T, h, w, 3], its frame 0 replaced by ``ref``) upscaled
    ``scale`` x (bicubic), tracked by the classical mask tracker from ``prompts``, per frame the centroid of the
    pixels of both hand labels in pixels of the original size; NaN when no hand pixel (or no hand prompt): [T, 2]."""
    import cv2

    from hoicap.reconstruct.masks import MaskConfig
    from hoicap.reconstruct.masks.api import track_clip
    from hoicap.reconstruct.masks.backends.base import Clip

    out = np.full((len(video), 2), np.nan)
    if not any(p.is_hand for p in prompts):
        return out
    h, w = video.shape[1:3]
    frames = [cv2.resize(ref if i == 0 else f, (w * scale, h * scale), interpolation=cv2.INTER_CUBIC)
              for i, f in enumerate(video)]
    cfg = MaskConfig.from_dict({"objects": {"mode": "prompt"}, "hands": {"detector": "prompt"}})
    with gt_anchors(anchors):
        track = track_clip(Clip(lambda i: frames[i], len(frames), w * scale, h * scale, source="bench"), cfg, prompts)
    for t in range(len(video)):
        ys, xs = np.nonzero(np.isin(track.labels(t), (1, 2)))
        if len(xs):
            out[t] = ((xs.mean() + 0.5) / scale - 0.5, (ys.mean() + 0.5) / scale - 0.5)
    return out


def hand_masks(c, size: tuple[int, int]) -> np.ndarray:
    """Projected hand points (labels 1, 2) of a clip splatted into [T, h, w] bool, dilated 2 pixels."""
    from hoicap.generate.data import splat_mask

    labels = np.where(np.isin(c.labels, (1, 2)), c.labels, 0)
    return splat_mask(c.uv, labels, size, dilate=2) > 0


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="folder of held-out condition clips")
    ap.add_argument("--weights", type=Path, default=None, help="model folder (default: the bundled weights)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--guidance", type=float, default=1.0)
    ap.add_argument("--control-scale", type=float, default=1.0, help="ControlNet injection scale (1: as trained)")
    ap.add_argument("--eta", type=float, default=0.0, help="sampler stochasticity in [0, 1] (0: Euler)")
    ap.add_argument("--limit", type=int, default=None, help="at most this many clips")
    ap.add_argument("--swaps", type=int, default=8, help="motion-swap pairs")
    ap.add_argument("--swap-start-px", type=float, default=6.0,
                    help="motion swap: B's frame-0 hands at most this far from A's (px of 96x64)")
    ap.add_argument("--clips", action=argparse.BooleanOptionalAction, default=True,
                    help="generate and score every clip (--no-clips: the motion swaps only)")
    ap.add_argument("--warps", action=argparse.BooleanOptionalAction, default=True,
                    help="the time-warped condition measure (motion_warp, see above)")
    ap.add_argument("--variants", type=Path, default=None,
                    help="folder of motion-variant clips (<clip>_m<k>.npz) of clips in --data (motion_variant)")
    ap.add_argument("--follow-gt", type=Path, default=None,
                    help="folder for the follow clips of the swap pairs (rendered on demand, see above): "
                         "scores each swap against A's scene with B's hand motion")
    ap.add_argument("--cache", type=Path, default=None, help="synthetic capture cache for --follow-gt")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--strips", type=Path, default=None, help="folder for PNG strips (GT / conditioned / none)")
    ap.add_argument("--mask-stage", action=argparse.BooleanOptionalAction, default=True,
                    help="also measure hand positions with the classical mask tracker (see above)")
    ap.add_argument("--mask-prompt", choices=("mask", "box"), default="mask",
                    help="frame-0 segmentation of the prompts: the GT mask (default) or the tracker's GrabCut")
    return ap.parse_args(argv)


SEL = slice(8, None)  # frames scored: after the first tubelet, the reference's own hands have had time to move


def _means(rows: list[dict], skip: tuple[str, ...]) -> dict:
    """The nan-mean over ``rows`` of every key but ``skip``."""
    return {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0] if k not in skip}


class Bench:
    """The held-out clips, the model and what has been generated and tracked so far (each video made once)."""

    def __init__(self, a: argparse.Namespace) -> None:
        from hoicap.generate.checkpoint import load_bundled

        self.a = a
        self.knobs = {"steps": a.steps, "seed": a.seed, "guidance": a.guidance, "control_scale": a.control_scale,
                      "eta": a.eta, "show_progress": False}  # the sampler's, every video
        self.model = load_bundled(a.weights)
        self.cfg = self.model.cfg
        self.size = (self.cfg.width, self.cfg.height)
        self.paths = sorted(a.data.glob("*.npz"))[:a.limit]
        self.rows: list[dict] = []
        self.seconds: list[float] = []
        self.mask_seconds: list[float] = []
        self.own_frames: dict[Path, np.ndarray] = {}  # per clip: the video from its own condition
        self.none_frames: dict[Path, np.ndarray] = {}  # per clip: from no condition
        self.tensors: dict = {}
        self.gt_label_maps: dict[Path, np.ndarray] = {}  # per clip: GT label maps at model size [T, h, w]
        self.prompts: dict[Path, tuple[list, dict | None]] = {}
        self.mask_gt: dict[Path, np.ndarray] = {}  # per clip: tracked hands on its GT video, distance to its points
        self.cents: dict[Path, np.ndarray] = {}  # per clip: its projected hand points' centroids [T, 2]

    def generate(self, ref: np.ndarray, cond) -> np.ndarray:
        from hoicap.generate.pipeline import generate_frames

        return generate_frames(self.model, ref, cond, **self.knobs)

    def own(self, p: Path) -> np.ndarray:
        if p not in self.own_frames:
            self.own_frames[p] = self.generate(self.tensors[p].video[0], self.tensors[p])
        return self.own_frames[p]

    def none(self, p: Path) -> np.ndarray:
        if p not in self.none_frames:
            self.none_frames[p] = self.generate(self.tensors[p].video[0], None)
        return self.none_frames[p]

    def track(self, video: np.ndarray, p: Path) -> np.ndarray:
        t0 = time.monotonic()
        out = tracked_hand_centroids(video, self.tensors[p].video[0], *self.prompts[p])
        self.mask_seconds.append(time.monotonic() - t0)
        return out

    # -- every clip: its own condition, none, the reference frozen -------------------------------------------------
    def load_clip(self, p: Path) -> dict:
        """Read a clip, its GT masks and prompts; the mask stage's floor on its GT video. Returns its row."""
        from hoicap.generate.data import load_clip_tensors

        c = self.tensors[p] = load_clip_tensors(p, self.size, self.cfg.frames, points=CONDITION_POINTS)
        masks = self.gt_label_maps[p] = gt_masks(p, self.size, self.cfg.frames)
        own = self.cents[p] = hand_centroids_from_points(c.uv, c.labels, self.size)
        row = {"clip": p.stem, "preset": p.stem.split("_")[0]}
        if self.a.mask_stage:
            ps, anchors = reference_prompts(p, self.size)
            self.prompts[p] = (ps, anchors if self.a.mask_prompt == "mask" else None)
            tracked = self.track(c.video, p)
            self.mask_gt[p] = np.linalg.norm(tracked[SEL] - own[SEL], axis=1)
            row["mask_gt_px"] = nanstat(np.nanmean, self.mask_gt[p])
            row["mask_motion_gt_px"] = hand_motion(tracked, SEL)
            row["gt_mask_vs_points_px"] = nanstat(np.nanmean, np.linalg.norm(mask_centroids(masks)[SEL] - own[SEL],
                                                                             axis=1))
        return row

    def score_clip(self, p: Path, row: dict) -> dict:
        """Generate the clip conditioned and not, score both and the frozen reference against its GT."""
        c, masks = self.tensors[p], self.gt_label_maps[p]
        strip_rows = [c.video[::12]]
        for mode in ("cond", "none"):
            t0 = time.monotonic()
            frames = self.own(p) if mode == "cond" else self.none(p)
            self.seconds.append(time.monotonic() - t0) if mode == "cond" else None
            for k, v in frame_scores(frames[1:], c.video[1:], masks[1:]).items():
                row[f"{k}_{mode}"] = v
            if self.a.mask_stage:
                tracked = self.track(frames, p)
                row[f"mask_{mode}_px"] = nanstat(np.nanmean, np.linalg.norm(tracked[SEL] - self.cents[p][SEL], axis=1))
                row[f"mask_motion_{mode}_px"] = hand_motion(tracked, SEL)
            strip_rows.append(frames[::12])
        copy = np.repeat(c.video[:1], self.cfg.frames - 1, axis=0)  # trivial baseline: the reference, frozen
        for k, v in frame_scores(copy, c.video[1:], masks[1:]).items():
            row[f"{k}_refcopy"] = v
        if self.a.strips:
            from hoicap import io as hio

            hio.write_rgb(self.a.strips / f"{p.stem}.png",
                          np.concatenate([np.concatenate(list(r), 1) for r in strip_rows]))
        return row

    def clip_summary(self) -> dict:
        rows = self.rows

        def mean(key: str, pick) -> float:
            vals = [r[key] for r in rows if pick(r) and np.isfinite(r[key])]
            return float(np.mean(vals)) if vals else float("nan")

        a = self.a
        summary: dict = {"clips": len(rows), "steps": a.steps, "guidance": a.guidance,
                         "control_scale": a.control_scale, "eta": a.eta, "size": list(self.size),
                         "seconds_per_clip": float(np.mean(self.seconds)) if self.seconds else None}
        for name, pick in (("all", lambda r: True), ("held_out_seeds", lambda r: r["preset"] != "handover"),
                           ("handover", lambda r: r["preset"] == "handover")):
            s = summary[name] = {f"{m}_{mode}": mean(f"{m}_{mode}", pick) for m in ("psnr", "ssim", "psnr_masked")
                                 for mode in ("cond", "none", "refcopy")}
            s["masked_psnr_gain_db"] = s["psnr_masked_cond"] - s["psnr_masked_none"]
            if a.mask_stage:  # tracked hands vs the clip's own projected hand points (px of 96x64, frames 8..48)
                for k in ("mask_cond_px", "mask_none_px", "mask_gt_px", "gt_mask_vs_points_px", "mask_motion_cond_px",
                          "mask_motion_none_px", "mask_motion_gt_px"):
                    s[k] = mean(k, pick)
                s["mask_cond_closer_than_none"] = int(sum(r["mask_cond_px"] < r["mask_none_px"]
                                                          for r in rows if pick(r)))
        return summary

    # -- motion swaps: A's reference with the condition of another clip B --------------------------------------
    def apart(self, pa: Path, pb: Path) -> float:
        d = np.linalg.norm(self.cents[pa][8:] - self.cents[pb][8:], axis=1)
        return float(np.nanmean(d)) if np.isfinite(d).any() else -1.0

    def start_gap(self, pa: Path, pb: Path) -> float:
        ca, cb = self.cents[pa], self.cents[pb]
        d = np.linalg.norm(np.nanmean(ca[:2], axis=0) - np.nanmean(cb[:2], axis=0))
        return float(d) if np.isfinite(d) else np.inf

    def swap_pairs(self) -> dict[str, list[tuple[Path, Path]]]:
        """"motion_swap": B's hands start where A's do (frame-0 hand centroids within --swap-start-px) and then go
        elsewhere, the farthest such B; "motion_swap_far": the farthest B whatever its start (the hands must jump
        at frame 1)."""
        paths, a = self.paths, self.a
        near = [(pa, max(nb, key=lambda pb: self.apart(pa, pb))) for pa in paths
                if (nb := [pb for pb in paths if pb != pa and self.start_gap(pa, pb) <= a.swap_start_px])]
        far = [(pa, max((pb for pb in paths if pb != pa), key=lambda pb: self.apart(pa, pb))) for pa in paths]
        near = sorted(near, key=lambda ab: -self.apart(*ab))[:a.swaps]
        return {"motion_swap": near, "motion_swap_far": far[::max(1, len(far) // max(1, a.swaps))][:a.swaps]}

    def follow_scores(self, pa: Path, pb: Path, frames: np.ndarray) -> dict:
        """The swap's video, A's own-condition video and the no-condition video against the follow clip's GT
        (A's scene with B's hand motion), full frame and over the hands of either (see the module docstring)."""
        from hoicap.generate.data import load_clip_tensors
        from hoicap.generate.prepare import prepare_follow

        def key(q: Path) -> tuple[str, int]:
            preset, seed = q.stem.rsplit("_", 1)
            return preset, int(seed)

        A, size, T = self.tensors[pa], self.size, self.cfg.frames
        w, h = A.image_size  # rendered as A's clip was
        fp = prepare_follow(self.a.follow_gt, [(key(pa), key(pb))], size=f"{w}x{h}", cache_dir=self.a.cache)[0]
        fc = load_clip_tensors(fp, size, T, points=CONDITION_POINTS)
        region = np.isin(gt_masks(fp, size, T), (1, 2)) | np.isin(self.gt_label_maps[pa], (1, 2))
        own, none = self.own(pa), self.none(pa)
        r = {}
        # the follow clip's own condition (A's hands and objects, B's hand motion): the swap's motion in a
        # condition that describes A's scene
        fcond = self.generate(A.video[0], fc)
        fcents = hand_centroids_from_points(fc.uv, fc.labels, size)
        if self.a.mask_stage:  # the tracker on the ideal answer: can it tell that the hands went to B's places?
            m_b, m_a, _ = distances_to(self.track(fc.video, pa)[SEL], self.cents[pb][SEL], self.cents[pa][SEL])
            r.update({"follow_gt_mask_to_condition_px": nanstat(np.nanmean, m_b),
                      "follow_gt_mask_to_original_px": nanstat(np.nanmean, m_a)})
            tracked = self.track(fcond, pa)
            m_b, m_a, _ = distances_to(tracked[SEL], fcents[SEL], self.cents[pa][SEL])
            r.update({"follow_cond_mask_to_condition_px": nanstat(np.nanmean, m_b),
                      "follow_cond_mask_to_original_px": nanstat(np.nanmean, m_a),
                      "follow_cond_mask_motion_px": hand_motion(tracked, SEL),
                      "follow_cond_points_motion_px": hand_motion(fcents, SEL)})
        for mode, video in (("swap", frames), ("own", own), ("none", none), ("followcond", fcond),
                            ("refcopy", np.repeat(A.video[:1], T, axis=0))):
            for k, v in frame_scores(video[1:], fc.video[1:], region[1:]).items():
                r[f"follow_{k.replace('masked', 'hands')}_{mode}"] = v
        return r

    def swap(self, pa: Path, pb: Path) -> dict:
        A, B = self.tensors[pa], self.tensors[pb]
        frames = self.generate(A.video[0], B)
        gen = change_centroids(frames)
        ca, cb = self.cents[pa], self.cents[pb]
        d_b = np.linalg.norm(gen[SEL] - cb[SEL], axis=1)
        d_a = np.linalg.norm(gen[SEL] - ca[SEL], axis=1)
        d_ab = np.linalg.norm(ca[SEL] - cb[SEL], axis=1)
        d_proxy = np.linalg.norm(change_centroids(A.video)[SEL] - ca[SEL], axis=1)
        ha, hb = hand_masks(A, self.size)[SEL], hand_masks(B, self.size)[SEL]
        r = {"ref": pa.stem, "condition": pb.stem, "start_gap_px": self.start_gap(pa, pb),
             "to_condition_px": float(np.nanmean(d_b)),
             "to_original_px": float(np.nanmean(d_a)), "condition_vs_original_px": float(np.nanmean(d_ab)),
             "proxy_error_on_gt_px": float(np.nanmean(d_proxy)),
             "energy_in_condition_hands": change_energy(frames[SEL], hb, ha),
             "energy_in_original_hands": change_energy(frames[SEL], ha, hb),
             "gt_energy_in_condition_hands": change_energy(A.video[SEL], hb, ha),
             "gt_energy_in_original_hands": change_energy(A.video[SEL], ha, hb)}
        if self.a.mask_stage:
            tracked = self.track(frames, pa)
            m_b, m_a, closer = distances_to(tracked[SEL], cb[SEL], ca[SEL])
            r.update({"mask_to_condition_px": nanstat(np.nanmean, m_b),
                      "mask_to_original_px": nanstat(np.nanmean, m_a),
                      "mask_to_condition_median_px": nanstat(np.nanmedian, m_b),
                      "mask_to_original_median_px": nanstat(np.nanmedian, m_a),
                      "mask_frames_closer_to_condition": closer,
                      "mask_frames_tracked": float(np.isfinite(tracked[SEL, 0]).mean()),
                      "mask_motion_px": hand_motion(tracked, SEL),
                      "condition_points_motion_px": hand_motion(cb, SEL),
                      "mask_error_on_gt_px": nanstat(np.nanmean, self.mask_gt[pa])})
        if self.a.follow_gt is not None:
            r.update(self.follow_scores(pa, pb, frames))
        print(json.dumps(r), flush=True)
        return r

    def summarise_swaps(self, swap_rows: list[dict]) -> dict:
        def count(key: str, other: str) -> int:
            return int(sum(r[key] < r[other] for r in swap_rows))

        ms = _means(swap_rows, ("ref", "condition"))
        ms["pairs"] = len(swap_rows)
        ms["closer_to_condition"] = count("to_condition_px", "to_original_px")
        if self.a.mask_stage:
            for k in ("mask_to_condition_px", "mask_to_original_px"):
                ms[f"{k}_median_over_pairs"] = nanstat(np.nanmedian, np.array([r[k] for r in swap_rows]))
            ms["mask_closer_to_condition"] = count("mask_to_condition_px", "mask_to_original_px")
        if self.a.follow_gt is not None:
            if self.a.mask_stage:
                for k in ("follow_gt_mask", "follow_cond_mask"):
                    ms[f"{k}_closer_to_condition"] = count(f"{k}_to_condition_px", f"{k}_to_original_px")
            for other in ("own", "none", "refcopy"):
                ms[f"follow_hands_better_than_{other}"] = count(f"follow_psnr_hands_{other}", "follow_psnr_hands_swap")
        return ms

    # -- foreign motions with a ground-truth video: the clip's own reference, another motion's condition ---------
    def foreign_cases(self) -> dict[str, list[tuple]]:
        """``motion_warp``: each clip on the fixed time lines; ``motion_variant``: its motion variants in
        --variants. Each case: (clip, other motion's name, its ClipTensors, its GT label maps)."""
        from hoicap.generate.data import load_clip_tensors

        cases: dict[str, list[tuple]] = {"motion_warp": [], "motion_variant": []}
        if self.a.warps:
            for p in self.paths:
                for wname, fn in BENCH_WARPS.items():
                    w = fn(self.cfg.frames)
                    cases["motion_warp"].append((p, wname, warp_tensors(self.tensors[p], w), self.gt_label_maps[p][w]))
        if self.a.variants is not None:
            by_stem = {p.stem: p for p in self.paths}
            for vp in sorted(self.a.variants.glob("*_m*.npz")):
                base = by_stem.get(vp.stem.rsplit("_m", 1)[0])
                if base is not None:
                    cases["motion_variant"].append((base, vp.stem, load_clip_tensors(vp, self.size, self.cfg.frames,
                                                                                     points=CONDITION_POINTS),
                                                    gt_masks(vp, self.size, self.cfg.frames)))
        return cases

    def foreign(self, p: Path, other: str, cw, wmasks: np.ndarray) -> dict:
        """One case: the video from the other motion's condition and from the clip's own, against the other's GT."""
        frames = self.generate(self.tensors[p].video[0], cw)
        r = {"clip": p.stem, "other": other, "preset": p.stem.split("_")[0]}
        for mode, video in (("other", frames), ("own", self.own(p))):
            for k, v in frame_scores(video[1:], cw.video[1:], wmasks[1:]).items():
                r[f"{k}_{mode}"] = v
        if self.a.mask_stage:
            target = hand_centroids_from_points(cw.uv, cw.labels, self.size)
            m_w, m_o, closer = distances_to(self.track(frames, p)[SEL], target[SEL], self.cents[p][SEL])
            r.update({"mask_to_other_px": nanstat(np.nanmean, m_w), "mask_to_own_px": nanstat(np.nanmean, m_o),
                      "mask_frames_closer_to_other": closer,
                      "other_vs_own_points_px": nanstat(np.nanmean, np.linalg.norm(target[SEL] - self.cents[p][SEL],
                                                                                   axis=1))})
        print(json.dumps(r), flush=True)
        return r

    def summarise_foreign(self, key: str, rows: list[dict]) -> dict:
        mw: dict = {"pairs": len(rows), **_means(rows, ("clip", "other", "preset"))}
        mw["masked_psnr_gain_over_own_db"] = mw["psnr_masked_other"] - mw["psnr_masked_own"]
        mw["psnr_masked_better_than_own"] = int(sum(r["psnr_masked_other"] > r["psnr_masked_own"] for r in rows))
        if self.a.mask_stage:
            mw["mask_closer_to_other"] = int(sum(r["mask_to_other_px"] < r["mask_to_own_px"] for r in rows))
        if key == "motion_warp":
            groups = {w: (lambda r, w=w: r["other"] == w) for w in BENCH_WARPS}
        else:  # by preset, and by the kind of variant (odd k: other destinations, even k: wandering hands)
            from hoicap.capture.synthetic.presets import wanders

            groups = {"handover": lambda r: r["preset"] == "handover",
                      "training presets": lambda r: r["preset"] != "handover",
                      "destination": lambda r: not wanders(int(r["other"].rsplit("_m", 1)[1])),
                      "wander": lambda r: wanders(int(r["other"].rsplit("_m", 1)[1]))}
        for g, pick in groups.items():
            sub = [r for r in rows if pick(r)]
            if sub:
                mw[g] = {**_means(sub, ("clip", "other", "preset")), "pairs": len(sub)}
                if self.a.mask_stage:
                    mw[g]["mask_closer_to_other"] = int(sum(r["mask_to_other_px"] < r["mask_to_own_px"] for r in sub))
        return mw


def report(summary: dict, swaps: dict, mask_stage: bool, follow_gt: bool, n_clips: int) -> None:
    """The summary lines docs/generate.md quotes."""
    size = summary["size"]
    if mask_stage and n_clips:
        al = summary["all"]
        print(f"mask stage, own hands (px of {size[0]}x{size[1]}, frames 8..48): conditioned {al['mask_cond_px']:.2f}, "
              f"no condition {al['mask_none_px']:.2f}, GT floor {al['mask_gt_px']:.2f} "
              f"(GT mask vs points {al['gt_mask_vs_points_px']:.2f}); conditioned closer in "
              f"{al['mask_cond_closer_than_none']}/{n_clips} clips; tracked hands move from frame 0 by "
              f"{al['mask_motion_cond_px']:.2f} (conditioned), {al['mask_motion_none_px']:.2f} (no condition), "
              f"{al['mask_motion_gt_px']:.2f} (GT)")
    for key in (k for k in ("motion_swap", "motion_swap_far") if swaps.get(k)):
        ms = summary[key]
        if mask_stage:
            print(f"mask stage, {key}: to condition B {ms['mask_to_condition_px']:.2f} px (median over pairs "
                  f"{ms['mask_to_condition_px_median_over_pairs']:.2f}), to original A {ms['mask_to_original_px']:.2f} "
                  f"({ms['mask_to_original_px_median_over_pairs']:.2f}); closer to B in "
                  f"{ms['mask_closer_to_condition']}/{ms['pairs']} pairs, "
                  f"{ms['mask_frames_closer_to_condition']:.0%} of frames; "
                  f"GT floor {ms['mask_error_on_gt_px']:.2f} px; "
                  f"proxy: {ms['to_condition_px']:.2f} vs {ms['to_original_px']:.2f}, "
                  f"{ms['closer_to_condition']}/{ms['pairs']}")
    for key in (k for k in ("motion_swap", "motion_swap_far") if swaps.get(k) and follow_gt):
        report_follow(key, summary[key], mask_stage)
    for key in (k for k in ("motion_warp", "motion_variant") if k in summary):
        mw = summary[key]
        line = (f"{key} ({mw['pairs']} cases): masked PSNR vs the other motion's GT {mw['psnr_masked_other']:.2f} dB "
                f"from its condition, {mw['psnr_masked_own']:.2f} from the clip's own "
                f"({mw['psnr_masked_better_than_own']}/{mw['pairs']} better)")
        if mask_stage:
            line += (f"; tracked hands to the other motion's points {mw['mask_to_other_px']:.2f} px, to the own "
                     f"{mw['mask_to_own_px']:.2f} (closer to the other in {mw['mask_closer_to_other']}/{mw['pairs']})")
        print(line)


def report_follow(key: str, ms: dict, mask_stage: bool) -> None:
    print(f"{key} vs the follow GT (A's scene, B's hands), PSNR over the hands: swap "
          f"{ms['follow_psnr_hands_swap']:.2f} dB, A's own condition {ms['follow_psnr_hands_own']:.2f}, none "
          f"{ms['follow_psnr_hands_none']:.2f}, reference frozen {ms['follow_psnr_hands_refcopy']:.2f}; swap "
          f"better than own in {ms['follow_hands_better_than_own']}/{ms['pairs']}, than none in "
          f"{ms['follow_hands_better_than_none']}/{ms['pairs']}, than frozen in "
          f"{ms['follow_hands_better_than_refcopy']}/{ms['pairs']}"
          + (f"; the mask stage on the follow GT itself: closer to B in "
             f"{ms['follow_gt_mask_closer_to_condition']}/{ms['pairs']}" if mask_stage else ""))
    print(f"{key}, the follow clip's own condition (A's hands and objects on B's hand path): PSNR over the hands "
          f"{ms['follow_psnr_hands_followcond']:.2f} dB"
          + (f"; mask stage {ms['follow_cond_mask_to_condition_px']:.2f} px to its hand points vs "
             f"{ms['follow_cond_mask_to_original_px']:.2f} to A's, closer in "
             f"{ms['follow_cond_mask_closer_to_condition']}/{ms['pairs']}; tracked motion "
             f"{ms['follow_cond_mask_motion_px']:.1f} px (its points {ms['follow_cond_points_motion_px']:.1f})"
             if mask_stage else ""))


def main(argv: list[str] | None = None) -> dict:
    a = parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.mask_stage:
        from hoicap.log import get_logger

        get_logger("masks").setLevel(logging.WARNING)
    bench = Bench(a)
    for p in bench.paths:
        row = bench.load_clip(p)
        if a.clips:
            bench.rows.append(bench.score_clip(p, row))
            print(json.dumps(row), flush=True)
    summary = bench.clip_summary()
    swaps: dict[str, list[dict]] = {}
    for key, pairs in bench.swap_pairs().items():
        swaps[key] = [bench.swap(pa, pb) for pa, pb in pairs]
        if swaps[key]:
            summary[key] = bench.summarise_swaps(swaps[key])
    for key, todo in ((k, v) for k, v in bench.foreign_cases().items() if v):
        swaps[key] = [bench.foreign(*case) for case in todo]
        summary[key] = bench.summarise_foreign(key, swaps[key])
    if a.mask_stage:
        summary["mask_stage"] = {"scale": MASK_SCALE, "prompt": a.mask_prompt,
                                 "seconds_per_video": float(np.mean(bench.mask_seconds)) if bench.mask_seconds
                                 else None}
    print(json.dumps(summary, indent=2))
    report(summary, swaps, a.mask_stage, a.follow_gt is not None, len(bench.rows))
    if a.json:
        a.json.write_text(json.dumps({"summary": summary, "clips": bench.rows, **swaps}, indent=2))
    return summary


if __name__ == "__main__":
    main()
