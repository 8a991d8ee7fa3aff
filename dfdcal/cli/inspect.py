"""`dfdcal inspect`: human summary of an h3 table, optional kernel montage."""

from __future__ import annotations

import click

from dfdcal.cli.options import output_options


@click.command(short_help="Summary of an h3 table (camera, range, residuals); --plot for a kernel montage.")
@output_options
@click.argument("table", type=click.Path(exists=True, dir_okay=False))
@click.option("--plot", type=click.Path(dir_okay=False), default=None,
              help="Write a PNG montage of kernels across the range.")
def inspect(table, plot):
    """Human summary of an h3 table: camera, range, K, k, residuals, kernel statistics."""
    from dfdcal.io.table import read_table, warnings
    from dfdcal.table.summary import summarize

    t = read_table(table)
    click.echo(summarize(t))
    for w in warnings(t):
        click.echo(f"note: {w}")
    if plot:
        from dfdcal.plots.table import plot_montage
        plot_montage(t, plot)
        click.echo(f"wrote {plot}")
