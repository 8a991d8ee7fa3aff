"""`dfdcal demo`: the whole pipeline on a simulated camera, scored in the paper's metrics.

1. a chart for the reference camera (``dfdcal target``);
2. calibration captures at the plan's 11 distances, both f-numbers, 4 noisy frames each,
   through a lens rendered by the independent 2-D pupil-FFT path (dfdcal.simulate.pupil;
   by default DEMO_LENS: spherical aberration and longitudinal colour, with
   aperture-dependent vignetting) that shares no code with the fitted families -- the fits
   must cope, as with a real lens;
3. ``measure`` -> ``fit`` (model comparison; and the non-parametric ``measured`` model) ->
   ``build-table`` for both, like the paper's geometric-optics and experimentally derived
   tables (sec. III-A-2); and the oracle table from the lens's own PSFs
   (dfdcal.table.oracle), the floor any calibrated table is measured against;
4. depth on the paper's scenes: the slanted alphabet sheet (sec. III-A) and the scene with
   a shadow edge, an occlusion edge and a printed grey ramp edge (sec. III-B), by the table
   runtime (eq. 72 and blur equalization) and by constrained inverse filtering (eq. 41-62);
5. a results table in the paper's two metrics beside the paper's own figures, and the
   calibration's HTML page (`dfdcal report`, ``report.html``).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dfdcal.depth.evaluate import PAPER, DepthError, depth_error
from dfdcal.io.atomic import output_dir
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE
from dfdcal.optics.plan import plan_range
from dfdcal.simulate import Sensor, edges_scene, simulate_calibration, simulate_scene
from dfdcal.simulate.lenses import simulated_lens

#: The demo's default lens (dfdcal.simulate.lenses): 0.5 waves of spherical aberration at
#: f/1.3 and 40 um of longitudinal colour over 450-650 nm, a lens no fitted family is built
#: from (issue 11); `dfdcal demo --lens` takes any other name of the registry.
DEMO_LENS = "sa+0.5+lca"
#: Table label of the oracle table built from the simulated lens's own PSFs.
ORACLE = "true PSFs"

#: Methods scored on every scene: (table label, depth method).
METHODS = (("measured", "equalize"), ("measured", "ratio"), ("parametric", "equalize"),
           ("parametric", "ratio"), (ORACLE, "equalize"), (ORACLE, "ratio"),
           ("measured", "inverse-filter"))
#: Folders the demo lays out inside its output folder (the leaves are made by each stage).
DEMO_FOLDERS = ("plots", "scenes")
#: Points per edge in the various-edges scene, as in the paper's Tables II-III.
EDGE_POINTS = 11
#: Corner fall-off of the demo's images (aperture-dependent in the renderer).
VIGNETTING = 0.08
#: Chart design for the reference camera: 100 x 75 mm, 5 mm edges, 300 dpi.
CHART_SIZE_MM, CHART_EDGE_MM, CHART_DPI = (100.0, 75.0), 5.0, 300


@dataclass
class DemoReport:
    out_dir: Path
    family: str                          # the parametric family the comparison chose
    scores: dict = field(default_factory=dict)   # (scene, row, table, method) -> DepthError
    timings: dict = field(default_factory=dict)  # stage -> seconds
    artifacts: dict = field(default_factory=dict)
    maps: dict = field(default_factory=dict)     # (scene, table, method) -> depth map
    truth: dict = field(default_factory=dict)    # scene -> true depth map

    def table(self) -> str:
        """The results beside the paper's figures (Table II, Table III, 1.3 % / 7.4 %)."""
        lines = [f"{'scene / edge':<22} {'method':<32} {'%range':>7} {'%dist':>7} {'points':>6} "
                 f"{'cover':>6}   paper (%range, %dist)"]
        for (scene, row, tab, method), err in self.scores.items():
            lines.append(f"{row:<22} {_label(tab, method, self.family):<32} {err.row()}   "
                         f"{_paper(scene, row, method)}")
        return "\n".join(lines)


def _label(table: str, method: str, family: str) -> str:
    """The method column of the results table."""
    if method == "inverse-filter":
        return "inverse filtering (eq. 52, 62)"
    return f"table {family if table == 'parametric' else table}, {method}"


def _paper(scene: str, row: str, method: str) -> str:
    if scene == "alphabet":
        key = "inverse filtering" if method == "inverse-filter" else "table, measured operators"
        v = PAPER["alphabet"][key]
    else:
        v = PAPER["Table II (inverse filtering)" if method == "inverse-filter"
                  else "Table III (table method)"][row]
    return "no valid result" if v is None else f"{v[0]:.2f}, {v[1]:.2f}"


def edge_points(shape, bands: dict, window: int) -> dict:
    """EDGE_POINTS evaluation pixels on each vertical edge at the image centre column,
    spread over the rows whose windows stay inside that edge's band."""
    h, w = shape
    out = {}
    for name, (rows, _) in bands.items():
        lo, hi = rows.start + window // 2, min(rows.stop, h) - window // 2 - 1
        ys = np.linspace(lo, hi, EDGE_POINTS).round().astype(int) if hi > lo else \
            np.full(EDGE_POINTS, (rows.start + rows.stop) // 2)
        mask = np.zeros(shape, bool)
        mask[ys, w // 2] = True
        out[name] = mask
    return out


def _stage(report, name, log, t0):
    report.timings[name] = time.perf_counter() - t0
    log(f"[{sum(report.timings.values()):6.1f} s] {name} done in {report.timings[name]:.1f} s")
    return time.perf_counter()


@contextlib.contextmanager
def silent_bar(desc, unit="it", **_):
    """The default ``bar`` of :func:`run_demo`: no progress callback, no notes."""
    yield None, None


def run_demo(out_dir, seed: int = 0, log=print, bar=silent_bar,
             image_shape=(480, 640), scene_frames: int = 16, lens: str = DEMO_LENS) -> DemoReport:
    """Run the pipeline into ``out_dir``; returns the scores (see module docstring).

    ``bar(desc, unit, leave=...)`` is a context manager yielding ``(progress, note)`` for one
    stage (the CLI passes :func:`dfdcal.cli.bars.progress_bar`; the default is silent).
    ``lens`` names the simulated lens (dfdcal.simulate.lenses.SIMULATED_LENSES).
    """
    import tifffile

    from dfdcal.depth.run import run_depth
    from dfdcal.fit.run import fit_file
    from dfdcal.io.depthmaps import map_metadata, write_map
    from dfdcal.io.measurements import write_measurements
    from dfdcal.measure.capture import measure_manifest
    from dfdcal.plots.demo import plot_depth_vs_expected
    from dfdcal.plots.depth import write_preview
    from dfdcal.plots.fit import write_plots
    from dfdcal.plots.measure import plot_captures
    from dfdcal.plots.report import write_report
    from dfdcal.table.request import TableRequest, build_table_file

    out = output_dir(out_dir)
    for sub in DEMO_FOLDERS:          # the demo's own layout inside the folder it was given
        (out / sub).mkdir(exist_ok=True)
    cam, (near, far) = REFERENCE_CAMERA, REFERENCE_RANGE
    lens_name, lens = lens, simulated_lens(cam, lens)
    sensor = Sensor()
    t = time.perf_counter()
    report = DemoReport(out, family="")

    log(f"dfdcal demo: reference camera {cam.focal_length_m * 1e3:g} mm, focus "
        f"{cam.focus_distance_m:g} m, f/{cam.f_numbers[0]:g} and f/{cam.f_numbers[1]:g}, "
        f"range {near}-{far} m; simulated lens: {lens_name} (rendered by a path that "
        "shares no code with the fitted families)")
    with bar("simulate captures", "capture") as (progress, _):
        manifest = simulate_chart_captures(out, lens, sensor, seed, image_shape, progress)
    t = _stage(report, "simulate calibration", log, t)

    with bar("measure captures", "capture") as (progress, notes):
        meas = measure_manifest(manifest, keep_images=True, progress=progress, log=notes)
    plot_captures(out / "plots" / "measure", meas)
    write_measurements(out / "measurements.h5", meas.measurements)
    t = _stage(report, "measure", log, t)

    fits = {}
    for label, model in (("parametric", "auto"), ("measured", "measured")):
        path = out / f"psf_{label}.h5"
        with bar(None, leave=False) as (progress, _):    # the emcee bar names its stage
            res = fit_file(out / "measurements.h5", path, model, seed=seed, progress=progress,
                           command_line=f"dfdcal fit measurements.h5 -o {path.name} --model {model}")
        res.report.append("plots: " + ", ".join(
            str(p) for p in write_plots(res, out / "plots" / f"fit_{label}")))
        fits[label] = path
        if label == "parametric":
            report.family = res.record.family
            for line in res.report:
                log("  " + line)
    t = _stage(report, "fit", log, t)

    tables = {}
    for label, path in fits.items():
        tables[label] = out / f"table_{label}.h5"
        with bar("h3 entries", "entry") as (progress, _):
            build_table_file(TableRequest(str(path), str(tables[label]), near, far),
                             progress=progress)
    tables[ORACLE] = out / "table_true_psf.h5"
    with bar("h3 entries (true PSFs)", "entry") as (progress, _):
        write_oracle_table(lens, fits["measured"], tables[ORACLE], near, far, progress)
    t = _stage(report, "build tables", log, t)

    bands = edges_scene(image_shape, near, far, seed)[4]
    for scene in ("slanted", "edges"):
        paths = simulate_scene(out / "scenes" / scene, scene, lens, sensor, scene_frames, seed,
                               image_shape, VIGNETTING, near, far)
        truth = tifffile.imread(paths["depth_true"])
        report.truth[scene] = truth
        for tab, method in METHODS:
            run = run_depth(tables[tab], paths["image1"], paths["image2"], method=method)
            res = run.result
            report.maps[(scene, tab, method)] = res.depth
            stem = out / "scenes" / scene / f"depth_{tab.replace(' ', '_')}_{method}"
            write_map(stem.with_suffix(".tiff"), res.depth, map_metadata("depth", "m", run.table.table_id))
            write_preview(stem.with_suffix(".png"), res.depth, f"{scene}: {_label(tab, method, report.family)}")
            if scene == "slanted":
                report.scores[("alphabet", "alphabet sheet", tab, method)] = \
                    depth_error(res.depth, truth, near, far)
            else:
                pts = edge_points(image_shape, bands, res.window)
                errs = []
                for name, mask in pts.items():
                    e = depth_error(res.depth, np.where(mask, bands[name][1], truth), near, far, mask)
                    report.scores[("edges", name, tab, method)] = e
                    errs.append(e)
                report.scores[("edges", "total", tab, method)] = _pool(errs)
        t = _stage(report, f"depth on the {scene} scene", log, t)

    (out / "results.txt").write_text(report.table() + "\n")
    plot_depth_vs_expected(report, out / "plots" / "depth_vs_expected.png", _label)
    with bar("report: overlays", "capture") as (progress, _):
        page = write_report(out, progress=progress)
    report.artifacts = {"tables": tables, "psf": fits, "results": out / "results.txt",
                        "plot": out / "plots" / "depth_vs_expected.png", "report": page.path}
    log(report.table())
    log(f"total {sum(report.timings.values()):.1f} s; artifacts in {out}, the calibration's "
        f"page in {page.path}")
    return report


def simulate_chart_captures(out_dir, lens, sensor, seed: int = 0, image_shape=(480, 640),
                            progress=None, near_m: float = REFERENCE_RANGE[0],
                            far_m: float = REFERENCE_RANGE[1], vignetting: float = VIGNETTING) -> Path:
    """The demo's calibration path up to the photographs: a chart for the lens's camera
    (``dfdcal target``) in ``out_dir/chart``, rendered through ``lens`` at the plan's
    calibration distances for both f-numbers, 4 noisy frames each, into
    ``out_dir/captures``. Returns the manifest (the input of ``dfdcal measure``)."""
    from dfdcal.measure.chart import design_for_camera, write_chart
    from dfdcal.plots.chart import write_chart_pdf

    out = Path(out_dir)
    cam = lens.camera
    chart = write_chart(out / "chart", design_for_camera(cam, near_m, far_m, *CHART_SIZE_MM,
                                                          CHART_EDGE_MM, CHART_DPI))
    write_chart_pdf(out / "chart" / chart["pdf"], chart)
    plan = plan_range(cam, near_m, far_m)
    return simulate_calibration(out / "captures", out / "chart" / "chart.yaml", lens,
                                plan.calibration_distances_m, sensor=sensor, n_frames=4,
                                seed=seed, image_shape=image_shape, vignetting=vignetting,
                                progress=progress)


def write_oracle_table(lens, psf_path, out_path, near_m: float, far_m: float, progress=None):
    """Write the true-PSF table of ``lens`` (dfdcal.table.oracle) with the build-table defaults
    and the capture settings of the calibration fit at ``psf_path`` (the same sensor took
    the scenes), so the runtime reads the scene images as it does for the fitted tables."""
    from dfdcal.io.table import write_table
    from dfdcal.table.oracle import true_psf_table
    from dfdcal.table.source import open_source

    table = true_psf_table(lens, near_m, far_m, progress=progress)
    table.capture = open_source(str(psf_path)).capture
    return write_table(out_path, table)


def _pool(errs: list[DepthError]) -> DepthError:
    """Combine per-edge rms errors into the rms over all their points."""
    ok = [e for e in errs if e.n_points > 0]
    n = sum(e.n_points for e in ok)
    if not n:
        return DepthError(float("nan"), float("nan"), 0, 0.0)
    rr = np.sqrt(sum(e.rms_range_pct**2 * e.n_points for e in ok) / n)
    rd = np.sqrt(sum(e.rms_distance_pct**2 * e.n_points for e in ok) / n)
    cover = n / (EDGE_POINTS * len(errs))
    return DepthError(float(rr), float(rd), n, cover)
