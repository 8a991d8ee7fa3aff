"""Depth error of each table source x lens variant x scene, beside the true-PSF table.

Every lens variant (dfdcal.simulate.lenses: spherical aberration of both signs and two
strengths, longitudinal colour and an apodized Gaussian-ish lens, all rendered by the 2-D
pupil-diffraction path of dfdcal.simulate.pupil, plus the radial bright-rim lens) photographs
three scenes on the reference camera (640 x 480, sensor noise, 4 frames, vignetting 0.1):

- slanted: the alphabet sheet receding from 0.95 m (left) to 0.80 m (right), sec. III-A;
- texture: the same plane with a 1/f noise texture (a natural-image spectrum);
- step: a near textured plane occluding a far one (sec. III-B).

Each scene is scored (rms % of distance over the pixels with an estimate, default runtime
settings) with every table source in TABLE_SOURCES. The oracle is the table built from the
lens's own PSFs (dfdcal.table.oracle): the floor a calibrated table is measured against
(issue 11). Fitted families add their sources to TABLE_SOURCES: a callable
(lens, work_dir) -> table file path. Writes docs/lens-models.md and
docs/img/lens-models-bias.png.

    python benchmarks/lens_models.py [--variants sa+1.5,rim] [--entries 64] [--jobs 2]

Variants are independent and run in ``--jobs`` worker processes (default 2, one per core).
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dfdcal.depth.runtime as runtime  # noqa: E402
import dfdcal.simulate as simulate  # noqa: E402
from dfdcal.depth.evaluate import depth_error  # noqa: E402
from dfdcal.io.table import write_table  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE  # noqa: E402
from dfdcal.plots.lens_models import write_bias_plot  # noqa: E402
from dfdcal.simulate.lenses import simulated_lens  # noqa: E402
from dfdcal.table.oracle import true_psf_table  # noqa: E402

NEAR, FAR = REFERENCE_RANGE
SHAPE = (480, 640)
VARIANTS = ("sa+0.5", "sa-0.5", "sa+1.5", "sa-1.5", "lca", "apodized", "rim")
SCENES = ("slanted", "texture", "step")
#: Corner fall-off of the simulated images (as in docs/runtime-methods.md).
VIGNETTING = 0.1
#: Depth bins of the bias-vs-depth plot over the slanted plane's range.
BIAS_BINS = 10
#: 1/f noise texture: amplitude spectrum ~ 1/f above a low cut (cycles/px) that keeps the
#: field from being one blob, rescaled to reflectances 0.1-0.9 (a printed natural image).
NOISE_LOW_CUT = 1.0 / 64.0


def noise_texture(shape, seed: int = 0) -> np.ndarray:
    """A 1/f-spectrum random reflectance in [0.1, 0.9] (natural images fall off as 1/f)."""
    rng = np.random.default_rng(seed)
    fy, fx = np.fft.fftfreq(shape[0])[:, None], np.fft.rfftfreq(shape[1])[None, :]
    amp = 1.0 / np.maximum(np.hypot(fx, fy), NOISE_LOW_CUT)
    spec = amp * (rng.normal(size=amp.shape) + 1j * rng.normal(size=amp.shape))
    field = np.fft.irfft2(spec, s=shape)
    lo, hi = np.percentile(field, [1, 99])
    return 0.1 + 0.8 * np.clip((field - lo) / (hi - lo), 0.0, 1.0)


def scene(kind: str, seed: int = 0):
    """(radiance, depth map to render, occluders, true depth map) of a benchmark scene."""
    if kind == "texture":
        depth = simulate.slanted_plane_depth(SHAPE, FAR, NEAR)
        return noise_texture(SHAPE, seed), depth, (), depth
    return simulate.scene_truth(kind, SHAPE, seed, NEAR, FAR)


def oracle_source(lens, work: Path, entries: int) -> Path:
    """The true-PSF table of ``lens`` (dfdcal.table.oracle), written to ``work``."""
    return write_table(work / "true-psf.h5", true_psf_table(lens, NEAR, FAR, entries=entries))


#: Column label -> callable (lens, work_dir, entries) -> table file.
TABLE_SOURCES = {"true PSF": oracle_source}


def score_variant(name: str, entries: int, seed: int = 0):
    """Rows (variant, scene, source, DepthError, seconds) and the slanted-plane bias curves."""
    lens = simulated_lens(REFERENCE_CAMERA, name)
    rows, bias = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        tables = {label: runtime.load_table(src(lens, Path(tmp), entries))
                  for label, src in TABLE_SOURCES.items()}
        t_tables = time.perf_counter() - t
        for kind in SCENES:
            rad, depth, occ, truth = scene(kind, seed)
            t = time.perf_counter()
            i1, i2 = simulate.simulate_pair(rad, depth, lens, simulate.Sensor(),
                                            np.random.default_rng(seed), 4, occ, VIGNETTING)
            t_render = time.perf_counter() - t
            for label, table in tables.items():
                r = runtime.estimate_depth(table, i1, i2)
                e = depth_error(r.depth, truth, NEAR, FAR)
                rows.append((name, kind, label, e, t_render))
                print(name, kind, label, e.row(), f"render {t_render:.0f}s", file=sys.stderr)
                if kind in ("slanted", "texture"):
                    ok = np.isfinite(r.depth)
                    bias[(kind, f"{name} / {label}")] = binned_median(
                        truth[ok], 1e3 * (r.depth[ok] - truth[ok]),
                        np.linspace(NEAR, FAR, BIAS_BINS + 1))
    print(f"{name}: tables {t_tables:.0f}s", file=sys.stderr)
    return rows, bias


def binned_median(truth: np.ndarray, error: np.ndarray, edges: np.ndarray):
    """(bin centres, median error per bin; NaN for empty bins)."""
    centres = 0.5 * (edges[1:] + edges[:-1])
    idx = np.digitize(truth, edges) - 1
    med = np.array([np.median(error[idx == i]) if np.any(idx == i) else np.nan
                    for i in range(len(centres))])
    return centres, med


def report(rows, entries: int, seconds: float) -> str:
    sources = list(TABLE_SOURCES)
    lines = ["# PSF models against lens variants: depth error beside the true-PSF table", "",
             "Generated by `python benchmarks/lens_models.py` (do not edit by hand).", "",
             "Reference camera (50 mm, focus 1 m, f/2 and f/1.3, 12 um pixels), 640x480, sensor "
             f"noise, 4 frames averaged, vignetting {VIGNETTING}. Lens variants from "
             "`dfdcal.simulate.lenses` (`dfdcal simulate --psf NAME`): `sa+-0.5`, `sa+-1.5` = "
             "W040 of +-0.5 / +-1.5 waves (550 nm) at f/1.3, scaled as (N_ref/N)^4 at f/2; `lca` = "
             "longitudinal colour, 20 um of focus shift per 100 nm; `apodized` = Gaussian pupil "
             "apodization (sd 0.5 pupil radii), a Gaussian-ish defocus PSF; all rendered by 2-D "
             "scalar diffraction of the pupil over 7 wavelengths 450-650 nm "
             "(`dfdcal.simulate.pupil`, docs/optics.md); `rim` = the radial bright-rim lens "
             "(`RimLens`). Scenes: the slanted alphabet sheet (0.95 -> 0.80 m), the same plane "
             "with a 1/f noise texture, and the step scene (a near plane occluding a far one). "
             f"Tables: {entries} entries over 0.80-0.95 m, default regularization; `true PSF` = "
             "the oracle, built from the PSFs the images were rendered with "
             "(`dfdcal.table.oracle.true_psf_table`). Runtime defaults (`dfdcal depth`); rms over "
             "every pixel with an estimate.", "",
             "rms % of distance (coverage):", "",
             "| lens | scene | " + " | ".join(sources) + " |",
             "|---|---|" + "---|" * len(sources)]
    cells = {(v, s, src): e for v, s, src, e, _ in rows}
    for v in dict.fromkeys(r[0] for r in rows):
        for s in SCENES:
            vals = [cells.get((v, s, src)) for src in sources]
            lines.append(f"| {v} | {s} | " + " | ".join(
                f"{e.rms_distance_pct:.3f} ({100 * e.coverage:.0f} %)" if e else "-" for e in vals)
                + " |")
    lines += ["", "Median depth error against true depth (slanted and texture scenes):", "",
              "![bias vs depth](img/lens-models-bias.png)", "",
              f"Total run time {seconds / 60:.1f} min (2-core machine shared with other jobs)."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--entries", type=int, default=64)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "lens-models.md")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows, curves = [], {}
    names = args.variants.split(",")
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(score_variant, names, [args.entries] * len(names)))
    for r, b in results:
        rows += r
        for (kind, label), c in b.items():
            curves.setdefault(kind, {})[label] = c
    write_bias_plot(args.out.parent / "img" / "lens-models-bias.png", curves,
                    "median error of the true-PSF table's depth")
    args.out.write_text(report(rows, args.entries, time.perf_counter() - t0))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
