"""``hoicap batch scan`` and ``hoicap batch dataset`` (mounted by hoicap/cli/main.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from hoicap.batch.runner import BatchConfig
from hoicap.cli.options import ConfigOptions, config_options

app = typer.Typer(help="Many inputs at once on Ray (a local Ray, or a cluster with --address): scan them into a "
                  "results table, gather their clips into a training set.", no_args_is_help=True)
_B = BatchConfig()
BATCH = ConfigOptions(BatchConfig, {"address": "address", "workers": "workers", "cpus_per_item": "cpus_per_item",
                                    "gpus_per_item": "gpus_per_item", "max_retries": "max_retries",
                                    "timeout": "timeout_s", "retry_failed": "retry_failed"})


@app.command("scan")
@config_options(BATCH)
def batch_scan_command(
    inputs: Annotated[Path, typer.Argument(help="A folder (each video and subfolder in it is an item), a text "
                                                "file of paths (one per line), or a CSV/Parquet manifest: an "
                                                "'input' column, optional 'id' and per-item option columns "
                                                "(docs/batch.md).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Batch folder: OUT/<item id>/ (a scan each), "
                                                                 "OUT/batch.parquet and batch.csv.")],
    address: Annotated[str | None, typer.Option(help="Ray cluster to join: auto (the one this machine is part "
                                                     "of, `ray start`), ray://HOST:10001; default: a local Ray "
                                                     "started for the run.")] = _B.address,
    workers: Annotated[int | None, typer.Option(help="Local Ray: worker slots (default: CPUs // "
                                                     "--cpus-per-item).")] = _B.workers,
    cpus_per_item: Annotated[float, typer.Option("--cpus-per-item", help="CPUs each item's task declares.")
                             ] = _B.cpus_per_item,
    gpus_per_item: Annotated[float, typer.Option("--gpus-per-item", help="GPUs each item's task declares (learned "
                                                                         "depth on a GPU).")] = _B.gpus_per_item,
    max_retries: Annotated[int, typer.Option("--max-retries", help="Retries of an item whose worker died "
                                                                    "(killed, out of memory); its own errors are "
                                                                    "not retried.")] = _B.max_retries,
    timeout: Annotated[float, typer.Option(help="Seconds an item may run before it is stopped and marked failed; "
                                                "0 = no limit.")] = _B.timeout_s,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="Rerun the items whose last attempt "
                                                                       "failed (done items are always skipped).")
                            ] = _B.retry_failed,
    depth: Annotated[str | None, typer.Option(help="Every item: depth source (as `hoicap scan --depth`).")] = None,
    poses: Annotated[str | None, typer.Option(help="Every item: pose source (as `hoicap scan --poses`).")] = None,
    masks: Annotated[str | None, typer.Option(help="Every item: masks (as `hoicap scan --masks`).")] = None,
    objects: Annotated[str | None, typer.Option(help="Every item: objects auto, prompt or none.")] = None,
    hands: Annotated[str | None, typer.Option(help="Every item: hands mediapipe, prompt or off.")] = None,
    max_frames: Annotated[int | None, typer.Option("--max-frames", help="Every item: at most this many scan "
                                                                         "frames.")] = None,
    clip_frames: Annotated[int | None, typer.Option("--clip-frames", help="Every item: frames per clip.")] = None,
    size: Annotated[str | None, typer.Option(help="Every item: clip image size WxH.")] = None,
    report: Annotated[bool | None, typer.Option("--report/--no-report", help="Every item: write its "
                                                                             "report.html (default: yes).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar; the log only.")] = False,
) -> None:
    """Scan every input through `hoicap scan`'s code, one Ray task each; rerun to resume (done items skipped).

    Writes OUT/<id>/ (a scan folder per item), OUT/batch.parquet and OUT/batch.csv (per item: input,
    fingerprint, status, error, timings per stage, frames, points, clips, flags) and OUT/.batch/ (the journal and
    each item's log). Exits 1 when an item failed, after the others finished.
    """
    from hoicap.batch.runner import run_batch

    defaults = {"depth": depth, "poses": poses, "masks": masks, "objects": objects, "hands": hands,
                "max_frames": max_frames, "clip_frames": clip_frames, "size": size, "report": report}
    cfg = BatchConfig(address=address, cpus_per_item=cpus_per_item, gpus_per_item=gpus_per_item, workers=workers,
                      max_retries=max_retries, timeout_s=timeout, retry_failed=retry_failed)
    result = run_batch(inputs, output, defaults, cfg, quiet=quiet)
    typer.echo("\n".join(result.lines()))
    if result.failed:
        raise typer.Exit(1)


@app.command("dataset")
def batch_dataset_command(
    batch: Annotated[Path, typer.Argument(help="The -o folder of a `hoicap batch scan`.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Dataset folder: train/, val/, test/ (one "
                                                                 "folder of clips per item) and index.json.")],
    val: Annotated[float, typer.Option(help="Fraction of the items in the validation split.")] = 0.1,
    test: Annotated[float, typer.Option(help="Fraction of the items in the test split.")] = 0.1,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Rebuild an existing dataset folder.")] = False,
) -> None:
    """Gather a batch's condition clips into a training set, split by item (one video never in two splits).

    Train on it with `hoicap train generator --data DATA/train`.
    """
    from hoicap.batch.dataset import SPLITS, build_dataset

    index = build_dataset(batch, output, val=val, test=test, overwrite=overwrite)
    for s in SPLITS:
        c = index["splits"][s]
        typer.echo(f"{s}: {c['items']} items, {c['clips']} clips -> {output / s}")
    for sk in index["skipped"]:
        typer.echo(f"left out {sk['id']}: {sk['why']}")
