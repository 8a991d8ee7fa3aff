"""The `dfdcal` command line: thin click wrappers over the library functions.

Every command parses its options, calls one library function and reports. Bad input
raises ``InputError`` (or ``OpticsError``) in the library; ``main`` turns it into one line
on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import json
import sys

import click

from dfdcal import __version__
from dfdcal.errors import InputError
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE, Camera, OpticsError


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


@cli.command(short_help="Blur radii, depth resolution and recommended sizes for a camera and range.")
@camera_options
@click.option("--steps", type=int, default=7, show_default=True, help="Rows in the table.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def plan(focal_length_mm, focus_m, f1, f2, pixel_um, near, far, steps, as_json):
    """Blur radii, depth resolution and recommended table/window sizes for a camera and range."""
    from dfdcal.optics.camera import plan_range

    p = plan_range(make_camera(focal_length_mm, focus_m, f1, f2, pixel_um), near, far, steps)
    click.echo(json.dumps(p.to_dict(), indent=2) if as_json else p.format())


def sim_options(f):
    """Lens and sensor options shared by the simulate commands."""
    from dfdcal.optics.lens import LENS_KINDS

    opts = [
        click.option("--psf", "psf_kind", type=click.Choice(LENS_KINDS), default="pillbox-gauss",
                     show_default=True, help="Simulated lens PSF."),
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
    from dfdcal.optics.lens import make_lens
    from dfdcal.simulate.campaign import Sensor

    cam = make_camera(focal_length_mm, focus_m, f1, f2, pixel_um)
    sensor = Sensor(full_well_e=full_well_e, read_noise_e=read_noise_e, bit_depth=int(bits),
                    reference_f_number=f2)
    return make_lens(cam, psf_kind, sigma_px), sensor


@cli.group(short_help="Simulated captures of a chart, or a 3-D scene with its true depth.")
def simulate():
    """Render what a camera would record: chart captures or a 3-D scene."""


@simulate.command("calibration")
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--chart", "chart_yaml", type=click.Path(exists=True, dir_okay=False), required=True,
              help="chart.yaml written by `dfdcal target`.")
@click.option("--distances", type=int, default=11, show_default=True,
              help="Number of calibration distances (the plan's recommendation).")
@sim_options
def simulate_calibration_cmd(out_dir, chart_yaml, distances, near, far, frames, size, vignetting,
                             seed, **kw):
    """Chart captures at the planned calibration distances, both f-numbers -> manifest.yaml."""
    from dfdcal.optics.camera import plan_range
    from dfdcal.simulate.campaign import simulate_calibration

    lens, sensor = _sim_setup(**kw)
    dists = plan_range(lens.camera, near, far, n_calibration=distances).calibration_distances_m
    m = simulate_calibration(out_dir, chart_yaml, lens, dists, sensor=sensor, n_frames=frames,
                             seed=seed, image_shape=(size[1], size[0]), progress=True,
                             vignetting=vignetting)
    click.echo(f"wrote {len(dists) * 2} captures x {frames} frames; manifest: {m}")


@simulate.command("scene")
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--scene", type=click.Choice(["slanted", "step", "edges"]), default="slanted",
              show_default=True,
              help="slanted: the paper's alphabet sheet, far at the left to near at the right; "
              "step: a near plane occluding a far one; edges: shadow, occlusion and grey ramp "
              "edges (sec. III-B).")
@sim_options
def simulate_scene_cmd(out_dir, scene, near, far, frames, size, vignetting, seed, **kw):
    """A textured scene with a known depth map: image1.png (f1), image2.png (f2), depth_true.tiff."""
    from dfdcal.simulate.campaign import simulate_scene

    lens, sensor = _sim_setup(**kw)
    paths = simulate_scene(out_dir, scene, lens, sensor, frames, seed, (size[1], size[0]), vignetting,
                           near, far)
    click.echo("wrote " + ", ".join(str(p) for p in paths.values()))


def _command_line(ctx, params=None) -> str:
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


@cli.command("build-table", short_help="Regularized h3 table (eq. 80-82) from a psf.h5 -> table.h5.")
@click.argument("source")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Table file to write (HDF5, docs/table-format.md).")
@click.option("--near", type=float, required=True, help="Near end of the range, metres.")
@click.option("--far", type=float, required=True, help="Far end of the range, metres.")
@click.option("--entries", type=int, default=64, show_default=True, help="Number of depths K.")
@click.option("--spacing", type=click.Choice(["inverse", "linear"]), default="inverse",
              show_default=True, help="Depth grid: uniform in 1/D (blur is affine in 1/D) or in D.")
@click.option("--kernel-size", type=int, default=None,
              help="Odd h3 size k [default: 2 ceil(2.5 s3) + 1, s3 the rms width of the ratio].")
@click.option("--lambda-smooth", type=float, default=None,
              help="Smoothness weight lambda_1 of eq. (81), relative [default: see docs/h3-regularization.md].")
@click.option("--lambda-tail", type=float, default=None, help="Tail weight lambda_2 of eq. (81), relative.")
@click.option("--tail-power", type=float, default=None, help="Tail weighting w(r) = (r/c)^p.")
@click.option("--method", type=click.Choice(["lift", "radial", "2d"]), default=None,
              help="lift: solve in 1-D, lift to a circular 2-D kernel; radial: solve in 2-D over "
              "circular kernels; 2d: solve over all k x k pixels [default: see docs].")
@click.option("--auto-lambda", is_flag=True, help="Choose lambda_1 by the L-curve (printed).")
@click.option("--posterior-samples", type=int, default=0, show_default=True,
              help="Propagate M posterior PSF samples to /depth_sigma_m.")
@click.option("--seed", type=int, default=0, show_default=True, help="Posterior sampling seed.")
def build_table_cmd(source, output, near, far, entries, spacing, kernel_size, lambda_smooth,
                    lambda_tail, tail_power, method, auto_lambda, posterior_samples, seed):
    """Build a versioned h3 table (eq. 81) from SOURCE: a psf.h5 written by `dfdcal fit`, or
    `reference` for the built-in reference camera with a thin-lens PSF."""
    import numpy as np

    from dfdcal.table import build as h3
    from dfdcal.io.table import write_table

    if auto_lambda and lambda_smooth is not None:
        raise InputError("--auto-lambda chooses lambda_smooth: do not give --lambda-smooth too")
    if kernel_size is not None and (kernel_size < 3 or kernel_size % 2 == 0):
        raise InputError(f"--kernel-size {kernel_size}: must be odd and >= 3 (a kernel has a "
                         f"centre pixel); try {max(3, kernel_size + 1 - kernel_size % 2)}")
    src = h3.open_source(source)
    d = h3.Regularization()
    reg = h3.Regularization(d.lambda_smooth if lambda_smooth is None else lambda_smooth,
                            d.lambda_tail if lambda_tail is None else lambda_tail,
                            d.tail_power if tail_power is None else tail_power, method or d.method)
    try:
        post = src.posterior(posterior_samples, seed) if posterior_samples > 0 and src.posterior else None
        if posterior_samples > 0 and post is None:
            raise InputError(f"{source}: has no posterior samples; omit --posterior-samples")
        table = h3.build_table(src.lens, near, far, entries, spacing, kernel_size, reg,
                               auto_lambda=auto_lambda, posterior_lenses=post, source_sha256=src.source_sha256,
                               provenance={"family": src.family}, progress=True)
    except ValueError as e:
        if isinstance(e, (InputError, OpticsError)):
            raise
        raise InputError(f"build-table: {e}") from None
    table.provenance["command_line"] = _command_line(click.get_current_context(), {
        "kernel_size": table.kernel_size, "method": reg.method, "lambda_tail": reg.lambda_tail,
        "tail_power": reg.tail_power, "lambda_smooth": None if auto_lambda else reg.lambda_smooth})
    write_table(output, table)
    if auto_lambda:
        click.echo(table.regularization["auto"])
    click.echo(f"wrote {output}: {len(table.depth_m)} entries, k = {table.kernel_size}, "
               f"residual median {float(np.median(table.residual)):.3f}, table_id {table.table_id[:16]}")


@cli.command(short_help="Summary of an h3 table (camera, range, residuals); --plot for a kernel montage.")
@click.argument("table", type=click.Path(exists=True, dir_okay=False))
@click.option("--plot", type=click.Path(dir_okay=False), default=None,
              help="Write a PNG montage of kernels across the range.")
def inspect(table, plot):
    """Human summary of an h3 table: camera, range, K, k, residuals, kernel statistics."""
    from dfdcal.table import build as h3
    from dfdcal.io.table import read_table, warnings

    t = read_table(table)
    click.echo(h3.summarize(t))
    for w in warnings(t):
        click.echo(f"note: {w}")
    if plot:
        h3.plot_montage(t, plot)
        click.echo(f"wrote {plot}")


@cli.command(short_help="Check a table against every MUST of the format spec (exit 0/1).")
@click.argument("table", type=click.Path(dir_okay=False))
def validate(table):
    """Check every MUST of docs/table-format.md and the checksums: exit 0 if valid, else 1."""
    from dfdcal.io.table import validate as check

    problems = check(table)
    for p in problems:
        click.echo(f"{table}: {p}")
    if problems:
        click.echo(f"{table}: INVALID ({len(problems)} violation(s))")
        sys.exit(1)
    click.echo(f"{table}: valid h3 table (format 1.x)")


@cli.command(short_help="Depth map from two images (small aperture, large aperture) and a table.")
@click.argument("table", type=click.Path(dir_okay=False))
@click.argument("image1", type=click.Path(dir_okay=False))
@click.argument("image2", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Depth map in metres: float32 TIFF (.tif/.tiff) or .npy; NaN = no estimate.")
@click.option("--method", type=click.Choice(["ratio", "equalize", "inverse-filter"]),
              default=None,
              help="equalize: i1*h2 vs i2*h1 (default: the most accurate, "
                   "docs/runtime-methods.md); ratio: eq. (72) with the table's h3; "
                   "inverse-filter: the paper's baseline, eq. (41)-(62).")
@click.option("--confidence", type=click.Path(dir_okay=False), default=None,
              help="Also write the confidence map in [0, 1] (float32 TIFF or .npy).")
@click.option("--preview", type=click.Path(dir_okay=False), default=None,
              help="Also write a colour-mapped PNG of the depth with a colour bar in metres.")
@click.option("--window", type=int, default=None,
              help="Window side N in pixels, larger than the kernels [default: 2k + 1; 64 for "
                   "inverse-filter].")
@click.option("--response", default="linear", show_default=True,
              help="Camera response of both frames: linear, srgb or gamma:<g>.")
@click.option("--black-level", type=float, default=0.0, show_default=True,
              help="Black level in DN, subtracted before linearizing.")
@click.option("--white-level", type=float, default=None,
              help="White level in DN [default: 255 if every pixel is <= 255, else 65535]; "
              "matters for srgb/gamma responses (e.g. 4095 for 12-bit data in 16-bit files).")
def depth(table, image1, image2, output, method, confidence, preview, window, response,
          black_level, white_level):
    """Depth map from IMAGE1 (smaller aperture, the table's f_number_1) and IMAGE2 (larger
    aperture) with an h3 TABLE from `dfdcal build-table`."""
    from pathlib import Path

    import numpy as np
    from tqdm import tqdm

    from dfdcal.depth.run import run_depth, write_preview
    from dfdcal.io.images import write_float_map

    for opt, path, exts in (("-o", output, (".tif", ".tiff", ".npy")),
                            ("--confidence", confidence, (".tif", ".tiff", ".npy")),
                            ("--preview", preview, (".png",))):
        if path and Path(path).suffix.lower() not in exts:
            raise InputError(f"{opt} {path}: the file name must end in {' or '.join(exts)}")
    bars = []

    def progress(done, total):      # the bar appears once the inputs are validated
        if not bars:
            bars.append(tqdm(total=total, desc="depth", unit="tile", file=sys.stderr,
                             leave=False))
        bars[0].update(done - bars[0].n)

    try:
        run = run_depth(table, image1, image2, method, window, response, black_level,
                        white_level, progress=progress)
    finally:
        for b in bars:
            b.close()
    for w in run.warnings:
        click.echo(f"dfdcal: warning: {w}", err=True)
    r = run.result
    write_float_map(output, r.depth)
    if confidence:
        write_float_map(confidence, r.confidence)
    if preview:
        write_preview(preview, r.depth, f"{Path(image1).name}: {r.method}, window {r.window}")
    ok = np.isfinite(r.depth)
    rng = f", {np.nanmin(r.depth):.3f}-{np.nanmax(r.depth):.3f} m" if ok.any() else ""
    click.echo(f"wrote {output}: {r.depth.shape[1]}x{r.depth.shape[0]}, method {r.method}, "
               f"window {r.window}, {100 * ok.mean():.1f} % of pixels with depth{rng}, "
               f"{int(r.at_end[ok].sum())} at a table end")


@cli.command(short_help="Printable edge chart for a max blur: PDF, PNG, spec.")
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--width-mm", type=float, required=True, help="Chart width (printed size).")
@click.option("--height-mm", type=float, required=True, help="Chart height (printed size).")
@click.option("--dpi", type=int, default=600, show_default=True, help="Resolution of chart.png.")
@click.option("--slant-deg", type=float, default=5.0, show_default=True,
              help="Rotation of the edges from the image axes (ISO 12233 uses about 5).")
@click.option("--max-blur-px", type=float, default=None,
              help="Largest blur radius to design for [default: the largest `dfdcal plan` "
              "predicts over the calibration distances at the larger aperture].")
@camera_options
def target(out_dir, width_mm, height_mm, dpi, slant_deg, max_blur_px, focal_length_mm, focus_m,
           f1, f2, pixel_um, near, far):
    """Printable slanted-edge chart: chart.pdf (vector, 100 %), chart.png, chart.yaml.

    The chart is made for a maximum blur radius: its edges are long enough, and far enough
    from each other, the markers and the border (edge strips of 2.25 R + 4 px, clearance
    R more), to measure the whole blur at the distance where the camera options put the
    largest blur (the near end of the calibration distances, at the larger aperture). The
    chart must be fully in view there; the command prints its size in pixels.
    """
    from dfdcal.measure.chart import design_for_camera, write_chart

    cam = make_camera(focal_length_mm, focus_m, f1, f2, pixel_um)
    design = design_for_camera(cam, near, far, width_mm, height_mm, slant_deg, dpi, max_blur_px)
    spec = write_chart(out_dir, design)
    w, h = spec["size_px_at_intended_distance"]
    click.echo(f"wrote chart.pdf, chart.png, chart.yaml to {out_dir}: {spec['chart_id']}, "
               f"{len(spec['rectangles'])} rectangles, {len(spec['edges'])} edges, markers "
               f"{[m['id'] for m in spec['markers']]} ({spec['aruco_dictionary']})")
    click.echo(f"designed for blur radius {spec['max_blur_radius_px']:.1f} px at "
               f"{spec['intended_distance_m']:.3f} m, where the chart spans {w:.0f} x {h:.0f} px "
               f"({spec['mm_per_px']:.3f} mm/px); print chart.pdf at 100 % and check its scale bar")


@cli.command(short_help="Edge ESF/LSF/MTF of every capture -> measurements.h5.")
@click.argument("manifest", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), default="measurements.h5",
              show_default=True, help="Measurements file (docs/measurements-format.md).")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False), default=None,
              help="Write a PNG per capture (edge regions, ESF, LSF, MTF) into this folder.")
@click.option("--skip-bad", is_flag=True,
              help="Report and leave out captures that cannot be measured instead of stopping.")
@click.option("--channel", type=click.Choice(["luma", "r", "g", "b"]), default="luma",
              show_default=True, help="Colour frames: luminance or one channel.")
def measure(manifest, output, plots_dir, skip_bad, channel):
    """Slanted-edge ESF -> LSF -> MTF of every edge of every capture -> measurements.h5."""
    from dfdcal.io.measurements import write_measurements
    from dfdcal.measure.edge import measure_manifest

    res = measure_manifest(manifest, channel, plots_dir, skip_bad, progress=True,
                           log=lambda m: click.echo(m, err=True))
    write_measurements(output, res.measurements)
    click.echo(res.table())
    click.echo(f"wrote {output}")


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
    from tqdm import tqdm

    from dfdcal.fit.run import fit_file

    bars = []                     # the emcee bar appears when sampling starts

    def progress(done, total, what):
        if not bars:
            bars.append(tqdm(total=total, desc=what, file=sys.stderr, leave=False))
        bars[0].update(done - bars[0].n)

    try:
        out = fit_file(measurements, output, model, walkers, steps, seed, global_opt, local_opt,
                       wavelength_nm * 1e-9, _command_line(click.get_current_context()),
                       progress=progress)
    finally:
        for bar in bars:
            bar.close()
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


@cli.command(short_help="The whole pipeline on a simulated camera, scored against the paper.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="dfdcal-demo",
              show_default=True, help="Folder for every artifact (captures, h5 files, previews).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every noisy frame.")
def demo(out_dir, seed):
    """Run the whole pipeline on a simulated camera and score it against the paper."""
    from dfdcal.demo import run_demo

    run_demo(out_dir, seed=seed, log=lambda m: click.echo(m, err=False))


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
