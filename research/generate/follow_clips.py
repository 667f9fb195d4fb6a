"""Follow clips and swap pairs as training data (tried and dropped, 2026-12-14; research/generate/README.md).

For seeds 0..N-1 of each training preset, one clip of the scene moving its hands as a random clip of another
preset does, from the scene's own frame 0 (``hoicap.generate.prepare.prepare_follow``, which stays in hoicap:
``bench/bench_generate.py --follow-gt`` scores swaps against such clips). In hoicap up to commit a149b03 this was
``python -m hoicap.generate.prepare OUT --follow-seeds N``; now ``python research/generate/follow_clips.py
OUT/train --follow-seeds N`` after prepare.

With ``--swaps`` (was ``prepare --follow-swaps``): also each follow clip of (A, B) paired with **B's own
condition** (:func:`prepare_swaps`, was ``hoicap.generate.data.prepare_swaps``): the exact input of a
cross-scene motion swap with its right answer as the video.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hoicap.errors import InputError, NotFoundError
from hoicap.formats.condition import ConditionClip
from hoicap.generate.prepare import TRAIN_PRESETS, follow_name, prepare_follow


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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("train", type=Path, help="the training folder (prepare's OUT/train)")
    ap.add_argument("--follow-seeds", type=int, required=True, help="training seeds (0..N-1) of each preset")
    ap.add_argument("--train-seeds", type=int, default=60, help="as given to prepare: the partners' seed pool")
    ap.add_argument("--size", default="144x96", help="render size WxH (3:2)")
    ap.add_argument("--cache", type=Path, default=None, help="synthetic capture cache folder")
    ap.add_argument("--swaps", action="store_true", help="also the swap pairs (B's condition, the follow clip's "
                    "video; B's clips must be in the folder: prepare makes them)")
    a = ap.parse_args(argv)
    pairs = follow_pairs(TRAIN_PRESETS, min(a.follow_seeds, a.train_seeds), a.train_seeds)
    prepare_follow(a.train, pairs, size=a.size, cache_dir=a.cache)
    if a.swaps:
        prepare_swaps(a.train, pairs)


if __name__ == "__main__":
    main()
