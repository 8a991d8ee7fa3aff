"""`dfdcal build-table`: a regularized h3 table (eq. 80-82) from a psf.h5."""

from __future__ import annotations

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import output_options
from dfdcal.table.regularization import SOLVERS


@click.command("build-table", short_help="Regularized h3 table (eq. 80-82) from a psf.h5 -> table.h5.")
@output_options
@click.argument("source")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Table file to write (HDF5, docs/table-format.md).")
@click.option("--near", type=float, required=True, help="Near end of the range, metres.")
@click.option("--far", type=float, required=True, help="Far end of the range, metres.")
@click.option("--entries", type=int, default=64, show_default=True, help="Number of depths K.")
@click.option("--spacing", type=click.Choice(["inverse", "linear"]), default="inverse",
              show_default=True, help="Depth grid: uniform in 1/D (blur is affine in 1/D) or in D.")
@click.option("--kernel-size", type=int, default=None,
              help="Odd h3 size k, at most the PSF size [default: 2 ceil(2.2 s3) + 1, s3 the rms width of the ratio].")
@click.option("--lambda-smooth", type=float, default=None,
              help="Smoothness weight lambda_1 of eq. (81), relative [default: see docs/h3-regularization.md].")
@click.option("--lambda-tail", type=float, default=None, help="Tail weight lambda_2 of eq. (81), relative.")
@click.option("--tail-power", type=float, default=None, help="Tail weighting w(r) = (r/c)^p.")
@click.option("--method", type=click.Choice(SOLVERS), default=None,
              help="lift: solve in 1-D, lift to a circular 2-D kernel; radial: solve in 2-D over "
              "circular kernels; 2d: solve over all k x k pixels [default: see docs].")
@click.option("--auto-lambda", is_flag=True, help="Choose lambda_1 by the L-curve (printed).")
@click.option("--posterior-samples", type=int, default=0, show_default=True,
              help="Propagate M posterior PSF samples to /depth_sigma_m.")
@click.option("--seed", type=int, default=0, show_default=True, help="Posterior sampling seed.")
def build_table_cmd(source, output, near, far, entries, spacing, kernel_size, lambda_smooth,
                    lambda_tail, tail_power, method, auto_lambda, posterior_samples, seed):
    """Build a versioned h3 table (eq. 81) from SOURCE: a psf.h5 written by `dfdcal fit`, or
    `reference` for the built-in reference camera with a thin-lens PSF."""
    import numpy as np

    from dfdcal.table.request import TableRequest, build_table_file

    request = TableRequest(source, output, near, far, entries, spacing, kernel_size,
                           lambda_smooth, lambda_tail, tail_power, method, auto_lambda,
                           posterior_samples, seed)
    with progress_bar("h3 entries", "entry") as (progress, _):
        table = build_table_file(request, progress=progress,
                                 warn=lambda line: click.echo(f"dfdcal: {line}", err=True))
    if auto_lambda:
        click.echo(table.regularization["auto"])
    click.echo(f"wrote {output}: {len(table.depth_m)} entries, k = {table.kernel_size}, "
               f"residual median {float(np.median(table.residual)):.3f}, table_id {table.table_id[:16]}")
