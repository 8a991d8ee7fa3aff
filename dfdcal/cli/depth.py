"""`dfdcal depth`: depth map from two images and an h3 table (eq. 72)."""

from __future__ import annotations

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import output_options
from dfdcal.errors import InputError


@click.command(short_help="Depth map from two images (small aperture, large aperture) and a table.")
@output_options
@click.argument("table", type=click.Path(dir_okay=False))
@click.argument("image1", type=click.Path(dir_okay=False))
@click.argument("image2", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Depth map in metres: float32 TIFF (.tif/.tiff) or .npy; NaN = no estimate.")
@click.option("--method", type=click.Choice(["ratio", "equalize", "inverse-filter"]),
              default=None,
              help="equalize: i1*h2 vs i2*h1 (default: the most accurate, "
                   "docs/runtime-methods.md); ratio: eq. (72) with the table's h3; "
                   "inverse-filter: the paper's baseline, eq. (41)-(62).")
@click.option("--confidence", type=click.Path(dir_okay=False), default=None,
              help="Also write the confidence map in [0, 1] (float32 TIFF or .npy).")
@click.option("--preview", type=click.Path(dir_okay=False), default=None,
              help="Also write a colour-mapped PNG of the depth with a colour bar in metres.")
@click.option("--window", type=int, default=None,
              help="Window side N in pixels, larger than the kernels [default: 2k + 1; 64 for "
                   "inverse-filter].")
@click.option("--response", default="linear", show_default=True,
              help="Camera response of both frames: linear, srgb or gamma:<g>.")
@click.option("--black-level", type=float, default=0.0, show_default=True,
              help="Black level in DN, subtracted before linearizing.")
@click.option("--white-level", type=float, default=None,
              help="White level in DN [default: 255 if every pixel is <= 255, else 65535]; "
              "matters for srgb/gamma responses (e.g. 4095 for 12-bit data in 16-bit files).")
def depth(table, image1, image2, output, method, confidence, preview, window, response,
          black_level, white_level):
    """Depth map from IMAGE1 (smaller aperture, the table's f_number_1) and IMAGE2 (larger
    aperture) with an h3 TABLE from `dfdcal build-table`."""
    from pathlib import Path

    import numpy as np

    from dfdcal.depth.run import run_depth
    from dfdcal.io.images import write_float_map

    for opt, path, exts in (("-o", output, (".tif", ".tiff", ".npy")),
                            ("--confidence", confidence, (".tif", ".tiff", ".npy")),
                            ("--preview", preview, (".png",))):
        if path and Path(path).suffix.lower() not in exts:
            raise InputError(f"{opt} {path}: the file name must end in {' or '.join(exts)}")
    with progress_bar("depth", "tile", leave=False) as (progress, _):
        run = run_depth(table, image1, image2, method, window, response, black_level,
                        white_level, progress=progress)
    for w in run.warnings:
        click.echo(f"dfdcal: warning: {w}", err=True)
    r = run.result
    write_float_map(output, r.depth)
    if confidence:
        write_float_map(confidence, r.confidence)
    if preview:
        from dfdcal.plots.depth import write_preview

        write_preview(preview, r.depth, f"{Path(image1).name}: {r.method}, window {r.window}")
    ok = np.isfinite(r.depth)
    rng = f", {np.nanmin(r.depth):.3f}-{np.nanmax(r.depth):.3f} m" if ok.any() else ""
    click.echo(f"wrote {output}: {r.depth.shape[1]}x{r.depth.shape[0]}, method {r.method}, "
               f"window {r.window}, {100 * ok.mean():.1f} % of pixels with depth{rng}, "
               f"{int(r.at_end[ok].sum())} at a table end")
