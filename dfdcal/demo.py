"""`dfdcal demo`: the whole pipeline on a simulated camera, scored in the paper's metrics.

1. a chart for the reference camera (``dfdcal target``);
2. calibration captures at the plan's 11 distances, both f-numbers, 4 noisy frames each,
   through a lens that is *outside* every fitted family (a pillbox with a bright rim and a
   growing Gaussian, with aperture-dependent vignetting) -- the fits must cope, as with a
   real lens;
3. ``measure`` -> ``fit`` (model comparison; and the non-parametric ``measured`` model) ->
   ``build-table`` for both, like the paper's geometric-optics and experimentally derived
   tables (sec. III-A-2);
4. depth on the paper's scenes: the slanted alphabet sheet (sec. III-A) and the scene with
   a shadow edge, an occlusion edge and a printed grey ramp edge (sec. III-B), by the table
   runtime (eq. 72 and blur equalization) and by constrained inverse filtering (eq. 41-62);
5. a results table in the paper's two metrics beside the paper's own figures.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dfdcal.depth.evaluate import PAPER, DepthError, depth_error
from dfdcal.optics.lens import AberratedLens
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE, plan_range
from dfdcal.simulate.campaign import Sensor, edges_scene, simulate_calibration, simulate_scene

#: Methods scored on every scene: (table label, depth method).
METHODS = (("measured", "equalize"), ("measured", "ratio"), ("parametric", "equalize"),
           ("parametric", "ratio"), ("measured", "inverse-filter"))
#: Points per edge in the various-edges scene, as in the paper's Tables II-III.
EDGE_POINTS = 11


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
    if method == "inverse-filter":
        return "inverse filtering (eq. 52, 62)"
    return f"table {table if table == 'measured' else family}, {method}"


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


def run_demo(out_dir, seed: int = 0, log=print, progress: bool = True,
             image_shape=(480, 640), scene_frames: int = 16) -> DemoReport:
    """Run the pipeline into ``out_dir``; returns the scores (see module docstring)."""
    import tifffile
    from tqdm import tqdm

    from dfdcal.depth.run import run_depth, write_preview
    from dfdcal.fit.run import fit_file
    from dfdcal.plots.fit import write_plots
    from dfdcal.table.build import build_table, open_source
    from dfdcal.io.images import write_float_map
    from dfdcal.io.measurements import write_measurements
    from dfdcal.measure.edge import measure_manifest
    from dfdcal.io.table import write_table
    from dfdcal.measure.chart import design_for_camera, write_chart

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cam, (near, far) = REFERENCE_CAMERA, REFERENCE_RANGE
    lens = AberratedLens(cam)
    sensor = Sensor()
    vignetting = 0.08
    t = time.perf_counter()
    report = DemoReport(out, family="")

    log(f"dfdcal demo: reference camera {cam.focal_length_m * 1e3:g} mm, focus "
        f"{cam.focus_distance_m:g} m, f/{cam.f_numbers[0]:g} and f/{cam.f_numbers[1]:g}, "
        f"range {near}-{far} m; simulated lens: {lens.family} (outside the fitted families)")
    write_chart(out / "chart", design_for_camera(cam, near, far, 100.0, 75.0, 5.0, 300))
    plan = plan_range(cam, near, far)
    manifest = simulate_calibration(out / "captures", out / "chart" / "chart.yaml", lens,
                                    plan.calibration_distances_m, sensor=sensor, n_frames=4,
                                    seed=seed, image_shape=image_shape, progress=progress,
                                    vignetting=vignetting)
    t = _stage(report, "simulate calibration", log, t)

    meas = measure_manifest(manifest, plots_dir=out / "plots" / "measure", progress=progress,
                            log=lambda m: None)
    write_measurements(out / "measurements.h5", meas.measurements)
    t = _stage(report, "measure", log, t)

    fits = {}
    for label, model in (("parametric", "auto"), ("measured", "measured")):
        path = out / f"psf_{label}.h5"
        bars = []                 # the emcee bar appears when sampling starts

        def fit_progress(done, total, what):
            if not bars:
                bars.append(tqdm(total=total, desc=what, leave=False))
            bars[0].update(done - bars[0].n)

        res = fit_file(out / "measurements.h5", path, model, seed=seed,
                       progress=fit_progress if progress else None,
                       command_line=f"dfdcal fit measurements.h5 -o {path.name} --model {model}")
        for bar in bars:
            bar.close()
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
        src = open_source(str(path))
        table = build_table(src.lens, near, far, source_sha256=src.source_sha256,
                            provenance={"family": src.family, "command_line":
                                        f"dfdcal build-table {path.name} -o table_{label}.h5 "
                                        f"--near {near} --far {far}"}, progress=progress)
        tables[label] = write_table(out / f"table_{label}.h5", table)
    t = _stage(report, "build tables", log, t)

    bands = edges_scene(image_shape, near, far, seed)[4]
    for scene in ("slanted", "edges"):
        paths = simulate_scene(out / "scenes" / scene, scene, lens, sensor, scene_frames, seed,
                               image_shape, vignetting, near, far)
        truth = tifffile.imread(paths["depth_true"])
        report.truth[scene] = truth
        for tab, method in METHODS:
            run = run_depth(tables[tab], paths["image1"], paths["image2"], method=method)
            res = run.result
            report.maps[(scene, tab, method)] = res.depth
            stem = out / "scenes" / scene / f"depth_{tab}_{method}"
            write_float_map(stem.with_suffix(".tiff"), res.depth)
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
    plot_depth_vs_expected(report, out / "plots" / "depth_vs_expected.png")
    report.artifacts = {"tables": tables, "psf": fits, "results": out / "results.txt",
                        "plot": out / "plots" / "depth_vs_expected.png"}
    log(report.table())
    log(f"total {sum(report.timings.values()):.1f} s; artifacts in {out}")
    return report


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


def plot_depth_vs_expected(report: DemoReport, path) -> None:
    """Depth across the slanted sheet vs the expected depth (the paper's Figs. 6-8): per
    image column the median estimate and its 10-90 % band, the expected depth dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dfdcal.io.atomic import atomic_path

    truth = report.truth["slanted"][0]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
    cols = np.arange(truth.size)
    for (scene, tab, method), depth in report.maps.items():
        if scene != "slanted":
            continue
        with warnings.catch_warnings():  # all-NaN columns (outside the windows) are expected
            warnings.simplefilter("ignore", RuntimeWarning)
            q10, q50, q90 = np.nanpercentile(depth, [10, 50, 90], axis=0)
        line, = ax.plot(cols, q50, lw=1.2, label=_label(tab, method, report.family))
        ax.fill_between(cols, q10, q90, color=line.get_color(), alpha=0.15, lw=0)
    ax.plot(cols, truth, "k--", lw=1.5, label="expected depth")
    ax.set_xlabel("image column [px] (sheet slants from far at the left to near at the right)")
    ax.set_ylabel("depth [m]")
    ax.set_title("slanted alphabet sheet: median depth per column, 10-90 % band")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
