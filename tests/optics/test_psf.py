"""Radial-OTF PSFs: moments, normalization, agreement between LSF, kernel and OTF."""

import numpy as np
import pytest

from dfdcal.optics.psf import Convolved, Gaussian, Mixture, Pillbox, Ring, pillbox_gauss


@pytest.mark.parametrize("R", [1.0, 3.0, 8.0, 21.0])
def test_pillbox_lsf_second_moment_is_R2_over_4_plus_pixel(R):
    x = np.arange(-R - 10, R + 10, 0.01)
    lsf = Pillbox(R).lsf(x)
    assert lsf.sum() * 0.01 == pytest.approx(1.0, abs=1e-6)
    var = (lsf * x**2).sum() / lsf.sum()
    # sampling the LSF on a 1/8-px grid adds < 1/(6*64) px^2
    assert var == pytest.approx(R**2 / 4 + 1 / 12, abs=2.0 / (6 * 64) + 1e-4)


def test_pillbox_lsf_matches_analytic_semicircle_away_from_edges():
    R = 10.0
    x = np.linspace(-7, 7, 29)
    # pixel box convolved with 2/(pi R^2) sqrt(R^2 - x^2); inside |x| < R - 1 the box
    # average of the semicircle differs from its centre value by < 1e-3 relative
    fine = np.linspace(-0.5, 0.5, 2001)
    ref = np.array([np.mean(2 / (np.pi * R**2) * np.sqrt(R**2 - (xi + fine) ** 2)) for xi in x])
    np.testing.assert_allclose(Pillbox(R).lsf(x), ref, rtol=2e-3)


@pytest.mark.parametrize("R", [0.7, 4.0, 15.0])
def test_kernel_equals_area_coverage_of_the_disk(R):
    size = 2 * int(np.ceil(R)) + 5
    k = Pillbox(R).kernel(size)
    s = 32
    yy, xx = (np.mgrid[: size * s, : size * s] + 0.5) / s - size / 2
    ref = (xx**2 + yy**2 <= R * R).reshape(size, s, size, s).mean(axis=(1, 3))
    ref /= np.pi * R**2
    assert abs(k.sum() - 1) < 1e-3
    np.testing.assert_allclose(k, ref, atol=2e-3 * k.max() + 1.0 / (s * np.pi * R**2))


def test_variances_add_under_convolution_and_mix():
    p = Convolved((Pillbox(5.0), Gaussian(1.5)))
    assert p.variance_px2() == pytest.approx(25 / 4 + 2.25)
    # numerical moment from the OTF curvature agrees with the analytic one
    num = super(Convolved, p).variance_px2()
    assert num == pytest.approx(25 / 4 + 2.25, rel=1e-4)
    m = Mixture((Pillbox(4.0), Ring(4.0)), (0.6, 0.4))
    assert m.variance_px2() == pytest.approx(0.6 * 4 + 0.4 * 8)
    assert super(Mixture, m).variance_px2() == pytest.approx(0.6 * 4 + 0.4 * 8, rel=1e-4)


def test_mtf_includes_pixel_sinc_and_pillbox_zero():
    R = 6.0
    rho0 = 3.8317 / (2 * np.pi * R)  # first zero of J1, eq. (55)-(57)
    assert Pillbox(R).mtf(np.array([rho0]))[0] == pytest.approx(0.0, abs=1e-4)
    g = Gaussian(1.0)
    rho = np.linspace(0, 0.5, 11)
    np.testing.assert_allclose(g.mtf(rho), np.exp(-2 * np.pi**2 * rho**2) * np.abs(np.sinc(rho)))


def test_pillbox_gauss_reduces_to_pillbox():
    assert pillbox_gauss(3.0, 0.0) == Pillbox(3.0)
    with pytest.raises(ValueError):
        Pillbox(3.0).kernel(4)
