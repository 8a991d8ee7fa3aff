"""The `dfdcal` command line: one thin click module per command (parse -> one library call
-> print), like rasterio's `rio`.

Every command parses its options, calls one library function and reports. Bad input
raises ``InputError`` (or ``OpticsError``) in the library; ``main`` turns it into one line
on stderr and exit code 2, never a traceback. Progress bars exist only here
(:mod:`dfdcal.cli.bars`); ``-q`` or ``TQDM_DISABLE=1`` silences them.
"""

from __future__ import annotations

import os
import sys

import click

from dfdcal import __version__
from dfdcal.cli.build_table import build_table_cmd
from dfdcal.cli.demo import demo
from dfdcal.cli.depth import depth
from dfdcal.cli.fit import fit
from dfdcal.cli.inspect import inspect
from dfdcal.cli.measure import measure
from dfdcal.cli.plan import plan
from dfdcal.cli.report import report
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

    Pipeline: plan -> target -> (photograph the chart) -> measure -> fit -> build-table -> depth;
    `dfdcal report` makes one HTML page of a calibration folder.
    `dfdcal demo` runs all of it on a simulated camera.
    """
    ctx.obj = {"quiet": quiet}


for _command in (plan, target, simulate, measure, fit, build_table_cmd, inspect, validate, depth,
                 report, demo):
    cli.add_command(_command)


def main(argv=None):
    """Console entry point: InputError / OpticsError -> one line on stderr, exit 2; any other
    error from reading a hostile input file (h5py, numpy, ...) -> one line, exit 2
    (``DFDCAL_TRACEBACK=1`` shows the traceback instead); Ctrl-C -> KeyboardInterrupt, for
    :mod:`dfdcal.launch` to report."""
    try:
        cli.main(args=argv, prog_name="dfdcal", standalone_mode=False)
    except (InputError, OpticsError) as e:
        click.echo(f"dfdcal: error: {e}", err=True)
        sys.exit(2)
    except click.exceptions.Abort as e:
        if isinstance(e.__context__, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        click.echo("dfdcal: aborted", err=True)
        sys.exit(1)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except Exception as e:  # noqa: BLE001 - the promise: no traceback on any input
        if os.environ.get("DFDCAL_TRACEBACK"):
            raise
        first = str(e).splitlines()[0] if str(e) else ""
        click.echo(f"dfdcal: error: {e.__class__.__name__}: {first} (an input file the "
                   "checks did not catch; DFDCAL_TRACEBACK=1 shows where)", err=True)
        sys.exit(2)
