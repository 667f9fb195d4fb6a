"""Depth sources; each yields per-frame depth (m, NaN = none) and confidence in [0, 1] with a stated meaning."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.session import Session

#: what the confidence of each source means (also in docs/reconstruct.md)
MEANINGS = {
    "sensor": "the session's own confidence stream (its 'meaning' is recorded); 1 where depth, 0 where none "
              "when the session has no confidence",
    "rig-mvs": "exp(-ln2 x c / pm_cost_half) of the slanted-window (PatchMatch) 1 - NCC cost c, best view(s); 0 "
               "where the nearest camera's depth disagrees (sweep.consistency) or no view saw texture "
               "(refine='none': exp(-c / cost_scale) x sqrt(1 - best/second-best cost) of the plane sweep); outside "
               "the dilated hand/object masks (sweep.region='masks', background='coarse') that plane-sweep "
               "confidence at 1/2 resolution, 0 with background='none'. depth.sweep.method='sgbm' (not the default for "
               "rig-mvs): as video-mvs' sgbm, the votes being the other cameras",
    "video-mvs": "depth.sweep.method 'sgbm' (what 'auto' picks for video-mvs): (1 - 0.5^a) x a / max(v, 2) with "
                 "v the temporal neighbours whose rectified SGBM match passes its left-right check (votes) and a "
                 "those within sweep.sgbm_agree_px of the median depth's disparity (and whose colour matches); 0.5 = "
                 "two agreeing neighbours and at most one contradicting, one alone 0.25; 0 within sgbm_block px of a "
                 "depth jump or a hole; moving parts match their neighbours at different depths and fall below 0.5 "
                 "(outside the dilated masks the same from the 1/2-resolution pass). method 'sweep': as rig-mvs with "
                 "the cost averaged over all temporal neighbours",
    "hand-lift": "per hand and frame: landmark score x exp(-fit / 0.25) x exp(-se / 0.07), fit = the robust PnP's "
                 "inlier reprojection RMSE / hand pixel size, se = the temporal smoother's relative standard error "
                 "of the hand's depth; only on that hand's mask pixels (docs/reconstruct.md, Hand lift)",
    "learned": "Depth Anything and Depth Pro (which has no confidence output): as import without a confidence "
               "file (the clip's fit to the metric clues, per pixel; 0 near depth jumps); VGGT: its depth_conf "
               "1 + exp(x) mapped to 1 - 1/conf = sigmoid(x) (learned.confidence='map'), or its per-frame "
               "percentile rank ('percentile')",
    "import": "the imported folder's confidence when it has one (DIR/confidence or the .npz), else exp(-ln2 x "
              "sqrt(e^2 + u^2) / depth.fit.residual_half), e the frame's median relative residual to the metric "
              "clues after the clip's fit (the clip's where the frame has none; 0.5 overall for metric depth kept as "
              "given without clues), u the map's relative standard "
              "error at the pixel's value; 0 within depth.fit.edge_px of a relative depth jump above "
              "depth.fit.edge_tol",
    "sfm-points": "sparse: the SfM points each photo observes, (1 - 1 / track length) x exp(-reprojection error / "
                  "2 px) (0.5 for two views without error)",
    "none": "no depth: poses only (SfM's sparse points are in sfm/model); no frame gets points",
}


def sensor_depth(session: Session, camera: str, frames: list[int]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The session's depth (m) and confidence ([0, 1]; 1 where depth when the session has none) per frame."""
    cam = session.camera(camera)
    if not cam.has_depth:
        raise InputError(f"--depth sensor: camera '{camera}' of {session.root} has no depth stream; choose "
                         "--depth rig-mvs (several calibrated cameras), video-mvs (a moving camera) or hand-lift")
    for i in frames:
        d = session.depth(camera, i)
        c = session.confidence(camera, i)
        if c is None:
            c = np.isfinite(d).astype(np.float32)
        yield d, c
