"""PSF model families (dfdcal.optics.families, dfdcal.optics.diffraction): physics of each
family and the measured model."""

import numpy as np
import pytest
from scipy.integrate import quad

from dfdcal.optics.camera import REFERENCE_CAMERA as CAM
from dfdcal.optics.camera import Camera, inverse_spaced
from dfdcal.optics.diffraction import hopkins_otf
from dfdcal.optics.families import (MeasuredLens, blur_radius_px, family_lens, get_family,
                                    lsf_to_otf, width_ratio)
from dfdcal.optics.lens import RimLens, ThinLens
from dfdcal.optics.psf import Pillbox, pillbox_gauss

PITCH = CAM.pixel_pitch_m


def rms_width(x, lsf):
    w = lsf / np.trapezoid(lsf, x)
    m = np.trapezoid(x * w, x)
    return np.sqrt(np.trapezoid((x - m) ** 2 * w, x))


def test_blur_radius_is_eq7():
    d = np.array([0.7, 0.85, 0.95, 1.3])
    for f in CAM.f_numbers:
        np.testing.assert_allclose(
            blur_radius_px(CAM.focal_length_m, CAM.focus_distance_m, f, d, PITCH),
            CAM.blur_radius_px(d, f), rtol=1e-12)


def test_pillbox_and_pillbox_gauss_match_psf_module():
    rho = np.linspace(0, 3, 301)
    pb = get_family("pillbox").psf(7.3, 2.0, (), PITCH)
    np.testing.assert_allclose(pb.otf(rho), Pillbox(7.3).otf(rho), atol=2e-6)  # table lookup
    pg = get_family("pillbox-gauss").psf(7.3, 2.0, (0.4, 0.1), PITCH)
    np.testing.assert_allclose(pg.otf(rho), pillbox_gauss(7.3, np.hypot(0.4, 0.73)).otf(rho), atol=2e-6)


def test_gauss_has_the_pillbox_second_moment():
    # Subbarao's generalization: sigma^2 = per-axis second moment of the pillbox, R^2 / 4
    for R in (1.0, 5.0, 12.0):
        g = get_family("gauss").psf(R, 2.0, (), PITCH)
        assert g.variance_px2() == pytest.approx(Pillbox(R).variance_px2(), rel=1e-3)


def test_hopkins_in_focus_is_the_diffraction_limited_mtf():
    s = np.linspace(0, 2, 41)
    exact = (2 / np.pi) * (np.arccos(s / 2) - (s / 2) * np.sqrt(1 - s**2 / 4))
    np.testing.assert_allclose(hopkins_otf(s, 0 * s), exact, atol=1e-4)


@pytest.mark.parametrize("s,w", [(0.3, 3.7), (1.1, 0.8), (0.05, 40.0), (1.7, 2.0)])
def test_hopkins_table_matches_direct_quadrature(s, w):
    # H(s) = (4/pi) int_0^{1-s/2} sqrt(1-(x+s/2)^2) cos(4 pi w s x) dx
    a = 1 - s / 2
    direct = 4 / np.pi * quad(lambda x: np.sqrt(max(0.0, 1 - (x + s / 2) ** 2))
                              * np.cos(4 * np.pi * w * s * x), 0, a, limit=400)[0]
    assert hopkins_otf(s, w * s * a) == pytest.approx(direct, abs=3e-4)


def test_diffraction_tends_to_geometric_for_large_blur():
    # 12 um pixels at f/2: Airy radius 0.11 px << R = 10 px, so eq. (13) holds up to the
    # loss of contrast of the diffraction-limited pupil, 1 - MTF_dl(s), s = 2 rho lambda f / p
    rho = np.linspace(0, 1, 101)
    d = get_family("diffraction").psf(10.0, 2.0, (), PITCH)
    s = 2 * rho * 550e-9 * 2.0 / PITCH
    mtf_dl = (2 / np.pi) * (np.arccos(s / 2) - (s / 2) * np.sqrt(1 - s**2 / 4))
    assert np.all(np.abs(d.otf(rho) - Pillbox(10.0).otf(rho)) <= (1 - mtf_dl) + 2e-3)


def test_diffraction_in_focus_blurs_by_the_airy_pattern():
    # small pixels (2 um) at f/8: cutoff p / (lambda f) = 0.45 cy/px, so nothing passes above it
    fam = get_family("diffraction", wavelength_m=550e-9)
    psf = fam.psf(0.0, 8.0, (), 2e-6)
    cutoff = 2e-6 / (550e-9 * 8.0)
    assert psf.otf(np.array([0.99 * cutoff]))[0] > 0
    assert psf.otf(np.array([1.01 * cutoff, 0.6]))[0] == 0
    # and the LSF is wider than the pixel alone (rms of a 1-px box is sqrt(1/12))
    x = np.arange(-20, 20.01, 0.125)
    assert rms_width(x, psf.lsf(x)) > 1.5 * np.sqrt(1 / 12)


def test_model_lens_accepts_nominal_and_effective_f_numbers():
    lens = family_lens(get_family("pillbox"), [0.05, 1.0, 1.95, 1.33], PITCH, (2.0, 1.3))
    assert lens.family == "pillbox"
    assert lens.psf(0.9, 2.0).radius_px == pytest.approx(lens.psf(0.9, 1.95).radius_px)
    assert lens.psf(0.9, 2.0).radius_px == pytest.approx(
        abs(Camera(0.05, 1.0, PITCH, (1.95, 1.33)).blur_radius_px(0.9, 1.95)))
    with pytest.raises(ValueError, match="not calibrated"):
        lens.psf(0.9, 2.8)


def test_lsf_to_otf_is_the_projection_slice():
    # FT of the (pixel-integrated) LSF = radial OTF x pixel aperture along the normal (eq. 74-77)
    psf = Pillbox(6.0)
    x = np.arange(-20, 20.01, 0.25)
    rho = np.linspace(0, 1, 51)
    np.testing.assert_allclose(lsf_to_otf(x, psf.lsf(x), rho), psf.mtf(rho) * np.sign(
        psf.transfer(rho, 0 * rho)), atol=3e-3)


def _measured_lens(truth, distances):
    f_eff = truth.camera.f_numbers
    rho = np.linspace(0, 2, 513)
    rows, dist, fn, sup = [], [], [], []
    for f in f_eff:
        for d in distances:
            R = abs(truth.camera.blur_radius_px(d, f))
            x = np.arange(-(3 * R + 8), 3 * R + 8.01, 0.25)
            rows.append(lsf_to_otf(x, truth.psf(d, f).lsf(x), rho))
            dist.append(d), fn.append(f), sup.append(x.max())
    return MeasuredLens(truth.camera, np.array(dist), np.array(fn), rho, np.array(rows), np.array(sup))


@pytest.mark.parametrize("truth", [ThinLens(CAM, sigma_px=0.5), RimLens(CAM, rim_weight=0.4)],
                         ids=["pillbox-gauss", "rim"])
def test_measured_model_interpolates_in_blur_radius(truth):
    cal = inverse_spaced(0.8, 0.95, 6)
    lens = _measured_lens(truth, cal)
    x = np.arange(-60, 60.01, 0.125)
    for f in CAM.f_numbers:
        # at a calibration distance it is the measurement itself
        w_cal = rms_width(x, truth.psf(cal[2], f).lsf(x))
        assert rms_width(x, lens.psf(cal[2], f).lsf(x)) == pytest.approx(w_cal, rel=0.01)
        # half-way (in 1/D) between two calibration distances: the rms width follows the true
        # one, sqrt(var_optical + 1/12), to 2 %
        d = 2.0 / (1.0 / cal[2] + 1.0 / cal[3])
        w_true = rms_width(x, truth.psf(d, f).lsf(x))
        assert rms_width(x, lens.psf(d, f).lsf(x)) == pytest.approx(w_true, rel=0.02)
        assert not lens.psf(d, f).pixel_aperture


def test_width_ratio_reduces_to_the_radius_ratio_for_large_blur():
    assert width_ratio(20.0, 10.0) == pytest.approx(2.0, rel=2e-3)
    assert width_ratio(0.0, 0.0) == 1.0

