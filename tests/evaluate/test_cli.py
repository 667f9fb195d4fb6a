"""``hoicap evaluate`` end to end on tiny generated videos (registered on a local typer app as the lead does)."""

import csv
import json

import numpy as np
import pytest
import typer
from conftest import add_noise, moving_pattern
from PIL import Image
from typer.testing import CliRunner

from hoicap.errors import HoicapError
from hoicap.evaluate.cli import evaluate_command
from hoicap.evaluate.metrics.features import locate
from hoicap.video import write_video

app = typer.Typer()
app.command("evaluate")(evaluate_command)


@app.command("other")
def _other() -> None:  # a second command, so typer keeps the "evaluate" sub-command name
    pass


def _dataset(root, sigma, n=2, T=16):
    for i in range(n):
        gt = moving_pattern(T=T, H=48, W=64, seed=i)
        write_video(root / "gt" / f"clip{i}.mp4", gt, 20)
        write_video(root / sigma[0] / f"clip{i}.mp4", add_noise(gt, sigma[1], seed=i), 20)
        (root / "masks" / f"clip{i}").mkdir(parents=True, exist_ok=True)
        for t in range(T):
            m = np.zeros((48, 64), np.uint8)
            m[20:40, 8 + 2 * t:24 + 2 * t] = 2  # the moving square is the "hand"
            Image.fromarray(m).save(root / "masks" / f"clip{i}" / f"{t:06d}.png")


def _run(args):
    r = CliRunner().invoke(app, ["evaluate", *map(str, args)])
    if r.exception and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r


@pytest.mark.slow
def test_end_to_end_all_metrics(tmp_path):
    _dataset(tmp_path, ("good", 4))
    _dataset(tmp_path, ("bad", 30))
    _run(["--pred", tmp_path / "bad", "--gt", tmp_path / "gt", "--masks", tmp_path / "masks", "-o", tmp_path / "r_bad",
          "--metrics", "psnr,ssim,l1,st_ssim,gmsd_t,lpips", "--device", "cpu"])
    r = _run(["--pred", tmp_path / "good", "--gt", tmp_path / "gt", "--masks", tmp_path / "masks",
              "-o", tmp_path / "rep", "--compare", tmp_path / "r_bad", "--label", "ours", "--device", "cpu"])
    out = tmp_path / "rep"
    doc = json.loads((out / "metrics.json").read_text())
    agg = doc["aggregate"]
    for region in ("full", "masked"):
        for m in ("psnr", "ssim", "st_ssim", "gmsd_t", "l1"):
            assert isinstance(agg[region][m], float)
    assert doc["counts"]["clips"] == 2 and doc["counts"]["frames"] == 32
    assert set(doc["per_clip"]) == {"clip0", "clip1"}
    assert doc["masked_policy"].startswith("pixels outside the ground-truth mask")
    if locate("inception").available and locate("i3d").available:
        assert agg["full"]["fid"] > 0 and agg["full"]["fvd"] >= 0 and agg["masked"]["fvd"] >= 0
        assert doc["counts"]["fvd_samples"] == 2
        assert any("FVD: only 2 clips" in w and "256" in w for w in doc["warnings"])
        assert any("FID: only 32 frames" in w and "2048" in w for w in doc["warnings"])
        assert "i3d" in doc["feature_networks"] and "inception" in doc["feature_networks"]
    for m in ("lpips", "clipscore", "clip_fid"):
        if m in doc["unavailable"]:  # reported, with the command that enables it, never silently dropped
            assert agg["full"][m] is None and "pip install" in doc["unavailable"][m]["enable"]
    table = (out / "table.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| Method | L1↓ | PSNR↑ | SSIM↑ | LPIPS↓")
    assert [r.split(" | ")[0] for r in rows[1:]] == ["| ours (Full Frame)", "| bad (Full Frame)",
                                                    "| ours (Masked Region)", "| bad (Masked Region)"]
    good_psnr = f"**{agg['full']['psnr']:.2f}**"
    assert good_psnr in rows[1]  # the better run is bold
    assert "ours (Full Frame)" in r.output
    assert doc["compared_with"] == ["bad"]
    rows_csv = list(csv.DictReader((out / "metrics.csv").open()))
    assert {(x["run"], x["clip"], x["region"]) for x in rows_csv} >= {("ours", "*", "full"), ("bad", "clip1", "masked")}
    for png in ("per_clip_full.png", "per_clip_masked.png", "psnr_per_frame.png"):
        assert (out / png).stat().st_size > 1000


def test_cli_errors_are_one_line_hoicap_errors(tmp_path):
    _dataset(tmp_path, ("pred", 4), n=1, T=4)
    (tmp_path / "pred" / "clip0.mp4").rename(tmp_path / "pred" / "other.mp4")
    r = CliRunner().invoke(app, ["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
                                 "-o", str(tmp_path / "o"), "--metrics", "psnr"])
    assert isinstance(r.exception, HoicapError) and "only in --pred: other" in str(r.exception)
    assert "\n" not in str(r.exception)
    r = CliRunner().invoke(app, ["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
                                 "-o", str(tmp_path / "o"), "--metrics", "psnr,sharpness"])
    assert isinstance(r.exception, HoicapError) and "unknown metric(s) sharpness" in str(r.exception)
    r = CliRunner().invoke(app, ["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
                                 "-o", str(tmp_path / "o"), "--compare", str(tmp_path / "nothing")])
    assert isinstance(r.exception, HoicapError) and "no metrics.json" in str(r.exception)
