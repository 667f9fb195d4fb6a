"""``python -m hoicap.generate.prepare OUT``: the synthetic condition clips the bundled weights were trained on.

Training: presets lift, pour, slide, bimanual with seeds 0..N-1 (ground-truth points), plus ``--scan-seeds``
clips of the same presets (seeds 1000..) made by ``hoicap scan`` from RGB-D captures (``train/scan_*``), plus
``--motion-variants K`` more clips of each of the first ``--motion-seeds`` seeds: the same scene and frame 0,
for odd k the held object taken elsewhere, for even k no grasp and the hands wandering over the table
(``<preset>_<seed>_m<k>.npz``), so that a reference does not tell the motion, plus ``--follow-seeds N`` clips
per preset of the scene moving its hands as a clip of another preset does, from the scene's own frame 0
(``<preset>_<seed>_f<other>_<seed>.npz``: what another clip's condition should do to a reference), and
with ``--follow-swaps`` the same pairs with the other clip's own condition (``_s``: the swap with its answer).
Evaluation: seeds 9000.. of the same presets (never seen in training) and the whole ``handover`` preset
(left out of training entirely); ``eval_variants/`` holds their motion variants 1..K (``--eval-motion-variants``,
by default ``--motion-variants``) for ``bench/bench_generate.py --variants``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hoicap.generate.data import (
    HELD_OUT_PRESET,
    TRAIN_PRESETS,
    prepare_follow,
    prepare_scans,
    prepare_swaps,
    prepare_synthetic,
)

EVAL_SEED0 = 9000
SCAN_SEED0 = 1000


def follow_pairs(presets: tuple[str, ...], seeds: int, pool: int, seed: int = 0
                 ) -> list[tuple[tuple[str, int], tuple[str, int]]]:
    """For seeds 0..N-1 of each preset, a partner: a random clip (preset, seed < ``pool``) of another preset."""
    rng = np.random.default_rng(seed)
    pairs = []
    for p in presets:
        others = [q for q in presets if q != p]
        for s in range(seeds):
            pairs.append(((p, s), (others[int(rng.integers(len(others)))], int(rng.integers(pool)))))
    return pairs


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
    ap.add_argument("--follow-seeds", type=int, default=0,
                    help="training seeds (0..N-1) of each preset that also get a follow clip: the scene with the "
                         "hand motion of a random clip of another training preset, its reference the scene's own "
                         "frame 0 (<preset>_<seed>_f<other>_<seed>.npz)")
    ap.add_argument("--follow-swaps", action="store_true",
                    help="with --follow-seeds: also each pair as the motion swap poses it, B's own condition with "
                         "the follow clip's reference and video (<preset>_<seed>_s<other>_<seed>.npz)")
    ap.add_argument("--size", default="144x96", help="render size WxH (3:2)")
    ap.add_argument("--cache", type=Path, default=None, help="synthetic capture cache folder")
    ap.add_argument("--only", choices=("train", "eval", "both"), default="both")
    a = ap.parse_args(argv)
    if a.follow_swaps and a.follow_seeds <= 0:
        ap.error("--follow-swaps pairs the follow clips with their other clip's condition: give --follow-seeds N")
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
        if a.follow_seeds > 0:
            pairs = follow_pairs(TRAIN_PRESETS, min(a.follow_seeds, a.train_seeds), a.train_seeds)
            prepare_follow(a.out / "train", pairs, size=a.size, cache_dir=a.cache)
            if a.follow_swaps:
                prepare_swaps(a.out / "train", pairs)
        prepare_scans(a.out / "train", TRAIN_PRESETS, range(SCAN_SEED0, SCAN_SEED0 + a.scan_seeds),
                      cache_dir=a.cache)


if __name__ == "__main__":
    main()
