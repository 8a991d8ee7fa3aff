"""Choose the h3 regularization (lambda_smooth, lambda_tail, tail power, kernel size, 1-D lift
vs 2-D solve) by the DEPTH error on a simulated slanted scene, and report residuals too.

Scene: the paper's slanted alphabet sheet (sec. III-A), 0.95 m at the left edge to 0.80 m at
the right, reference camera, f/2.0 (image 1) and f/1.3 (image 2), rendered by the project's
simulator (dfdcal.simulate: scatter model, shot + read noise, 4 frames averaged).
Depth is estimated by a minimal eq. (72) evaluator: for each window (N = 65 px, on a stride
grid), i1 (x) h3_e on the window's valid region against i2 with a least-squares gain, argmin
over entries, parabola sub-entry refinement, linear interpolation in 1/D.

    python benchmarks/h3_regularization.py            # writes docs/h3-regularization.md

Takes ~8 min on 2 cores.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import ndimage, signal
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from dfdcal.table.build import build_table, default_kernel_size, depth_grid  # noqa: E402
from dfdcal.table.lcurve import choose_lambda_lcurve  # noqa: E402
from dfdcal.table.regularization import DEFAULT_TAIL_POWER, SOLVERS, Regularization  # noqa: E402
from dfdcal.table.sampling import psf_pair, psf_size  # noqa: E402
from dfdcal.table.solvers import ratio_from_psfs  # noqa: E402
import dfdcal.simulate as simulate  # noqa: E402
from dfdcal.optics.lens import RimLens, ThinLens  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE  # noqa: E402

NEAR, FAR = REFERENCE_RANGE
SHAPE = (240, 640)
N_FRAMES = 4
WINDOW = 65
STRIDE = 12
ENTRIES = 64
SEEDS = (0, 1)
HOLDOUT_SEEDS = (2, 3, 4, 5)


def grid_centres(shape, window, stride):
    h = window // 2
    ys = np.arange(h, shape[0] - h, stride)
    xs = np.arange(h, shape[1] - h, stride)
    return ys, xs


def estimate(kernels, depths, i1, i2, window=WINDOW, stride=STRIDE, method="ratio"):
    """Minimal eq. (72) evaluator on a stride grid; kernels [K, k, k] (ratio) or (h1, h2)."""
    ys, xs = grid_centres(i1.shape, window, stride)
    sel = np.ix_(ys, xs)
    if method == "ratio":
        k = kernels.shape[-1]
        region = window - k + 1
        box = lambda a: ndimage.uniform_filter(a, region, mode="constant")[sel]  # noqa: E731
        s22 = box(i2 * i2)
        cost = []
        for h in kernels:
            c = signal.fftconvolve(i1, h, mode="same")
            s11, s12 = box(c * c), box(c * i2)
            cost.append(s22 - s12**2 / np.maximum(s11, 1e-30))
    else:  # blur equalization: i1 (x) h2 against i2 (x) h1
        H1, H2 = kernels
        region = window - H1.shape[-1] + 1
        box = lambda a: ndimage.uniform_filter(a, region, mode="constant")[sel]  # noqa: E731
        cost = []
        for a, b in zip(H1, H2):
            u, v = signal.fftconvolve(i1, b, mode="same"), signal.fftconvolve(i2, a, mode="same")
            suu, suv, svv = box(u * u), box(u * v), box(v * v)
            cost.append(svv - suv**2 / np.maximum(suu, 1e-30))
    cost = np.stack(cost)
    t = _subentry(cost)
    inv = np.interp(t, np.arange(len(depths)), 1 / depths)
    return 1 / inv, sel


def _subentry(cost):
    K = cost.shape[0]
    i = np.clip(np.argmin(cost, axis=0), 1, K - 2)
    a, b, c = (np.take_along_axis(cost, (i + d)[None], 0)[0] for d in (-1, 0, 1))
    den = a - 2 * b + c
    off = np.where(den > 0, 0.5 * (a - c) / np.where(den > 0, den, 1), 0.0)
    return np.clip(i + np.clip(off, -1, 1), 0, K - 1)


def depth_error(est, truth):
    rel = (est - truth) / truth
    return float(np.sqrt(np.mean(rel**2)) * 100), float(np.sqrt(np.mean((est - truth) ** 2))
                                                          / (FAR - NEAR) * 100)


def wiener_table(pairs, k, eps=1e-3, n=256):
    """Frequency-domain regularized division H3 = H2 H1* / (|H1|^2 + eps), cropped to k x k
    (the approach the issue measured as inferior; kept here for comparison)."""
    out = []
    for h1, h2 in pairs:
        F1, F2 = np.fft.fft2(np.fft.ifftshift(_padto(h1, n))), np.fft.fft2(np.fft.ifftshift(_padto(h2, n)))
        h = np.fft.fftshift(np.real(np.fft.ifft2(F2 * np.conj(F1) / (np.abs(F1) ** 2 + eps))))
        c = n // 2
        h = h[c - k // 2:c + k // 2 + 1, c - k // 2:c + k // 2 + 1]
        out.append(h / h.sum())
    return np.stack(out)


def _padto(h, n):
    p = (n - h.shape[0]) // 2
    return np.pad(h, (p, n - h.shape[0] - p))


class Case:
    """A true lens, its rendered noisy scenes (dfdcal.simulate, as the demo renders them: one
    text texture per seed) and cached PSF pairs at the table depths."""

    def __init__(self, name, lens, seeds=SEEDS):
        self.name, self.lens = name, lens
        self.depths = depth_grid(NEAR, FAR, ENTRIES, "inverse")
        self.m = psf_size(lens, self.depths)
        self.pairs = [psf_pair(lens, d, self.m) for d in self.depths]
        self.scenes = []
        for seed in seeds:
            radiance, depth, _, truth = simulate.scene_truth("slanted", SHAPE, seed, NEAR, FAR)
            i1, i2 = simulate.simulate_pair(radiance, depth, lens, simulate.Sensor(),
                                            np.random.default_rng(seed), N_FRAMES)
            self.scenes.append((i1, i2, truth))

    def estimate(self, kernels, window=WINDOW, method="ratio"):
        """(estimated, true) depths of every window of every scene, raveled."""
        est, truth = [], []
        for i1, i2, t in self.scenes:
            e, sel = estimate(kernels, self.depths, i1, i2, window, method=method)
            est.append(e.ravel())
            truth.append(t[sel].ravel())
        return np.concatenate(est), np.concatenate(truth)

    def evaluate(self, k, reg, window=WINDOW):
        ents = [ratio_from_psfs(h1, h2, k, reg, d) for (h1, h2), d in zip(self.pairs, self.depths)]
        return (ents, *self.estimate(np.stack([e.h3 for e in ents]).astype(np.float32), window))


#: Depth errors within this fraction of the minimum are ties (the spread between scenes).
TIE = 0.02
#: On a plateau of tied values, take the most regularized lambda (the benchmark's PSFs are
#: exact, so it cannot see how lambda suppresses measurement noise); the other parameters
#: take the first value listed (k takes the plain minimum).
PREFER = {"lambda_smooth": max, "lambda_tail": max}


def plateau(errs: dict, prefer=None):
    """The preferred value among those whose error is within TIE of the minimum."""
    low = min(errs.values())
    tied = [v for v, e in errs.items() if e <= (1 + TIE) * low]
    return prefer(tied) if prefer else tied[0]


def canonical(reg):
    """The tail power does not matter without a tail penalty: one spelling per setting."""
    return replace(reg, tail_power=DEFAULT_TAIL_POWER) if reg.lambda_tail == 0 else reg


def main(out=Path(__file__).resolve().parents[1] / "docs" / "h3-regularization.md"):
    t0 = time.time()
    cases = [Case("ThinLens(sigma 0.5 px)", ThinLens(REFERENCE_CAMERA, 0.5)),
             Case("RimLens(rim 0.4)", RimLens(REFERENCE_CAMERA, 0.4))]
    main_case = cases[0]
    rows, cache = [], {}

    def run(k, reg, case=main_case):
        key = (case.name, k, reg)
        if key not in cache:
            ents, est, truth = case.evaluate(k, reg)
            cache[key] = (ents, depth_error(est, truth), est, truth)
            e = cache[key][1]
            rows.append((case.name, k, reg, e, np.median([x.residual for x in ents]),
                         np.median([x.residual_profile for x in ents]),
                         max(x.negative_mass for x in ents)))
            tqdm.write(f"{case.name} k={k} {reg}: depth err {e[0]:.3f} % dist, "
                       f"{e[1]:.2f} % range; median residual 2-D {rows[-1][4]:.3f}", file=sys.stderr)
        return cache[key][1][0]

    # Per method, a coordinate search over one parameter at a time (twice), from the plan's
    # kernel size; "2d" (k^2 unknowns, slow) is evaluated at the optimum of "radial".
    space = {"k": [21, 25, 29, 33, 37, 43],
             "lambda_smooth": [0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0],
             "lambda_tail": [0.0, 1e-3, 1e-2, 1e-1, 1.0],
             "tail_power": [1.0, 2.0, 4.0]}
    optimum = {}
    for method in ("lift", "radial"):
        best_k = default_kernel_size(main_case.lens, NEAR, FAR)
        best = Regularization(1e-3, 1e-2, 2.0, method)
        for _ in range(2):
            for name, values in tqdm(space.items(), desc=f"search {method}", file=sys.stderr):
                if name == "k":
                    errs = {v: run(v, best) for v in values}
                    best_k = min(errs, key=errs.get)
                else:
                    errs = {v: run(best_k, canonical(replace(best, **{name: v}))) for v in values}
                    best = canonical(replace(best, **{name: plateau(errs, PREFER.get(name))}))
        optimum[method] = (best_k, best)
    run(optimum["radial"][0], replace(optimum["radial"][1], method="2d"))
    # Hold-out validation: the search used the scenes of SEEDS, so its minimum is optimistic.
    # The three best configurations of each method and its search optimum (plateau rule)
    # are re-evaluated on new scenes and the default is the best there.
    holdout = Case(main_case.name, main_case.lens, HOLDOUT_SEEDS)
    cands = []
    for method in SOLVERS:
        mine = sorted((r for r in rows if r[0] == main_case.name and r[2].method == method),
                      key=lambda r: r[3][0])
        top = [(r[1], r[2]) for r in mine[:3]] + ([optimum[method]] if method in optimum else [])
        cands += [c for c in top if c not in cands]
    held = {}
    for c in tqdm(cands, desc="hold-out", file=sys.stderr):
        held[c] = depth_error(*holdout.evaluate(*c)[1:])
        tqdm.write(f"hold-out k={c[0]} {c[1]}: depth err {held[c][0]:.3f} % dist", file=sys.stderr)
    # Near-ties on the hold-out scenes are broken by robustness to a PSF outside the
    # pillbox family (RimLens): equal in-family accuracy, prefer the one that fails less;
    # remaining ties go to the most regularized.
    low = min(e[0] for e in held.values())
    ties = [c for c in held if held[c][0] <= (1 + TIE) * low]
    rim = {c: run(*c, cases[1]) for c in ties}
    rim_ties = [c for c in ties if rim[c] <= (1 + TIE) * min(rim.values())]
    best_k, best = max(rim_ties, key=lambda c: (c[1].lambda_smooth, c[1].lambda_tail))
    for method in SOLVERS:
        run(best_k, replace(best, method=method), cases[1])
    auto = choose_lambda_lcurve(main_case.lens, main_case.depths, best_k, best.lambda_tail,
                                   best.tail_power)
    run(best_k, replace(best, lambda_smooth=auto.lambda_smooth))
    run(best_k, best)
    # Reference points: frequency-domain division and blur equalization on the same scenes.
    w_err = depth_error(*main_case.estimate(wiener_table(main_case.pairs, best_k)))
    H1 = np.stack([p[0] for p in main_case.pairs]).astype(np.float32)
    H2 = np.stack([p[1] for p in main_case.pairs]).astype(np.float32)
    eq_err = depth_error(*main_case.estimate((H1, H2), method="equalize"))
    # The window is the runtime's choice: how the best kernel size and the error depend on it.
    by_window = []
    for N in (49, 65, 81, 97):
        errs = {k: depth_error(*main_case.evaluate(k, best, N)[1:])
                for k in space["k"] + [51] if k < N - 8}
        kb = min(errs, key=lambda k: errs[k][0])
        by_window.append((N, kb, errs[kb]))
    rt = runtime_check(main_case.lens, best_k, best)
    ents, _, est, truth = cache[(main_case.name, best_k, best)]
    text = report(rows, held, best_k, best, auto, w_err, eq_err, ents, est, truth, main_case,
                  by_window, rt, time.time() - t0)
    out.write_text(text)
    print(text)


def runtime_check(lens, k, reg, seed=7, shape=(480, 640)):
    """The chosen table through the project's runtime (dfdcal.depth.runtime: every pixel, no
    stride, its own gain and sub-entry refinement) on a full-size slanted scene."""
    import tempfile

    import dfdcal.depth.runtime as runtime
    import dfdcal.io.table as tableio
    table = build_table(lens, NEAR, FAR, ENTRIES, kernel_size=k, reg=reg)
    radiance, depth, _, truth = simulate.scene_truth("slanted", shape, seed, NEAR, FAR)
    i1, i2 = simulate.simulate_pair(radiance, depth, lens, simulate.Sensor(),
                                    np.random.default_rng(seed), N_FRAMES)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        t = runtime.load_table(tableio.write_table(Path(tmp) / "t.h5", table))
        for method, window in (("ratio", WINDOW), ("ratio", None), ("equalize", None)):
            r = runtime.estimate_depth(t, i1, i2, window=window, method=method, threshold=0.0)
            ok = np.isfinite(r.depth)
            out.append((method, r.window, depth_error(r.depth[ok], truth[ok]), float(ok.mean())))
    return out


def findings(rows, k, best, w_err, eq_err, by_window) -> list[str]:
    """The conclusions, with the numbers they rest on."""
    main = [r for r in rows if r[0] == rows[0][0]]
    ours = next(r for r in main if r[1] == k and r[2] == best)[3][0]     # search scenes
    by_res = min(main, key=lambda r: r[4])
    by_depth = min(main, key=lambda r: r[3][0])
    same = [r for r in main if r[1] == k and r[2].method == best.method
            and r[2].lambda_tail == best.lambda_tail and r[2].tail_power == best.tail_power]
    lo, hi = min(same, key=lambda r: r[2].lambda_smooth), max(same, key=lambda r: r[2].lambda_smooth)
    win = {N: e[0] for N, _, e in by_window}
    return [
        "Findings:",
        "",
        f"- Spatial least squares with the support constraint beats frequency-domain division "
        f"by far: {ours:.2f} % vs {w_err[0]:.2f} % of distance (search scenes).",
        f"- The residual does not rank tables by depth accuracy: the lowest median residual "
        f"searched ({by_res[4]:.3f}, {by_res[2].method}, k = {by_res[1]}) gives "
        f"{by_res[3][0]:.3f} % depth error, the best depth ({by_depth[3][0]:.3f} %) comes with "
        f"residual {by_depth[4]:.3f}.",
        f"- lambda_smooth hardly changes the depth error on exact PSFs ({lo[2].lambda_smooth:g}"
        f" -> {hi[2].lambda_smooth:g}: {lo[3][0]:.3f} -> {hi[3][0]:.3f} %) while it cuts the "
        f"negative mass ({lo[6]:.2f} -> {hi[6]:.2f}); it matters for noisy measured PSFs, "
        "which this benchmark does not have. Tail weights of 0.1 and more cost accuracy.",
        f"- The window matters more than the regularization: {min(win)} px -> {max(win)} px "
        f"takes the error from {win[min(win)]:.2f} % to {win[max(win)]:.2f} %.",
        f"- Blur equalization with /h1, /h2 is {ours / eq_err[0]:.1f}x more accurate than "
        f"the chosen h3 on the same scenes ({eq_err[0]:.3f} % vs {ours:.3f} %): it needs no "
        "division at all.",
    ]


def report(rows, held, k, best, auto, w_err, eq_err, ents, est, truth, case, by_window, rt,
           seconds) -> str:
    L = ["# Choosing the h3 regularization by depth error",
         "",
         "Generated by `python benchmarks/h3_regularization.py` (do not edit by hand; "
         f"{seconds / 60:.1f} min on this machine).",
         "",
         "How the solvers scale with the kernel size (time, memory, the matrix-free "
         "operators): [build-table-scaling.md](build-table-scaling.md).",
         "",
         f"Scene: slanted alphabet sheet {SHAPE[1]}x{SHAPE[0]} px, {FAR} m (left) to {NEAR} m "
         f"(right), reference camera f/2.0 vs f/1.3, rendered by `dfdcal.simulate` (the demo's "
         f"scene: text texture, scatter model, default Sensor, {N_FRAMES} noisy frames averaged), "
         f"{ENTRIES} entries uniform in 1/D, window "
         f"{WINDOW} px on a {STRIDE}-px grid ({truth.size} windows over {len(SEEDS)} scenes), "
         "minimal eq. (72) evaluator "
         "with a per-window least-squares gain. Depth error: rms in % of distance and in % of "
         "the expected range (0.15 m). Residual: eq. (82), median over entries. "
         "Neg. mass: largest sum of |negative values| of an h3 kernel.",
         "",
         "## What is being chosen",
         "",
         "eq. (81) with the k x k support as a hard constraint and sum(h3) = 1: "
         "|| A h3 - h2 ||^2 + l1 || C h3 ||^2 + l2 || T h3 ||^2, with C the circulant second "
         "difference (1-D) or 5-point Laplacian (2-D), T the diagonal tail weight "
         "w(r) = (r / c)^p, c = k // 2 (0 at the centre, 1 at the kernel border), and "
         "relative weights l = lambda tr(A'A) / tr(B'B). Methods: `lift` solves the 1-D "
         "problem of the projections (eq. 74-77) and lifts the profile to a circularly "
         "symmetric kernel by inverse-Abel onion peeling (exact projection, no cropping); "
         "`radial` solves the 2-D problem over circularly symmetric kernels (1-px annuli); "
         "`2d` solves over all k^2 pixels. Search: one parameter at a time, twice, on the "
         f"search scenes; errors within {TIE:.0%} of the minimum count as ties, and among "
         "tied values the largest lambda is taken (the simulated PSFs are exact, so the "
         "benchmark cannot reward noise suppression). Then hold-out "
         "validation on new scenes; hold-out ties are broken by the depth error with the "
         "RimLens (a PSF outside the pillbox family), then by the larger lambdas.",
         "",
         f"**Chosen defaults: k = {k}, lambda_smooth = {best.lambda_smooth:g}, lambda_tail = "
         f"{best.lambda_tail:g}, tail weight w(r) = (r/c)^{best.tail_power:g}, method = "
         f"{best.method}.**",
         "",
         *findings(rows, k, best, w_err, eq_err, by_window),
         "",
         "## Search (search scenes)",
         "",
         "| lens | k | method | lambda_smooth | lambda_tail | tail p | depth err % dist | "
         "% range | residual 2-D | residual 1-D | neg. mass |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, kk, reg, e, r2, r1, neg in rows:
        L.append(f"| {name} | {kk} | {reg.method} | {reg.lambda_smooth:g} | {reg.lambda_tail:g} | "
                 f"{reg.tail_power:g} | {e[0]:.3f} | {e[1]:.2f} | {r2:.3f} | {r1:.3f} | {neg:.2f} |")
    L += ["",
          f"## Hold-out validation ({len(HOLDOUT_SEEDS)} new scenes, ThinLens)",
          "",
          "The search above is optimistic (it chose on its own scenes); the best three "
          "configurations of each method and its search optimum were re-run on new textures. "
          "The default is the best here (ties as described above).",
          "",
          "| k | method | lambda_smooth | lambda_tail | tail p | depth err % dist | % range |",
          "|---|---|---|---|---|---|---|"]
    for (kk, reg), e in sorted(held.items(), key=lambda kv: kv[1][0]):
        L.append(f"| {kk} | {reg.method} | {reg.lambda_smooth:g} | {reg.lambda_tail:g} | "
                 f"{reg.tail_power:g} | {e[0]:.3f} | {e[1]:.2f} |")
    L += ["",
          "Reference points on the search scenes and table depths:",
          "",
          f"- frequency-domain regularized division (H2 H1* / (|H1|^2 + 1e-3), cropped to k x k): "
          f"{w_err[0]:.3f} % of distance, {w_err[1]:.2f} % of range;",
          f"- blur equalization with /h1, /h2 (i1 (x) h2 vs i2 (x) h1): {eq_err[0]:.3f} % of "
          f"distance, {eq_err[1]:.2f} % of range.",
          "",
          "Automatic choice (`--auto-lambda`): " + auto.explain() + ".",
          "",
          "## Window size (the runtime's choice) with the chosen lambdas",
          "",
          "| window N | best k | depth err % dist | % range |",
          "|---|---|---|---|"]
    L += [f"| {N} | {kb} | {e[0]:.3f} | {e[1]:.2f} |" for N, kb, e in by_window]
    L += ["",
          "## Cross-check with the project's runtime",
          "",
          "The default table through `dfdcal.depth.runtime.estimate_depth` (windows centred on every "
          "pixel, confidence threshold 0) on a new 640x480 slanted scene:",
          "",
          "| method | window | depth err % dist | % range | pixels with depth |",
          "|---|---|---|---|---|"]
    L += [f"| {m} | {w} | {e[0]:.3f} | {e[1]:.2f} | {cov:.0%} |" for m, w, e, cov in rt]
    L += ["",
          "",
          "## Per entry, chosen defaults",
          "",
          "Depth error per entry: rms % of distance over the windows whose true depth is "
          "nearest to that entry.",
          "",
          "| entry | depth [m] | residual 2-D | residual 1-D | neg. mass | windows | depth err % |",
          "|---|---|---|---|---|---|---|"]
    nearest = np.argmin(np.abs(truth[:, None] - case.depths[None, :]), axis=1)
    rel = (est - truth) / truth * 100
    for i, e in enumerate(ents):
        sel = nearest == i
        err = f"{np.sqrt(np.mean(rel[sel] ** 2)):.3f}" if sel.any() else "-"
        L.append(f"| {i} | {e.depth_m:.4f} | {e.residual:.3f} | {e.residual_profile:.3f} | "
                 f"{e.negative_mass:.2f} | {int(sel.sum())} | {err} |")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    main()
