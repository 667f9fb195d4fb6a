"""``hoicap export SCAN --to colmap|nerfstudio|ply|das -o OUT`` (the lead mounts ``export_command``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def export_command(
    scan: Annotated[Path, typer.Argument(help="A scan folder (what `hoicap reconstruct` / `hoicap scan` wrote).")],
    to: Annotated[str, typer.Option("--to", help="colmap (COLMAP model sparse/0 + images), nerfstudio "
                                    "(transforms.json, OpenGL camera-to-world, + images, points3D.ply), ply (one "
                                    "PLY per frame: xyz, rgb, confidence, label), das (DaS-style tracking video "
                                    "per condition clip).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Folder to write; must not exist or be empty "
                                         "(see --overwrite).")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace OUT when it holds an earlier hoicap "
                                            "export.")] = False,
    max_points: Annotated[int, typer.Option("--max-points", help="colmap points3D / nerfstudio initial points: "
                                            "a seeded subsample of this many over the posed frames.")] = 100_000,
    seed: Annotated[int, typer.Option(help="Seed of the point subsample.")] = 0,
    text: Annotated[bool, typer.Option("--text", help="colmap: write the model as text (default binary).")] = False,
    no_images: Annotated[bool, typer.Option("--no-images", help="colmap: the model only, no RGB images.")] = False,
    point_radius: Annotated[int, typer.Option("--point-radius", help="das: splat radius in pixels.")] = 2,
) -> None:
    """Export a scan for other tools: COLMAP, nerfstudio, per-frame PLY, DaS tracking videos.

    Poses are converted from hoicap's OpenCV cam_from_world here only (nerfstudio: camera-to-world, OpenGL
    axes; COLMAP and nerfstudio principal points + 0.5 px for their pixel-centre convention).
    """
    from hoicap.condition.export import export_scan

    out = export_scan(scan, output, to, overwrite=overwrite, max_points=max_points, seed=seed, binary=not text,
                      images=not no_images, point_radius_px=point_radius)
    typer.echo(str(out))
