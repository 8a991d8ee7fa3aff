"""Speed of the depth runtime against a literal implementation of eq. (72).

A 640 x 480 simulated pair (the paper's slanted alphabet sheet, reference camera, sensor
noise) and a 64-entry table of the reference camera over 0.80-0.95 m. The literal
implementation (``runtime.reference_cost``: per window, per entry, direct valid
convolution) runs on a crop; the fast runtime on the whole frame. Reports identical argmin,
speed ratio per pixel, megapixel-entries per second, peak memory, and the scaling with
tile size, threads and image size. Writes docs/runtime-speed.md.

    python benchmarks/runtime_speed.py [--table tables/reference.h5] [--crop 6]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dfdcal.table.build as h3  # noqa: E402
import dfdcal.depth.runtime as runtime  # noqa: E402
import dfdcal.simulate as simulate  # noqa: E402
import dfdcal.io.table as tableio  # noqa: E402
from dfdcal.optics.lens import ThinLens  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE  # noqa: E402

LENS = ThinLens(REFERENCE_CAMERA, sigma_px=0.5)
#: Where the table comes from when tables/reference.h5 is absent.
TABLE_ORIGIN = ("tables/reference.h5 if present, else h3.build_table(ThinLens(REFERENCE_CAMERA, "
                "sigma_px=0.5), 0.80, 0.95, entries=64) with the default regularization")


def reference_table(path: Path | None, entries: int = 64) -> runtime.Table:
    if path is None or not path.exists():
        path = Path("/tmp") / f"dfdcal-bench-reference-{entries}.h5"
        if not path.exists():
            tableio.write_table(path, h3.build_table(LENS, *REFERENCE_RANGE, entries=entries))
    return runtime.load_table(path)


def scene(shape=(480, 640), seed=0):
    depth = simulate.slanted_plane_depth(shape, 0.95, 0.80)
    tex = simulate.text_texture(shape, seed=seed)
    i1, i2 = simulate.simulate_pair(tex, depth, LENS, simulate.Sensor(),
                                    np.random.default_rng(seed), n_frames=4, vignetting=0.1)
    return i1, i2, depth


def timed(fn, repeat=3):
    """(best wall time, first-call wall time, result, CPU time of the best call). On a
    machine shared with other jobs the wall time is inflated; CPU time / cores is what an
    idle machine with that many cores would take at perfect parallel efficiency."""
    times, cpus, out = [], [], None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    best = int(np.argmin(times))
    return times[best], times[0], out, cpus[best]


def peak_memory(fn):
    """Peak traced allocation (numpy arrays included) during fn, bytes."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", type=Path, default=ROOT / "tables" / "reference.h5")
    ap.add_argument("--crop", type=int, default=6, help="literal crop side in output pixels")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "runtime-speed.md")
    args = ap.parse_args(argv)

    table = reference_table(args.table)
    K, k = table.entries, table.h3.shape[-1]
    m = table.h1.shape[-1]
    i1, i2, truth = scene()
    H, W = i1.shape
    rows = []
    print(f"table {table.path}: K={K}, h3 {k}x{k}, h1/h2 {m}x{m}; image {W}x{H}", file=sys.stderr)

    configs = [("ratio", 65, None), ("ratio", 65, 1e-6),
               ("ratio", runtime.default_window(table, "ratio"), None),
               ("equalize", 87, None),
               ("equalize", runtime.default_window(table, "equalize"), None),
               ("equalize", runtime.default_window(table, "equalize"), 1e-6)]
    for method, n, tol in configs:
        best, first, res, cpu = timed(lambda: runtime.estimate_depth(
            table, i1, i2, window=n, method=method, rank_tol=tol))
        valid = int((res.entry >= 0).sum())
        # literal eq. (72) on a crop x crop block of output pixels at the image centre
        c = args.crop
        pix = [(H // 2 + dy, W // 2 + dx) for dy in range(c) for dx in range(c)]
        t = time.perf_counter()
        ref = runtime.reference_cost(table, i1, i2, n, pix, method)
        t_lit = (time.perf_counter() - t) / len(pix)
        same = all(res.entry[y, x] == a for (y, x), a in zip(pix, ref.argmin(axis=1)))
        cost_err = max(abs(res.cost[y, x] - r.min()) / r.min() for (y, x), r in zip(pix, ref))
        t_fast = best / valid
        peak = peak_memory(lambda: runtime.estimate_depth(table, i1, i2, window=n, method=method,
                                                          rank_tol=tol))
        ranks = [runtime._Convolver(h, (8, 8), 1, tol).rank
                 for h in table.kernels(method) if h is not None]
        ok = np.isfinite(res.depth)
        rms = float(np.sqrt(np.mean(((res.depth[ok] - truth[ok]) / truth[ok]) ** 2)))
        rows.append(dict(load=os.getloadavg()[0], method=method, window=n, basis="/".join(map(str, ranks)) if tol else "exact",
                         first=first, best=best, cpu=cpu, valid=valid,
                         mpxe=valid * K / best / 1e6, lit_px=t_lit, ratio=t_lit / t_fast,
                         same=same, npix=len(pix), cost_err=cost_err, peak=peak,
                         rms=rms, kept=ok.sum() / valid))
        print(rows[-1], file=sys.stderr)

    # scaling: tile size, threads (ratio, window 65)
    scal = []
    for tile, threads in ((64, 2), (130, 1), (130, 2), (256, 2), (10_000, 1)):
        best, _, _, cpu = timed(lambda: runtime.estimate_depth(table, i1, i2, window=65,
                                                               tile=tile, threads=threads))
        peak = peak_memory(lambda: runtime.estimate_depth(table, i1, i2, window=65, tile=tile,
                                                          threads=threads))
        scal.append((tile, threads, best, cpu, peak))
        print(scal[-1], file=sys.stderr)
    # memory with image size: bounded by the tiles, the rest is the H x W outputs
    big = []
    for f in (1, 2):
        b1, b2 = np.tile(i1, (f, f)), np.tile(i2, (f, f))
        best, _, _, _ = timed(lambda: runtime.estimate_depth(table, b1, b2, window=65), repeat=1)
        peak = peak_memory(lambda: runtime.estimate_depth(table, b1, b2, window=65))
        big.append((b1.shape, best, peak))
        print(big[-1], file=sys.stderr)

    write_report(args.out, table, (H, W), rows, scal, big)
    print(f"wrote {args.out}")


def write_report(path, table, shape, rows, scal, big):
    K, k = table.entries, table.h3.shape[-1]
    mib = 2**20
    lines = [
        "# Depth runtime speed",
        "",
        "Generated by `python benchmarks/runtime_speed.py` (do not edit by hand).",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs "
        f"(shared with other jobs), Python {platform.python_version()}, numpy {np.__version__}. "
        f"The load average is given per row: above ~1 other jobs were competing for the two "
        f"cores and the wall times are inflated (the CPU time is less affected). Load at the "
        f"end: {os.getloadavg()[0]:.2f}.",
        "",
        f"Table: `{Path(table.path).name}` ({TABLE_ORIGIN}), reference camera, {K} entries over "
        f"{table.depth_m.min():.2f}-{table.depth_m.max():.2f} m, h3 {k}x{k}"
        + f", h1/h2 {table.h1.shape[-1]}x{table.h1.shape[-1]}"
        + f". Image: {shape[1]}x{shape[0]} simulated slanted alphabet sheet "
          "(0.95 m left to 0.80 m right, sensor noise, 4 frames averaged, vignetting).",
        "",
        "Windows are centred on **every** output pixel (no stride); 'valid px' are the pixels",
        "whose window fits in the image (a border of N/2 has no estimate).",
        "The literal implementation is `runtime.reference_cost`: per window and entry, a direct",
        "valid convolution (sum over k x k for each of the (N-k+1)^2 pixels), the least-squares",
        "gain and the normalized residual of eq. (72). It runs on a crop at the image centre.",
        "",
        "| method | window N | kernels (SVD rank) | fast: first call [s] | fast: best of 3 [s] | CPU time of it [s] "
        "| valid px | Mpx-entries/s "
        "| literal [s/px] | speed ratio per px | argmin identical | max rel. cost diff "
        "| peak traced memory [MiB] | rms depth error [% of distance] | load avg (1 min) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['method']} | {r['window']} | {r['basis']} | {r['first']:.2f} | {r['best']:.2f} | {r['cpu']:.2f} "
            f"| {r['valid']} "
            f"| {r['mpxe']:.1f} | {r['lit_px']:.3f} | {r['ratio']:.0f}x "
            f"| {'yes' if r['same'] else 'NO'} ({r['npix']} px) | {r['cost_err']:.1e} "
            f"| {r['peak'] / mib:.0f} | {100 * r['rms']:.2f} ({100 * r['kept']:.0f} % kept) "
            f"| {r['load']:.1f} |")
    lines += [
        "",
        "Targets (issue 6): literal >= 100x slower per pixel; a 640x480 map in < 1 s on 2 cores.",
        "Mpx-entries/s = valid pixels x K / best wall time. The speed ratio compares the literal",
        "time per pixel with the fast wall time per valid pixel.",
        "",
        "## Tiles and threads (ratio, N = 65)",
        "",
        "| tile [output px] | threads | best of 3 [s] | CPU time [s] | peak traced memory [MiB] |",
        "|---|---|---|---|---|",
    ]
    for tile, threads, best, cpu, peak in scal:
        lines.append(f"| {'untiled' if tile >= 10_000 else tile} | {threads} | {best:.2f} "
                     f"| {cpu:.2f} | {peak / mib:.0f} |")
    lines += [
        "",
        "## Image size (ratio, N = 65, default tiles: at most 2 N = 130 a side)",
        "",
        "| image | time [s] | peak traced memory [MiB] | of which H x W outputs [MiB] |",
        "|---|---|---|---|",
    ]
    for shp, best, peak in big:
        outputs = shp[0] * shp[1] * (5 * 8 + 1)  # five float64 maps + the bool flag map
        lines.append(f"| {shp[1]}x{shp[0]} | {best:.2f} | {peak / mib:.0f} | {outputs / mib:.0f} |")
    lines += [
        "",
        "Memory beyond the H x W outputs is bounded by the tiles (cost volume K x tile^2 plus",
        "per-chunk temporaries), independent of the image size.",
        "",
        "## Where the time goes",
        "",
        "Per tile and per chunk of 4 entries: one inverse FFT per entry (the forward FFT of the",
        "tile is shared), two products and two box filters (integral images in float64) for",
        "S_ab and S_aa (S_bb once per tile for `ratio`; per entry for `equalize`), then the",
        "argmin, parabola and confidence over the cost volume. Profiling a 130 x 130 tile",
        "(ratio, N = 65) shows the cumulative sums of the box filters as the largest item",
        "(~40 %), the inverse FFTs next (~25 %), then the element-wise arithmetic. Chunks of",
        "4 entries (instead of 8 or 16) and tiles of 2 N (instead of 128 for every N) cut the",
        "CPU time by ~25 % (cache reuse; less overlap for large windows).",
        "",
        "`rank_tol` (off by default) replaces the kernels by a truncated SVD basis (rows with",
        "an SVD rank above): the block is convolved with the r basis kernels and each entry is",
        "a matrix product of the r basis images. The FFTs are not where the time goes, and the",
        "matrix products run in OpenBLAS, whose own threads compete with the tile threads (on",
        "one tile with single-threaded BLAS the basis saved ~24 % CPU for `ratio`; with the",
        "default BLAS threading the CPU time doubled). The exact kernels stay the default.",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    _ = resource  # ru_maxrss is not reported: tracemalloc covers numpy allocations


if __name__ == "__main__":
    main()
