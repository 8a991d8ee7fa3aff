"""Accuracy and coverage of the depth runtime with a perfect table: which compared region,
window and confidence threshold should `dfdcal depth` use?

Lens variants of the independent renderer (dfdcal.simulate.lenses: spherical aberration
+0.5 and -1.5 waves, longitudinal colour, the bright-rim lens) photograph the scenes of
benchmarks/lens_models.py on the reference camera (640 x 480, sensor noise, 4 frames,
vignetting 0.1): the slanted alphabet sheet, the same plane with a 1/f texture and the step
(a near plane occluding a far one). Each is estimated with its own true-PSF table
(dfdcal.table.oracle), so the table is not the limit. Scored (rms % of distance, coverage =
share of the scored pixels with a depth; on the step the edge band, every pixel whose
largest window or its kernel support reaches across the step, is not scored):

- ``old``: the compared region of the previous runtime, (2 k + 1) - k + 1 = k + 2 pixels a
  side inside a 2 k + 1 window whose border of k pixels had no depth, threshold 0.1 (it is
  the present runtime at window k + 2 restricted to those pixels, with the per-window gain
  alone and no re-centring, as then);
- ``plain``: a literal full-window blur-equalization search (scipy fftconvolve and
  uniform_filter, integer argmin and parabola, no confidence) over the pixels whose whole
  window lies in the convolution domain, image 2 divided by the runtime's brightness field
  (``runtime.fit_gain_field``) -- an independent check of the runtime's cost;
- the runtime at windows N = k + 2, 1.25 k, 1.5 k and 2 k (the compared region is the whole
  window): its pixels with a whole window (``full``), and every pixel with confidence >= t
  for t = 0.1, 0.15, 0.2, 0.3 (partial windows at the border included, their confidence scaled
  by the share of the window they compare); ``unplaced``: at the default threshold, each
  window's estimate left where the texture puts it (``place=False``, dfdcal/depth/placement.py).

Writes docs/runtime-accuracy.md.

    python benchmarks/runtime_accuracy.py [--variants sa+0.5,rim] [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy import ndimage, signal

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from lens_models import SCENES, SHAPE, VIGNETTING, oracle_source, scene  # noqa: E402

import dfdcal.depth.runtime as runtime  # noqa: E402
import dfdcal.simulate as simulate  # noqa: E402
from dfdcal.depth.evaluate import depth_error  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE  # noqa: E402
from dfdcal.simulate.lenses import simulated_lens  # noqa: E402

NEAR, FAR = REFERENCE_RANGE
VARIANTS = ("sa+0.5", "sa-1.5", "lca", "rim")
#: Candidate windows as multiples of the kernel side k (k + 2 = the old compared region).
WINDOW_FACTORS = (1.25, 1.5, 2.0)
THRESHOLDS = (0.1, 0.15, 0.2, 0.3)
#: The previous runtime's threshold (and the reference for the ``old`` column).
OLD_THRESHOLD = 0.1


def windows(k: int) -> list[int]:
    return [k + 2] + [2 * int(round(f * k / 2)) + 1 for f in WINDOW_FACTORS]


def plain_depth(table, i1, i2, window: int) -> np.ndarray:
    """Literal full-window blur equalization: a = i1 (x) h2, b = i2 (x) h1 ('valid'), the
    window sums by uniform_filter, cost 1 - S_ab^2 / (S_aa S_bb), argmin + parabola; depth
    where the whole window lies in the convolution domain, NaN elsewhere."""
    k, K, n = table.h1.shape[-1], table.entries, window
    i2 = i2 / runtime.fit_gain_field(table, i1, i2).at()
    cost = np.stack([_plain_cost(i1, i2, table.h2[e], table.h1[e], n) for e in range(K)])
    j = np.argmin(cost, axis=0)
    take = lambda i: np.take_along_axis(cost, np.clip(i, 0, K - 1)[None], 0)[0]  # noqa: E731
    index = j + np.where((j > 0) & (j < K - 1),
                         np.clip(runtime.parabola_offset(take(j - 1), take(j), take(j + 1)),
                                 -0.5, 0.5), 0.0)
    depth = np.full(i1.shape, np.nan)
    h0, c = n // 2, k // 2
    inner = np.s_[h0 + c:h0 + c + cost.shape[1], h0 + c:h0 + c + cost.shape[2]]
    depth[inner] = 1.0 / np.interp(index, np.arange(K), 1.0 / table.depth_m)
    return depth


def _plain_cost(i1, i2, h2, h1, n):
    a = signal.fftconvolve(i1, h2, mode="valid")
    b = signal.fftconvolve(i2, h1, mode="valid")
    box = lambda x: ndimage.uniform_filter(x, n, mode="constant")  # noqa: E731
    h0 = n // 2
    sl = np.s_[h0:a.shape[0] - (n - 1 - h0), h0:a.shape[1] - (n - 1 - h0)]
    return (1.0 - box(a * b) ** 2 / (box(a * a) * box(b * b)))[sl]


def score_variant(name: str, entries: int = 64, seed: int = 0):
    """Rows (variant, scene, label, DepthError) for every candidate of the module docstring."""
    lens = simulated_lens(REFERENCE_CAMERA, name)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        table = runtime.load_table(oracle_source(lens, Path(tmp), entries))
    k = table.h2.shape[-1]
    H, W = SHAPE
    for kind in SCENES:
        rad, depth, occ, truth = scene(kind, seed)
        i1, i2 = simulate.simulate_pair(rad, depth, lens, simulate.Sensor(),
                                        np.random.default_rng(seed), 4, occ, VIGNETTING)
        scored = np.ones(SHAPE, bool)
        if kind == "step":                  # the edge band of the largest window
            band = windows(k)[-1] // 2 + k // 2
            scored[:, W // 2 - band:W // 2 + band + 1] = False
        err = lambda d: depth_error(d, truth, NEAR, FAR, scored)  # noqa: E731
        old_valid = np.zeros(SHAPE, bool)
        old_valid[k:H - k, k:W - k] = True  # the previous default window 2 k + 1 fits
        for n in windows(k):
            r = runtime.estimate_depth(table, i1, i2, window=n, threshold=0.0)
            if n == k + 2:
                o = runtime.estimate_depth(table, i1, i2, window=n, threshold=0.0,
                                           gain_degree=0, recentre=False, place=False)
                rows.append((name, kind, "old", n, err(
                    np.where(old_valid & (o.confidence >= OLD_THRESHOLD), o.depth, np.nan))))
            rows.append((name, kind, "full", n, err(np.where(r.partial, np.nan, r.depth))))
            for t in THRESHOLDS:
                rows.append((name, kind, f"t{t}", n,
                             err(np.where(r.confidence >= t, r.depth, np.nan))))
            u = runtime.estimate_depth(table, i1, i2, window=n, place=False)
            rows.append((name, kind, "unplaced", n, err(u.depth)))
            rows.append((name, kind, "plain", n, err(plain_depth(table, i1, i2, n))))
            print(name, kind, n, file=sys.stderr, flush=True)
    return rows, k


def report(results, seconds: float) -> str:
    lines = ["# Runtime accuracy and coverage with a perfect table", "",
             "Generated by `python benchmarks/runtime_accuracy.py` (do not edit by hand).", "",
             "True-PSF tables (64 entries, 0.80-0.95 m) of lens variants of the independent "
             "renderer, 640x480, sensor noise, 4 frames, vignetting 0.1 (scenes and lenses of "
             "docs/lens-models.md); blur equalization, exact mode. Each cell: rms % of distance "
             "/ coverage % of the scored pixels (step: the edge band of the largest window is "
             "not scored). `old` = the previous runtime (region k + 2 inside a 2 k + 1 window, "
             "no depth within k px of the border, threshold 0.1, per-window gain only); "
             "`plain` = a literal full-window cost (image 2 divided by the runtime's "
             "brightness field), whole windows only, no confidence; `full` = the runtime's "
             "pixels with a whole window; `t` = every pixel with confidence >= t, partial "
             "windows at the border included; `unplaced` = the runtime at the default "
             f"threshold {runtime.DEFAULT_THRESHOLD} without the placement of each window's "
             "estimate at its region's centre (dfdcal/depth/placement.py).", ""]
    labels = ["old", "plain", "unplaced", "full"] + [f"t{t}" for t in THRESHOLDS]
    for rows, k in results:
        name = rows[0][0]
        lines += [f"## {name} (h1/h2 {k}x{k})", "",
                  "| scene | N | " + " | ".join(labels) + " |",
                  "|---|---|" + "---|" * len(labels)]
        cells = {(s, lab, n): e for _, s, lab, n, e in rows}
        for s in SCENES:
            for n in windows(k):
                vals = [cells.get((s, lab, n)) for lab in labels]
                lines.append(f"| {s} | {n} | " + " | ".join(
                    f"{e.rms_distance_pct:.3f} / {100 * e.coverage:.0f}" if e else "" for e in vals)
                    + " |")
        lines.append("")
    lines.append(f"Total run time {seconds / 60:.1f} min (2-core machine shared with other jobs).")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "runtime-accuracy.md")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    names = args.variants.split(",")
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(score_variant, names))
    args.out.write_text(report(results, time.perf_counter() - t0))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
