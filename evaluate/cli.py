"""``hoicap evaluate``: the TACO-style table (HVG-3D supplement Tab. S1) for a folder of generated clips.

hoicap/cli/main.py mounts :func:`evaluate_command`. Heavy modules (torch, the feature networks) are imported
inside the function so ``hoicap --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.cli.options import ConfigOptions, config_options

#: options whose defaults are evaluate_dirs' (named: the runner imports torch; the literals below are checked
#: against it by tests/spine/test_cli_defaults.py)
EVALUATE = ConfigOptions("hoicap.evaluate.runner:evaluate_dirs", {"resize": "resize", "device": "device"})


@config_options(EVALUATE)
def evaluate_command(
    pred: Annotated[Path, typer.Option("--pred", help="Folder of generated clips: NAME.mp4 videos or NAME/ frame "
                                       "folders (000000.png ...).")],
    gt: Annotated[Path, typer.Option("--gt", help="Folder of ground-truth clips, same names as --pred.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Report folder: metrics.json, metrics.csv, table.md, "
                                      "PNG plots.")],
    masks: Annotated[Path | None, typer.Option("--masks", help="Folder of GT masks: NAME/000000.png label maps "
                                               "(0 background, >0 hand/object); adds the masked-region rows.")] = None,
    metrics: Annotated[list[str] | None, typer.Option(
        "--metrics", help="Comma-separated subset of l1,psnr,ssim,lpips,clipscore,st_ssim,gmsd_t,fid,fvd,clip_fid "
        "(default: all).")] = None,
    compare: Annotated[list[str] | None, typer.Option(
        "--compare", help="Another run for the same table (repeatable): a report folder from an earlier "
        "`hoicap evaluate`, or LABEL=PRED_DIR to evaluate another generated folder against the same --gt.")] = None,
    resize: Annotated[str, typer.Option("--resize", help="Size mismatch policy: 'none' (error) or 'pred-to-gt' "
                                        "(bilinear, antialiased).")] = "none",
    device: Annotated[str, typer.Option("--device", help="auto (CUDA when present), cpu, cuda, cuda:N.")] = "auto",
    label: Annotated[str | None, typer.Option("--label", help="Row name of this run in table.md (default: the "
                                              "--pred folder name).")] = None,
) -> None:
    """Compare generated clips with ground truth: L1, PSNR, SSIM, LPIPS, CLIPScore, ST-SSIM, GMSD-T, FID, FVD,
    CLIP-FID on the full frame and (with --masks) on the masked region."""
    from hoicap.evaluate.report import load_run, write_report
    from hoicap.evaluate.runner import evaluate_dirs, parse_metrics
    from hoicap.log import get_logger

    log = get_logger("evaluate")
    spec = parse_metrics(metrics) if metrics else None
    inputs = {"pred": str(pred), "gt": str(gt), "masks": str(masks) if masks else None, "resize": resize}
    others = []
    for c in compare or []:
        if "=" in c:
            name, path = c.split("=", 1)
            r = evaluate_dirs(path, str(gt), str(masks) if masks else None, spec, device, resize)
            others.append({"label": name, "inputs": {**inputs, "pred": path}, **r})
        else:
            others.append(load_run(c))
    result = evaluate_dirs(str(pred), str(gt), str(masks) if masks else None, spec, device, resize)
    write_report(out, result, label or pred.name, inputs, others)
    log.info("wrote %s", out / "table.md")
    typer.echo((out / "table.md").read_text())
