"""dfdcal.depth.dask: tiles agree with the untiled runtime, bags of pairs, threads per task."""

import pickle

import cv2
import numpy as np
import pytest

dask = pytest.importorskip("dask")

import dfdcal.depth.batch as batch  # noqa: E402
import dfdcal.depth.placement as placement  # noqa: E402
import dfdcal.depth.runtime as runtime  # noqa: E402
from dfdcal.depth.dask import depth_bag, depth_map_dask, overlap_depth  # noqa: E402
from dfdcal.io.depthmaps import read_map  # noqa: E402

import _tables as T  # noqa: E402

#: Tiled and untiled results differ only by the FFT length of their blocks, i.e. by the
#: rounding of float64 sums over ~1e4 terms: relative 1e-9 is generous for that and far
#: below any real disagreement (one table entry is ~0.3 % of depth here).
ROUNDING = 1e-9


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    return runtime.load_table(T.write(tmp_path_factory.mktemp("t") / "table.h5"))


@pytest.fixture(scope="module")
def pair():
    # a realistic simulated pair (textured slanted sheet, sensor noise, vignetting), larger
    # than several tiles so every tile has inner edges
    return T.slanted_pair(shape=(240, 300), seed=3)


@pytest.fixture(scope="module")
def other_camera(tmp_path_factory):
    """Not the paper's camera: 25 mm, f/2.8 and f/1.8, 4 um pixels, focused at 0.6 m;
    its table (13 px h3, 25 px h1/h2) and a slanted sheet 0.558-0.577 m in its range."""
    import dfdcal.io.table as tableio
    import dfdcal.simulate as simulate
    import dfdcal.table.build as h3
    from dfdcal.optics.camera import Camera
    from dfdcal.optics.lens import ThinLens

    lens = ThinLens(Camera(0.025, 0.6, 4e-6, (2.8, 1.8)), sigma_px=0.5)
    path = tmp_path_factory.mktemp("t2") / "table.h5"
    tableio.write_table(path, h3.build_table(lens, 0.555, 0.58, entries=12))
    shape = (200, 300)
    depth = simulate.slanted_plane_depth(shape, 0.577, 0.558)
    tex = simulate.text_texture(shape, seed=5, letter_px=20)
    i1, i2 = simulate.simulate_pair(tex, depth, lens, simulate.Sensor(), np.random.default_rng(5),
                                    n_frames=4, vignetting=0.1)
    return runtime.load_table(path), (i1, i2, depth)


@pytest.mark.parametrize("camera,scheduler,method,window,chunks", [
    ("reference", "synchronous", "equalize", None, (120, 110)),  # default window 1.5 m
    ("reference", "threads", "ratio", 44, (70, 96)),   # even window: centred half a pixel up-left
    ("other", "threads", "equalize", None, (45, 57)),  # chunks < the overlap: merged
])
def test_tiles_agree_with_the_untiled_map(request, camera, scheduler, method, window, chunks):
    if camera == "reference":
        table, (i1, i2, _) = request.getfixturevalue("table"), request.getfixturevalue("pair")
    else:
        table, (i1, i2, _) = request.getfixturevalue("other_camera")
    ref = runtime.estimate_depth(table, i1, i2, window=window, method=method)
    maps = depth_map_dask(table, i1, i2, chunks=chunks, method=method, window=window,
                          fields=("depth", "confidence", "index"), dtype=np.float64)
    assert len(maps["depth"].chunks[0]) > 1 and len(maps["depth"].chunks[1]) > 1
    with dask.config.set(scheduler=scheduler):
        depth, conf, index = dask.compute(maps["depth"], maps["confidence"], maps["index"])
    assert depth.shape == i1.shape
    assert np.isfinite(ref.depth).mean() > 0.3          # the comparison has substance
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(ref.depth))
    np.testing.assert_allclose(depth, ref.depth, rtol=ROUNDING, equal_nan=True)
    np.testing.assert_allclose(index, ref.index, rtol=0, atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(conf, ref.confidence, rtol=0, atol=1e-7)


def test_overlap_is_half_the_window_plus_the_kernel(table):
    """... plus half the border extrapolation's base (N) when partial windows are re-centred,
    plus the reach of the placement's gradients when estimates are placed."""
    k3, m = table.h3.shape[-1], table.h1.shape[-1]
    bare = dict(recentre=False, place=False)
    assert overlap_depth(table, "ratio", 44, **bare) == 22 + k3
    assert overlap_depth(table, "ratio", 44, place=False) == 22 + k3 + 22
    assert overlap_depth(table, "ratio", 44) == 22 + k3 + 22 + placement.reach(44)
    n = runtime.default_window(table, "equalize")
    assert overlap_depth(table, "equalize", **bare) == n // 2 + m


def test_tasks_run_with_one_thread_each(table, pair, monkeypatch):
    """Each task builds its estimator with threads=1 and runs with BLAS pools limited to 1,
    so two Dask worker threads never start 2 x cores FFT/BLAS threads."""
    from threadpoolctl import threadpool_info

    seen = []

    class Recorder:
        def __init__(self, table, shape, **options):
            self.inner = runtime.DepthEstimator(table, shape, mode="exact", **options)
            self.options = options

        def estimate(self, i1, i2, **kw):
            seen.append((self.options.get("threads"), [p["num_threads"] for p in threadpool_info()]))
            return self.inner.estimate(i1, i2, **kw)

    monkeypatch.setattr(batch, "make_estimator", Recorder)
    i1, i2, _ = pair
    with dask.config.set(scheduler="threads", num_workers=2):
        depth_map_dask(table, i1, i2, chunks=(120, 150))["depth"].compute()
    assert len(seen) == 4
    assert all(threads == 1 for threads, _ in seen)
    assert all(pools and max(pools) == 1 for _, pools in seen), seen


def test_cache_pickles_for_distributed_workers(table, pair):
    i1, i2, _ = pair
    cache = batch.EstimatorCache(table, method="equalize", window=None)
    cache.estimate(i1, i2)                                   # holds a built estimator
    clone = pickle.loads(pickle.dumps(cache))
    np.testing.assert_array_equal(clone.estimate(i1, i2).entry, cache.estimate(i1, i2).entry)


def test_bag_of_pairs_writes_maps_and_reports_the_bad_pair(table, tmp_path):
    pairs = []
    for seed in (0, 1):
        i1, i2, _ = T.slanted_pair(seed=seed)
        names = [tmp_path / f"p{seed}_{a}.png" for a in ("a", "b")]
        for p, img in zip(names, (i1, i2)):
            cv2.imwrite(str(p), np.rint(img).astype(np.uint16))
        pairs.append(batch.Pair(f"p{seed}", str(names[0]), str(names[1])))
    pairs.append(batch.Pair("missing", str(tmp_path / "nope.png"), str(names[1])))
    outs = batch.Outputs(depth=str(tmp_path / "out"), confidence=str(tmp_path / "out"))
    bag = depth_bag(table, pairs, outs, window=T.WINDOW, method="ratio", npartitions=2)
    with dask.config.set(scheduler="threads", num_workers=2):
        outcomes = bag.compute()
    assert [o.name for o in outcomes] == ["p0", "p1", "missing"]
    assert [o.ok for o in outcomes] == [True, True, False]
    assert "nope.png" in outcomes[2].error and "not found" in outcomes[2].error
    for o in outcomes[:2]:
        d, meta = read_map(tmp_path / "out" / f"{o.name}.tiff")
        assert meta["table_id"] == table.table_id and meta["units"] == "m"
        assert o.summary.coverage == pytest.approx(np.isfinite(d).mean())
        assert (tmp_path / "out" / f"{o.name}_confidence.tiff").exists()
        assert o.result is None                              # no maps travel back
