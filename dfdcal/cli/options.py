"""Options and helpers shared by several commands."""

from __future__ import annotations

import os
from pathlib import Path

import click

from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE, Camera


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



def command_line(ctx, params=None) -> str:
    """The running command with every option that has a value (``params`` overrides
    ctx.params, e.g. with resolved defaults), as a shell line: running it again rebuilds
    the same artifact even if defaults change."""
    import shlex

    params = {**ctx.params, **(params or {})}
    parts = ["dfdcal", ctx.info_name]
    for p in ctx.command.params:
        v = params.get(p.name)
        if isinstance(p, click.Argument):
            parts.append(str(v))
        elif v is True:
            parts.append(max(p.opts, key=len))
        elif v is not None and v is not False:
            parts += [max(p.opts, key=len), str(v)]
    return " ".join(shlex.quote(x) for x in parts)


#: The flags of ``output_options``: how outputs are written, not what (no artifact records them).
OUTPUT_FLAGS = ("--mkdir", "--follow-symlinks")
#: Parameter names of the output files and folders of the commands (checked up front).
OUTPUT_FILES = ("output", "confidence", "preview", "plot", "sigma", "depth_mm", "colour")
OUTPUT_DIRS = ("out_dir", "plots_dir", "csv_dir", "overlays_dir")


#: In a file output's name, the pair's name (dfdcal depth with many pairs): "out/{name}.tiff".
NAME_FIELD = "{name}"


def _check_output(value) -> None:
    """A file output, or (dfdcal depth with many pairs) a folder or a {name} template: the
    folder is checked as an output folder (made at the first write, if only its last
    component is missing)."""
    from dfdcal.io.atomic import check_output, check_output_dir

    text = str(value)
    if NAME_FIELD in text:
        check_output_dir(Path(text.replace(NAME_FIELD, "x")).parent)
    elif text.endswith(("/", os.sep)) or Path(text).is_dir():
        check_output_dir(text)
    else:
        check_output(text)


def output_options(f):
    """``--mkdir`` and ``--follow-symlinks`` for a command that writes files: without them
    a missing output folder or a symbolic link at an output path is refused with one line
    (dfdcal.io.atomic.output_policy)."""
    import functools

    @functools.wraps(f)
    def run(*args, mkdir, follow_symlinks, **kw):
        from dfdcal.io.atomic import check_output_dir, output_policy

        with output_policy(mkdir=mkdir, follow_symlinks=follow_symlinks):
            for name in OUTPUT_FILES:
                if kw.get(name):
                    _check_output(kw[name])     # refused before any work, not after it
            for name in OUTPUT_DIRS:
                if kw.get(name):
                    check_output_dir(kw[name])
            return f(*args, **kw)

    run = click.option(OUTPUT_FLAGS[1], is_flag=True,
                       help="Write to the file an output symlink points at (default: refuse).")(run)
    return click.option(OUTPUT_FLAGS[0], is_flag=True,
                        help="Create missing output folders (default: refuse).")(run)
