"""`dfdcal plan`: blur radii, depth resolution and recommended sizes (eq. 7, 15)."""

from __future__ import annotations

import json

import click

from dfdcal.cli.options import camera_options, make_camera


@click.command(short_help="Blur radii, depth resolution and recommended sizes for a camera and range.")
@camera_options
@click.option("--steps", type=int, default=7, show_default=True, help="Rows in the table.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def plan(focal_length_mm, focus_m, f1, f2, pixel_um, near, far, steps, as_json):
    """Blur radii, depth resolution and recommended table/window sizes for a camera and range."""
    from dfdcal.optics.plan import plan_range

    p = plan_range(make_camera(focal_length_mm, focus_m, f1, f2, pixel_um), near, far, steps)
    click.echo(json.dumps(p.to_dict(), indent=2) if as_json else p.format())
