"""`dfdcal fit`: PSF families fitted to measured LSFs (nlopt MAP + emcee posterior)."""

from __future__ import annotations

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import command_line, output_options
from dfdcal.fit.optimize import GLOBAL_ALGORITHMS, LOCAL_ALGORITHMS
from dfdcal.optics.families import MODEL_NAMES


@click.command(short_help="Fit PSF models (MAP + posterior) to measurements.h5 -> psf.h5.")
@output_options
@click.argument("measurements", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="psf.h5 to write (atomically).")
@click.option("--model", type=click.Choice(("auto",) + MODEL_NAMES),
              default="auto", show_default=True,
              help="PSF family; auto fits every parametric family and keeps the one that best "
                   "predicts held-out calibration distances (leave-one-distance-out LOO); "
                   "measured keeps the measured LSFs (interpolated in blur radius); smooth "
                   "fits one penalized OTF surface over (frequency, 1/D) per aperture.")
@click.option("--walkers", type=int, default=16, show_default=True, help="emcee walkers.")
@click.option("--steps", type=int, default=2500, show_default=True,
              help="emcee steps per walker (0: MAP only). Converged needs >= 50 tau after burn-in.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed (reproducible runs).")
@click.option("--global-opt", default="GN_CRS2_LM", show_default=True,
              type=click.Choice(GLOBAL_ALGORITHMS),
              help="nlopt global algorithm over the prior box.")
@click.option("--local-opt", default="LN_BOBYQA", show_default=True,
              type=click.Choice(LOCAL_ALGORITHMS),
              help="nlopt local algorithm polishing the MAP.")
@click.option("--wavelength-nm", type=float, default=550.0, show_default=True,
              help="Wavelength of the diffraction family.")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False), default=None,
              help="Write LSF, blur-vs-distance and corner plots into this folder.")
def fit(measurements, output, model, walkers, steps, seed, global_opt, local_opt, wavelength_nm,
        plots_dir):
    """Fit PSF models to measurements.h5 (from `dfdcal measure`) and write psf.h5.

    One parameter set (focal length, focus distance, both effective f-numbers, shape) per
    family is fitted to every used edge at once: MAP by nlopt, posterior by emcee, families
    compared by how well they predict a calibration distance left out. Priors come from the nominal camera in the measurements file.
    """
    from dfdcal.fit.run import fit_file

    with progress_bar(None, leave=False) as (progress, _):   # the emcee bar names its stage
        out = fit_file(measurements, output, model, walkers, steps, seed, global_opt, local_opt,
                       wavelength_nm * 1e-9, command_line(click.get_current_context()),
                       progress=progress)
    if plots_dir is not None:
        from dfdcal.plots.fit import write_plots

        out.report.append("plots: " + ", ".join(str(p) for p in write_plots(out, plots_dir)))
    for line in out.report:
        click.echo(line)
    rec = out.record
    for name, value in zip(rec.param_names, rec.map_theta):
        click.echo(f"  {name:>18} = {value:.6g}")
    click.echo(f"  {'noise_scale':>18} = {rec.noise_scale:.4g}")
    for w in rec.warnings:
        click.echo(f"warning: {w}", err=True)
    click.echo(f"wrote {output}")
