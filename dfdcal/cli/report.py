"""`dfdcal report`: one self-contained HTML page of a calibration folder."""

from __future__ import annotations

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import output_options


@click.command(short_help="One self-contained HTML page of a calibration folder.")
@output_options
@click.argument("directory", type=click.Path(file_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="HTML file to write (default: DIRECTORY/report.html).")
def report(directory, output):
    """One HTML page (images embedded, no other file) of the calibration in DIRECTORY:
    measurements.h5 and, when present, psf*.h5, table*.h5 and depth maps (the layout of
    `dfdcal demo`): captures with overlays, LSF fits, blur vs distance with posterior
    bands, model comparison, kernel montages, depth check."""
    from dfdcal.plots.report import write_report

    with progress_bar("report: overlays", "capture") as (progress, _):
        page = write_report(directory, output, progress=progress)
    click.echo(f"wrote {page.path} ({len(page.sections)} sections: "
               f"{', '.join(s.title for s in page.sections)})")
