"""Depth maps with Dask on this machine: tiles of one large pair (``depth_map_dask``) and a
bag of pairs (``depth_bag``) against the plain loop in the same run, with the peak number of
OS threads of the process (FFT/BLAS oversubscription shows as threads beyond the cores).

Scene: the slanted alphabet sheet (reference camera, 0.95 -> 0.80 m, sensor noise, 4
frames, vignetting 0.1), the shipped table tables/reference.h5, the default method. Writes
docs/runtime-dask.md and docs/img/runtime-dask.png.

    python benchmarks/depth_dask.py [--size 900x1200] [--pairs 4]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dask  # noqa: E402

import dfdcal.depth.runtime as runtime  # noqa: E402
import dfdcal.simulate as simulate  # noqa: E402
from dfdcal.depth.batch import EstimatorCache, Outputs, Pair, process_pair  # noqa: E402
from dfdcal.depth.dask import depth_bag, depth_map_dask  # noqa: E402
from dfdcal.depth.run import FrameReader  # noqa: E402
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE  # noqa: E402
from dfdcal.optics.lens import ThinLens  # noqa: E402

TABLE = ROOT / "tables" / "reference.h5"
LENS = ThinLens(REFERENCE_CAMERA, sigma_px=0.5)
#: Sampling period of the thread monitor, seconds (short against any run here).
POLL_S = 0.002


def os_threads() -> int:
    with open("/proc/self/status") as fh:
        return int(next(ln for ln in fh if ln.startswith("Threads")).split()[1])


def measured(fn):
    """(wall seconds, peak OS threads of the process during the call, result, CPU seconds
    of all the process's threads: under load from other jobs the wall time inflates, the
    CPU time much less, and oversubscription shows as CPU time spent waiting/spinning)."""
    peak, stop = [0], threading.Event()

    def watch():
        while not stop.is_set():
            peak[0] = max(peak[0], os_threads())
            time.sleep(POLL_S)

    th = threading.Thread(target=watch)
    th.start()
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    stop.set()
    th.join()
    return dt, peak[0] - 1, out, cpu     # minus the monitor thread itself


def scene(shape, seed):
    near, far = REFERENCE_RANGE
    depth = simulate.slanted_plane_depth(shape, far, near)
    tex = simulate.text_texture(shape, seed=seed)
    return simulate.simulate_pair(tex, depth, LENS, simulate.Sensor(),
                                  np.random.default_rng(seed), n_frames=4, vignetting=0.1)


def tiles(table, shape):
    i1, i2 = scene(shape, 0)
    rows, ref = [], None
    dt, th, ref, cpu = measured(lambda: runtime.estimate_depth(table, i1, i2))
    rows.append(("untiled `estimate_depth` (its own threads)", dt, th, cpu, 0.0))
    for chunk in (300, 600):
        for workers in (1, 2):
            maps = depth_map_dask(table, i1, i2, chunks=chunk, dtype=np.float64)
            with dask.config.set(scheduler="threads", num_workers=workers):
                dt, th, d, cpu = measured(maps["depth"].compute)
            diff = float(np.nanmax(np.abs(d - ref.depth) / ref.depth))
            rows.append((f"`depth_map_dask`, chunks {chunk}, {workers} worker thread(s)", dt, th,
                         cpu, diff))
    return rows


def batch(table, shape, n_pairs, folder):
    import cv2

    pairs = []
    for seed in range(n_pairs):
        names = [folder / f"p{seed}_{k}.png" for k in (1, 2)]
        for path, img in zip(names, scene(shape, seed + 1)):
            cv2.imwrite(str(path), np.rint(img).astype(np.uint16))
        pairs.append(Pair(f"p{seed}", *map(str, names)))
    out = Outputs(depth=str(folder / "out"))
    cache = EstimatorCache(table, method=runtime.DEFAULT_COST_METHOD, window=None)
    rows = []
    dt, th, _, cpu = measured(lambda: [process_pair(cache, FrameReader(), p, i, out)
                                       for i, p in enumerate(pairs)])
    rows.append((f"loop over {n_pairs} pairs (`dfdcal depth --pairs`)", dt, th, cpu, 0.0))
    for workers in (1, 2):
        bag = depth_bag(table, pairs, out, FrameReader(), npartitions=n_pairs)  # as the loop
        with dask.config.set(scheduler="threads", num_workers=workers):
            dt, th, outcomes, cpu = measured(bag.compute)
        assert all(o.ok for o in outcomes), [o.error for o in outcomes if not o.ok]
        rows.append((f"`depth_bag`, {workers} worker thread(s)", dt, th, cpu, 0.0))
    return rows


def plot(rows, path):
    import dfdcal.plots  # noqa: F401  (the Agg backend)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(rows) + 1.2))
    labels = [r[0].replace("`", "") for r in rows]
    ax.barh(range(len(rows)), [r[1] for r in rows], color="tab:blue")
    for i, r in enumerate(rows):
        ax.text(r[1], i, f"  {r[1]:.2f} s, {r[2]} threads", va="center", fontsize=8)
    ax.set_yticks(range(len(rows)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("wall time [s]")
    ax.set_xlim(0, 1.35 * max(r[1] for r in rows))
    ax.set_title(f"dfdcal.depth.dask on {os.cpu_count()} cores", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(tile_rows, bag_rows, shape, pair_shape, base_threads, table):
    def table_md(rows, diff):
        head = "| run | wall time | CPU time | peak OS threads |" + (
            " max rel. diff to untiled |" if diff else "")
        out = [head, "|---|---:|---:|---:|" + ("---:|" if diff else "")]
        for name, dt, th, cpu, d in rows:
            out.append(f"| {name} | {dt:.2f} s | {cpu:.2f} s | {th} |" + (f" {d:.1e} |" if diff else ""))
        return "\n".join(out)

    return f"""# Depth with Dask: measured

Generated by `python benchmarks/depth_dask.py` (do not edit). Machine: {os.cpu_count()} cores,
shared with other jobs (wall times are inflated and vary by tens of percent between runs).
Table: {Path(table.path).relative_to(ROOT)} ({table.entries} entries, h1/h2 {table.h1.shape[-1]} px), default
method; scene: slanted alphabet sheet, reference camera, sensor noise, vignetting.
The process had {base_threads} OS threads before the runs (interpreter, BLAS pool).

## Tiles of one {shape[1]}x{shape[0]} pair (`depth_map_dask`, threaded scheduler)

{table_md(tile_rows, True)}

## A batch of pairs, {pair_shape[1]}x{pair_shape[0]} (`depth_bag`, threaded scheduler)

{table_md(bag_rows, False)}

![wall time and peak threads](img/runtime-dask.png)

Tiles agree with the untiled map to floating-point rounding (last column). CPU time is
that of all the process's threads; under load from other jobs it is the steadier measure. Peak threads
above {base_threads} + Dask's worker threads are each task's estimator's own pool of one thread (its
work runs there while the task's thread waits) and scipy.fft's idle workers: with
`threads=1` a task computes on one core (docs/runtime.md, "Threads per task";
tests/depth/test_runtime.py checks its CPU time stays within its wall time). Tiles pay
for their overlap (half the window plus the kernel support on every inner side): chunks
of 300 px cost about three times the untiled CPU, chunks of 600 px one and a half.
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="900x1200", help="HxW of the tiled pair")
    ap.add_argument("--pairs", type=int, default=4, help="pairs in the batch (600x800 each)")
    args = ap.parse_args(argv)
    shape = tuple(int(v) for v in args.size.split("x"))
    pair_shape = (600, 800)
    table = runtime.load_table(TABLE)
    base = os_threads()
    tile_rows = tiles(table, shape)
    with tempfile.TemporaryDirectory() as tmp:
        bag_rows = batch(table, pair_shape, args.pairs, Path(tmp))
    plot(tile_rows + bag_rows, ROOT / "docs" / "img" / "runtime-dask.png")
    text = markdown(tile_rows, bag_rows, shape, pair_shape, base, table)
    (ROOT / "docs" / "runtime-dask.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
