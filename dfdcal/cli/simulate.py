"""`dfdcal simulate calibration|scene`: simulated captures of a chart or a scene."""

from __future__ import annotations

import click

from dfdcal.cli.bars import progress_bar
from dfdcal.cli.options import camera_options, make_camera, output_options


def sim_options(f):
    """Lens and sensor options shared by the simulate commands."""
    from dfdcal.simulate.lenses import SIMULATED_LENSES

    opts = [
        click.option("--psf", "psf_kind", type=click.Choice(SIMULATED_LENSES), default="pillbox-gauss",
                     show_default=True, help="Simulated lens PSF: a radial model, or a 2-D pupil "
                     "lens (pupil, sa+-0.5/1.5 spherical aberration, lca colour, apodized)."),
        click.option("--sigma-px", type=float, default=0.5, show_default=True,
                     help="Gaussian blur added to the pillbox (pillbox-gauss)."),
        click.option("--frames", type=int, default=4, show_default=True, help="Noisy frames per capture."),
        click.option("--bits", type=click.Choice(["8", "16"]), default="16", show_default=True),
        click.option("--read-noise-e", type=float, default=3.0, show_default=True),
        click.option("--full-well-e", type=float, default=20000.0, show_default=True),
        click.option("--size", type=(int, int), default=(640, 480), show_default=True,
                     help="Image width and height in pixels."),
        click.option("--vignetting", type=float, default=0.0, show_default=True,
                     help="Corner fall-off at f/2 (grows as 1/f^2)."),
        click.option("--seed", type=int, default=0, show_default=True),
    ]
    for o in reversed(opts):
        f = o(f)
    return camera_options(f)


def _sim_setup(focal_length_mm, focus_m, f1, f2, pixel_um, psf_kind, sigma_px, bits,
               read_noise_e, full_well_e):
    from dfdcal.simulate import Sensor
    from dfdcal.simulate.lenses import simulated_lens

    cam = make_camera(focal_length_mm, focus_m, f1, f2, pixel_um)
    sensor = Sensor(full_well_e=full_well_e, read_noise_e=read_noise_e, bit_depth=int(bits),
                    reference_f_number=f2)
    return simulated_lens(cam, psf_kind, sigma_px), sensor


@click.group(short_help="Simulated captures of a chart, or a 3-D scene with its true depth.")
def simulate():
    """Render what a camera would record: chart captures or a 3-D scene."""


@simulate.command("calibration")
@output_options
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--chart", "chart_yaml", type=click.Path(exists=True, dir_okay=False), required=True,
              help="chart.yaml written by `dfdcal target`.")
@click.option("--distances", type=int, default=11, show_default=True,
              help="Number of calibration distances (the plan's recommendation).")
@sim_options
def simulate_calibration_cmd(out_dir, chart_yaml, distances, near, far, frames, size, vignetting,
                             seed, **kw):
    """Chart captures at the planned calibration distances, both f-numbers -> manifest.yaml."""
    from dfdcal.optics.plan import plan_range
    from dfdcal.simulate import simulate_calibration

    lens, sensor = _sim_setup(**kw)
    dists = plan_range(lens.camera, near, far, n_calibration=distances).calibration_distances_m
    with progress_bar("simulate captures", "capture") as (progress, _):
        m = simulate_calibration(
            out_dir, chart_yaml, lens, dists, sensor=sensor, n_frames=frames, seed=seed,
            image_shape=(size[1], size[0]), vignetting=vignetting,
            progress=progress)
    click.echo(f"wrote {len(dists) * 2} captures x {frames} frames; manifest: {m}")


@simulate.command("scene")
@output_options
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--scene", type=click.Choice(["slanted", "step", "edges"]), default="slanted",
              show_default=True,
              help="slanted: the paper's alphabet sheet, far at the left to near at the right; "
              "step: a near plane occluding a far one; edges: shadow, occlusion and grey ramp "
              "edges (sec. III-B).")
@sim_options
def simulate_scene_cmd(out_dir, scene, near, far, frames, size, vignetting, seed, **kw):
    """A textured scene with a known depth map: image1.png (f1), image2.png (f2), depth_true.tiff."""
    from dfdcal.simulate import simulate_scene

    lens, sensor = _sim_setup(**kw)
    paths = simulate_scene(out_dir, scene, lens, sensor, frames, seed, (size[1], size[0]), vignetting,
                           near, far)
    click.echo("wrote " + ", ".join(str(p) for p in paths.values()))
