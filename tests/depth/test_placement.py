"""dfdcal.depth.placement: a window's estimate belongs to the sensitivity-weighted centre of
its region; placed, it is moved back to the region's centre."""

import numpy as np
import pytest

import dfdcal.depth.runtime as runtime
import dfdcal.simulate as simulate
from dfdcal.depth.placement import limited_gradient

import _tables as T

#: The slanted plane of the scenes below (m, left and right image columns).
LEFT, RIGHT = 0.945, 0.905
#: Columns next to the window's first textured column left out of the band: there the
#: textured part is a few pixels wide and its centre set by single letters.
BAND_MARGIN = 4


def test_limited_gradient_is_the_slope_on_a_ramp_and_flat_across_a_step():
    x = np.append(np.arange(0.0, 60.0, 3.0), 58.0)        # the last node closer, as in a map
    ramp = 0.1 * x[:, None] * np.ones((1, 4))
    np.testing.assert_allclose(limited_gradient(ramp, x, 4, 0), 0.1, rtol=1e-12)
    step = np.where(x < 30, 0.0, 5.0)[None, :]
    # every sample has a flat side within the baseline or sees the jump on one side only
    np.testing.assert_array_equal(limited_gradient(step, x, 4, 1), 0.0)
    gaps = ramp.copy()
    gaps[10] = np.nan                                      # a table end: one-sided beside it
    np.testing.assert_allclose(np.delete(limited_gradient(gaps, x, 4, 0), 10, 0), 0.1,
                               rtol=1e-12)


@pytest.fixture(scope="module")
def half_textured():
    """A slanted plane whose left half carries text and whose right half is blank."""
    shape, edge = (120, 320), 160
    depth = simulate.slanted_plane_depth(shape, LEFT, RIGHT)
    tex = simulate.text_texture(shape, seed=1, letter_px=20)
    tex[:, edge:] = tex.mean()
    i1, i2 = simulate.simulate_pair(tex, depth, T.LENS, simulate.Sensor(),
                                    np.random.default_rng(1), n_frames=4, vignetting=0.0)
    return i1, i2, depth, edge


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    return runtime.load_table(T.write(tmp_path_factory.mktemp("t") / "table.h5"))


def test_placement_removes_the_bias_where_the_texture_ends(table, half_textured):
    """A window reaching past the text's edge measures the depth at the centre of its
    textured part, c = (p - N/2 + edge) / 2: unplaced, its error is the slope times c - p
    (the premise, within 25 %: the blur softens the edge by the kernels' support). There
    c - p changes by -1/2 per pixel, which the first gradient pass takes for part of the
    slope; after the second the bias left is (1/2)^2 of it, so placed the error is under
    half. Where the text fills the window the placement does not add error."""
    i1, i2, depth, edge = half_textured
    n, k = T.WINDOW, table.h2.shape[-1]
    x = np.arange(depth.shape[1])
    centre = np.where(x + n // 2 > edge, (x - n // 2 + edge) / 2.0, x)
    predicted = (RIGHT - LEFT) / (depth.shape[1] - 1) * (centre - x) / depth[0]
    band = (x > edge - n // 2 + BAND_MARGIN) & (x <= edge)
    inner = (x > n) & (x < edge - n // 2)
    rows = slice(n // 2 + k // 2, depth.shape[0] - n // 2 - k // 2)   # whole windows
    err = {place: ((runtime.estimate_depth(table, i1, i2, window=n, threshold=0.0,
                                           place=place).depth - depth) / depth)[rows]
           for place in (False, True)}
    rms = lambda e, cols: np.sqrt(np.nanmean(e[:, cols] ** 2))  # noqa: E731
    assert np.nanmedian(err[False][:, band]) == pytest.approx(np.median(predicted[band]),
                                                               rel=0.25)
    assert rms(err[True], band) < 0.5 * rms(err[False], band)
    assert rms(err[True], inner) < rms(err[False], inner)


def test_placement_is_off_when_asked(table, half_textured):
    i1, i2, _, _ = half_textured
    off = runtime.DepthEstimator(table, i1.shape, window=T.WINDOW, mode="exact", place=False)
    on = runtime.DepthEstimator(table, i1.shape, window=T.WINDOW, mode="exact")
    a, b = off.estimate(i1, i2), on.estimate(i1, i2)
    np.testing.assert_array_equal(a.index, b.index)      # the windows' own estimates
    assert np.nanmax(np.abs(a.depth - b.depth)) > 0      # moved only when placed
