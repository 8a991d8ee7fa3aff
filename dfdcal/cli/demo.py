"""`dfdcal demo`: the whole pipeline on a simulated camera."""

from __future__ import annotations

import click

from dfdcal.cli.options import output_options
from dfdcal.demo import DEMO_LENS
from dfdcal.simulate.lenses import SIMULATED_LENSES


@click.command(short_help="The whole pipeline on a simulated camera, scored against the paper.")
@output_options
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="dfdcal-demo",
              show_default=True, help="Folder for every artifact (captures, h5 files, previews).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every noisy frame.")
@click.option("--lens", "lens", type=click.Choice(SIMULATED_LENSES), default=DEMO_LENS,
              show_default=True, help="Simulated lens that photographs the chart and the scenes "
              "(pupil variants: 2-D pupil-FFT diffraction, dfdcal.simulate.lenses).")
def demo(out_dir, seed, lens):
    """Run the whole pipeline on a simulated camera and score it against the paper."""
    from dfdcal.cli.bars import progress_bar
    from dfdcal.demo import run_demo

    run_demo(out_dir, seed=seed, log=click.echo, bar=progress_bar, lens=lens)
