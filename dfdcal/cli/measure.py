"""`dfdcal measure`: slanted-edge ESF -> LSF -> MTF of every capture."""

from __future__ import annotations

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import output_options


@click.command(short_help="Edge ESF/LSF/MTF of every capture -> measurements.h5.")
@output_options
@click.argument("manifest", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), default="measurements.h5",
              show_default=True, help="Measurements file (docs/measurements-format.md).")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False), default=None,
              help="Write a PNG per capture (edge regions, ESF, LSF, MTF) into this folder.")
@click.option("--csv", "csv_dir", type=click.Path(file_okay=False), default=None,
              help="Write the ESF, LSF and MTF of every edge as CSV (one file per edge, units "
                   "in the header) into this folder.")
@click.option("--overlays", "overlays_dir", type=click.Path(file_okay=False), default=None,
              help="Write an annotated PNG per capture (regions, fitted edges, MTF50 per edge, "
                   "rejected edges with their reason) into this folder.")
@click.option("--skip-bad", is_flag=True,
              help="Report and leave out captures that cannot be measured instead of stopping.")
@click.option("--channel", type=click.Choice(["luma", "r", "g", "b", "g1"]), default="luma",
              show_default=True, help="Colour frames: luminance (of linear RGB) or one channel; g1: RAW only, one Bayer green site (half resolution).")
def measure(manifest, output, plots_dir, csv_dir, overlays_dir, skip_bad, channel):
    """Slanted-edge ESF -> LSF -> MTF of every edge of every capture -> measurements.h5.

    The summary gives per capture the medians of MTF50, MTF50P and MTF at Nyquist/2 (cycles
    per pixel and lp/mm, ISO 12233). One f-number is enough to measure; `dfdcal fit` needs
    two."""
    from dfdcal.io.measurements import write_measurements
    from dfdcal.measure.capture import measure_manifest

    with progress_bar("measure captures", "capture") as (progress, note):
        res = measure_manifest(manifest, channel, skip_bad,
                               keep_images=plots_dir is not None or overlays_dir is not None,
                               progress=progress, log=note)
    if plots_dir is not None:
        from dfdcal.plots.measure import plot_captures

        plot_captures(plots_dir, res)
    if overlays_dir is not None:
        from dfdcal.plots.measure import plot_overlays

        plot_overlays(overlays_dir, res)
    if csv_dir is not None:
        from dfdcal.io.edgecsv import write_edge_csvs

        write_edge_csvs(csv_dir, res.measurements)
    write_measurements(output, res.measurements)
    click.echo(res.table())
    click.echo(f"wrote {output}")
