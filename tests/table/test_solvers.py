"""The regularized convolution ratio h3 (eq. 73-82): operators, the three solvers, eq. (82)."""

import numpy as np
import pytest
from scipy import signal

from dfdcal.optics.camera import REFERENCE_CAMERA
from dfdcal.optics.lens import GaussianLens, RimLens, ThinLens
from dfdcal.table.build import ratio_entry
from dfdcal.table.regularization import Regularization
from dfdcal.table.sampling import psf_pair, psf_size
from dfdcal.table.regularization import SOLVERS
from dfdcal.table.solvers import (check_kernel_size, convolution_matrix, lift_profile,
                                  project, residual_1d, smoothness_operator, solve_kernel_2d,
                                  solve_profile)

LENS = ThinLens(REFERENCE_CAMERA, 0.5)


def test_projection_and_convolution_matrix_follow_eq_75_and_78():
    rng = np.random.default_rng(0)
    h = rng.random((7, 7))
    assert np.allclose(project(h), [h[y, :].sum() for y in range(7)])  # integrate over x
    a, x = rng.random(9), rng.random(5)
    assert np.allclose(convolution_matrix(a, 5) @ x, np.convolve(a, x))


def test_2d_normal_equations_match_an_explicit_convolution_matrix():
    """solve_kernel_2d builds A'A from the autocorrelation of h1; compare with dense A."""
    m, k = 9, 5
    h1 = psf_pair(LENS, 0.93, m)[0]
    h2 = psf_pair(LENS, 0.93, m)[1]
    s = m + k - 1
    A = np.zeros((s, s, k, k))
    for u in range(k):
        for v in range(k):
            A[u:u + m, v:v + m, u, v] = h1
    A = A.reshape(s * s, k * k)
    b = np.pad(h2, k // 2).ravel()
    reg = Regularization(0.0, 0.0)
    M, rhs = A.T @ A, A.T @ b
    u, v = np.linalg.solve(M, rhs), np.linalg.solve(M, np.ones(k * k))
    dense = (u + v * (1 - u.sum()) / v.sum()).reshape(k, k)
    assert np.allclose(solve_kernel_2d(h1, h2, k, reg), dense, atol=1e-9)


def test_lift_reproduces_the_profile_and_is_circularly_symmetric():
    x = np.arange(-10, 11)
    profile = np.exp(-x**2 / 18.0)
    profile /= profile.sum()
    k2 = lift_profile(profile)
    assert np.allclose(project(k2), profile, atol=1e-12)
    assert np.allclose(k2, k2.T) and np.allclose(k2, k2[::-1]) and np.allclose(k2, k2[:, ::-1])
    yy, xx = np.indices(k2.shape) - 10
    assert np.all(k2[np.hypot(yy, xx) > 11.5] == 0)         # stays inside r <= c + 1/2


@pytest.mark.parametrize("method", ["lift", "2d"])
def test_entry_reproduces_h2_within_its_stored_residual(method):
    m, k = 41, 21
    e = ratio_entry(LENS, 0.90, k, Regularization(method=method), m)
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
    m = psf_size(lens, [d])
    e = ratio_entry(lens, d, k, Regularization(1e-6, 0.0), m)
    x = np.arange(k) - k // 2
    var = float((e.profile * x**2).sum())
    expected = lens.psf(d, f2).variance_px2() - lens.psf(d, f1).variance_px2()
    assert var == pytest.approx(expected, rel=0.02)
    assert e.residual_profile < 0.01 and e.residual < 0.02


def test_larger_lambda_smooth_gives_smoother_kernels_and_larger_residuals():
    m, k = psf_size(LENS, [0.85]), 29
    h1, h2 = psf_pair(LENS, 0.85, m)
    C = smoothness_operator(k)
    rough, res, neg = [], [], []
    for lam in (1e-4, 1e-2, 1.0, 100.0):
        p = solve_profile(project(h1), project(h2), k, Regularization(lam, 0.0))
        rough.append(np.linalg.norm(C @ p))
        res.append(residual_1d(project(h1), p, project(h2)))
        lifted = lift_profile(p)
        neg.append(-lifted[lifted < 0].sum())
    assert np.all(np.diff(rough) < 0), rough
    assert np.all(np.diff(res) > 0), res
    # smoothing is what makes the kernels non-negative-ish: the negative mass falls with it
    assert np.all(np.diff(neg) < 0) and neg[-1] < 0.01, neg


@pytest.mark.parametrize("method", SOLVERS)
def test_rim_lens_outside_the_family_still_gives_valid_kernels(method):
    """A bright-rim PSF (not a pillbox) at every method: unit sum, symmetric; a solution
    fits better than not dividing at all (h3 = delta) in the space it was solved in."""
    lens, k = RimLens(REFERENCE_CAMERA), 21
    depths = [0.88, 0.95]
    m = psf_size(lens, depths)
    for d in depths:
        e = ratio_entry(lens, d, k, Regularization(method=method), m)
        assert abs(e.h3.sum() - 1) < 1e-12 and np.allclose(e.h3, e.h3[::-1, ::-1])
        delta = np.linalg.norm(e.h1 - e.h2) / np.linalg.norm(e.h2)
        p1, p2 = project(e.h1), project(e.h2)
        delta_1d = np.linalg.norm(p1 - p2) / np.linalg.norm(p2)
        if method == "2d":                       # the delta kernel is in its search space
            assert e.residual < delta
        if method == "lift":                     # likewise for the 1-D problem
            assert e.residual_profile < delta_1d
        assert np.isfinite(e.residual)


@pytest.mark.parametrize("k", [1, 2, 4, 20])
def test_kernel_sizes_must_be_odd_and_at_least_3(k):
    with pytest.raises(ValueError, match="odd and >= 3"):
        check_kernel_size(k)
    with pytest.raises(ValueError, match="odd and >= 3"):
        ratio_entry(LENS, 0.90, k, Regularization(), 21)
