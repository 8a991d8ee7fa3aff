"""`dfdcal demo`: the whole pipeline on a simulated camera."""

from __future__ import annotations

import click

from dfdcal.cli.options import output_options


@click.command(short_help="The whole pipeline on a simulated camera, scored against the paper.")
@output_options
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="dfdcal-demo",
              show_default=True, help="Folder for every artifact (captures, h5 files, previews).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every noisy frame.")
def demo(out_dir, seed):
    """Run the whole pipeline on a simulated camera and score it against the paper."""
    from dfdcal.cli.bars import progress_bar
    from dfdcal.demo import run_demo

    run_demo(out_dir, seed=seed, log=click.echo, bar=progress_bar)
