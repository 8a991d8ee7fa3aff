"""The 2-D pupil renderer against closed-form optics (no fitted family is used here).

Cameras differ from the paper's on purpose: a 2 um pixel at f/8-f/11 (diffraction spans
several pixels) and the reference 12 um camera (defocus dominates).
"""

import numpy as np
import pytest
from scipy import fft as sfft

from dfdcal.optics.camera import REFERENCE_CAMERA, Camera
from dfdcal.simulate.pupil import PupilLens
from dfdcal.simulate.render import render_depth

#: 2 um pixels, 50 mm lens focused at 1 m: the Airy radius 1.22 lambda N_w is 2.8 px at f/8.
SMALL_PIXEL = Camera(0.05, 1.0, 2e-6, (11.0, 8.0))
MONO = {"wavelengths_nm": (550.0,), "weights": (1.0,)}


def tail_fraction(airy_px: float, r_px: float) -> float:
    """Energy of a hard-edged pupil's PSF beyond radius r: 1 - J0(v)^2 - J1(v)^2 ~ 2 / (pi v),
    v = pi r / (lambda N) (Born & Wolf sec. 8.5.2, asymptotic form)."""
    return 2.0 * airy_px / (np.pi**2 * r_px)


def test_kernels_hold_all_but_the_diffraction_tail_of_the_energy():
    lens = PupilLens(REFERENCE_CAMERA, w040_waves=1.5)
    for d, f in ((0.82, 1.3), (0.93, 2.0), (1.0, 2.0)):
        p = lens.psf(d, f)
        for s in (1, 4):
            k = p.sampled_kernel(s)
            r = (k.shape[0] // 2) / s
            assert k.shape[0] % 2 == 1 and np.allclose(k, k.T) and np.allclose(k, k[::-1])
            # energy is conserved over the FFT period; the crop loses the edge-diffraction
            # tail, of the Airy asymptote's order (spread along the blur circle's rim under
            # defocus, same order of energy): allow twice the asymptote
            assert 1.0 - 2 * tail_fraction(lens.airy_px(f, 650.0), r) < k.sum() <= 1.0 + 1e-9
        # the LSF is a projection of the same PSF: unit area over the period, and at
        # integer offsets the column sums of the pixel kernel (up to the cropped tail)
        x = np.arange(-p.projection.size // 2, p.projection.size // 2) / p.fine
        assert np.sum(p.lsf(x)) / p.fine == pytest.approx(1.0, abs=1e-9)
        k = p.sampled_kernel(1)
        xi = np.arange(k.shape[0]) - k.shape[0] // 2
        np.testing.assert_allclose(p.lsf(xi), k.sum(axis=0), atol=1e-3 * k.sum(axis=0).max())
        np.testing.assert_allclose(p.lsf(xi, np.pi / 2), p.lsf(xi), atol=1e-12)


def test_sensor_gaussian_adds_its_variance():
    """Convolution adds variances: the LSF's second moment over the FFT period (pixel box and
    sensor Gaussian applied in the Fourier domain) grows by sigma^2, and so does that of the
    pixel kernel's central part (same crop for both; the Gaussian moves a little of the
    diffraction tail across the crop, hence 5 %)."""
    d, f, sigma = 0.9, 2.0, 0.7
    base = PupilLens(REFERENCE_CAMERA, w040_waves=0.5).psf(d, f)
    blurred = PupilLens(REFERENCE_CAMERA, w040_waves=0.5, sensor_sigma_px=sigma).psf(d, f)
    x = np.arange(-base.projection.size // 2, base.projection.size // 2) / base.fine

    def lsf_var(p):
        y = p.lsf(x)
        return np.sum(y * x**2) / np.sum(y)

    # the blurred tail wraps around the period edge (where x^2 is largest): 2 %
    assert lsf_var(blurred) - lsf_var(base) == pytest.approx(sigma**2, rel=0.02)
    assert lsf_var(base) == pytest.approx(base.lsf_variance_px2(), rel=0.02)
    m = base.sampled_kernel(1).shape[0]
    xi = np.arange(m) - m // 2

    def kernel_var(p):
        col = p.kernel(m).sum(axis=0)
        return np.sum(col * xi**2) / col.sum()

    assert kernel_var(blurred) - kernel_var(base) == pytest.approx(sigma**2, rel=0.05)


def test_in_focus_psf_is_the_airy_pattern():
    """First zero at 1.22 lambda N_w; the 1/4 px samples are located by a parabola through
    the three samples about the minimum (error << 1/4 px), and the 1/4 px footprint shifts
    the zero of the quadratic minimum by O(footprint^2): 2 % is ample."""
    lens = PupilLens(SMALL_PIXEL, **MONO)
    for f in SMALL_PIXEL.f_numbers:
        k = lens.psf(1.0, f).sampled_kernel(4)
        c = k.shape[0] // 2
        prof = k[c, c:]
        i = int(np.argmax(np.diff(prof) > 0))
        a, b, e = prof[i - 1:i + 2]
        zero = (i + 0.5 * (a - e) / (a - 2 * b + e)) / 4
        assert zero == pytest.approx(1.22 * lens.airy_px(f, 550.0), rel=0.02)
        assert b < 2e-3 * prof[0]  # a true zero, filled only by the 1/4 px footprint


def test_in_focus_mtf_is_the_diffraction_mtf_of_a_circular_pupil():
    """Goodman eq. (6-32): (2/pi)(acos nu - nu sqrt(1 - nu^2)), nu = f / cutoff, 0 beyond.
    The DFT of the periodized PSF is the OTF folded with the energy outside the period,
    which lands on the lowest frequencies: tolerance = twice that tail fraction, plus the
    pupil's edge sampling (one sample of Np across the diameter: 1 / Np)."""
    lens = PupilLens(SMALL_PIXEL, **MONO)
    for f in SMALL_PIXEL.f_numbers:
        p = lens.psf(1.0, f)
        n_fft = p.projection.size
        freq = np.arange(n_fft // 2 + 1) * p.fine / n_fft
        cutoff = 1.0 / lens.airy_px(f, 550.0)
        nu = np.clip(freq / cutoff, 0.0, 1.0)
        goodman = (2 / np.pi) * (np.arccos(nu) - nu * np.sqrt(1 - nu**2))
        mtf = np.abs(sfft.rfft(p.projection))
        pupil_samples = n_fft / p.fine * cutoff
        tol = 2 * tail_fraction(1.0 / cutoff, n_fft / p.fine / 2) + 1.0 / pupil_samples
        np.testing.assert_allclose(mtf, goodman, atol=tol)
        # nothing beyond the cutoff of the sampled pupil (its edge ramp reaches 1 + 1/Np)
        assert np.all(mtf[freq > cutoff * (1 + 1.5 / pupil_samples)] < 1e-6)  # float32 DCTs


def test_large_defocus_approaches_the_geometric_pillbox():
    """At R = 21 px and lambda N_w = 0.07 px the PSF is geometric: second moment R^2 / 4 of
    eq. (2)'s pillbox; the diffraction fringes and the periodized tail add ~1 %."""
    lens = PupilLens(REFERENCE_CAMERA)
    for d, f in ((0.80, 1.3), (0.80, 2.0), (0.85, 1.3)):
        R = abs(float(REFERENCE_CAMERA.blur_radius_px(d, f)))
        assert lens.ray_radius_px(d, f) == pytest.approx(R, rel=1e-9)   # W020 = R / (4 N_w)
        assert lens.psf(d, f).variance_px2() == pytest.approx(R**2 / 4, rel=0.03)


def test_spherical_aberration_of_opposite_signs_mirrors_through_focus():
    """(W020, W040) and (-W020, -W040) give conjugate pupil functions, hence mirrored
    (for a round pupil: identical) PSFs: +W040 at a near distance equals -W040 at the far
    distance of opposite blur (1/D_far = 2/D_f - 1/D_near, eq. 7 affine in 1/D)."""
    cam = REFERENCE_CAMERA
    plus, minus = PupilLens(cam, w040_waves=1.5), PupilLens(cam, w040_waves=-1.5)
    near = 0.96
    far = 1.0 / (2.0 / cam.focus_distance_m - 1.0 / near)
    for f in cam.f_numbers:
        assert cam.blur_radius_px(far, f) == pytest.approx(-cam.blur_radius_px(near, f))
        a, b = plus.psf(near, f).kernel(31), minus.psf(far, f).kernel(31)
        np.testing.assert_allclose(a, b, atol=1e-9 * a.max())
        # ... while the sign matters on one side of focus (the test can fail)
        c = minus.psf(near, f).kernel(31)
        assert np.abs(a - c).max() > 0.05 * a.max()


def test_stopping_down_scales_spherical_aberration_as_the_cube_of_the_aperture():
    """At paraxial focus a ray at pupil radius rho lands at eps = C rho^3,
    C = 4 W040 z_i / w (Seidel transverse spherical aberration); over a uniform pupil the
    second moment per axis is C^2 / 8. With W040 ~ (N_ref/N)^4 and w ~ 1/N, C ~ N^-3: the
    moment falls as N^-6. W040 = 40 waves keeps both apertures geometric (the diffraction
    core, lambda N_w = 0.1 px, adds < 1 %)."""
    cam = REFERENCE_CAMERA
    lens = PupilLens(cam, w040_waves=40.0, **MONO)
    moments = {}
    for f in cam.f_numbers:
        w = lens.aperture_radius_m(f)
        w040 = lens.coefficients_m(cam.focus_distance_m, f, 550.0)[1]
        C = 4 * w040 * cam.sensor_distance_m / w / cam.pixel_pitch_m
        moments[f] = lens.psf(cam.focus_distance_m, f).variance_px2()
        assert moments[f] == pytest.approx(C**2 / 8, rel=0.03)
    f1, f2 = cam.f_numbers
    assert moments[f1] / moments[f2] == pytest.approx((f2 / f1) ** 6, rel=0.05)


@pytest.mark.parametrize("supersample", [1, 4])
def test_rendered_point_has_the_pupil_psf_moment(supersample):
    """The renderer uses the pupil kernels as they are: a point source images with the
    PSF's moment + 1/12 (pixel) + 1/(12 s^2) (the fine sample's footprint)."""
    lens = PupilLens(REFERENCE_CAMERA, w040_waves=-0.5)
    d, f, s = 0.88, 2.0, supersample
    n = 41 * s
    rad = np.zeros((n, n))
    rad[n // 2 + s // 2, n // 2 + s // 2] = 1.0
    img = render_depth(rad, np.full(rad.shape, d), lens, f, supersample=s)
    assert img.sum() * s**2 == pytest.approx(1.0, rel=1e-9)
    x = np.arange(img.shape[1])
    col = img.sum(axis=0) / img.sum()
    var = np.sum(col * (x - np.sum(col * x)) ** 2)
    want = lens.psf(d, f).variance_px2() + 1 / 12 + (1 / (12 * s**2) if s > 1 else 0.0)
    assert var == pytest.approx(want, rel=0.02)
