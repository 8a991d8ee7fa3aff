"""The regularized convolution ratio h3 (eq. 73-82) and the table builder."""

import numpy as np
import pytest
from scipy import signal

import dfdcal.table.build as h3
from dfdcal.optics.lens import GaussianLens, RimLens, ThinLens
from dfdcal.optics.camera import REFERENCE_CAMERA, REFERENCE_RANGE, Camera, OpticsError

LENS = ThinLens(REFERENCE_CAMERA, 0.5)
NEAR, FAR = REFERENCE_RANGE
#: eq. (82) residual level of the default regularization over the reference range, measured
#: with `dfdcal inspect tables/reference.h5` (2-D: median 0.24, max 0.296 at 0.80 m; 1-D:
#: max 0.128; k = 37). A compact h3 cannot reproduce a pillbox ratio; this guards the level.
MAX_RESIDUAL_2D = 0.305
MAX_RESIDUAL_1D = 0.135


@pytest.fixture(scope="module")
def small_table():
    return h3.build_table(LENS, NEAR, FAR, entries=6)


def test_projection_and_convolution_matrix_follow_eq_75_and_78():
    rng = np.random.default_rng(0)
    h = rng.random((7, 7))
    assert np.allclose(h3.project(h), [h[y, :].sum() for y in range(7)])  # integrate over x
    a, x = rng.random(9), rng.random(5)
    assert np.allclose(h3.convolution_matrix(a, 5) @ x, np.convolve(a, x))


def test_2d_normal_equations_match_an_explicit_convolution_matrix():
    """solve_kernel_2d builds A'A from the autocorrelation of h1; compare with dense A."""
    m, k = 9, 5
    h1 = h3.psf_pair(LENS, 0.93, m)[0]
    h2 = h3.psf_pair(LENS, 0.93, m)[1]
    s = m + k - 1
    A = np.zeros((s, s, k, k))
    for u in range(k):
        for v in range(k):
            A[u:u + m, v:v + m, u, v] = h1
    A = A.reshape(s * s, k * k)
    b = np.pad(h2, k // 2).ravel()
    reg = h3.Regularization(0.0, 0.0)
    M, rhs = A.T @ A, A.T @ b
    u, v = np.linalg.solve(M, rhs), np.linalg.solve(M, np.ones(k * k))
    dense = (u + v * (1 - u.sum()) / v.sum()).reshape(k, k)
    assert np.allclose(h3.solve_kernel_2d(h1, h2, k, reg), dense, atol=1e-9)


def test_lift_reproduces_the_profile_and_is_circularly_symmetric():
    x = np.arange(-10, 11)
    profile = np.exp(-x**2 / 18.0)
    profile /= profile.sum()
    k2 = h3.lift_profile(profile)
    assert np.allclose(h3.project(k2), profile, atol=1e-12)
    assert np.allclose(k2, k2.T) and np.allclose(k2, k2[::-1]) and np.allclose(k2, k2[:, ::-1])
    yy, xx = np.indices(k2.shape) - 10
    assert np.all(k2[np.hypot(yy, xx) > 11.5] == 0)         # stays inside r <= c + 1/2


@pytest.mark.parametrize("method", ["lift", "2d"])
def test_entry_reproduces_h2_within_its_stored_residual(method):
    m, k = 41, 21
    e = h3.ratio_entry(LENS, 0.90, k, h3.Regularization(method=method), m)
    h2_hat = signal.convolve2d(e.h1, e.h3)                  # independent full convolution
    b = np.pad(e.h2, k // 2)
    assert np.linalg.norm(h2_hat - b) / np.linalg.norm(b) == pytest.approx(e.residual, rel=1e-6)
    assert abs(e.h3.sum() - 1) < 1e-12
    assert np.allclose(e.h3, e.h3[::-1, ::-1]) and np.allclose(e.h3, e.h3.T)
    assert np.isfinite(e.negative_mass) and e.negative_mass >= 0


def test_gaussian_lens_ratio_is_the_gaussian_of_the_variance_difference():
    """Gaussians (outside the pillbox family) have an exact Gaussian ratio: variances add
    under convolution, so the profile's variance is var2 - var1 and the residual is small."""
    lens = GaussianLens(REFERENCE_CAMERA)
    d, k = 0.90, 29
    f1, f2 = REFERENCE_CAMERA.f_numbers
    m = h3.psf_size(lens, [d])
    e = h3.ratio_entry(lens, d, k, h3.Regularization(1e-6, 0.0), m)
    x = np.arange(k) - k // 2
    var = float((e.profile * x**2).sum())
    expected = lens.psf(d, f2).variance_px2() - lens.psf(d, f1).variance_px2()
    assert var == pytest.approx(expected, rel=0.02)
    assert e.residual_profile < 0.01 and e.residual < 0.02


def test_larger_lambda_smooth_gives_smoother_kernels_and_larger_residuals():
    m, k = h3.psf_size(LENS, [0.85]), 29
    h1, h2 = h3.psf_pair(LENS, 0.85, m)
    C = h3.smoothness_operator(k)
    rough, res, neg = [], [], []
    for lam in (1e-4, 1e-2, 1.0, 100.0):
        p = h3.solve_profile(h3.project(h1), h3.project(h2), k, h3.Regularization(lam, 0.0))
        rough.append(np.linalg.norm(C @ p))
        res.append(h3.residual_1d(h3.project(h1), p, h3.project(h2)))
        lifted = h3.lift_profile(p)
        neg.append(-lifted[lifted < 0].sum())
    assert np.all(np.diff(rough) < 0), rough
    assert np.all(np.diff(res) > 0), res
    # smoothing is what makes the kernels non-negative-ish: the negative mass falls with it
    assert np.all(np.diff(neg) < 0) and neg[-1] < 0.01, neg


def test_default_residuals_over_the_reference_range_stay_at_the_measured_level(small_table):
    t = small_table
    assert t.kernel_size == h3.default_kernel_size(LENS, NEAR, FAR)
    assert np.all(t.residual < MAX_RESIDUAL_2D), t.residual
    assert np.all(t.residual_profile < MAX_RESIDUAL_1D), t.residual_profile
    sums = t.h3.astype(np.float64).sum(axis=(1, 2))
    assert np.all(np.abs(sums - 1) < 1e-5)
    for name in ("h1", "h2"):
        assert np.all(np.abs(getattr(t, name).astype(np.float64).sum(axis=(1, 2)) - 1) < 1e-5)
    # the stored profile is the projection of the stored 2-D kernel (eq. 77)
    assert np.allclose(t.h3.sum(axis=1), t.h3_profile, atol=1e-6)


@pytest.mark.parametrize("method", h3.METHODS)
def test_rim_lens_outside_the_family_still_gives_valid_kernels(method):
    """A bright-rim PSF (not a pillbox) at every method: unit sum, symmetric; a solution
    fits better than not dividing at all (h3 = delta) in the space it was solved in."""
    lens, k = RimLens(REFERENCE_CAMERA), 21
    depths = [0.88, 0.95]
    m = h3.psf_size(lens, depths)
    for d in depths:
        e = h3.ratio_entry(lens, d, k, h3.Regularization(method=method), m)
        assert abs(e.h3.sum() - 1) < 1e-12 and np.allclose(e.h3, e.h3[::-1, ::-1])
        delta = np.linalg.norm(e.h1 - e.h2) / np.linalg.norm(e.h2)
        p1, p2 = h3.project(e.h1), h3.project(e.h2)
        delta_1d = np.linalg.norm(p1 - p2) / np.linalg.norm(p2)
        if method == "2d":                       # the delta kernel is in its search space
            assert e.residual < delta
        if method == "lift":                     # likewise for the 1-D problem
            assert e.residual_profile < delta_1d
        assert np.isfinite(e.residual)


def test_range_across_focus_is_refused():
    with pytest.raises(OpticsError, match="ambiguous"):
        h3.build_table(LENS, 0.95, 1.05, entries=4)


def test_identical_inputs_give_identical_table_id(small_table):
    again = h3.build_table(LENS, NEAR, FAR, entries=6)
    assert again.table_id == small_table.table_id
    other = h3.build_table(LENS, NEAR, FAR, entries=6, reg=h3.Regularization(lambda_smooth=0.5))
    assert other.table_id != small_table.table_id


def test_depth_sigma_follows_a_focus_distance_posterior():
    """Posterior lenses focused at D_f +- delta: eq. (7) R ~ (1/D - 1/D_f), so a point at D
    looks like one at 1/D' = 1/D -+ delta / D_f^2, i.e. |D' - D| = D^2 delta / D_f^2."""
    cams = [Camera(0.05, 1.0 + s, 12e-6, (2.0, 1.3)) for s in (-0.01, 0.01)]
    post = [ThinLens(c, 0.5) for c in cams]
    t = h3.build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=post)
    inner = slice(2, -2)                                   # ends of the table clip the estimate
    expected = t.depth_m**2 * 0.01 / 1.0**2
    assert np.allclose(t.depth_sigma_m[inner], expected[inner], rtol=0.25)
    same = h3.build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=[LENS])
    assert np.all(same.depth_sigma_m == 0)


def test_auto_lambda_picks_an_interior_lcurve_corner_and_says_why():
    choice = h3.choose_lambda_lcurve(LENS, h3.depth_grid(NEAR, FAR, 8, "inverse"), 21,
                                     grid=np.logspace(-5, 1, 13), n_probe=3)
    assert choice.grid[0] < choice.lambda_smooth < choice.grid[-1]
    text = choice.explain()
    assert f"{choice.lambda_smooth:.3g}" in text and "L-curve" in text
