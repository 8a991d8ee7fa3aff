"""The depth runtime (dfdcal.depth.runtime): table loading, eq. (72) cost volume, confidence,
tiling, and the `dfdcal depth` command."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from _cli import run_cli as _cli

import dfdcal.depth.runtime as runtime
import dfdcal.io.table as tableio

import _tables as T
from _paths import REFERENCE_TABLE

RUNTIME_PY = Path(runtime.__file__)


@pytest.fixture(scope="module")
def table_path(tmp_path_factory):
    return T.write(tmp_path_factory.mktemp("tables") / "table.h5")


@pytest.fixture(scope="module")
def table(table_path):
    return runtime.load_table(table_path)


@pytest.fixture(scope="module")
def slanted():
    return T.slanted_pair()


def inverse_step(table):
    """Relative depth spacing of neighbouring entries (uniform in 1/D)."""
    return float(np.max(np.abs(np.diff(1 / table.depth_m)) * table.depth_m[1:]))


# --------------------------------------------------------------------------- vendorable

def test_runtime_imports_only_numpy_h5py_optional_helpers_and_stdlib():
    tree = ast.parse(RUNTIME_PY.read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in runtime.py"
            roots.add(node.module.split(".")[0])
    third_party = roots - set(sys.stdlib_module_names)
    assert third_party <= {"numpy", "h5py", "scipy", "threadpoolctl"}, third_party


def test_runtime_works_vendored_alone(tmp_path, table_path):
    """Copied out of the package, it loads a table without importing dfdcal."""
    shutil.copy(RUNTIME_PY, tmp_path / "dfd_runtime.py")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import dfd_runtime as r; "
            "t = r.load_table(sys.argv[2]); "
            "assert not any(m.split('.')[0] == 'dfdcal' for m in sys.modules), 'dfdcal imported'; "
            "print(t.entries)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path), str(table_path)],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) == T.ENTRIES


def test_runtime_without_scipy_gives_the_same_depth(tmp_path, table_path, slanted):
    """scipy and threadpoolctl are optional: with numpy's FFT the result is the same to
    rounding, in both modes."""
    i1, i2, _ = slanted
    np.save(tmp_path / "i1.npy", i1[:60, :80])
    np.save(tmp_path / "i2.npy", i2[:60, :80])
    for module in ("fast.py", "placement.py"):
        shutil.copy(RUNTIME_PY.parent / module, tmp_path / module)
    shutil.copy(RUNTIME_PY, tmp_path / "dfd_runtime.py")
    code = ("import sys; sys.modules['scipy'] = sys.modules['threadpoolctl'] = None; "
            "sys.path.insert(0, sys.argv[1]); "
            "import numpy as np, dfd_runtime as r; assert r._fft is np.fft; "
            "t = r.load_table(sys.argv[2]); d = sys.argv[1]; "
            "i1, i2 = np.load(d + '/i1.npy'), np.load(d + '/i2.npy'); "
            "res = r.estimate_depth(t, i1, i2, window=41); "
            "np.save(d + '/index.npy', res.index); "
            "res = r.DepthEstimator(t, i1.shape, window=41).estimate(i1, i2); "
            "np.save(d + '/fast.npy', res.index)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path), str(table_path)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    ref = runtime.estimate_depth(runtime.load_table(table_path), i1[:60, :80], i2[:60, :80],
                                 window=41)
    np.testing.assert_allclose(np.load(tmp_path / "index.npy"), ref.index, atol=1e-6,
                               equal_nan=True)
    # The fast mode's basis images and window sums are float32: the two FFTs round
    # differently (~1e-7), which the cost's cancellation at its minimum (~1e-5) amplifies
    # to ~1e-5 entries, most where the parabola's three costs are nearly equal; 1e-2
    # entries is still 20x below the 0.2 entries (0.05 % of the distance) it promises.
    fast = runtime.DepthEstimator(runtime.load_table(table_path), (60, 80), window=41)
    np.testing.assert_allclose(np.load(tmp_path / "fast.npy"), fast.estimate(
        i1[:60, :80], i2[:60, :80]).index, atol=1e-2, equal_nan=True)


# --------------------------------------------------------------------------- loading

def test_load_table_matches_the_writer(table, table_path):
    src = T.table_object()
    assert table.table_id == src.table_id
    np.testing.assert_array_equal(table.depth_m, src.depth_m)
    np.testing.assert_array_equal(table.h3, src.h3.astype(np.float64))
    assert table.camera.f_number_1 == 2.0 and table.camera.f_number_2 == 1.3
    assert table.camera.expected_gain == pytest.approx((2.0 / 1.3) ** 2)
    with pytest.raises(ValueError):
        table.h3[0, 0, 0] = 1.0          # frozen arrays


def _corrupt(src, dst, edit):
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        edit(f)
    return dst


def _flip_byte(path, dataset="h3"):
    with h5py.File(path, "r") as f:
        offset = f[dataset].id.get_chunk_info(3).byte_offset
    data = bytearray(Path(path).read_bytes())
    data[offset + 20] ^= 0xFF
    Path(path).write_bytes(bytes(data))


CORRUPTIONS = {
    "newer major version": (lambda f: f.attrs.__setitem__("format_version", "2.0"), "2.0"),
    "not a table": (lambda f: f.attrs.__setitem__("format", "something-else"), "format"),
    "missing h3": (lambda f: f.__delitem__("h3"), "/h3"),
    "missing h1": (lambda f: f.__delitem__("h1"), "/h1"),
    "swapped f-numbers": (lambda f: f["camera"].attrs.__setitem__("f_number_1", 1.0), "f_number_1"),
    "decreasing depth": (lambda f: f["depth_m"].__setitem__(slice(0, 2), [0.95, 0.90]), "depth_m"),
}


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_load_rejects_what_the_validator_rejects(name, table_path, tmp_path):
    edit, word = CORRUPTIONS[name]
    bad = _corrupt(table_path, tmp_path / "bad.h5", edit)
    assert tableio.validate(bad), "the validator should reject this file too"
    with pytest.raises(runtime.TableError) as e:
        runtime.load_table(bad)
    msg = str(e.value)
    assert "\n" not in msg and str(bad) in msg and word in msg


def test_load_rejects_flipped_byte(table_path, tmp_path):
    bad = tmp_path / "flipped.h5"
    shutil.copy(table_path, bad)
    _flip_byte(bad)
    assert tableio.validate(bad)
    with pytest.raises(runtime.TableError, match="checksum"):
        runtime.load_table(bad)


def test_loads_the_shipped_reference_table():
    path = REFERENCE_TABLE
    if not path.exists():
        pytest.skip("tables/reference.h5 not built yet")
    t = runtime.load_table(path)
    assert t.table_id == tableio.read_table(path).table_id and t.entries >= 2


def test_load_rejects_non_hdf5(tmp_path):
    p = tmp_path / "x.h5"
    p.write_text("hello")
    with pytest.raises(runtime.TableError, match="not a readable HDF5"):
        runtime.load_table(p)



def _rewrite_unfiltered(f, name="residual"):
    data = f[name][()]
    del f[name]
    f.create_dataset(name, data=data)


def _scale_entry(f, name="h3", entry=2, factor=1.01):
    data = f[name][()]
    data[entry] *= factor
    del f[name]
    tableio._dataset(f, name, data, data.dtype)


def _edit(edit):
    def apply(path):
        with h5py.File(path, "a") as f:
            edit(f)
    return apply


#: Broken tables for the agreement of the two entry points: each edit makes one MUST fail.
BROKEN = {
    "newer major version": _edit(lambda f: f.attrs.__setitem__("format_version", "2.0")),
    "no format_version": _edit(lambda f: f.attrs.__delitem__("format_version")),
    "missing h1": _edit(lambda f: f.__delitem__("h1")),
    "flipped byte": _flip_byte,
    "unfiltered dataset": _edit(_rewrite_unfiltered),
    "kernel not summing to 1": _edit(_scale_entry),
    "camera attribute not a number": _edit(lambda f: f["camera"].attrs.__setitem__(
        "pixel_pitch_m", "12 um")),
    "missing provenance": _edit(lambda f: f.__delitem__("provenance")),
    "stale table_id": _edit(lambda f: f.attrs.__setitem__("table_id", "0" * 64)),
    "not HDF5": lambda p: p.write_text("hello"),
    "h3 a group": _edit(lambda f: (f.__delitem__("h3"), f.create_group("h3"))),
    "residual text": _edit(lambda f: (f.__delitem__("residual"),
                                      f.create_dataset("residual", data="none"))),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_dfdcal_validate_and_load_table_agree(name, table_path, tmp_path, capsys):
    """One checker behind both entry points: each broken table is rejected by `dfdcal
    validate` (exit 1) and by load_table (TableError) with the same problems, first first."""
    from dfdcal.cli import main

    bad = tmp_path / "bad.h5"
    shutil.copy(table_path, bad)
    BROKEN[name](bad)
    with pytest.raises(runtime.TableError) as e:
        runtime.load_table(bad)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(["validate", str(bad)])
    lines = capsys.readouterr().out.splitlines()
    assert exit_.value.code == 1
    problems = e.value.problems
    assert problems and problems == runtime.check_table(bad) == tableio.validate(bad)
    assert lines[0] == f"{bad}: {problems[0]}"
    assert lines[:-1] == [f"{bad}: {p}" for p in problems]
    assert str(e.value).startswith(f"{bad}: {problems[0]}")


def test_check_table_takes_an_open_file(table_path):
    with h5py.File(table_path, "r") as f:
        assert runtime.check_table(f) == []


def test_writer_refuses_a_table_that_breaks_the_spec(tmp_path):
    import dataclasses

    from dfdcal.errors import InputError

    t = T.table_object()
    bad = dataclasses.replace(t, depth_m=t.depth_m[::-1].copy())
    out = tmp_path / "bad.h5"
    with pytest.raises(InputError, match="strictly increasing"):
        tableio.write_table(out, bad)
    assert not out.exists() and list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- eq. (72)

@pytest.mark.parametrize("method", runtime.COST_METHODS)
def test_fast_cost_equals_literal_eq72(table, slanted, method):
    """At random pixels anywhere in the image, border (partial windows) included."""
    i1, i2, _ = slanted
    i1, i2 = i1[:64, 60:130], i2[:64, 60:130]
    fast = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method)
    rng = np.random.default_rng(1)
    pixels = [(int(y), int(x)) for y, x in zip(rng.integers(0, 64, 10), rng.integers(0, 70, 10))]
    pixels += [(0, 0), (63, 69)]                  # the corners: the smallest partial windows
    ref = runtime.reference_cost(table, i1, i2, T.WINDOW, pixels, method)
    for (y, x), c in zip(pixels, ref):
        assert fast.entry[y, x] == np.argmin(c)
        assert abs(fast.index[y, x] - np.argmin(c)) <= 0.5
        assert fast.cost[y, x] == pytest.approx(c.min(), rel=1e-8, abs=1e-14)


@pytest.mark.parametrize("method", runtime.COST_METHODS)
def test_fast_argmin_identical_to_literal(table, slanted, method):
    """The integer argmin and the cost of the cost volume equal the literal ones on a grid
    of pixels of a crop: whole windows in the middle, windows cut by every border."""
    i1, i2, _ = slanted
    i1, i2 = i1[:50, 80:130], i2[:50, 80:130]
    k1, k2 = table.kernels(method)
    grid = [0, 3, 12, 24, 25, 37, 46, 49]
    pixels = [(y, x) for y in grid for x in grid]
    ref = runtime.reference_cost(table, i1, i2, T.WINDOW, pixels, method)
    conv1 = runtime._Convolver(k1, i1.shape, 1)
    conv2 = None if k2 is None else runtime._Convolver(k2, i1.shape, 1)
    rows, cols = (runtime.window_bounds(v, T.WINDOW, k1.shape[-1]) for v in i1.shape)
    cost, _ = runtime._cost_block(i1, i2, conv1, conv2, rows, cols)
    cost = cost[:, grid][:, :, grid].reshape(table.entries, -1)
    np.testing.assert_array_equal(cost.argmin(axis=0), ref.argmin(axis=1))
    np.testing.assert_allclose(cost.T, ref, rtol=1e-8, atol=1e-14)


@pytest.mark.parametrize("method", runtime.COST_METHODS)
def test_tiled_equals_untiled(table, slanted, method):
    i1, i2, _ = slanted
    whole = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method, tile=10_000)
    tiled = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method, tile=17,
                                   threads=2)
    for name in ("index", "cost", "confidence", "gain"):
        a, b = getattr(whole, name), getattr(tiled, name)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9, equal_nan=True, err_msg=name)
    np.testing.assert_array_equal(whole.entry, tiled.entry)
    np.testing.assert_array_equal(whole.at_end, tiled.at_end)


@pytest.mark.parametrize("method", runtime.COST_METHODS)
def test_low_rank_basis_keeps_the_argmin(table, slanted, method):
    """A truncated SVD basis of the kernels (error <= 1e-6) changes the cost by ~1e-6
    relative and leaves the argmin unchanged."""
    i1, i2, _ = slanted
    exact = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method)
    low = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method, rank_tol=1e-6)
    assert runtime._Convolver(table.kernels(method)[0], (8, 8), 1, 1e-6).rank < table.entries
    np.testing.assert_array_equal(exact.entry, low.entry)
    np.testing.assert_allclose(low.cost, exact.cost, rtol=1e-4, equal_nan=True)


def test_threads_do_not_change_the_result(table, slanted):
    i1, i2, _ = slanted
    a = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, tile=32, threads=1)
    b = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, tile=32, threads=2)
    np.testing.assert_array_equal(a.index, b.index)


@pytest.mark.parametrize("method", runtime.COST_METHODS)
def test_gain_invariance(table, slanted, method):
    """Image 2 scaled by 2.4 (exposure, vignetting) gives the same depth; the gain scales."""
    i1, i2, _ = slanted
    a = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method)
    b = runtime.estimate_depth(table, i1, 2.4 * i2, window=T.WINDOW, method=method)
    np.testing.assert_allclose(a.index, b.index, rtol=0, atol=1e-7, equal_nan=True)
    np.testing.assert_allclose(b.gain, 2.4 * a.gain, rtol=1e-5, equal_nan=True)


def test_gain_estimates_the_aperture_brightness_ratio(table, slanted):
    """Per-window gain ~ (f1/f2)^2 times the vignetting ratio, which is <= 1 off-centre."""
    i1, i2, _ = slanted
    r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW)
    g = r.gain[np.isfinite(r.gain)]
    expected = table.camera.expected_gain
    assert np.all(g < expected * 1.01) and np.median(g) > 0.9 * expected


def test_gain_field_fits_a_quadratic_ratio_exactly():
    """A quadratic ratio q over a flat image: the tent-weighted means of q are q at the node
    plus q's curvature times the tent's variance, a constant for a quadratic, so the fitted
    field is q shifted by that constant, to rounding; ``at`` on a part of the image is that
    part of the field."""
    H, W, step = 300, 420, 25
    y, x = np.mgrid[:H, :W]
    ys, xs = (2 * y + 1) / H - 1, (2 * x + 1) / W - 1
    curv = -0.08                                     # q = ... + curv (x^2 + y^2)
    q = 1.0 + 0.1 * xs - 0.05 * ys + curv * (xs**2 + ys**2) + 0.02 * xs * ys
    flat = np.full((H, W), 3.0)
    G = runtime.GainField
    field = G.fit(G.node_means(flat, step), G.node_means(flat * q, step), step, (H, W))
    t = np.arange(1 - step, step)
    w = 1 - np.abs(t) / step
    var = np.sum(w * t**2) / np.sum(w)               # the discrete tent's variance, px^2
    shift = curv * 4 * var * (1 / W**2 + 1 / H**2)   # scaled coordinates: 2 / size per px
    assert field.degree == runtime.DEFAULT_GAIN_DEGREE
    np.testing.assert_allclose(field.at(), q + shift, rtol=1e-10)
    np.testing.assert_array_equal(field.at(slice(40, 97), slice(300, None)),
                                  field.at()[40:97, 300:])


def test_gain_field_removes_the_vignetting_bias(table):
    """Noise-free plane with differential vignetting (the larger aperture falls off more):
    with the fitted field the map equals the vignetting-free one to a twentieth of a table
    step (the sub-entry tolerance of a noise-free plane is 0.25 entry), where the window
    gain alone is off by more than that."""
    import dfdcal.simulate as simulate
    from dfdcal.optics.camera import REFERENCE_CAMERA

    inv = 1 / table.depth_m
    d = 1 / (0.5 * (inv[8] + inv[9]))
    shape = (320, 320)                   # enough tent nodes for the quadratic (k = 31)
    tex = simulate.text_texture(shape, seed=0, letter_px=20)
    f1, f2 = REFERENCE_CAMERA.f_numbers

    def index(vignetting, degree):
        i1, i2 = (simulate.render_scene(tex, np.full(shape, d), T.LENS, f, vignetting=vignetting)
                  for f in (f1, f2))
        r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, threshold=0.0,
                                   gain_degree=degree)
        return r.index[~r.partial]

    free = index(0.0, 0)
    rms = lambda a: float(np.sqrt(np.mean((a - free) ** 2)))  # noqa: E731
    assert rms(index(0.1, runtime.DEFAULT_GAIN_DEGREE)) < 0.05 < rms(index(0.1, 0))


@pytest.mark.parametrize("window", [41, 44])
def test_recentre_places_each_window_at_its_centre(window):
    """Windows on a surface whose index is affine in position measure it at the centres of
    their compared regions; re-centred, the map is that affine index at the pixels, to
    rounding (linear interpolation and extrapolation are exact for it). Even windows keep
    their half-pixel convention: inside, the map is unchanged."""
    H, W, k = 90, 120, 31
    (ly, hy), (lx, hx) = (runtime.window_bounds(v, window, k) for v in (H, W))
    half = (window - 1) / 2 - window // 2
    cy, cx = ((lo + hi - 1) / 2 + k // 2 - half for lo, hi in ((ly, hy), (lx, hx)))
    affine = lambda y, x: 7.0 + 0.02 * x[None, :] - 0.013 * y[:, None]  # noqa: E731
    out = runtime.recentre_index(affine(cy, cx), window, k)
    np.testing.assert_allclose(out, affine(np.arange(H), np.arange(W)), rtol=1e-12)


def test_recentre_carries_standard_deviations_through_its_weights():
    """sd=True: a uniform sd s stays s where the pixels lie between centres (weights of one
    sign summing to 1, errors alike) and grows to s sqrt(w0^2 + w1^2) > s where it is
    extrapolated (the outermost pixels: the weight beyond the last centre exceeds 1)."""
    H, W, k, window, s = 90, 120, 31, 41, 0.3
    out = runtime.recentre_index(np.full((H, W), s), window, k, sd=True)
    np.testing.assert_allclose(out[H // 2, W // 3:2 * W // 3], s, rtol=1e-12)
    lo, hi = runtime.window_bounds(W, window, k)
    centre = (lo + hi - 1) / 2 + k // 2
    beyond = np.arange(W) < centre[0]          # nearer the border than any centre
    assert beyond.any() and np.all(out[H // 2, beyond] > s)
    between = ~beyond & (np.arange(W) <= centre[-1])
    np.testing.assert_allclose(out[H // 2, between], s, rtol=1e-12)
    assert np.all(out[H // 2, beyond] < 2 * s)  # bounded: |w0| + |w1| <= 2 at base N


def test_recentre_removes_the_off_centre_bias_of_border_windows(table):
    """Slanted plane: a partial window measures the depth at the centre of its region (its
    own error is that against the true depth there). At its pixel that is off by the slope
    times the offset; re-centred, the border's error is the windows' own error, amplified
    at most by the extrapolation to the outermost pixels: weights 1 - t and t, t = -c_0 / N
    (c_0 = 17.5 px, N = 41), sqrt((1 - t)^2 + t^2) < 1.5."""
    i1, i2, truth = T.slanted_pair(shape=(160, 320))
    k = table.h2.shape[-1]
    (ly, hy), (lx, hx) = (runtime.window_bounds(v, T.WINDOW, k) for v in truth.shape)
    cy, cx = (np.rint((lo + hi - 1) / 2 + k // 2).astype(int) for lo, hi in ((ly, hy), (lx, hx)))
    at_centre = truth[np.ix_(cy, cx)]
    rms = lambda d, t, m: np.sqrt(np.mean(((d - t) / t)[m] ** 2))  # noqa: E731
    # the re-centring alone (the placement's moves, tested in test_placement.py, are not
    # among the windows' own errors that the bound amplifies)
    plain = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, recentre=False, place=False)
    moved = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, place=False)
    kept = plain.partial & np.isfinite(plain.depth)
    own = rms(plain.depth, at_centre, kept)
    assert rms(moved.depth, truth, kept) < 1.5 * own < rms(plain.depth, truth, kept)


# --------------------------------------------------------------------------- accuracy

@pytest.mark.parametrize("method", runtime.COST_METHODS)
def test_slanted_plane_depth_accuracy(table, slanted, method):
    """Noisy slanted plane: rms depth error well below one table step (sub-entry
    interpolation works), most of the valid pixels confident."""
    i1, i2, truth = slanted
    r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method=method)
    kept = np.isfinite(r.depth)
    assert kept[~r.partial].mean() > 0.8            # whole windows: most are confident
    rel = (r.depth[kept] - truth[kept]) / truth[kept]
    assert np.sqrt(np.mean(rel**2)) < 0.5 * inverse_step(table)
    # a slanted plane: depth decreases left to right
    cols = np.flatnonzero(np.isfinite(r.depth).any(axis=0))
    col = np.nanmedian(r.depth[:, cols], axis=0)
    assert np.corrcoef(np.arange(col.size), col)[0, 1] < -0.95


@pytest.mark.parametrize("entry", [3, 8, 12])
def test_fronto_parallel_plane_sub_entry(table, entry):
    """Noise-free plane halfway between two entries: fractional index within 0.25."""
    inv = 1 / table.depth_m
    d = 1 / (0.5 * (inv[entry] + inv[entry + 1]))
    i1, i2 = T.plane_pair(d)
    r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW)
    assert np.nanmedian(r.index) == pytest.approx(entry + 0.5, abs=0.25)


def test_beyond_the_table_is_flagged(table):
    i1, i2 = T.plane_pair(0.975)            # table ends at 0.95 m
    # threshold 0: the end entry's depth is reported, not masked (the one-sided minimum
    # has little curvature, hence little confidence)
    r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW, threshold=0.0)
    valid = np.isfinite(r.index)
    assert r.at_end[valid].mean() > 0.9
    assert np.nanmedian(r.depth) == pytest.approx(table.depth_m[-1], rel=1e-9)


def test_black_images_give_no_depth(table):
    z = np.zeros((50, 50))
    r = runtime.estimate_depth(table, z, z, window=T.WINDOW)
    assert np.all(np.isnan(r.depth)) and np.all(r.confidence == 0)
    assert np.all(np.isnan(r.gain)) and np.all(r.cost[np.isfinite(r.cost)] == 1.0)


def test_flat_region_has_no_confidence(table):
    i1 = np.full((60, 60), 0.4) + np.random.default_rng(0).normal(0, 1e-4, (60, 60))
    i2 = 2.37 * np.full((60, 60), 0.4) + np.random.default_rng(1).normal(0, 1e-4, (60, 60))
    r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW)
    assert np.all(r.confidence < 0.05) and np.all(np.isnan(r.depth))


def test_outputs_at_input_resolution(table, slanted):
    """Every pixel gets an estimate; those whose window (or its kernel support, k // 2 px
    beyond it) passes the image border are flagged partial, and only those."""
    i1, i2, _ = slanted
    r = runtime.estimate_depth(table, i1, i2, window=T.WINDOW)
    for a in (r.depth, r.confidence, r.cost, r.index, r.gain, r.at_end, r.partial):
        assert a.shape == i1.shape
    assert np.all(np.isfinite(r.index)) and np.all(r.entry >= 0)
    k = table.h2.shape[-1]
    lead, trail = T.WINDOW // 2 + k // 2, (T.WINDOW - 1 - T.WINDOW // 2) + (k - 1 - k // 2)
    inside = np.zeros(i1.shape, bool)
    inside[lead:i1.shape[0] - trail, lead:i1.shape[1] - trail] = True
    np.testing.assert_array_equal(r.partial, ~inside)
    assert np.all((r.confidence >= 0) & (r.confidence <= 1))


def test_partial_windows_lower_the_confidence(table, slanted):
    """The confidence is scaled by the compared share of the window: at a corner the window
    keeps N - N // 2 - k // 2 of its N rows and columns (the rest lies beyond the border or
    within the kernel half-width of it), and the confidence is at most that share."""
    i1, i2, _ = slanted
    est = runtime.DepthEstimator(table, i1.shape, window=T.WINDOW, mode="exact")
    r = est.estimate(i1, i2)
    frac = est.window_fraction()
    k = table.h2.shape[-1]
    share = (T.WINDOW - T.WINDOW // 2 - k // 2) / T.WINDOW     # rows kept at row 0
    assert frac[0, 0] == pytest.approx(share**2)
    assert np.all(r.confidence <= frac + 1e-12)
    assert np.all(frac[~r.partial] == 1.0) and np.all(frac[r.partial] < 1.0)


@pytest.mark.parametrize("mode", runtime.MODES)
def test_partial_windows_measure_the_plane_up_to_the_corners(table, mode):
    """Noise-free fronto-parallel plane halfway between two entries, larger than the
    window: every pixel, corners included, has a depth, and its fractional index is within
    a quarter entry (the sub-entry tolerance of the whole-window test) -- a partial window
    sees the same plane, only fewer of its pixels."""
    inv = 1 / table.depth_m
    entry = 8
    i1, i2 = T.plane_pair(1 / (0.5 * (inv[entry] + inv[entry + 1])), shape=(90, 90))
    r = runtime.DepthEstimator(table, i1.shape, window=T.WINDOW, mode=mode,
                               threshold=0.0).estimate(i1, i2)
    assert r.partial.mean() > 0.5 and r.partial[0, 0] and not r.partial[45, 45]
    assert np.all(np.isfinite(r.depth))
    assert np.max(np.abs(r.index - (entry + 0.5))) < 0.25
    assert r.confidence[0, 0] < r.confidence[45, 45]


# --------------------------------------------------------------------------- bad inputs

def test_bad_inputs(table, slanted):
    i1, i2, _ = slanted
    with pytest.raises(ValueError, match="same size"):
        runtime.estimate_depth(table, i1, i2[:, :-1], window=T.WINDOW)
    with pytest.raises(ValueError, match="larger than the table"):
        runtime.estimate_depth(table, i1, i2, window=table.h3.shape[-1])
    with pytest.raises(ValueError, match="larger than the images"):
        runtime.estimate_depth(table, i1, i2, window=i1.shape[0] + 1)
    with pytest.raises(ValueError, match="method"):
        runtime.estimate_depth(table, i1, i2, window=T.WINDOW, method="magic")
    with pytest.raises(ValueError, match="2-D"):
        runtime.estimate_depth(table, np.dstack([i1] * 3), np.dstack([i2] * 3))


def test_brightness_warning(table, slanted):
    i1, i2, _ = slanted
    assert runtime.brightness_warning(table, i1, i2) is None
    msg = runtime.brightness_warning(table, i2, i1)
    assert "swapped" in msg and "2.37" in msg


# --------------------------------------------------------------------------- CLI

@pytest.fixture(scope="module")
def frames(tmp_path_factory, slanted):
    import cv2

    d = tmp_path_factory.mktemp("frames")
    i1, i2, _ = slanted
    paths = {"i1": d / "i1.png", "i2": d / "i2.png", "narrow": d / "narrow.png"}
    for key, img in (("i1", i1), ("i2", i2), ("narrow", i2[:, :-5])):
        cv2.imwrite(str(paths[key]), np.rint(img).astype(np.uint16))
    return paths


def test_cli_depth_writes_maps_and_preview(table, table_path, frames, tmp_path, capsys, slanted):
    import tifffile

    out, conf, prev = tmp_path / "depth.tiff", tmp_path / "conf.tiff", tmp_path / "p.png"
    code, stdout, stderr = _cli(["depth", table_path, frames["i1"], frames["i2"], "-o", out,
                                 "--confidence", conf, "--preview", prev,
                                 "--window", T.WINDOW], capsys)
    assert code == 0, stderr
    d = tifffile.imread(out)
    truth = slanted[2]
    assert d.dtype == np.float32 and d.shape == truth.shape
    ok = np.isfinite(d)
    assert ok.mean() > 0.3
    assert np.sqrt(np.mean(((d[ok] - truth[ok]) / truth[ok]) ** 2)) < 0.5 * inverse_step(table)
    c = tifffile.imread(conf)
    assert c.shape == truth.shape and np.all((c >= 0) & (c <= 1))
    assert prev.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "warning" not in stderr


def test_cli_depth_npy_and_inverse_filter(table_path, frames, tmp_path, capsys):
    out = tmp_path / "depth.npy"
    code, _, stderr = _cli(["depth", table_path, frames["i1"], frames["i2"], "-o", out,
                            "--method", "inverse-filter", "--window", 48], capsys)
    assert code == 0, stderr
    assert np.load(out).shape == (80, 200)


@pytest.mark.parametrize("case,word", [("sizes", "same size"), ("window", "larger than"),
                                        ("table", "HDF5"), ("preview", ".png")])
def test_cli_depth_errors_exit_2_with_one_line(case, word, table_path, frames, tmp_path, capsys):
    args = {"sizes": [table_path, frames["i1"], frames["narrow"]],
            "window": [table_path, frames["i1"], frames["i2"], "--window", 9],
            "table": [frames["i1"], frames["i1"], frames["i2"]],
            "preview": [table_path, frames["i1"], frames["i2"], "--preview", tmp_path / "p.jpg"]}[case]
    code, _, stderr = _cli(["depth", *args, "-o", tmp_path / "d.tiff"], capsys)
    line = [ln for ln in stderr.splitlines() if "error" in ln]
    assert code == 2 and len(line) == 1 and word in line[0]
    assert not (tmp_path / "d.tiff").exists()


def test_cli_depth_warns_on_swapped_images(table_path, frames, tmp_path, capsys):
    code, _, stderr = _cli(["depth", table_path, frames["i2"], frames["i1"], "-o",
                            tmp_path / "d.tiff", "--window", T.WINDOW], capsys)
    assert code == 0 and "warning" in stderr and "swapped" in stderr


# One thread means one: a Dask task (dfdcal.depth.dask) limits BLAS to one thread, asks for
# threads=1 and must not compute on more (FFT workers included). One computing thread cannot
# use more CPU time than wall time, whatever the machine's load; in a fresh process
# (scipy.fft keeps its workers), under the task's BLAS limit.
CPU_OVER_WALL = """
import sys, time
import numpy as np
from threadpoolctl import threadpool_limits
import dfdcal.depth.runtime as runtime
threadpool_limits(1)
table = runtime.load_table(sys.argv[1])
rng = np.random.default_rng(0)
i1 = rng.random((400, 400)); i2 = i1.copy()
est = runtime.DepthEstimator(table, i1.shape, mode=sys.argv[2], threads=1)
est.estimate(i1, i2)
c, t = time.process_time(), time.perf_counter()
for _ in range(3):
    est.estimate(i1, i2)
print((time.process_time() - c) / (time.perf_counter() - t))
"""
#: CPU / wall of one computing thread: 1 plus the clocks' granularity and the interpreter's
#: idle helper threads (seen: 1.000-1.006; the exact mode's FFTs on both cores gave 1.11-1.24)
ONE_THREAD_CPU_OVER_WALL = 1.05


@pytest.mark.parametrize("mode", ["exact", "fast"])
def test_one_thread_computes_on_one_core(mode):
    out = subprocess.run([sys.executable, "-c", CPU_OVER_WALL, str(REFERENCE_TABLE), mode],
                         capture_output=True, text=True, check=True)
    assert float(out.stdout.split()[-1]) <= ONE_THREAD_CPU_OVER_WALL
