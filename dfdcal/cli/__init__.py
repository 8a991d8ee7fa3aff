"""The `dfdcal` command line: one thin click module per command (parse -> one library call
-> print), like rasterio's `rio`.

Every command parses its options, calls one library function and reports. Bad input
raises ``InputError`` (or ``OpticsError``) in the library; ``main`` turns it into one line
on stderr and exit code 2, never a traceback. Progress bars exist only here
(:mod:`dfdcal.cli.bars`); ``-q`` or ``TQDM_DISABLE=1`` silences them.
"""

from __future__ import annotations

import sys

import click

from dfdcal import __version__
from dfdcal.cli.build_table import build_table_cmd
from dfdcal.cli.demo import demo
from dfdcal.cli.depth import depth
from dfdcal.cli.inspect import inspect
from dfdcal.cli.measure import measure
from dfdcal.cli.options import _command_line
from dfdcal.cli.plan import plan
from dfdcal.cli.simulate import simulate
from dfdcal.cli.target import target
from dfdcal.cli.validate import validate
from dfdcal.errors import InputError
from dfdcal.optics.camera import OpticsError


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="dfdcal")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or progress notes.")
@click.pass_context
def cli(ctx, quiet):
    """dfdcal: calibrate a lens for depth from defocus (Ens & Lawrence 1993).

    Pipeline: plan -> target -> (photograph the chart) -> measure -> fit -> build-table -> depth.
    `dfdcal demo` runs all of it on a simulated camera.
    """
    ctx.obj = {"quiet": quiet}


for _command in (plan, target, simulate, measure, build_table_cmd, inspect, validate, depth, demo):
    cli.add_command(_command)


@cli.command(short_help="Fit PSF models (MAP + posterior) to measurements.h5 -> psf.h5.")
@click.argument("measurements", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="psf.h5 to write (atomically).")
@click.option("--model", type=click.Choice(["auto", "pillbox", "gauss", "pillbox-gauss",
                                            "diffraction", "measured"]),
              default="auto", show_default=True,
              help="PSF family; auto fits every parametric family and keeps the lowest BIC; "
                   "measured keeps the measured LSFs (interpolated in blur radius).")
@click.option("--walkers", type=int, default=16, show_default=True, help="emcee walkers.")
@click.option("--steps", type=int, default=2500, show_default=True,
              help="emcee steps per walker (0: MAP only). Converged needs >= 50 tau after burn-in.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed (reproducible runs).")
@click.option("--global-opt", default="GN_CRS2_LM", show_default=True,
              type=click.Choice(["GN_CRS2_LM", "GN_DIRECT_L", "GN_ISRES", "GN_ESCH", "none"]),
              help="nlopt global algorithm over the prior box.")
@click.option("--local-opt", default="LN_BOBYQA", show_default=True,
              type=click.Choice(["LN_BOBYQA", "LN_SBPLX", "LN_NELDERMEAD", "LN_COBYLA"]),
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
    compared by BIC. Priors come from the nominal camera in the measurements file.
    """
    from dfdcal.fit.run import fit_file

    out = fit_file(measurements, output, model, walkers, steps, seed, global_opt, local_opt,
                   wavelength_nm * 1e-9, plots_dir, _command_line(click.get_current_context()))
    for line in out.report:
        click.echo(line)
    rec = out.record
    for name, value in zip(rec.param_names, rec.map_theta):
        click.echo(f"  {name:>18} = {value:.6g}")
    click.echo(f"  {'noise_scale':>18} = {rec.noise_scale:.4g}")
    for w in rec.warnings:
        click.echo(f"warning: {w}", err=True)
    click.echo(f"wrote {output}")


def main(argv=None):
    """Console entry point: InputError / OpticsError -> one line on stderr, exit 2."""
    try:
        cli.main(args=argv, prog_name="dfdcal", standalone_mode=False)
    except (InputError, OpticsError) as e:
        click.echo(f"dfdcal: error: {e}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        click.echo("dfdcal: aborted", err=True)
        sys.exit(1)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
