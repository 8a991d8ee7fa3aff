"""Independent ground truth: 2-D scalar-diffraction image formation through a circular pupil.

This path shares no code with the fitted PSF families (dfdcal.optics.families, .diffraction,
.psf): it samples the generalized pupil function on a 2-D grid, Fourier transforms it, sums
wavelengths and integrates over the pixel, so tests and benchmarks can check the fitted
models against a lens that none of them is built from.

Physics (Goodman, *Introduction to Fourier Optics*, 3rd ed., ch. 6; Hopkins 1955):

- generalized pupil P(rho) exp(i 2 pi W(rho) / lambda), rho the pupil radius normalized to
  the aperture radius w = F / (2 N) of the current f-number N (eq. 7 uses the same w);
- coherent impulse response U(u) = FT[P e^{i k W}] at u / (lambda z_i) (Goodman sec. 6.1,
  6.4), incoherent PSF |U|^2 (sec. 6.3); its OTF is the normalized pupil autocorrelation,
  cut off at 2 w / (lambda z_i) (sec. 6.3.2, eq. 6-32 for the aberration-free circular
  pupil), z_i = D_i the lens-to-sensor distance of eq. (6);
- defocus (focusing error, Goodman sec. 6.4.1): an object at D_o images at
  z_a = F D_o / (D_o - F) (+ the focus shift of this wavelength), the sensor is at z_i, so
  W020 = (w^2 / 2) (1 / z_i - 1 / z_a). With eq. (7)'s blur radius R = w (z_a - z_i) / z_a
  this is W020 = w R / (2 z_i) = R / (4 N_w), N_w = z_i / (2 w) the working f-number: the
  familiar geometric blur radius R = 4 N_w W020 (longitudinal defocus dz = 8 N_w^2 W020;
  Wyant & Creath, "Basic wavefront aberration theory", 1992, sec. 3). W020 has the sign
  of R: positive for objects nearer than the focus distance;
- spherical aberration W040 rho^4 (+ W060 rho^6), Seidel/Hopkins form, given in waves at
  REFERENCE_WAVELENGTH_NM at ``reference_f_number``; the same lens stopped down to N has
  an aperture radius smaller by N_ref / N, so W040 scales as (N_ref / N)^4 and W060 as
  (N_ref / N)^6 (the coefficient of r^4 in the pupil coordinate r = w rho is fixed);
- longitudinal colour: the image of wavelength lambda lies a distance
  ``lca_um_per_100nm`` * (lambda - lambda_ref) / 100 nm behind that of lambda_ref;
- optional amplitude apodization exp(-rho^2 / (2 a^2)) (a "smooth transfer focus" lens:
  under defocus the geometric PSF is the pupil's intensity transmission scaled by R, a
  truncated Gaussian of sigma a R);
- the ray aberration (Wyant & Creath eq. 2) eps(rho) = (z_i / w) dW/drho sizes the PSF.

Sampling (the reason for each number is next to its constant): the image-plane samples are
``n`` per pixel, n a multiple of every supersample the renderer asks for and at least twice
the incoherent cutoff in cycles per pixel, so the sampled intensity is not aliased and the
pixel (box) integration can be done exactly in the Fourier domain (multiply the DFT of the
intensity by sinc(fx / s) sinc(fy / s), then decimate). The field of view (the period of
the FFT) covers the largest ray aberration plus a margin, which is also the condition that
the pupil phase is sampled without aliasing (a ray landing outside the field of view is a
pupil phase gradient above the pupil grid's Nyquist rate).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from dfdcal.optics.camera import Camera

#: Wavelength at which W040 / W060 are specified and around which colour shifts focus (nm).
REFERENCE_WAVELENGTH_NM = 550.0
#: Default spectrum: 7 wavelengths over 450-650 nm weighted by a Gaussian of sd 80 nm about
#: 550 nm, roughly a daylight source seen by a silicon sensor behind an IR-cut filter.
DEFAULT_WAVELENGTHS_NM = tuple(np.linspace(450.0, 650.0, 7).tolist())
DEFAULT_WEIGHTS = tuple(np.exp(-0.5 * ((np.array(DEFAULT_WAVELENGTHS_NM) - 550.0) / 80.0) ** 2)
                        .round(6).tolist())
#: Kernel samplings (samples per pixel) the renderer may ask for: 1 (scenes) and 4 (charts,
#: dfdcal.simulate.chart.render_chart's default supersample). The fine grid has a multiple
#: of 4 samples per pixel, so every such grid is a decimation of it.
SUPERSAMPLES = (1, 4)
FINE_MULTIPLE = 4
#: Samples per cycle of the incoherent cutoff frequency: 2 = Nyquist for the intensity,
#: whose spectrum (the OTF) vanishes beyond the cutoff (Goodman eq. 6-32).
NYQUIST = 2.0
#: Field-of-view margin beyond the largest ray aberration, in pixels and in units of
#: lambda N_w (the Airy scale): diffraction spreads light a few Airy radii outside the
#: geometric shadow, and light beyond the FFT period would wrap around.
MARGIN_PX = 4.0
MARGIN_AIRY = 20.0
#: Ray-aberration curve samples over rho in [0, 1] (a polynomial of degree 5 at most).
RAY_SAMPLES = 129
#: Sensor-Gaussian support in standard deviations.
GAUSS_SUPPORT_SD = 5.0
#: PSFs kept per process (each holds its kernels at every SUPERSAMPLES sampling).
CACHE_SIZE = 384


@dataclass(frozen=True)
class PupilLens:
    """A lens imaged by 2-D scalar diffraction of its circular pupil (module docstring).

    Parameters
    ----------
    camera : Camera
        Thin-lens geometry (focal length, focus distance, pixel pitch, f-numbers).
    w040_waves, w060_waves : float
        Spherical aberration coefficients in waves at REFERENCE_WAVELENGTH_NM at
        ``reference_f_number``; scaled by (N_ref / N)^4 and ^6 at other f-numbers.
    reference_f_number : float or None
        f-number at which the coefficients are given; None = the larger aperture
        ``camera.f_numbers[1]``.
    lca_um_per_100nm : float
        Longitudinal colour: image-side focus shift per 100 nm of wavelength (um), > 0 when
        longer wavelengths focus farther from the lens.
    apodization : float
        Gaussian amplitude apodization sd in pupil radii; 0 = uniform pupil.
    sensor_sigma_px : float
        Optional Gaussian blur of the sensor (crosstalk), in pixels.
    wavelengths_nm, weights : tuple of float
        The spectrum: sample wavelengths and their flux weights (normalized to unit sum).
    """

    camera: Camera
    w040_waves: float = 0.0
    w060_waves: float = 0.0
    reference_f_number: float | None = None
    lca_um_per_100nm: float = 0.0
    apodization: float = 0.0
    sensor_sigma_px: float = 0.0
    wavelengths_nm: tuple[float, ...] = DEFAULT_WAVELENGTHS_NM
    weights: tuple[float, ...] = DEFAULT_WEIGHTS
    family: str = "pupil"

    def __post_init__(self):
        if len(self.wavelengths_nm) != len(self.weights) or not self.wavelengths_nm:
            raise ValueError("wavelengths_nm and weights must be non-empty and of equal length")
        if min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(f"spectral weights must be >= 0 with a positive sum, "
                             f"got {self.weights}")

    def psf(self, distance_m: float, f_number: float) -> PupilPSF:
        """The polychromatic PSF at this setting (cached per (distance, f-number))."""
        return _cached_psf(self, float(distance_m), float(f_number))

    def aperture_radius_m(self, f_number: float) -> float:
        """w = F / (2 N): the pupil radius of eq. (7)."""
        return self.camera.focal_length_m / (2.0 * f_number)

    def coefficients_m(self, distance_m: float, f_number: float, wavelength_nm: float):
        """(W020, W040, W060) in metres of optical path for one wavelength (module docstring)."""
        cam, w = self.camera, self.aperture_radius_m(f_number)
        F, zi, Do = cam.focal_length_m, cam.sensor_distance_m, float(distance_m)
        shift = self.lca_um_per_100nm * 1e-6 * (wavelength_nm - REFERENCE_WAVELENGTH_NM) / 100.0
        za = F * Do / (Do - F) + shift
        w020 = 0.5 * w**2 * (1.0 / zi - 1.0 / za)
        scale = (self.reference_f_number or cam.f_numbers[1]) / f_number
        lam0 = REFERENCE_WAVELENGTH_NM * 1e-9
        return w020, self.w040_waves * lam0 * scale**4, self.w060_waves * lam0 * scale**6

    def ray_radius_px(self, distance_m: float, f_number: float) -> float:
        """Largest transverse ray aberration |eps| = (z_i / w) |dW/drho| over the pupil and the
        spectrum, in pixels (for W020 alone: |R| of eq. 7, 15)."""
        rho = np.linspace(0.0, 1.0, RAY_SAMPLES)
        zi, w = self.camera.sensor_distance_m, self.aperture_radius_m(f_number)
        worst = 0.0
        for lam in self.wavelengths_nm:
            a2, a4, a6 = self.coefficients_m(distance_m, f_number, lam)
            slope = 2 * a2 * rho + 4 * a4 * rho**3 + 6 * a6 * rho**5
            worst = max(worst, float(np.max(np.abs(slope))) * zi / w)
        return worst / self.camera.pixel_pitch_m

    def airy_px(self, f_number: float, wavelength_nm: float) -> float:
        """lambda N_w in pixels, N_w = z_i / (2 w) the working f-number."""
        nw = self.camera.sensor_distance_m / (2.0 * self.aperture_radius_m(f_number))
        return wavelength_nm * 1e-9 * nw / self.camera.pixel_pitch_m


@dataclass(frozen=True, eq=False)
class PupilPSF:
    """A PSF sampled by :func:`pupil_psf`: kernels at each SUPERSAMPLES sampling, each sample
    the PSF integrated over its own footprint (1 / s px square), and the optical LSF.

    Implements what the simulator and the table builder ask of a PSF (``kernel``,
    ``sampled_kernel``, ``lsf``, ``support_px``, ``variance_px2``, ``lsf_variance_px2``).
    """

    kernels: dict            # supersample -> centred odd square kernel, unit total energy
    projection: np.ndarray   # optical PSF summed along y at 1 / fine px, centre at index 0
    fine: int                # samples per pixel of ``projection``
    support: float           # radius (px) outside which the optical PSF is negligible
    variance: float          # optical second central moment per axis, px^2
    sensor_sigma_px: float = 0.0
    pixel_aperture = True

    def support_px(self) -> float:
        return self.support

    def variance_px2(self) -> float:
        return self.variance

    def lsf_variance_px2(self) -> float:
        """Per-axis variance of the pixel-sampled LSF: optical + 1/12 for the pixel box."""
        return self.variance + 1.0 / 12.0

    def sampled_kernel(self, supersample: int = 1) -> np.ndarray:
        """The kernel at 1 / ``supersample`` px, each sample integrated over its footprint."""
        if supersample not in self.kernels:
            raise ValueError(f"pupil PSFs are sampled at {sorted(self.kernels)} samples per pixel, "
                             f"not {supersample}")
        return self.kernels[supersample]

    def kernel(self, size: int) -> np.ndarray:
        """Pixel-integrated ``size`` x ``size`` kernel (odd), centred, not renormalized."""
        if size < 1 or size % 2 == 0:
            raise ValueError(f"kernel size must be odd and positive, got {size}")
        k = self.kernels[1]
        h, c = size // 2, k.shape[0] // 2
        if h <= c:
            return k[c - h:c + h + 1, c - h:c + h + 1].copy()
        return np.pad(k, h - c)

    def lsf(self, x_px, angle_rad: float = 0.0) -> np.ndarray:
        """Line-spread function (unit area, per px) at ``x_px`` along a normal at ``angle_rad``.

        The optical PSF is circularly symmetric, so its projection is the same in every
        direction; the pixel box projects onto the normal as the convolution of boxes of
        widths |cos a| and |sin a|, applied (with the sensor Gaussian) in the Fourier domain.
        """
        n, N = self.fine, self.projection.size
        f = sfft.rfftfreq(N, d=1.0 / n)
        box = np.sinc(f * np.cos(angle_rad)) * np.sinc(f * np.sin(angle_rad))
        gauss = np.exp(-2.0 * (np.pi * self.sensor_sigma_px * f) ** 2)
        H = sfft.rfft(self.projection) * box * gauss
        line = sfft.fftshift(sfft.irfft(H, N)) * n
        grid = (np.arange(N) - N // 2) / n
        return np.interp(np.asarray(x_px, float), grid, line, left=0.0, right=0.0)


@functools.lru_cache(maxsize=CACHE_SIZE)
def _cached_psf(lens: PupilLens, distance_m: float, f_number: float) -> PupilPSF:
    return pupil_psf(lens, distance_m, f_number)


def fine_sampling(lens: PupilLens, distance_m: float, f_number: float) -> tuple[int, int, float]:
    """(n samples per pixel, FFT size, support radius in px) of the image-plane grid.

    n >= NYQUIST x the incoherent cutoff 1 / (lambda_min N_w) in cycles per pixel, a
    multiple of FINE_MULTIPLE; the FFT period (size / n px, an integer number of pixels)
    covers twice the largest ray aberration plus the margin.
    """
    lam_min, lam_max = min(lens.wavelengths_nm), max(lens.wavelengths_nm)
    cutoff = 1.0 / lens.airy_px(f_number, lam_min)
    n = FINE_MULTIPLE * int(np.ceil(NYQUIST * cutoff / FINE_MULTIPLE))
    support = (lens.ray_radius_px(distance_m, f_number)
               + MARGIN_AIRY * lens.airy_px(f_number, lam_max)
               + GAUSS_SUPPORT_SD * lens.sensor_sigma_px)
    period = 2 * int(np.ceil(support + MARGIN_PX)) + 1
    while sfft.next_fast_len(n * period) != n * period:
        period += 2
    return n, n * period, support


def pupil_amplitude(rho: np.ndarray, step: float, apodization: float) -> np.ndarray:
    """Pupil transmission: 1 inside rho < 1 with the edge sample weighted by its covered
    fraction (a one-sample linear ramp, so the sampled aperture area is right to O(step^2)),
    times the Gaussian apodization if any."""
    amp = np.clip((1.0 - rho) / step + 0.5, 0.0, 1.0)
    if apodization > 0:
        amp = amp * np.exp(-0.5 * (rho / apodization) ** 2)
    return amp


def _even_weights(m: int) -> np.ndarray:
    """Multiplicity of quadrant samples 0..m-1 in the even periodic extension of period
    2 (m - 1): the first and last once, the others twice (DCT-I symmetry)."""
    w = np.full(m, 2.0)
    w[0] = w[-1] = 1.0
    return w


def monochromatic_intensity(lens: PupilLens, distance_m: float, f_number: float,
                            wavelength_nm: float, n: int, size: int) -> np.ndarray:
    """|FT(pupil function)|^2 on the image grid of 1 / n px and period ``size`` samples,
    one quadrant (u, v >= 0, origin at [0, 0]), normalized to unit energy over the period
    (Goodman sec. 6.3; Parseval).

    Image spacing du = lambda z_i / (size dx) for pupil spacing dx (the amplitude PSF is the
    Fraunhofer pattern of the exit pupil at coordinates x / (lambda z_i), Goodman sec. 6.1),
    so du = pitch / n needs dx = lambda z_i n / (size pitch). The pupil function of a
    rotationally symmetric W is even in x and y, so its DFT is the sum of two type-I cosine
    transforms (of the real and imaginary parts) over one quadrant: the same numbers as the
    full 2-D FFT, 4x cheaper;
    single precision (relative rounding ~1e-7 of the peak) halves the cost again.
    """
    cam, lam = lens.camera, wavelength_nm * 1e-9
    w = lens.aperture_radius_m(f_number)
    step = lam * cam.sensor_distance_m * n / (size * cam.pixel_pitch_m) / w   # in pupil radii
    half = int(np.floor(1.0 / step + 0.5)) + 1
    x = np.arange(half + 1) * step
    rho = np.hypot(x[None, :], x[:, None])
    a2, a4, a6 = (c / lam for c in lens.coefficients_m(distance_m, f_number, wavelength_nm))
    r2 = rho**2
    phase = 2.0 * np.pi * r2 * (a2 + r2 * (a4 + r2 * a6))
    amp = pupil_amplitude(rho, step, lens.apodization)
    m = size // 2 + 1
    inten = np.zeros((m, m))
    for part in (amp * np.cos(phase), amp * np.sin(phase)):
        # rows beyond the pupil are zero: transform the pupil's rows first, then the columns
        rows = sfft.dct(part.astype(np.float32), type=1, n=m, axis=1, workers=1)
        inten += sfft.dct(rows, type=1, n=m, axis=0, workers=1).astype(np.float64) ** 2
    wq = _even_weights(m)
    return inten / (wq @ inten @ wq)


def pupil_psf(lens: PupilLens, distance_m: float, f_number: float) -> PupilPSF:
    """The polychromatic PSF of ``lens`` at (distance, f-number), pixel-integrated.

    Sum over the spectrum of the unit-energy monochromatic PSFs weighted by the flux
    weights; then, per sampling s in SUPERSAMPLES, the spectrum of the intensity (its OTF,
    again a type-I cosine transform of the quadrant) times the footprint box
    sinc(fx / s) sinc(fy / s) (exact for an intensity sampled above Nyquist) and the
    sensor Gaussian, back-transformed and decimated to s samples per pixel.
    """
    n, size, support = fine_sampling(lens, distance_m, f_number)
    wts = np.asarray(lens.weights, float) / np.sum(lens.weights)
    m = size // 2 + 1
    inten = np.zeros((m, m))
    for lam, wt in zip(lens.wavelengths_nm, wts):
        if wt > 0:
            inten += wt * monochromatic_intensity(lens, distance_m, f_number, lam, n, size)
    wq = _even_weights(m)
    xq = np.arange(m) / n                                   # px
    proj_q = wq @ inten                                      # summed over y, x >= 0
    variance = float(np.sum(wq * proj_q * xq**2)) + lens.sensor_sigma_px**2
    projection = np.concatenate([proj_q, proj_q[-2:0:-1]])   # periodic, origin at index 0
    spec = sfft.dctn(inten, type=1, workers=1)
    f = np.arange(m) * n / size                              # cycles per px
    gauss = np.exp(-2.0 * (np.pi * lens.sensor_sigma_px * f) ** 2)
    kernels = {}
    for s in SUPERSAMPLES:
        box = np.sinc(f / s) * gauss
        quad = sfft.idctn(spec * np.outer(box, box), type=1, workers=1)[::n // s, ::n // s]
        h = min(int(np.ceil(s * (support + 1.0))), quad.shape[0] - 2)
        quad = quad[:h + 1, :h + 1] * (n // s) ** 2
        full = np.concatenate([quad[:0:-1], quad])
        kernels[s] = np.concatenate([full[:, :0:-1], full], axis=1)
    return PupilPSF(kernels, projection, n, support, variance, lens.sensor_sigma_px)
