"""Depth maps with Dask: tiles of a very large image (``depth_map_dask``) and big batches of
pairs (``depth_bag``), on any Dask scheduler -- the local threaded or synchronous one, or a
``dask.distributed`` cluster (docs/runtime.md). Needs the ``dask`` extra
(``pip install dfdcal[dask]``).

Tiles: ``dask.array.map_overlap`` semantics. Each block of the output is computed from its
chunk of both images plus an overlap of ``overlap_depth`` pixels on every inner side -- half
the window (every output pixel's window then lies inside its block) plus the kernel
support (a margin for estimators that look past the window, e.g. partial windows at
borders) -- and trimmed back; the image's outer border is not padded (boundary "none"), so
border pixels are treated exactly as untiled. The brightness-ratio field of the runtime
(``runtime.GainField``) is fitted once to the whole images (its tent-weighted means are a
small reduction) and each tile gets its part of it. The tiled maps equal the untiled ones to
floating-point rounding (tests/depth/test_dask.py).

Threads: Dask already runs one task per worker thread, so each task's estimator must not
start more. Every task runs under ``threadpoolctl.threadpool_limits(1)`` (BLAS / OpenMP
pools) and asks for its estimator with ``threads=1``, whose FFTs then run on that thread
(docs/runtime.md, "Threads per task").
Parallelism then comes from Dask: ``num_workers`` threads, or distributed workers x
``--nthreads``.
"""

from __future__ import annotations

import dask.array as da
import dask.bag as db
import numpy as np

from dfdcal.depth import placement, runtime
from dfdcal.depth.batch import INVERSE_FILTER, EstimatorCache, Outputs, process_pair
from dfdcal.depth.run import FrameReader, frame_reader

#: Maps ``depth_map_dask`` can return (DepthResult attributes).
FIELDS = ("depth", "confidence", "cost", "index", "gain", "sigma_m")
#: Default chunk side in pixels: a 2048^2 float64 block and its cost volume stay well
#: below 1 GB per task for tables of ~64 entries.
DEFAULT_CHUNK = 2048
#: Threads each task may start: Dask's worker threads are the parallelism.
TASK_THREADS = 1


def overlap_depth(table, method: str | None = None, window: int | None = None,
                  recentre: bool = True, place: bool = True) -> int:
    """Overlap in pixels on each inner tile side: N // 2 + k (half the window N, plus the
    support k of the kernels the method convolves image 1 with), plus, with ``recentre``,
    half the extrapolation base b N of ``runtime.recentre_index`` (a border pixel's depth
    is extrapolated from the estimate up to ~ N / 2 + b N pixels in, which an edge tile,
    its chunk and its overlap each >= this depth, then holds with its whole window), plus,
    with ``place``, the reach of the placement's gradients (``placement.reach``)."""
    method = method or runtime.DEFAULT_COST_METHOD
    n = int(window if window is not None else runtime.default_window(table, method))
    extra = int(np.ceil(runtime.RECENTRE_BASE_PER_WINDOW * n / 2)) if recentre else 0
    extra += placement.reach(n) if place else 0
    return n // 2 + table.kernels(method)[0].shape[-1] + extra


def _task_cache(table, method, window, options) -> EstimatorCache:
    if method == INVERSE_FILTER:
        raise ValueError("the inverse-filter baseline estimates on a grid of windows, so its "
                         "tiles would not agree; use method 'ratio' or 'equalize' with Dask")
    options = {"threads": TASK_THREADS, **options}
    return EstimatorCache(table, method=method or runtime.DEFAULT_COST_METHOD, window=window,
                          **options)


def _limited(call, *args):
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=TASK_THREADS):
        return call(*args)


def _block(b1, b2, cache: EstimatorCache, fields, dtype, field, starts, depth,
           block_info=None):
    """One overlapped tile; its first image row / column is the start of its chunk less the
    overlap ``depth`` (none on the image's outer side)."""
    loc = block_info[0]["chunk-location"]
    r0, c0 = (s[i] - (depth if i > 0 else 0) for s, i in zip(starts, loc))
    tile = field.at(slice(r0, r0 + b1.shape[0]), slice(c0, c0 + b1.shape[1]))
    r = _limited(lambda: cache.estimate(b1, b2, gain_field=tile, origin=(r0, c0)))
    return np.stack([np.asarray(getattr(r, f), dtype=dtype) for f in fields])


def _gain_field(table, a1, a2, degree: int) -> runtime.GainField:
    """The whole images' ``runtime.GainField`` (as ``runtime.fit_gain_field``)."""
    step = runtime.gain_step(table)
    means = da.compute(*(runtime.GainField.node_means(a.astype(np.float64), step)
                         for a in (a1, a2)))
    return runtime.GainField.fit(*means, step, a1.shape, degree)


def depth_map_dask(table, image1, image2, chunks=DEFAULT_CHUNK, method: str | None = None,
                   window: int | None = None, fields=("depth", "confidence"),
                   dtype=np.float32, **options) -> dict:
    """Lazy depth maps of a (very large) image pair, tile by tile.

    Parameters
    ----------
    table : dfdcal.depth.runtime.Table
    image1, image2 : 2-D numpy or dask arrays, same shape
        Linear images (image 1 = the table's f_number_1); numpy arrays are chunked here.
    chunks : int or tuple
        Tile size (dask chunks); chunks smaller than ``overlap_depth`` are merged.
    method, window, options
        As dfdcal.depth.batch.make_estimator (``threads`` defaults to 1 per task).
    fields : names from ``FIELDS``
    dtype : output dtype (float32 halves the memory of float64)

    Returns
    -------
    dict field -> 2-D dask array; ``dask.compute(*maps.values())`` computes each tile once.
    """
    unknown = set(fields) - set(FIELDS)
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)}; choose from {', '.join(FIELDS)}")
    a1, a2 = (da.asarray(i, chunks=chunks) if not isinstance(i, da.Array) else i
              for i in (image1, image2))
    if a1.ndim != 2 or a1.shape != a2.shape:
        raise ValueError(f"images must be 2-D and of the same shape, got {a1.shape} and {a2.shape}")
    d = overlap_depth(table, method, window, options.get("recentre", True),
                      options.get("place", True))
    grid = tuple(da.overlap.ensure_minimum_chunksize(d, c) for c in a1.chunks)
    a1, a2 = a1.rechunk(grid), a2.rechunk(grid)
    depth = {0: d, 1: d}
    g1 = da.overlap.overlap(a1, depth=depth, boundary="none")
    g2 = da.overlap.overlap(a2, depth=depth, boundary="none")
    cache = _task_cache(table, method, window, options)
    field = _gain_field(table, a1, a2, options.get("gain_degree", runtime.DEFAULT_GAIN_DEGREE))
    starts = tuple(np.concatenate([[0], np.cumsum(c)[:-1]]) for c in a1.chunks)
    out = da.map_blocks(_block, g1, g2, cache, tuple(fields), dtype, field, starts, d,
                        new_axis=0,
                        chunks=((len(fields),), *g1.chunks), dtype=dtype,
                        meta=np.empty((0, 0, 0), dtype))
    out = da.overlap.trim_internal(out, {0: 0, 1: d, 2: d}, boundary="none")
    return {f: out[i] for i, f in enumerate(fields)}


def _pair_task(item, cache, reader, outputs):
    index, pair = item
    return _limited(process_pair, cache, reader, pair, index, outputs)


def depth_bag(table, pairs, outputs: Outputs | None = None, reader: FrameReader | None = None,
              method: str | None = None, window: int | None = None,
              npartitions: int | None = None, **options) -> db.Bag:
    """A bag of ``dfdcal.depth.batch.Outcome`` (one per pair, in order) for a big batch.

    Each task reads its pair (paths must be readable where the task runs), estimates and
    writes the maps of ``outputs`` (templates with {name}, or folders) there, and returns
    only the summary (no maps travel back). Errors stay in ``Outcome.error``; the other
    pairs still run. Estimators are built once per image shape per worker thread.
    ``reader`` defaults to the table's calibration settings (dfdcal.depth.run.frame_reader).
    """
    cache = _task_cache(table, method, window, options)
    items = list(enumerate(pairs))
    bag = db.from_sequence(items, npartitions=npartitions or min(len(items), 100) or 1)
    return bag.map(_pair_task, cache=cache, reader=reader or frame_reader(cache.table)[0],
                   outputs=outputs)
