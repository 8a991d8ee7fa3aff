"""The `dfdcal` command line: thin click wrappers over the library functions.

Every command parses its options, calls one library function and reports. Bad input
raises ``InputError`` (or ``OpticsError``) in the library; ``main`` turns it into one line
on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import json
import sys

import click

from . import __version__
from .errors import InputError
from .optics import REFERENCE_CAMERA, REFERENCE_RANGE, Camera, OpticsError


def camera_options(f):
    """The camera/range options shared by commands that take a thin-lens camera."""
    ref = REFERENCE_CAMERA
    opts = [
        click.option("--focal-length-mm", type=float, default=ref.focal_length_m * 1e3,
                     show_default=True, help="Focal length F."),
        click.option("--focus-m", type=float, default=ref.focus_distance_m, show_default=True,
                     help="Focus distance (object distance in sharp focus)."),
        click.option("--f1", type=float, default=ref.f_numbers[0], show_default=True,
                     help="f-number of image 1 (the smaller aperture)."),
        click.option("--f2", type=float, default=ref.f_numbers[1], show_default=True,
                     help="f-number of image 2 (the larger aperture)."),
        click.option("--pixel-um", type=float, default=ref.pixel_pitch_m * 1e6,
                     show_default=True, help="Sensor pixel pitch."),
        click.option("--near", type=float, default=REFERENCE_RANGE[0], show_default=True,
                     help="Near end of the working range, metres."),
        click.option("--far", type=float, default=REFERENCE_RANGE[1], show_default=True,
                     help="Far end of the working range, metres."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def make_camera(focal_length_mm, focus_m, f1, f2, pixel_um) -> Camera:
    return Camera(focal_length_mm * 1e-3, focus_m, pixel_um * 1e-6, (f1, f2))


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="dfdcal")
def cli():
    """dfdcal: calibrate a lens for depth from defocus (Ens & Lawrence 1993).

    Pipeline: plan -> target -> (photograph the chart) -> measure -> fit -> build-table -> depth.
    `dfdcal demo` runs all of it on a simulated camera.
    """


@cli.command()
@camera_options
@click.option("--steps", type=int, default=7, show_default=True, help="Rows in the table.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def plan(focal_length_mm, focus_m, f1, f2, pixel_um, near, far, steps, as_json):
    """Blur radii, depth resolution and recommended table/window sizes for a camera and range."""
    from .optics import plan_range

    p = plan_range(make_camera(focal_length_mm, focus_m, f1, f2, pixel_um), near, far, steps)
    click.echo(json.dumps(p.to_dict(), indent=2) if as_json else p.format())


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
