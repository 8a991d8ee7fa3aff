"""Speed of the depth runtime: fast mode, exact mode, a plain FFT implementation, literal eq. (72).

One run, one table, the same images: an 800 x 600 simulated pair (the paper's slanted
alphabet sheet through the reference camera's lens, sensor noise, vignetting) and the 64-entry
reference table, blur equalization (the default) with the default window. Measured:

- ``DepthEstimator(mode="fast")`` and ``mode="exact"`` (precomputed once, ``.estimate`` timed);
- the fast mode over a batch (``DepthEstimator.estimate_many``: a pair per core) and on
  one thread, and the CPU time of its steps;
- the plain implementation a careful user would write (``plain_depth``: one rfft2 per image,
  one irfft2 per entry and image, ``scipy.ndimage.uniform_filter`` box sums, argmin);
- the literal per-window eq. (72) (``runtime.reference_cost``) on a few pixels;

median wall time of repeats, the CPU time of the same calls, the load average (the machine is
shared), maps/s, ms per Mpx per entry against image size and entries, peak traced memory, and
the agreement of fast with exact. Writes docs/runtime-speed.md.

    python benchmarks/runtime_speed.py [--repeat 5] [--out docs/runtime-speed.md]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy import fft as sfft
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dfdcal.depth.fast as fast_module  # noqa: E402
import dfdcal.depth.heap as heap  # noqa: E402
import dfdcal.depth.runtime as runtime  # noqa: E402
import dfdcal.simulate as simulate  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA  # noqa: E402
from dfdcal.optics.lens import ThinLens  # noqa: E402

LENS = ThinLens(REFERENCE_CAMERA, sigma_px=0.5)
SHAPE = (600, 800)


def scene(shape=SHAPE, seed=0):
    depth = simulate.slanted_plane_depth(shape, 0.95, 0.80)
    tex = simulate.text_texture(shape, seed=seed)
    i1, i2 = simulate.simulate_pair(tex, depth, LENS, simulate.Sensor(),
                                    np.random.default_rng(seed), n_frames=4, vignetting=0.1)
    return i1, i2, depth


def plain_depth(table, i1, i2, window):
    """The 20-line blur-equalization search: integer argmin of 1 - S_ab^2 / (S_aa S_bb) over
    each whole N x N window of the convolution domain (the runtime's compared region), at
    the pixels whose window is whole ([H - N - k + 2, W - N - k + 2], from pixel
    (N // 2 + k // 2, N // 2 + k // 2)), image 2 divided by the runtime's brightness field
    first (the same preprocessing, so that the argmins are comparable)."""
    H, W = i1.shape
    m = table.h1.shape[-1]
    i2 = i2 / runtime.fit_gain_field(table, i1, i2).at()
    shape = (sfft.next_fast_len(H, True), sfft.next_fast_len(W, True))
    f1, f2 = sfft.rfft2(i1, shape, workers=-1), sfft.rfft2(i2, shape, workers=-1)
    k1 = sfft.rfft2(table.h1, shape, workers=-1)         # kernel spectra: once per table
    k2 = sfft.rfft2(table.h2, shape, workers=-1)
    h0 = window // 2
    ny, nx = H - m + 1 - window + 1, W - m + 1 - window + 1
    sel = np.s_[h0:h0 + ny, h0:h0 + nx]
    best, arg = np.full((ny, nx), np.inf), np.zeros((ny, nx), int)
    for e in range(table.entries):
        a = sfft.irfft2(f1 * k2[e], shape, workers=-1)[m - 1:H, m - 1:W]
        b = sfft.irfft2(f2 * k1[e], shape, workers=-1)[m - 1:H, m - 1:W]
        box = lambda x: ndimage.uniform_filter(x, window, mode="constant")[sel]  # noqa: E731
        cost = 1 - box(a * b) ** 2 / (box(a * a) * box(b * b))
        better = cost < best
        best[better], arg[better] = cost[better], e
    return arg


def timed(fn, repeat):
    """(median wall time, median CPU time, last result)."""
    walls, cpus = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return float(np.median(walls)), float(np.median(cpus)), out


#: Maps estimated before a batch is timed: the heap grows to a batch's working set once, as
#: in any long run (a video), and is not what the per-map figures are about.
WARM_UP_MAPS = 8


def consume(results):
    """Run through ``results`` keeping none (a stream's maps are written and dropped)."""
    collections.deque(results, maxlen=0)


def batch_rates(est, i1, i2, batch):
    """Per map of ``est.estimate_many`` over ``batch`` pairs, after WARM_UP_MAPS, the maps
    dropped as they come: wall s, CPU s (user + system), system s, minor page faults."""
    consume(est.estimate_many((i1, i2) for _ in range(WARM_UP_MAPS)))
    r0, t = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    consume(est.estimate_many((i1, i2) for _ in range(batch)))
    wall, r1 = time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF)
    user, system = r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime
    return (wall / batch, (user + system) / batch, system / batch,
            (r1.ru_minflt - r0.ru_minflt) / batch)


def retained_batch(table_path, batch):
    """:func:`batch_rates` in a fresh process that called heap.retain_freed_memory() before
    anything else (its settings are process-wide and must precede the threads' arenas)."""
    out = subprocess.run([sys.executable, __file__, "--table", str(table_path),
                          "--retained-batch", str(batch)], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def peak_memory(fn):
    """Peak traced allocation (numpy arrays included) during fn, bytes."""
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def fast_steps(est, i1, i2, repeat):
    """Median CPU seconds of the fast mode's steps on one thread (one map): FFTs, the cell
    layout and per-cell products, region sums and the coarse-to-fine search, the placement
    (dfdcal/depth/placement.py) and the rest (minimum, confidence, interpolation, outputs)."""
    f = est._fast
    steps = {"features": [], "cells": [], "search": [], "placement": [], "rest": []}
    r = est.estimate(i1, i2)
    field = runtime.fit_gain_field(est.table, i1, i2, est.gain_degree).at()
    with runtime._OneBlasThread():
        for _ in range(repeat):
            c = time.process_time()
            features = f._features(i1, i2, 1)
            t_feat = time.process_time() - c
            c = time.process_time()
            f._grid_cells(features, 0, f.ng[0] + f.q)
            t_cells = time.process_time() - c
            c = time.process_time()
            f._band(features, 0, f.ng[0], fast_module.NodeCosts.empty(f.L, f.ng))
            t_band = time.process_time() - c
            c = time.process_time()
            est._placement((0, 0)).shift(i1, i2, field, r.index, r.at_end)
            t_place = time.process_time() - c
            c = time.process_time()
            est._estimate(i1, i2, None, 1)
            t_all = time.process_time() - c
            for key, v in (("features", t_feat), ("cells", t_cells), ("search", t_band - t_cells),
                           ("placement", t_place), ("rest", t_all - t_feat - t_band - t_place)):
                steps[key].append(v)
    return {key: float(np.median(v)) for key, v in steps.items()}


def sub_table(table, step):
    """Every step-th entry of a table (fewer entries, same camera and kernels)."""
    sl = np.s_[::step]
    return dataclasses.replace(table, depth_m=table.depth_m[sl], h3=table.h3[sl],
                               h1=table.h1[sl], h2=table.h2[sl], residual=table.residual[sl])


def agreement(fast, exact, truth):
    ok = np.isfinite(exact.depth)
    both = ok & np.isfinite(fast.depth)
    rel = (fast.depth[both] - exact.depth[both]) / exact.depth[both]
    err = lambda r: float(np.sqrt(np.nanmean(((r.depth - truth) / truth) ** 2)))  # noqa: E731
    return dict(same=float(np.mean(fast.entry[ok] == exact.entry[ok])),
                rms=float(np.sqrt(np.mean(rel**2))), kept_fast=float(np.isfinite(fast.depth).mean()),
                kept_exact=float(ok.mean()), truth_fast=err(fast), truth_exact=err(exact))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", type=Path, default=ROOT / "tables" / "reference.h5")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "runtime-speed.md")
    ap.add_argument("--retained-batch", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.retained_batch:
        retained = heap.retain_freed_memory()
        i1, i2, _ = scene()
        est = runtime.DepthEstimator(runtime.load_table(args.table), SHAPE)
        print(json.dumps([*batch_rates(est, i1, i2, args.retained_batch), retained]))
        return
    table = runtime.load_table(args.table)
    n = runtime.default_window(table, runtime.DEFAULT_COST_METHOD)
    i1, i2, truth = scene()
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731

    rows = {}
    t0 = time.perf_counter()
    fast_est = runtime.DepthEstimator(table, SHAPE)
    t_setup_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    exact_est = runtime.DepthEstimator(table, SHAPE, mode="exact")
    t_setup_exact = time.perf_counter() - t0
    fast_est.estimate(i1, i2)                                      # warm-up
    rows["fast"] = timed(lambda: fast_est.estimate(i1, i2), args.repeat) + (os.getloadavg()[0],)
    log("fast", rows["fast"][:2])
    batch = 4 * args.repeat
    kernel = {}                  # per batch row: system CPU s and minor page faults per map
    unplaced = runtime.DepthEstimator(table, SHAPE, place=False)
    for key, est in (("batch", fast_est), ("unplaced", unplaced)):
        wall, cpu, *kernel[key] = batch_rates(est, i1, i2, batch)
        rows[key] = (wall, cpu, None, os.getloadavg()[0])
        log(key, rows[key][:2], kernel[key])
    wall, cpu, *kernel["retained"], accepted = retained_batch(args.table, batch)
    rows["retained"] = (wall, cpu, None, os.getloadavg()[0])
    log("retained", rows["retained"][:2], kernel["retained"], accepted)
    one_est = runtime.DepthEstimator(table, SHAPE, threads=1)
    one_est.estimate(i1, i2)
    rows["one"] = timed(lambda: one_est.estimate(i1, i2), args.repeat) + (os.getloadavg()[0],)
    log("one thread", rows["one"][:2])
    steps = fast_steps(fast_est, i1, i2, args.repeat)
    log("steps", steps)
    rows["exact"] = timed(lambda: exact_est.estimate(i1, i2), max(2, args.repeat // 2)) + (
        os.getloadavg()[0],)
    log("exact", rows["exact"][:2])
    rows["plain"] = timed(lambda: plain_depth(table, i1, i2, n), max(2, args.repeat // 2)) + (
        os.getloadavg()[0],)
    log("plain", rows["plain"][:2])
    fast, exact, plain = rows["fast"][2], rows["exact"][2], rows["plain"][2]
    h0 = n // 2
    valid = exact.entry >= 0
    c0 = h0 + table.h1.shape[-1] // 2                   # plain_depth's first pixel
    plain_same = float(np.mean(plain == exact.entry[c0:c0 + plain.shape[0], c0:c0 + plain.shape[1]]))
    agree = agreement(fast, exact, truth)
    # literal eq. (72) on a few pixels at the centre
    pix = [(SHAPE[0] // 2 + dy, SHAPE[1] // 2 + dx) for dy in range(2) for dx in range(2)]
    t = time.perf_counter()
    ref = runtime.reference_cost(table, i1, i2, n, pix, runtime.DEFAULT_COST_METHOD)
    literal_px = (time.perf_counter() - t) / len(pix)
    literal_same = all(exact.entry[y, x] == a for (y, x), a in zip(pix, ref.argmin(axis=1)))
    mem = {name: peak_memory(fn) for name, fn in (
        ("fast", lambda: fast_est.estimate(i1, i2)), ("one", lambda: one_est.estimate(i1, i2)),
        ("batch", lambda: list(fast_est.estimate_many((i1, i2) for _ in range(4)))),
        ("exact", lambda: exact_est.estimate(i1, i2)),
        ("plain", lambda: plain_depth(table, i1, i2, n)))}
    log("memory", mem)

    # how cost grows: image size (64 entries) and entries (800 x 600)
    sizes = []
    for shape in ((300, 400), (600, 800), (900, 1200)):
        a, b = (np.tile(i, (2, 2))[:shape[0], :shape[1]] for i in (i1, i2))
        fe = runtime.DepthEstimator(table, shape)
        fe.estimate(a, b)
        tf = timed(lambda: fe.estimate(a, b), 3)[0]
        te = timed(lambda: runtime.DepthEstimator(table, shape, mode="exact").estimate(a, b), 1)[0]
        sizes.append((shape, tf, te))
        log("size", sizes[-1])
    entries = []
    for step in (4, 2, 1):
        sub = sub_table(table, step)
        fe = runtime.DepthEstimator(sub, SHAPE)
        fe.estimate(i1, i2)
        tf = timed(lambda: fe.estimate(i1, i2), 3)[0]
        te = timed(lambda: runtime.DepthEstimator(sub, SHAPE, mode="exact").estimate(i1, i2), 1)[0]
        entries.append((sub.entries, tf, te, fe._fast.rank))
        log("entries", entries[-1])

    write_report(args.out, table, n, fast_est, rows, (t_setup_fast, t_setup_exact), agree,
                 plain_same, literal_px, literal_same, int(valid.sum()), mem, sizes, entries,
                 steps, batch, kernel)
    print(f"wrote {args.out}")


def write_report(path, table, n, fast_est, rows, setup, agree, plain_same, literal_px,
                 literal_same, valid, mem, sizes, entries, steps, batch, kernel):
    K, mib = table.entries, 2**20
    f = fast_est._fast
    mpx = valid / 1e6
    lines = [
        "# Depth runtime speed",
        "",
        "Generated by `python benchmarks/runtime_speed.py` (do not edit by hand).",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"**shared with other jobs**: the 1-minute load average is given with each row (above 2 "
        f"the two cores were oversubscribed and wall times are inflated; CPU time, summed over "
        f"threads, is less affected). Python {platform.python_version()}, numpy {np.__version__}, "
        f"FFT: {runtime._fft.__name__}. Load at the end: {os.getloadavg()[0]:.1f}.",
        "",
        f"Table `{Path(table.path).name}`: {K} entries over {table.depth_m.min():.2f}-"
        f"{table.depth_m.max():.2f} m, h1/h2 {table.h1.shape[-1]} px. Images {SHAPE[1]}x{SHAPE[0]}: "
        "the slanted alphabet sheet (0.95 m left to 0.80 m right) through the reference lens, "
        f"sensor noise, 4 frames averaged, vignetting. Blur equalization, window N = {n} "
        f"(the defaults); {valid} pixels have a window inside the image.",
        "",
        "## One 800x600 depth map, 64 entries",
        "",
        "| implementation | median wall [s] | maps/s | CPU [s] | maps/s at CPU / 2 cores "
        "| ms per Mpx per entry (wall) | peak traced memory [MiB] | load avg |",
        "|---|---|---|---|---|---|---|---|",
    ]
    names = {"fast": f"`DepthEstimator(mode=\"fast\")`, one map ({os.cpu_count()} threads)",
             "batch": f"`estimate_many` over {batch} pairs, a map per thread (per map)",
             "retained": "the same batch after `heap.retain_freed_memory()` (a fresh process)",
             "unplaced": "the same batch with `place=False` (estimates not placed)",
             "one": "`DepthEstimator(mode=\"fast\", threads=1)`, one map",
             "exact": "`DepthEstimator(mode=\"exact\")` = `estimate_depth`",
             "plain": "plain FFT + `uniform_filter` (`plain_depth`)"}
    for key in ("fast", "batch", "retained", "unplaced", "one", "exact", "plain"):
        wall, cpu, _, load = rows[key]
        lines.append(f"| {names[key]} | {wall:.3f} | {1 / wall:.2f} | {cpu:.3f} | {2 / cpu:.1f} "
                     f"| {1e3 * wall / mpx / K:.3f} | {mem.get(key, np.nan) / mib:.0f} "
                     f"| {load:.1f} |")
    lit = literal_px * valid
    fast_cpu = rows["fast"][1]
    target = 10.0
    labels = {"fast": "one map on both threads", "batch": "the batch",
              "retained": "the batch keeping freed memory"}
    best = max(labels, key=lambda k: 1 / rows[k][0])
    inflated = max(r[3] for r in rows.values()) > 2

    def batch_note(key):
        sys_s, faults = kernel[key]
        return (f"{1 / rows[key][0]:.1f} maps/s, {1e3 * rows[key][1]:.0f} ms of CPU per map of "
                f"which {1e3 * sys_s:.0f} ms in the kernel, {faults:.0f} minor page faults")

    lines += [
        f"| literal eq. (72) (`reference_cost`, {literal_px:.2f} s per pixel, extrapolated) "
        f"| {lit:.0f} | {1 / lit:.1e} | | | {1e3 * lit / mpx / K:.0f} | | |",
        "",
        f"**Against the target of {target:.0f} maps/s on 2 cores** (measured wall time): one "
        f"map at a time on both threads {1 / rows['fast'][0]:.1f} maps/s ("
        f"{1e3 * rows['fast'][0]:.0f} ms latency); a batch (`estimate_many`, a map per "
        f"thread) {batch_note('batch')}; the same batch in a process that keeps freed memory "
        f"(`dfdcal.depth.heap.retain_freed_memory()`, which `dfdcal depth` calls) "
        f"{batch_note('retained')}. Without the placement the batch gives "
        f"{1 / rows['unplaced'][0]:.1f} maps/s. The best ({labels[best]}) "
        f"{'meets' if 1 / rows[best][0] >= target else 'does NOT meet'} the target"
        + ("; the wall times of this run are inflated by the other jobs (load above 2)."
           if inflated else " (the machine was otherwise idle: load at most 2)."),
        "",
        f"Speed-up of the fast mode (one map): **{rows['exact'][0] / rows['fast'][0]:.1f}x** "
        f"over the exact mode, **{rows['plain'][0] / rows['fast'][0]:.1f}x** over the plain "
        f"implementation, {lit / rows['fast'][0]:.0e}x over literal eq. (72) (wall times of the "
        f"same run; CPU time: {rows['exact'][1] / fast_cpu:.1f}x and "
        f"{rows['plain'][1] / fast_cpu:.1f}x). "
        f"The exact mode takes {rows['exact'][0] / rows['plain'][0]:.2f} times the plain one's "
        f"wall time ({rows['exact'][1] / rows['plain'][1]:.2f} times its CPU time) "
        f"and has the same integer argmin at {100 * plain_same:.2f} % of the pixels "
        f"(rounding ties); literal eq. (72) gives the exact mode's entry at the "
        f"{'4 pixels checked' if literal_same else 'pixels checked: NO'}.",
        "",
        f"Setup (`DepthEstimator(...)`, once per table and image size): fast {setup[0]:.2f} s "
        f"(basis, kernel spectra at the FFT size), exact {setup[1]:.2f} s.",
        "",
        "## Fast against exact (same images)",
        "",
        f"Fast mode: stride {f.s} (compared region {f.m} px), basis ranks {f.rank[0]} (h2, on "
        f"image 1) and {f.rank[1]} (h1, on image 2) at weighted tolerance "
        f"{runtime.FAST_BASIS_TOL:g}; entries searched coarse-to-fine (every "
        f"{fast_module.COARSE_STEP}th of {K}, then {f.L} around the minimum).",
        "",
        f"- same entry as the exact mode at **{100 * agree['same']:.2f} %** of the pixels with "
        f"an exact depth (target >= 99 %);",
        f"- depth differs from the exact mode's by **{100 * agree['rms']:.4f} %** rms of the "
        f"distance (target <= 0.05 %);",
        f"- pixels with a depth: fast {100 * agree['kept_fast']:.1f} %, exact "
        f"{100 * agree['kept_exact']:.1f} % of the image;",
        f"- error against the true depth: fast {100 * agree['truth_fast']:.3f} %, exact "
        f"{100 * agree['truth_exact']:.3f} % rms of the distance.",
        "",
        "'maps/s at CPU / 2 cores' is what the two cores of this machine give when they are",
        "the job's: 2 / CPU seconds per map. A batch reaches it (a map per core, nothing",
        "shared but memory bandwidth); for one map at a time it is an upper bound (the",
        "two stacks of inverse FFTs are unequal, and the outputs run on one thread).",
        "",
        "## How the cost grows",
        "",
        "Image size (64 entries; larger images are the scene tiled):",
        "",
        "| image | fast [s] | fast ms per Mpx per entry | exact [s] | exact ms per Mpx per entry |",
        "|---|---|---|---|---|",
    ]
    for shape, tf, te in sizes:
        v = (shape[0] - n + 1) * (shape[1] - n + 1) / 1e6
        lines.append(f"| {shape[1]}x{shape[0]} | {tf:.3f} | {1e3 * tf / v / K:.3f} | {te:.2f} "
                     f"| {1e3 * te / v / K:.3f} |")
    lines += [
        "",
        "Entries (800x600; every 4th, 2nd, every entry of the table):",
        "",
        "| entries | fast [s] | basis ranks | exact [s] | exact ms per Mpx per entry |",
        "|---|---|---|---|---|",
    ]
    for k, tf, te, rank in entries:
        lines.append(f"| {k} | {tf:.3f} | {rank[0]}/{rank[1]} | {te:.2f} | {1e3 * te / mpx / k:.3f} |")
    lines += [
        "",
        "The exact mode's cost is linear in pixels x entries (one inverse FFT per entry and",
        "image, three box sums). The fast mode's is linear in the pixels and almost flat in",
        "the entries: R1 + R2 inverse FFTs, (R1 + R2)(R1 + R2 + 1) / 2 products a pixel",
        "summed per cell and region, and the entries only in the quadratic forms on the",
        "stride grid, K / 4 + 9 a node (coarse-to-fine).",
        "",
        "## Where the fast mode's time goes",
        "",
        f"CPU time of its steps, one map on one thread (medians of this run, "
        f"{1e3 * sum(steps.values()):.0f} ms in all):",
        "",
        "| step | CPU [ms] | share |",
        "|---|---|---|",
    ]
    labels = {"features": "FFTs (2 forward, R1 + R2 inverse one kernel at a time, float32)",
              "cells": "cell layout (each cell's pixels from the FFT outputs) and per-cell "
                       "products (einsum, float32)",
              "search": "region sums (float32, channels last), quadratic forms and costs of "
                        "the coarse entries (float32) then the window (float64)",
              "placement": "placement of each window's estimate (sensitivity weights on "
                           "3 x 3 cells, region sums, slopes; dfdcal/depth/placement.py)",
              "rest": "minimum, confidence, interpolation to every pixel, outputs"}
    for key, label in labels.items():
        lines.append(f"| {label} | {1e3 * steps[key]:.0f} | "
                     f"{100 * steps[key] / sum(steps.values()):.0f} % |")
    lines += [
        "",
        "What was measured on the way (same scene, CPU time under load, ratios within one",
        "run) and kept or dropped:",
        "",
        "- kept: the search over entries coarse-to-fine (every 4th entry, then the 9 around",
        "  the coarse minimum; the cost is one smooth basin over +-8 entries): the same argmin",
        "  as the full search at every node of the slanted sheet, 2.5x fewer quadratic forms;",
        "- kept: per-cell products as one einsum per feature over contiguous cells instead of",
        "  a batched 14 x 9 matrix product per cell (4x faster), and region sums streamed per",
        "  node row (running sum down, doubling along the row) instead of whole-array prefix",
        "  sums (2x, and mixed float32/float64 additions cost 4.5x same-type ones);",
        "- kept: per-cell and region sums in float32. The window's quadratic forms must stay",
        "  float64 (float32 S_aa, S_bb, S_ab: same entry at only 97.8 %), but a float32 Gram matrix",
        "  (windows of at most 19 + 64 terms, no long prefix sums to cancel) gives the same",
        "  agreement as float64 (99.50 %, 0.0016 %); float32 *prefix* sums, measured",
        "  before, lose the cost at the minimum (rounding of sums up to 10x the window);",
        "- kept: BLAS on one thread (threadpoolctl) during the fast mode: with OpenBLAS's",
        "  threads its many small products took 4x the CPU time under load;",
        "- kept: region sums and search 32 node rows at a time (the Gram matrices of a chunk",
        "  stay in cache; less memory, about the same CPU time);",
        "- dropped: stride 4 (the interpolation alone, on the exact index, keeps the entry at",
        "  99.26 % against 99.63 % at stride 3; cubic interpolation of the cost volume instead",
        "  of the index is no better: 99.69 % / 99.30 %): the fields have structure at the",
        "  pixel scale (the box windows gain and lose a row of pixels per step);",
        "- dropped: smaller bases. Ranks 7/6 keep 99.50 % (91 instead of 105 products a",
        "  pixel, 13 instead of 14 inverse FFTs), but 8/5 99.14 %, 7/5 99.17 %, 6/6 99.16 %,",
        "  9/5 99.19 % although its weighted errors combine to less than 7/6's: the h1",
        "  stack's truncation matters more than the h2 stack's at equal weighted error, so",
        "  one tolerance (3e-4) needs 8/6; a per-stack criterion is open;",
        "- dropped: windows grouped by first // 4 (fewer, larger products over 12 entries):",
        "  slower than one product per first entry;",
        "- dropped: running sums along the row over the whole image (a transposed copy of",
        "  every row costs more than the doubling saves).",
        "",
        "A second round, laid out for the memory moved (the batch runs two maps at once, whose",
        "arrays share one 32 MiB cache; measured against the previous layout in alternating",
        "processes under load 4-5, CPU time: one map on one thread 186-188 -> 130-147 ms, a",
        "batch 200-203 -> 137-142 ms per map):",
        "",
        "- kept: region sums with the channels last, so that every addition of the running",
        "  sums and the doubling is over one contiguous block: 2.4x faster per node row than",
        "  along the rows of the channels-first per-cell sums; the einsum still writes those,",
        "  a chunk of cell rows at a time, and the chunk's transposed copy stays in cache;",
        "- kept: the coarse entries' quadratic forms in float32 (2x faster products, no float64",
        "  copy of the Gram matrices): they only choose the basin and the runner-up, cost steps",
        "  of ~1e-4 against float32 errors of ~1e-6; on the slanted sheet the window start",
        "  differs at 0.16 % of the nodes (ties) and the entry and index at no pixel, the",
        "  confidence by at most 0.003;",
        "- kept: the cell layout made a chunk of cell rows at a time from the FFT outputs (no",
        "  whole-image copy of the 15 feature planes), the inverse FFTs one basis kernel at a",
        "  time (7 % less CPU alone, more with two maps at once), the window's costs of all",
        "  groups of nodes at once, the node fields written in place by the bands, and Keys",
        "  interpolation down contiguous rows (2x) whose results are the outputs (no copies);",
        "- dropped: float64 prefix sums (cumsum) along the rows instead of the doubling (1.7x",
        "  slower per node row), float32 inputs to the minimum (no faster), smaller chunks of",
        "  per-cell products (3000 cells: no difference), and the channels-last cells made",
        "  as each chunk of node rows reaches them, keeping the rows it shares with the",
        "  previous one (a quarter of the cells in flight: no difference in a batch);",
        "- dropped: basis ranks 7/6 (a looser tolerance for the h2 stack alone): ~8 % less",
        "  CPU, but the same-entry rate on the tests' scenes falls (slanted, seed 3: 99.22 ->",
        "  99.17 %; step 99.66 -> 99.56 %), too little margin above the 99 % promised.",
        "",
        "A third round, on what follows the cost volume (the brightness field, the minimum at",
        "the nodes and the per-pixel outputs: 25-30 % of a map's CPU time before), every change",
        "bit-identical on this scene; measured with the old and new code in one process, maps",
        "alternated, CPU time under load 3-6, medians of 10-12 alternations: a batch 0.92-0.96",
        "of the CPU time a map (161 -> 154 ms in the last run), one map on one thread 0.95:",
        "",
        "- kept: the per-pixel passes a block of 32k pixels at a time (`runtime.row_blocks`:",
        "  the clips, entry and table-end flags, the brightness gain, kept pixels, the index",
        "  sd's window share, depth and its sd), so that a chain of elementwise passes reads",
        "  and writes main memory once (a batch's two maps share its bandwidth);",
        "- kept: depth from the 1/D interpolation its sd computes anyway (no `np.interp`",
        "  search), the runner-up's exclusion of the entries around the minimum as one mask",
        "  (five `put_along_axis` passes before: the minimum at the nodes 9 -> 5.5 ms), the",
        "  re-centring in place, image 2 divided by the brightness field straight into",
        "  float32, the field's sign proven from its coefficients where the constant term",
        "  dominates (no second evaluation a pair), the images' finiteness from their sums;",
        "- dropped: a map's steps in the caller's thread when it has one (no pool of one): its",
        "  arrays then share one allocator arena, whose heap grows and shrinks every map (2-4x",
        "  the page faults; one map on one thread 3-10 -> 28 ms of system time);",
        "- dropped: each inverse FFT's output laid out in cells as it is made (no feature",
        "  planes): 11 % less CPU for one map on one thread, but 2-7 % more in a batch;",
        "- dropped: the Keys interpolation's row pass as a batch of small matrix products (1 ms",
        "  a map, not bit-identical), preallocated sums for the doubling of the region sums (no",
        "  difference), and the channels-last cells kept from map to map (more page faults).",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
