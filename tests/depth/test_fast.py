"""The fast mode of the depth runtime (dfdcal/depth/fast.py, DepthEstimator(mode="fast"))
against the exact mode, on scenes simulated through a lens (dfdcal.simulate)."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

import dfdcal.depth.fast as fast
import dfdcal.depth.runtime as runtime
import dfdcal.simulate as simulate
from dfdcal.optics.camera import REFERENCE_CAMERA
from dfdcal.optics.lens import ThinLens

import _tables as T
from _paths import REFERENCE_TABLE

#: Issue 12: the fast mode keeps the exact mode's entry at >= 99 % of the pixels with a
#: depth, and its depth within 0.05 % rms of the distance (a fifth of the 0.27 % spacing of
#: the reference table's entries, so the sub-entry parabola must agree too).
SAME_ENTRY = 0.99
DEPTH_RMS = 5e-4


def _pair(kind, shape, seed, lens):
    radiance, depth, occluders, _ = simulate.scene_truth(kind, shape, seed=seed)
    i1, i2 = simulate.simulate_pair(radiance, depth, lens, simulate.Sensor(),
                                    np.random.default_rng(seed), n_frames=4,
                                    occluders=occluders, vignetting=0.1)
    return i1, i2


def _compare(table, i1, i2, method=None, window=None, exclude=None):
    exact = runtime.estimate_depth(table, i1, i2, window=window,
                                   method=method or runtime.DEFAULT_COST_METHOD)
    est = runtime.DepthEstimator(table, i1.shape, method, window)
    fastr = est.estimate(i1, i2)
    ok = np.isfinite(exact.depth)
    if exclude is not None:
        ok &= ~exclude
    assert ok.mean() > 0.3, "the scene must give depth somewhere for the test to mean anything"
    same = np.mean(fastr.entry[ok] == exact.entry[ok])
    both = ok & np.isfinite(fastr.depth)
    rel = (fastr.depth[both] - exact.depth[both]) / exact.depth[both]
    return same, float(np.sqrt(np.mean(rel**2))), both.sum() / ok.sum(), exact, fastr


@pytest.fixture(scope="module")
def reference_table():
    return runtime.load_table(REFERENCE_TABLE)


@pytest.mark.parametrize("kind,seed,window", [("slanted", 3, None), ("step", 4, None),
                                              ("slanted", 6, 121)])
def test_fast_matches_exact_on_the_reference_table(reference_table, kind, seed, window):
    """64 entries, blur equalization, the default window, a scene through the lens the
    reference table describes (not the one the fast mode's defaults were chosen on: other
    seeds, and the step scene's occlusion edge); window 121, whose compared region (the
    window) is not a whole number of 3-px cells (the partial cells of fast._region_sums)."""
    shape = (300, 420)
    i1, i2 = _pair(kind, shape, seed, ThinLens(REFERENCE_CAMERA, sigma_px=0.5))
    # The step's edge band: pixels whose compared region (the window) or its convolutions'
    # support holds both planes, where the cost mixes two depths and no entry is right (the
    # step is at W / 2).
    band = None
    if kind == "step":
        half = (runtime.default_window(reference_table, "equalize") // 2
                + reference_table.h2.shape[-1] // 2)
        band = np.broadcast_to(np.abs(np.arange(shape[1]) - shape[1] // 2) <= half, shape)
    same, rms, kept, exact, fastr = _compare(reference_table, i1, i2, window=window,
                                             exclude=band)
    assert same >= SAME_ENTRY, same
    assert rms <= DEPTH_RMS, rms
    assert kept >= 0.98, kept                   # the confidence keeps the same pixels
    assert np.array_equal(np.isnan(fastr.index), np.isnan(exact.index))  # same valid region


def test_fast_matches_exact_for_ratio_on_another_table():
    """A 16-entry table with 10-19 px kernels, eq. (72) itself ("ratio"), window 41:
    another kernel size and a region (41 - k + 1) that is not a multiple of the stride."""
    table = _small_table()
    i1, i2, _ = T.slanted_pair(shape=(120, 240), seed=5)
    same, rms, _, _, _ = _compare(table, i1, i2, method="ratio", window=T.WINDOW)
    assert same >= SAME_ENTRY, same
    assert rms <= DEPTH_RMS, rms


def _small_table():
    with tempfile.TemporaryDirectory() as d:
        return runtime.load_table(T.write(Path(d) / "table.h5"))


def test_estimator_is_reusable_and_checks_the_image_size(reference_table):
    i1, i2 = _pair("slanted", (140, 160), 1, ThinLens(REFERENCE_CAMERA, sigma_px=0.5))
    est = runtime.DepthEstimator(reference_table, i1.shape, window=121)
    a, b = est.estimate(i1, i2), est.estimate(i1, i2)
    assert np.array_equal(a.entry, b.entry) and np.array_equal(a.depth, b.depth, equal_nan=True)
    with pytest.raises(ValueError, match="made for 160x140"):
        est.estimate(i1[:, :-1], i2[:, :-1])
    with pytest.raises(ValueError, match="mode"):
        runtime.DepthEstimator(reference_table, i1.shape, mode="quick")


def test_fast_mode_works_vendored_with_fast_py(tmp_path):
    """runtime.py, placement.py and fast.py copied out of the package run the fast mode
    without dfdcal; without fast.py the runtime says what is missing."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path
    table = T.write(tmp_path / "table.h5")
    shutil.copy(runtime.__file__, tmp_path / "dfd_runtime.py")
    shutil.copy(Path(runtime.__file__).parent / "placement.py", tmp_path / "placement.py")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import numpy as np, dfd_runtime as r; "
            "t = r.load_table(sys.argv[2]); rng = np.random.default_rng(0); "
            "i = rng.random((60, 70)); "
            "e = r.DepthEstimator(t, i.shape, 'ratio', 41).estimate(i, i); "
            "assert not any(m.split('.')[0] == 'dfdcal' for m in sys.modules); print(e.entry.max())")
    run = lambda: subprocess.run([sys.executable, "-c", code, str(tmp_path), str(table)],  # noqa: E731
                                 capture_output=True, text=True, cwd=tmp_path)
    alone = run()
    assert alone.returncode != 0 and "needs fast.py" in alone.stderr
    shutil.copy(fast.__file__, tmp_path / "fast.py")
    both = run()
    assert both.returncode == 0, both.stderr


def test_keys_upsampling_reproduces_quadratics():
    """Keys' cubic convolution (a = -0.5) is exact for polynomials up to degree 2 away
    from the ends, and interpolates the nodes."""
    s, ny, nx = 4, 9, 7
    y, x = np.arange(ny * s)[:, None] / 7.0, np.arange(nx * s)[None, :] / 5.0
    f = 1.0 + 0.3 * y - 0.2 * x + 0.05 * y**2 + 0.02 * x * y - 0.07 * x**2
    up = fast.upsample(f[::s, ::s], s, f.shape)
    assert np.allclose(up[::s, ::s], f[::s, ::s])
    assert np.allclose(up[s:-2 * s, s:-2 * s], f[s:-2 * s, s:-2 * s], atol=1e-12)


def test_weighted_basis_reaches_its_tolerance(reference_table):
    """A smaller tolerance gives a larger basis and kernels rebuilt closer to the table's
    (in the plain Frobenius norm, which the weighting does not optimize)."""
    h = reference_table.h2
    ranks, errs = [], []
    for tol in (1e-2, 1e-3):
        coef, basis = fast.weighted_basis(h, reference_table.h1, tol, np.fft.rfft2)
        ranks.append(len(basis))
        err = np.linalg.norm(coef @ basis.reshape(len(basis), -1) - h.reshape(len(h), -1))
        errs.append(err / np.linalg.norm(h))
    assert ranks[0] < ranks[1] < h.shape[0]
    assert errs[1] < errs[0] < 0.5


def test_coarse_to_fine_search_finds_the_full_search_minimum(reference_table):
    """The cost is smooth in the entry index, one basin over many entries where the scene
    has texture: every COARSE_STEP-th entry finds the basin and the window around it the
    minimum, so the argmin over all K entries is the same at every confident node. Only
    the runner-up of the uniqueness is coarser (a second basin's minimum from the coarse
    entries), so the pixels kept agree up to threshold ties."""
    i1, i2 = _pair("slanted", (300, 420), 7, ThinLens(REFERENCE_CAMERA, sigma_px=0.5))
    est = runtime.DepthEstimator(reference_table, i1.shape, threads=1)
    f = est._fast
    assert f.L < f.K                                 # the window is a real subset here

    def search(nodes, outside):
        m = runtime._minimum(nodes.cost, nodes.gain, outside=outside)
        conf = runtime._confidence(m, nodes.contrast2, 1.0, f.K, est.contrast, est.sharpness)
        return m.entry + nodes.first, m.index + nodes.first, conf >= est.threshold

    nodes = f.cost(i1, i2)
    entry, index, kept = search(nodes, (nodes.other, nodes.peak))
    f.L, f.coarse = f.K, np.arange(f.K)              # every entry: the full search
    full = f.cost(i1, i2)
    assert np.all(full.first == 0)
    entry_full, index_full, kept_full = search(full, None)
    assert kept_full.mean() > 0.5
    assert np.array_equal(entry[kept_full], entry_full[kept_full])
    assert np.allclose(index[kept_full], index_full[kept_full], atol=1e-6)
    assert np.mean(kept == kept_full) >= 0.999


def test_estimate_many_gives_each_pair_its_estimate_in_order():
    """Pairs run concurrently (one thread each) give the maps of one estimate per pair, in
    the order given, from a generator; the thread count changes only the float32 rounding
    of the window sums (~1e-5 entries; 1e-2 is 20x below the 0.2 entries promised)."""
    table = _small_table()
    pairs = [T.slanted_pair(shape=(90, 150), seed=s)[:2] for s in (1, 2, 3)]
    est = runtime.DepthEstimator(table, (90, 150), "ratio", T.WINDOW, threads=2)
    calls = []
    results = list(est.estimate_many((p for p in pairs), progress=lambda *a: calls.append(a),
                                     total=len(pairs)))
    assert calls == [(1, 3, "pairs"), (2, 3, "pairs"), (3, 3, "pairs")]
    for (i1, i2), got in zip(pairs, results):
        want = est.estimate(i1, i2)
        assert np.allclose(got.index, want.index, atol=1e-2, equal_nan=True)
        assert np.mean(got.entry == want.entry) > 0.999
    assert not np.allclose(results[0].index, results[1].index, equal_nan=True)


@pytest.mark.parametrize("r", [0, 1])
def test_cell_products_are_the_packed_pairs_of_the_quadratic_forms(r):
    """Per-cell sums of the feature products, in the packed order of FastCost.pairs (the
    order the quadratic forms read), over whole cells and, for a compared region that is
    not a whole number of cells (r > 0), over the first r columns, rows and corner."""
    s, ranks, shape = 3, (3, 2), (4, 5)
    x = np.random.default_rng(0).random((s, s, sum(ranks)) + shape).astype(np.float32)
    f = fast.FastCost.__new__(fast.FastCost)
    f.K, f.rank = 6, ranks
    f.coef1, f.coef2 = np.ones((f.K, ranks[0])), np.ones((f.K, ranks[1]))
    f._forms()
    n = f.npairs
    cells = np.zeros((shape[0], 2 * n if r else n, shape[1]), np.float32)
    partial = np.zeros_like(cells) if r else None
    parts = fast._cell_parts(r, (cells, partial) if r else cells)
    fast._cell_products(x, parts, ranks, chunk=3)           # two chunks of cell rows
    pixels = {"whole": np.s_[:, :], "cols": np.s_[:, :r], "rows": np.s_[:r, :],
              "corner": np.s_[:r, :r]}
    where = {"whole": (cells, 0), "cols": (cells, n), "rows": (partial, 0),
             "corner": (partial, n)}
    for part in (("whole", "cols", "rows", "corner") if r else ("whole",)):
        out, base = where[part]
        for c, (a, b) in enumerate(zip(*f.pairs)):
            want = (x[:, :, a] * x[:, :, b])[pixels[part]].sum(axis=(0, 1))
            np.testing.assert_allclose(out[:, base + c], want, rtol=1e-5)


@pytest.mark.parametrize("q", [1, 2, 3, 8, 19, 31])
def test_sliding_sums_are_window_sums(q):
    """The doubling of fast._sliding gives the sum of every q consecutive rows (float32:
    to its rounding, a few 1e-7 of the sum)."""
    a = np.random.default_rng(q).random((60, 5)).astype(np.float32)
    n = a.shape[0] - q + 1
    out = np.empty((n, 5), np.float32)
    fast._sliding(a, q, n, out)
    want = np.stack([a[i:i + q].sum(axis=0, dtype=np.float64) for i in range(n)])
    np.testing.assert_allclose(out, want, rtol=1e-6)


def test_more_threads_than_node_rows(reference_table):
    """An image only a few windows tall, split between more threads than it has node rows
    (a node every 3 rows from the first pixel to the last), gives the one-thread result: to
    the float32 rounding of the window sums where the window is whole, and within the 0.2
    entries the fast mode promises where the border cuts it (there the region holds a
    fraction of the sums' magnitude, and where the running sums restart moves the
    rounding: up to 0.1 entries measured in a corner)."""
    i1, i2 = _pair("slanted", (180, 200), 2, ThinLens(REFERENCE_CAMERA, sigma_px=0.5))
    one = runtime.DepthEstimator(reference_table, i1.shape, window=69, threads=1)
    many = runtime.DepthEstimator(reference_table, i1.shape, window=69, threads=64)
    assert many._fast.ng[0] < 64
    a, b = one.estimate(i1, i2), many.estimate(i1, i2)
    assert np.isfinite(a.index).any()
    whole = ~a.partial
    assert whole.mean() > 0.1                      # N + k - 1 = 123 px: some whole windows
    np.testing.assert_allclose(b.index[whole], a.index[whole], atol=1e-2, equal_nan=True)
    np.testing.assert_allclose(b.index, a.index, atol=0.2, equal_nan=True)


@pytest.mark.parametrize("stride", [3, 4])
def test_node_costs_equal_the_exact_regions_up_to_the_border(stride):
    """With a basis spanning the kernels (tol 0), the cost at each grid node is the exact cost of that
    pixel's window, partial windows at the border included: the zero cells stand exactly
    for the region outside the convolution domain (strides 3 and 4 put the domain's first
    row at two different offsets within a cell)."""
    table = _small_table()
    i1, i2, _ = T.slanted_pair(shape=(70, 90), seed=2)
    kern1, kern2 = table.kernels("equalize")
    f = fast.FastCost(kern1, kern2, table.h1, table.h2, i1.shape, T.WINDOW, stride, 0.0,
                      lambda x, s, threads=None: np.fft.rfft2(x, s, axes=(-2, -1)),
                      lambda x, s, threads=None: np.fft.irfft2(x, s, axes=(-2, -1)))
    assert f.lead % stride != 0                          # the domain starts inside a cell
    f.L, f.coarse = f.K, np.arange(f.K)              # every entry: the full search
    node = f.cost(i1, i2).cost
    conv1, conv2 = (runtime._Convolver(k, i1.shape, 1) for k in (kern1, kern2))
    rows, cols = (runtime.window_bounds(v, T.WINDOW, kern1.shape[-1]) for v in i1.shape)
    exact, _ = runtime._cost_block(i1, i2, conv1, conv2, rows, cols)
    exact = exact[:, ::stride, ::stride]
    node = node[:, :exact.shape[1], :exact.shape[2]]     # nodes past the last pixel dropped
    np.testing.assert_array_equal(node.argmin(axis=0), exact.argmin(axis=0))
    # float32 basis responses and float32 region sums (relative rounding ~1e-6 of each
    # Gram sum, fast._region_sums) leave the cost 1 - S_ab^2 / (S_aa S_bb) a few 1e-6 off;
    # a window one pixel smaller on each side changes it by ~4e-4, 40x the tolerance.
    np.testing.assert_allclose(node, exact, rtol=0, atol=1e-5)
