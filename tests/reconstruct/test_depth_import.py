"""``--depth import``: outside depth maps read by name or order, the clip's robust metric fit to the scan's
clues (hand-lift, SfM, sensor), its confidence, and the CLI on an RGB-only capture."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.reconstruct.config import MetricFitConfig
from hoicap.reconstruct.depth import imported
from hoicap.reconstruct.depth.metric_fit import ClipFit, Clue, depth_edges, fit_clip

from .helpers import gt_masks_folder, synthetic


def _scene(F: int = 6, H: int = 40, W: int = 60, seed: int = 0) -> list[np.ndarray]:
    """True depth per frame: a slanted plane 0.6..1.4 m with a box in front at 0.5 m."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(F):
        z = np.tile(np.linspace(0.6, 1.4, W), (H, 1)) + 0.02 * k
        x0 = 10 + k + int(rng.integers(0, 3))
        z[10:25, x0:x0 + 15] = 0.5
        out.append(z)
    return out


def _clues(z: list[np.ndarray], metric: bool, unit: float = 1.0, noise: float = 0.003, outliers: int = 0,
           seed: int = 1, source: str = "hand-lift") -> list[Clue]:
    rng = np.random.default_rng(seed)
    out = []
    for k, d in enumerate(z):
        v, u = np.mgrid[0:d.shape[0]:4, 0:d.shape[1]:4]
        v, u = v.ravel(), u.ravel()
        zz = d[v, u] * unit * (1 + rng.normal(0, noise, v.size))
        zz[:outliers] *= 3.0
        out.append(Clue(source, metric, k, v, u, zz))
    return out


def test_fit_recovers_an_affine_inverse_map_despite_outliers():
    z = _scene()
    alpha, beta = 2.0, 0.7
    values = [alpha / d + beta for d in z]  # the model's affine-invariant inverse depth
    fit = fit_clip(lambda k: values[k], _clues(z, True, outliers=8, source="sensor"), len(z), "inverse-relative",
                   MetricFitConfig(), np.arange(len(z)) * 0.05)
    assert fit.model == "scale-shift" and fit.info["units"] == "metric (m)"
    np.testing.assert_allclose([fit.a, fit.b], [1 / alpha, -beta / alpha], rtol=0.01, atol=0.01)
    for k, d in enumerate(z):
        assert np.median(np.abs(fit.apply(k, values[k]) / d - 1)) < 0.003
    assert fit.clip_residual < 0.005 and fit.info["clues"]["sensor"]["frames"] == len(z)
    c = fit.confidence(0, fit.apply(0, values[0]), MetricFitConfig())
    assert c.max() > 0.9 and c.min() == 0.0  # high where the clues agree, 0 at the box's edges


def test_scan_unit_clues_fit_the_map_and_metric_clues_measure_metres():
    """SfM points in arbitrary units (here 0.5 per metre) fit the map the poses need; the hands measure 2 m per unit."""
    z = _scene()
    values = [3.0 * d for d in z]  # depth up to scale
    clues = _clues(z, False, unit=0.5, source="sfm") + _clues(z, True, noise=0.02, seed=4)
    fit = fit_clip(lambda k: values[k], clues, len(z), "relative", MetricFitConfig(), np.arange(len(z)) * 0.05)
    assert fit.model == "scale" and abs(fit.a - 0.5 / 3.0) < 1e-3
    assert abs(fit.metric_factor - 2.0) < 0.02 and "not applied" in fit.info["units"]


def test_per_frame_smoothing_follows_a_drifting_map():
    z = _scene(F=20)
    drift = 1 + 0.05 * np.sin(np.arange(20) / 3.0)  # the model's scale drifts over the clip
    values = [drift[k] * d for k, d in enumerate(z)]
    t = np.arange(20) * 0.05
    one = fit_clip(lambda k: values[k], _clues(z, True), 20, "relative", MetricFitConfig(), t)
    per = fit_clip(lambda k: values[k], _clues(z, True), 20, "relative",
                   MetricFitConfig(smooth_s=0.03, frame_prior=0.05), t)

    def err(f):
        return max(float(np.median(np.abs(f.apply(k, values[k]) / z[k] - 1))) for k in range(20))
    assert err(per) < 0.01 < err(one)


def test_relative_depth_without_clues_is_one_clear_error():
    with pytest.raises(InputError, match="no metric clue"):
        fit_clip(lambda k: np.ones((4, 4)), [], 2, "relative", MetricFitConfig(), np.zeros(2))
    fit = fit_clip(lambda k: np.full((4, 4), 0.8), [], 2, "metric", MetricFitConfig(), np.zeros(2))
    assert fit.model == "none" and np.allclose(fit.apply(0, np.full((4, 4), 0.8)), 0.8)
    # unchecked metric depth: confidence 0.5, kept by the default threshold
    assert np.allclose(fit.confidence(0, np.full((4, 4), 0.8, np.float32), MetricFitConfig()), 0.5)


def test_depth_edges_mark_jumps_only():
    d = np.full((20, 20), 1.0, np.float32)
    d[:, 10:] = 0.5
    e = depth_edges(d, 0.05, 2)
    assert e[:, 8:12].all() and not e[:, :7].any() and not e[:, 13:].any()


def test_files_are_matched_by_number_or_order(tmp_path):
    names = [tmp_path / f"frame_{i}.npy" for i in range(1, 6)]  # ffmpeg-style 1-based numbers
    got, how = imported.match_files(names, 5, [0, 2, 4])
    assert "1-based" in how and [got[k].name for k in range(3)] == ["frame_1.npy", "frame_3.npy", "frame_5.npy"]
    zero = [tmp_path / f"{i:06d}.png" for i in range(10)]
    got, how = imported.match_files(zero, 10, [3, 7])
    assert got[0].name == "000003.png" and got[1].name == "000007.png" and "index" in how
    plain = [tmp_path / n for n in ("a.npy", "b.npy", "c.npy")]
    got, how = imported.match_files(plain, 3, [1, 2])
    assert got[0].name == "b.npy" and "order" in how
    with pytest.raises(InputError, match="name them by frame index"):
        imported.match_files(plain, 7, [0, 1])


def test_formats_and_confidence_are_read(tmp_path):
    z = np.full((30, 40), 0.75, np.float32)
    cv2.imwrite(str(tmp_path / "000000.png"), (z * 1000).astype(np.uint16))
    np.save(tmp_path / "000001.npy", z[::2, ::2])  # half size: resized to the frame
    np.savez(tmp_path / "000002.npz", depth=z, confidence=np.full_like(z, 0.3))
    (tmp_path / "confidence").mkdir()
    cv2.imwrite(str(tmp_path / "confidence" / "000000.png"), np.full((30, 40), 255, np.uint8))
    maps = imported.ImportedMaps(tmp_path, 3, [0, 1, 2], (40, 30))
    for k in range(3):
        np.testing.assert_allclose(maps.values(k), 0.75, atol=1e-3)
    assert np.allclose(maps.confidence(0), 1.0) and maps.confidence(1) is None
    assert np.allclose(maps.confidence(2), 0.3)
    cv2.imwrite(str(tmp_path / "000001.png"), np.zeros((30, 40), np.uint8))
    with pytest.raises(InputError, match="16-bit"):
        imported._read_array(tmp_path / "000001.png")
    with pytest.raises(InputError, match="aspect"):
        imported.to_size(np.zeros((30, 30)), 40, 30, "x")
    with pytest.raises(InputError, match="in \\[0, 1\\]"):
        imported.check_confidence(np.full((2, 2), 3.0), "x")


@pytest.fixture(scope="module")
def capture():
    """A static RGB-only capture (no depth stream) with hands and objects."""
    return synthetic(scene="pour", cameras=1, frames=10, width=320, height=240, seed=23)


def _inputs(cap, root, kind: str):
    """A masks folder (GT labels + noiseless GT landmarks: the hand-lift clue) and a stand-in model's maps."""
    s = Session.read(cap)
    F = s.num_frames("cam0")
    gt_masks_folder(s, root / "masks")
    out, truth = imported.simulate_model_output([s.gt.depth("cam0", k) for k in range(F)], kind, seed=5,
                                                jitter=0.01)
    (root / "model").mkdir()
    for k, d in enumerate(out):
        np.save(root / "model" / f"img{k + 1:03d}.npy", d)  # 1-based names, as a frame dump makes them
    return root / "masks", root / "model", truth


def test_cli_reconstruct_imports_relative_depth_at_metric_scale(tmp_path, capture):
    """`hoicap reconstruct CAPTURE --masks M --depth-from D --depth-kind inverse-relative`: auto picks import,
    one scale + shift fitted to the hand-lift clue, the hand points near the GT surface."""
    from hoicap.reconstruct.gt_eval import evaluate_scan

    masks, model, truth = _inputs(capture, tmp_path, "inverse-relative")
    out = tmp_path / "scan"
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(capture), "-o", str(out),
                           "--masks", str(masks), "--depth-from", str(model), "--depth-kind", "inverse-relative"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    scan = Scan.read(out)
    rec = scan.stages["depth"]
    assert rec.inputs["source"] == "import" and "--depth-from" in rec.inputs["why"]
    fit = rec.info["metric_fit"]
    assert fit["model"] == "scale-shift" and fit["units"] == "metric (m)" and "hand-lift" in fit["clues"]
    assert rec.info["import"]["matched_by"].endswith("(1-based)") and rec.info["import"]["files"] == 10
    s = Session.read(capture)
    on = np.isin(s.gt.masks("cam0", 3), [1, 2])
    zt = s.gt.depth("cam0", 3)[on]
    zhat = 1.0 / (fit["a"] * (truth["alpha"] / zt + truth["beta"]) + fit["b"])
    assert abs(np.median(zhat / zt) - 1) < 0.02  # the metric scale on the hands (hand-lift: ~1 % itself)
    res = evaluate_scan(scan, s, min_confidence=0.5)
    # objects away from the hands' depth depend on the shift, which one hand over 10 frames barely determines
    # (bench/bench_depth_import.py measures them): only the hands are held to the GT here
    assert res["chamfer_mean_m"]["right_hand"] < 0.01, res
    d, c = scan.depth(3)
    assert np.all((c >= 0) & (c <= 1)) and (c[np.isfinite(d)] >= 0.5).mean() > 0.5


def test_cli_refuses_bad_import_options_with_one_line(tmp_path, capture):
    from typer.testing import CliRunner

    from hoicap.cli.main import app

    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(capture), "-o",
                           str(tmp_path / "a"), "--depth-from", str(tmp_path / "nowhere"), "--depth-kind", "relative"],
                          capture_output=True, text=True, timeout=600)
    errors = [ln for ln in proc.stderr.splitlines() if "error" in ln.lower()]
    assert proc.returncode != 0 and len(errors) == 1 and "not a folder" in errors[0], proc.stderr
    r = CliRunner().invoke(app, ["reconstruct", str(capture), "-o", str(tmp_path / "b"), "--depth-from",
                                 str(tmp_path), "--depth-kind", "disparity"])
    assert r.exit_code != 0 and isinstance(r.exception, InputError)
    assert "--depth-kind must be one of" in str(r.exception)


def test_cli_scan_imports_depth_and_says_which(tmp_path, capture):
    """`hoicap scan CAPTURE --masks M --depth-from D --depth-kind inverse-relative`: condition clips from the
    imported depth; the summary names the depth source and why."""
    masks, model, _ = _inputs(capture, tmp_path, "inverse-relative")
    out = tmp_path / "scan"
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "scan", str(capture), "-o", str(out), "--masks",
                           str(masks), "--depth-from", str(model), "--depth-kind", "inverse-relative", "--no-report",
                           "--no-maps", "--clip-frames", "5"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "depth: import (--depth-from" in proc.stdout
    assert Scan.read(out).stages["depth"].config["imported"]["kind"] == "inverse-relative"
    assert sorted(p.name for p in (out / "conditions").glob("clip_*.npz"))


def _heights(cap) -> dict[str, float]:
    """Heights (m) of the capture's objects whose ground-truth height is their top's (not a kettle: its lid's
    knob stands 4 mm above it, nor a bowl: too flat to measure well at 320x240)."""
    import json

    objects = json.loads((cap / "gt" / "gt.json").read_text())["objects"]
    return {o["name"]: o["height_m"] for o in objects if o["kind"] in ("mug", "bottle", "box", "cylinder")}


def test_object_sizes_are_parsed_with_one_clear_error():
    from hoicap.reconstruct.config import parse_object_sizes

    assert parse_object_sizes(("mug=0.095", " bottle = 0.23")) == {"mug": 0.095, "bottle": 0.23}
    for bad in ("mug", "mug=abc", "=0.1", "mug=-1", "mug=12"):
        with pytest.raises(InputError, match="NAME=METRES"):
            MetricFitConfig(object_sizes=(bad,))
    with pytest.raises(InputError, match="twice"):
        parse_object_sizes(("mug=0.1", "mug=0.2"))


def test_standing_walls_fix_the_shift_of_inverse_depth(capture):
    """``table-walls``: on noise-free affine inverse depth, the table plane and the standing objects' front walls
    (perpendicular to it only under the right shift) give the map's shift ratio c = b / a = -beta."""
    from hoicap.reconstruct.depth.metric_fit import Scene, scene_clues

    s = Session.read(capture)
    F = s.num_frames("cam0")
    vals, truth = imported.simulate_model_output([s.gt.depth("cam0", k) for k in range(F)], "inverse-relative",
                                                 seed=3, jitter=0.0, noise=0.0, blur_px=0.0)
    scene = Scene(lambda k: s.gt.masks("cam0", k), dict(s.gt.label_names), np.asarray(s.gt.K("cam0")))
    sc = scene_clues(lambda k: vals[k], F, scene, MetricFitConfig(), "scale-shift", True)
    c, sd = sc.shift_ratio()
    assert len(sc.tables) == F and sc.wall_objects >= 1
    # the shift in units of the model's value on the table (alpha / z): within 1 %
    assert abs(c + truth["beta"]) < 0.01 * truth["alpha"] / 0.7, (c, truth)
    # not there, not invented: without label maps (no table, no walls) nothing is estimated, and it says why
    none = scene_clues(lambda k: vals[k], F, Scene(lambda k: None, {}, scene.K), MetricFitConfig(), "scale-shift",
                       True)
    assert none.shift_ratio() is None and "table-walls" in none.why
    with pytest.raises(InputError, match="no object of that name"):
        scene_clues(lambda k: vals[k], F, scene, MetricFitConfig(object_sizes=("teapot=0.1",)), "scale-shift", True)


def _relative_model(tmp_path, capture) -> tuple[Path, dict, str, float]:
    """Noise-free GT mask maps (tmp_path/masks) and a 'relative' model output of the GT depth (tmp_path/model,
    one .npy per frame): the masks folder, the simulation's truth, the tallest object's name and height (m).
    Noise-free maps: the height measured through them is exact (with noise its 99.5th percentile is biased up,
    a few %: bench/bench_depth_import.py measures that)."""
    s = Session.read(capture)
    F = s.num_frames("cam0")
    masks = gt_masks_folder(s, tmp_path / "masks", noise=None)
    out, truth = imported.simulate_model_output([s.gt.depth("cam0", k) for k in range(F)], "relative", seed=5,
                                                jitter=0.0, noise=0.0, blur_px=0.0)
    (tmp_path / "model").mkdir()
    for k, d in enumerate(out):
        np.save(tmp_path / "model" / f"{k:06d}.npy", d)
    name, height = max(_heights(capture).items(), key=lambda kv: kv[1])  # the tallest: most pixels of height
    return masks, truth, name, height


def test_cli_scan_object_size_fixes_the_metric_scale(tmp_path, capture):
    """`hoicap scan CAPTURE --masks M --depth import --depth-from D --depth-kind relative --object-size NAME=H`:
    the known height is a clue with its own weight and residual in the manifest, the fitted scale is the truth's
    within 1 %, and a wrong height moves it (the clue is used, not only recorded)."""
    masks, truth, name, height = _relative_model(tmp_path, capture)

    def scan(folder, *more):
        proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "scan", str(capture), "-o", str(folder),
                               "--masks", str(masks), "--depth", "import", "--depth-from", str(tmp_path / "model"),
                               "--depth-kind", "relative", "--no-maps", "--clip-frames", "5", *more],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        return Scan.read(folder).stages["depth"].info["metric_fit"]

    def scale_error(fit):  # the fitted depth / true depth on the objects: a * alpha - 1
        return fit["a"] * truth["alpha"] - 1

    given = scan(tmp_path / "given", "--object-size", f"{name}={height:.4f}")
    clue = given["clues"]["object-size"]
    assert clue["metric"] and clue["weight"] == MetricFitConfig().object_size_weight and clue["frames"] >= 1
    assert clue["objects"][name]["given_m"] == pytest.approx(height, abs=1e-4)
    assert clue["objects"][name]["residual_rel"] < 0.05 and "residual_median_rel" in clue
    assert abs(scale_error(given)) < 0.01, given
    page = (tmp_path / "given" / "report.html").read_text()  # the report shows the fit's clues
    assert "depth fit" in page and "object-size" in page and "given_m" in page and "hand-lift" in page
    wrong = scan(tmp_path / "wrong", "--object-size", f"{name}={1.2 * height:.4f}")
    assert scale_error(wrong) > scale_error(given) + 0.02, (wrong["a"], given["a"])


def test_cli_refuses_a_bad_object_size_before_anything_runs(tmp_path, capture):
    masks = gt_masks_folder(Session.read(capture), tmp_path / "masks")
    for arg, msg in (("teapot=0.1", "--object-size teapot: no object of that name"), ("mug", "NAME=METRES")):
        out = tmp_path / f"scan_{len(msg)}"
        proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "scan", str(capture), "-o", str(out),
                               "--masks", str(masks), "--depth-from", str(tmp_path), "--depth-kind", "relative",
                               "--object-size", arg], capture_output=True, text=True, timeout=600)
        errors = [ln for ln in proc.stderr.splitlines() if "error" in ln.lower()]
        assert proc.returncode != 0 and len(errors) == 1 and msg in errors[0], proc.stderr
        assert not out.exists()  # refused before the scan folder (or the session) was made


def test_cli_reconstruct_takes_an_object_size_too(tmp_path, capture):
    """`hoicap reconstruct ... --object-size NAME=H` gives the metric fit the same clue as `hoicap scan`; without
    masks to name the object it is refused in one line before anything is written."""
    masks, truth, name, height = _relative_model(tmp_path, capture)
    common = ["--depth", "import", "--depth-from", str(tmp_path / "model"), "--depth-kind", "relative"]

    def reconstruct(folder, *more):
        return subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(capture), "-o",
                               str(folder), *common, *more], capture_output=True, text=True, timeout=600)

    proc = reconstruct(tmp_path / "given", "--masks", str(masks), "--object-size", f"{name}={height:.4f}")
    assert proc.returncode == 0, proc.stderr
    fit = Scan.read(tmp_path / "given").stages["depth"].info["metric_fit"]
    assert fit["clues"]["object-size"]["objects"][name]["given_m"] == pytest.approx(height, abs=1e-4)
    assert abs(fit["a"] * truth["alpha"] - 1) < 0.01, fit
    proc = reconstruct(tmp_path / "bare", "--object-size", f"{name}={height:.4f}")
    errors = [ln for ln in proc.stderr.splitlines() if "error" in ln.lower()]
    assert proc.returncode != 0 and len(errors) == 1 and "--masks FOLDER" in errors[0], proc.stderr
    assert not (tmp_path / "bare").exists()


def test_a_known_height_needs_the_walls_for_inverse_depth(capture):
    """Inverse depth without ``table-walls``: a given height is not used (it would move the shift) and the fit
    says why; with the walls, both are in the fit's clue list and the map is the truth's."""
    from hoicap.reconstruct.depth.metric_fit import Scene

    s = Session.read(capture)
    F = s.num_frames("cam0")
    z = [s.gt.depth("cam0", k) for k in range(F)]
    vals, truth = imported.simulate_model_output(z, "inverse-relative", seed=3, jitter=0.0, noise=0.0, blur_px=0.0)
    labels = [s.gt.masks("cam0", k) for k in range(F)]
    hands = []
    for k in range(F):
        v, u = np.nonzero(np.isin(labels[k], [1, 2]))
        if len(v) >= 10:
            hands.append(Clue("hand-lift", True, k, v, u, z[k][v, u] * 1.02))  # hands read 2 % far
    scene = Scene(lambda k: labels[k], dict(s.gt.label_names), np.asarray(s.gt.K("cam0")))
    name, height = max(_heights(capture).items(), key=lambda kv: kv[1])
    t = np.arange(F) * 0.05
    alone = fit_clip(lambda k: vals[k], hands, F, "inverse-relative",
                     MetricFitConfig(clues=("hand-lift", "object-size"), object_sizes=(f"{name}={height}",)), t, scene)
    assert "object-size" not in alone.info["clues"] and "not used" in alone.info["missing_clues"]["object-size"]
    both = fit_clip(lambda k: vals[k], hands, F, "inverse-relative",
                    MetricFitConfig(object_sizes=(f"{name}={height}",)), t, scene)
    assert {"table-walls", "object-size"} <= set(both.info["clues"])
    obj = labels[0] >= 3
    err = np.median(both.apply(0, vals[0])[obj] / z[0][obj]) - 1
    err_alone = np.median(alone.apply(0, vals[0])[obj] / z[0][obj]) - 1
    assert abs(err) < 0.01 < abs(err_alone), (err, err_alone)


def test_object_size_names_are_checked_against_the_prompts():
    from hoicap.pipeline.options import ScanOptions, check_object_sizes

    opts = ScanOptions(prompts=("mug:10,10,50,60@0",))
    assert check_object_sizes(("mug=0.095",), opts) == ("mug=0.095",)
    with pytest.raises(InputError, match="--object-size cup: no object of that name \\(the --object prompts name mug"):
        check_object_sizes(("cup=0.1",), opts)
    with pytest.raises(InputError, match="no --object prompt names it"):
        check_object_sizes(("cup=0.1",), ScanOptions())
    with pytest.raises(InputError, match="needs object masks"):
        check_object_sizes(("cup=0.1",), ScanOptions(masks="none"))


def _static_clip(F: int = 12, H: int = 48, W: int = 64, seed: int = 2) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A static camera: (true depth, label maps) per frame. The table 0.6..1.0 m down the image, a box (label 3)
    sliding across it at 0.5 m, a hand (label 1) at 0.45 m moving down; on some frames an unlabelled blob at
    0.3 m in the background (something the masks miss: the registration must not follow it)."""
    rng = np.random.default_rng(seed)
    table = np.tile(np.linspace(1.0, 0.6, H)[:, None], (1, W))
    zs, labs = [], []
    for k in range(F):
        z, lab = table.copy(), np.zeros((H, W), np.uint8)
        x0 = 8 + 3 * k
        z[20:34, x0:x0 + 12], lab[20:34, x0:x0 + 12] = 0.5, 3
        z[4 + k:14 + k, 44:54], lab[4 + k:14 + k, 44:54] = 0.45, 1
        if k % 3 == 0:
            y0, x1 = int(rng.integers(36, 42)), int(rng.integers(0, 40))
            z[y0:y0 + 6, x1:x1 + 6] = 0.3
        zs.append(z)
        labs.append(lab)
    return zs, labs


def test_registration_keeps_frames_whose_background_is_flat_zero():
    """A model that outputs 0 on most of the background (a random tiny network's ReLU; a sky a model calls
    infinitely far) gives no fit there: those frames keep their values (scale 1, shift 0) instead of a division
    by zero (the median frame stays the gauge), and the frames with a real background are still registered."""
    from hoicap.reconstruct.depth.metric_fit import align_frames

    zs, labs = _static_clip()
    values = [2.0 * (1 + 0.02 * k) / z + 0.5 for k, z in enumerate(zs)]
    for k in (0, 2):
        values[k] = np.zeros_like(values[k])
    s, t, info = align_frames(lambda k: values[k], len(zs), lambda k: labs[k], shift=True)
    assert np.isfinite(s).all() and np.isfinite(t).all() and (s[0], t[0]) == (s[2], t[2])
    assert abs(s[0] - 1) < 0.05 and abs(t[0]) < 0.05  # as given, up to the gauge (the median frame)
    assert info["frames"] == len(zs) - 2
    every = [np.zeros_like(v) for v in values]
    s, t, info = align_frames(lambda k: every[k], len(zs), lambda k: labs[k], shift=False)
    assert np.all(s == 1) and np.all(t == 0) and info["frames"] == 0


def test_a_static_camera_registers_each_frame_on_the_background():
    """A relative model flickers: every frame its own affine inverse map (3 % in scale and shift). On a static
    camera the background's true depth does not change, so ``align_frames`` measures each frame's map there and
    the one map per clip then holds in every frame; without it (a moving camera) the flicker stays (measured:
    the worst frame's median error 0.02 % registered, 6.6 % not)."""
    from hoicap.reconstruct.depth.metric_fit import Scene

    zs, labs = _static_clip()
    rng = np.random.default_rng(3)
    alpha, beta = 2.0, 0.7
    jit = [(alpha * (1 + rng.normal(0, 0.03)), beta + rng.normal(0, 0.03) * alpha / 0.8) for _ in zs]
    values = [a / z + b for (a, b), z in zip(jit, zs, strict=True)]
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    t = np.arange(len(zs)) * 0.05

    def worst(static: bool) -> tuple[float, ClipFit]:
        scene = Scene(lambda k: labs[k], {1: "right_hand", 3: "box"}, K, static=static)
        fit = fit_clip(lambda k: values[k], _clues(zs, True, source="sensor"), len(zs), "inverse-relative",
                       MetricFitConfig(clues=("sensor",)), t, scene)
        return max(float(np.median(np.abs(fit.apply(k, values[k]) / zs[k] - 1))) for k in range(len(zs))), fit

    err_static, fit = worst(True)
    err_moving, moving = worst(False)
    assert err_static < 0.002 < 0.01 < err_moving, (err_static, err_moving)
    reg = fit.info["align_frames"]
    assert reg["frames"] == len(zs) and len(reg["scale"]) == len(zs) and reg["scale_sd"] > 0.01
    # the registration's scales are the flicker's up to the gauge (the median frame)
    ratio = np.array(reg["scale"]) / np.array([a for a, _ in jit])
    assert np.ptp(ratio) / np.median(ratio) < 0.002
    assert moving.info["align_frames"] == {"frames": 0, "why": "the camera moves"}
    # the confidence of the registered depth: high off the edges (the map's error is measured after registering)
    c = fit.confidence(5, fit.apply(5, values[5]), MetricFitConfig(), values[5])
    assert np.median(c) > 0.9


def test_clue_samples_on_blurred_depth_edges_are_not_fitted():
    """A model's map is blurred at a hand's outline: there the hand's values mix with the table's behind it, and
    a clue on the whole hand mask (hand-lift's depth is the hand's) drags inverse depth's shift. The fit leaves
    out the clue samples within ``edge_px`` of a jump above ``edge_tol``; with that off, the map is 4-5 % off at
    the fingers' depths and 12 % at the table's."""
    H, W = 60, 80
    z = np.full((H, W), 0.9)
    hand = np.zeros((H, W), bool)
    for i, x0 in enumerate((6, 30, 54)):  # three fingers, 10 px wide, at 0.45, 0.53, 0.61 m over the table
        hand[10:50, x0:x0 + 10] = True
        z[10:50, x0:x0 + 10] = 0.45 + 0.08 * i
    alpha, beta = 2.0, 1.0
    p = cv2.GaussianBlur((alpha / z + beta).astype(np.float32), (0, 0), 1.0)  # inverse depth, 1 px blur
    v, u = np.nonzero(hand)
    clues = [Clue("hand-lift", True, 0, v, u, z[v, u])]
    zz = np.array([0.45, 0.53, 0.61, 0.9])

    def worst(cfg: MetricFitConfig) -> float:  # the fitted map on the noise-free values vs the truth
        fit = fit_clip(lambda k: p, clues, 1, "inverse-relative", cfg, np.zeros(1))
        return float(np.max(np.abs(1 / (fit.a * (alpha / zz + beta) + fit.b) / zz - 1)))

    assert worst(MetricFitConfig()) < 0.002 < 0.05 < worst(MetricFitConfig(edge_tol=0.0))


def test_a_map_fitted_to_sfm_points_follows_each_frames_flicker():
    """A moving camera: no pixel-aligned background to register the frames on, but every frame has its own SfM
    points, so by default (``sfm_smooth_s``) each frame gets its own correction (half of it: ``frame_prior`` 1
    against one SfM clue per frame); off, the model's flicker stays in every frame (measured: the worst frame
    4.4 % on, 8.5 % off)."""
    z = _scene(F=12)
    flicker = 1 + 0.05 * np.random.default_rng(4).standard_normal(12)
    values = [flicker[k] * d for k, d in enumerate(z)]
    t = np.arange(12) / 30.0

    def worst(cfg: MetricFitConfig) -> float:
        fit = fit_clip(lambda k: values[k], _clues(z, False, unit=0.5, source="sfm"), 12, "relative", cfg, t)
        return max(float(np.median(np.abs(fit.apply(k, values[k]) / (0.5 * z[k]) - 1))) for k in range(12))

    on, off = worst(MetricFitConfig()), worst(MetricFitConfig(sfm_smooth_s=0.0))
    assert on < 0.6 * off and off > 0.04, (on, off)
    # the hand-lift clues alone (a static camera's only metric clue) get no per-frame correction by default
    hands = fit_clip(lambda k: values[k], _clues(z, True), 12, "relative", MetricFitConfig(), t)
    assert not np.any(hands.correction) and hands.info["smooth_s"] == 0.0
