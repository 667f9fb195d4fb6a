"""MVS only where it is used (``sweep.region='masks'``): the dilated masks, the coarse background, the nearest
camera's projected region, against hand-computed geometry and a synthetic rig's ground-truth depth."""

from __future__ import annotations

import numpy as np
import pytest

from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.reconstruct.config import SweepConfig
from hoicap.reconstruct.depth.sweep import _project_region, mvs_depth, mvs_region, patchmatch, select_views

from .helpers import synthetic
from .test_sweep import _plane_pair


def test_region_is_the_labelled_pixels_dilated_by_a_disc():
    lab = np.zeros((41, 41), np.uint8)
    lab[20, 20] = 3
    reg = mvs_region(lab, SweepConfig(mask_dilate=5))
    yy, xx = np.mgrid[:41, :41]
    assert np.array_equal(reg, (yy - 20) ** 2 + (xx - 20) ** 2 <= 25)
    assert mvs_region(lab, SweepConfig(region="all")) is None
    assert mvs_region(None, SweepConfig()) is None  # a frame without a label map: every pixel
    with pytest.raises(InputError, match="sweep.region"):
        SweepConfig(region="hands")


def test_patchmatch_on_every_pixel_as_a_region_is_the_dense_path():
    left, right, K, T = _plane_pair(z=0.8)
    cfg = SweepConfig(min_depth=0.4, max_depth=2.0, planes=48, pm_iterations=1)
    d0 = np.full(left.shape[:2], 0.9, np.float32)
    dense = patchmatch(left, K, [(right, K, T)], d0, cfg)
    region = patchmatch(left, K, [(right, K, T)], d0, cfg, region=np.ones(left.shape[:2], bool))
    for a, b in zip(dense, region, strict=True):
        assert np.array_equal(a, b, equal_nan=True)


def test_outside_the_region_coarse_background_or_nothing():
    left, right, K, T = _plane_pair(z=0.8)
    region = np.zeros(left.shape[:2], bool)
    region[30:60, 40:90] = True
    base = dict(min_depth=0.4, max_depth=2.0, planes=48, pm_iterations=1)
    d, c = mvs_depth(left, K, [(right, K, T)], SweepConfig(**base), region=region)
    inside = region & (c >= 0.5)
    assert inside.sum() > 0.8 * region.sum()
    assert np.abs(np.median(d[inside]) - 0.8) < 0.004  # the hand-computed plane depth
    outside = ~region
    outside[:10], outside[-10:], outside[:, :20], outside[:, -20:] = False, False, False, False
    bg = outside & np.isfinite(d)
    assert bg.mean() > 0.5 * outside.mean()  # the coarse sweep's depth around the region
    assert np.abs(np.median(d[bg]) - 0.8) < 0.02
    assert np.all((c >= 0) & (c <= 1))
    d2, c2 = mvs_depth(left, K, [(right, K, T)], SweepConfig(**base, background="none"), region=region)
    assert np.all(np.isnan(d2[~region])) and np.all(c2[~region] == 0)
    assert np.array_equal(d2[region], d[region], equal_nan=True)


def test_projected_region_lands_where_the_other_camera_sees_it():
    """A fronto-parallel plane at 0.8 m, the other camera 6 cm along x: the region moves by the disparity."""
    _, _, K, T = _plane_pair(z=0.8)
    depth = np.full((96, 128), 0.8, np.float32)
    region = np.zeros((96, 128), bool)
    region[40:50, 60:70] = True
    got = _project_region(depth, region, K, K, T, (128, 96), dilate=0)
    disp = K[0, 0] * 0.06 / 0.8  # 9 pixels to the left in the right camera
    ys, xs = np.nonzero(got)
    assert abs(xs.min() - (60 - disp)) <= 1.5 and abs(xs.max() - (69 - disp)) <= 1.5
    assert ys.min() >= 39 and ys.max() <= 50


@pytest.mark.slow
@pytest.mark.parametrize("method", ["sweep", "fast"])
def test_masked_mvs_against_gt_depth_on_a_synthetic_rig(method):
    """4-camera rig (43 degrees apart), 320x240: in the masks, confident depth is as right as the dense path's
    (measured on this frame, dense: mug 97.9 %, kettle 98.8 % of the confident pixels within 2 % of GT), with the
    3-level sweep + PatchMatch and coarse to fine (``method='fast'``, the rig-mvs default) alike."""
    s = Session.read(synthetic(scene="pour", cameras=4, frames=1, width=320, height=240, seed=5))
    ref = s.cameras[0]
    srcs = [(s.rgb(c.name, 0), c.intrinsics, c.rig_pose @ invert_pose(ref.rig_pose))
            for c in select_views(ref, s.cameras, 70.0)]
    cfg = SweepConfig(method=method)
    gt, lab = s.gt.depth(ref.name, 0), s.gt.masks(ref.name, 0)
    region = mvs_region(lab, cfg)
    assert 0.05 < region.mean() < 0.3
    d, c = mvs_depth(s.rgb(ref.name, 0), ref.intrinsics, srcs, cfg, region=region)
    rel = np.abs(d - gt) / gt
    for label in (3, 4):  # mug, kettle
        ok = (lab == label) & (c >= 0.5)
        assert ok.sum() >= 100, label
        assert np.mean(rel[ok] < 0.02) >= 0.95, (label, np.mean(rel[ok] < 0.02))
    assert np.all((c >= 0) & (c <= 1))
