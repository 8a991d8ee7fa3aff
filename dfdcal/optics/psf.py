"""Circularly symmetric point-spread functions, represented by their radial OTF.

One representation serves every model: a circularly symmetric optical PSF is fully
described by its radial optical transfer function H(rho) (the Hankel transform, eq. 11).
By the projection-slice theorem (eq. 74-77) the 1-D Fourier transform of the line-spread
function is a radial slice of the 2-D OTF, so LSFs, pixel-sampled 2-D kernels and h3 can
all be produced from H(rho). The square pixel aperture (a 1 x 1 px box, sinc(fx) sinc(fy))
is applied when sampling; it is *not* part of ``otf``.

Units: positions in sensor pixels, frequencies in cycles per pixel.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft
from scipy.special import j0, j1

#: Samples per pixel used when rendering LSFs and kernels from the OTF. Aliasing of the
#: pixel-integrated pillbox is below 1e-4 of the peak at this rate.
DEFAULT_OVERSAMPLE = 8


class RadialPSF(ABC):
    """A circularly symmetric, unit-volume optical PSF; subclasses define ``otf``."""

    #: False for PSFs that already contain the pixel aperture (measured ones).
    pixel_aperture: bool = True

    @abstractmethod
    def otf(self, rho):
        """Radial optical transfer function H(rho), rho in cycles/pixel; H(0) = 1."""

    @abstractmethod
    def support_px(self) -> float:
        """Radius outside which the optical PSF is negligible (sizes sampling grids)."""

    def variance_px2(self) -> float:
        """Second central moment per axis of the optical PSF, -H''(0) / (4 pi^2)."""
        h = 1e-3
        d2 = (self.otf(np.array([h]))[0] - 1.0) * 2.0 / h**2  # H even: H(h) = 1 + H''(0) h^2/2
        return float(-d2 / (4.0 * np.pi**2))

    def transfer(self, fx, fy):
        """2-D transfer function including the pixel aperture when it applies."""
        fx, fy = np.asarray(fx, float), np.asarray(fy, float)
        H = self.otf(np.hypot(fx, fy))
        if self.pixel_aperture:
            H = H * np.sinc(fx) * np.sinc(fy)
        return H

    def mtf(self, rho, angle_rad: float = 0.0):
        """|transfer| along the direction ``angle_rad`` from the x axis (what an edge measures)."""
        rho = np.asarray(rho, float)
        return np.abs(self.transfer(rho * np.cos(angle_rad), rho * np.sin(angle_rad)))

    def lsf(self, x_px, angle_rad: float = 0.0, oversample: int = DEFAULT_OVERSAMPLE):
        """Line-spread function (unit area) at positions ``x_px`` along a normal at
        ``angle_rad`` from the x axis: the 1-D inverse FT of the OTF slice (eq. 74-77)."""
        x_px = np.asarray(x_px, float)
        half = max(self.support_px() + 8.0, float(np.max(np.abs(x_px), initial=0.0)) + 4.0)
        n = sfft.next_fast_len(int(2 * half * oversample) + 1)
        freq = sfft.fftfreq(n, d=1.0 / oversample)
        H = self.transfer(freq * np.cos(angle_rad), freq * np.sin(angle_rad))
        line = np.real(sfft.ifft(H)) * oversample
        grid = (np.arange(n) - n // 2) / oversample
        return np.interp(x_px, grid, sfft.fftshift(line), left=0.0, right=0.0)

    def kernel(self, size: int, oversample: int = DEFAULT_OVERSAMPLE) -> np.ndarray:
        """Pixel-sampled 2-D PSF, ``size`` x ``size`` (odd), centred, float64.

        The value at integer offset (dy, dx) is the optical PSF integrated over the pixel
        at that offset. It is computed on a grid ``oversample`` times finer than the pixels
        (so aliasing of the slowly decaying pillbox OTF stays negligible) and decimated.
        The kernel is not renormalised: its sum is the fraction of the PSF's energy inside
        the crop (1 to rounding when ``size`` covers the support).
        """
        if size < 1 or size % 2 == 0:
            raise ValueError(f"kernel size must be odd and positive, got {size}")
        span = sfft.next_fast_len(int(max(size, 2 * self.support_px() + 9)) + 8)
        n = span * oversample
        f = sfft.fftfreq(n, d=1.0 / oversample)
        H = self.transfer(f[None, :], f[:, None])
        fine = np.real(sfft.ifft2(H, workers=-1))
        pix = sfft.fftshift(fine[::oversample, ::oversample]) * oversample**2
        c, h = span // 2, size // 2
        return pix[c - h:c + h + 1, c - h:c + h + 1]

    def lsf_variance_px2(self) -> float:
        """Per-axis variance of the pixel-sampled LSF: optical + 1/12 for the pixel box."""
        return self.variance_px2() + (1.0 / 12.0 if self.pixel_aperture else 0.0)


@dataclass(frozen=True)
class Pillbox(RadialPSF):
    """Geometric-optics defocus, eq. (2); OTF eq. (13): H = 2 J1(2 pi R rho) / (2 pi R rho)."""

    radius_px: float

    def otf(self, rho):
        z = 2.0 * np.pi * abs(self.radius_px) * np.asarray(rho, float)
        out = np.ones_like(z)
        nz = np.abs(z) > 1e-8
        out[nz] = 2.0 * j1(z[nz]) / z[nz]
        return out

    def support_px(self):
        return abs(self.radius_px)

    def variance_px2(self):
        return self.radius_px**2 / 4.0


@dataclass(frozen=True)
class Gaussian(RadialPSF):
    """Gaussian PSF of standard deviation sigma per axis (Pentland); H = exp(-2 pi^2 s^2 rho^2)."""

    sigma_px: float

    def otf(self, rho):
        return np.exp(-2.0 * np.pi**2 * self.sigma_px**2 * np.asarray(rho, float) ** 2)

    def support_px(self):
        return 5.0 * abs(self.sigma_px)

    def variance_px2(self):
        return self.sigma_px**2


@dataclass(frozen=True)
class Ring(RadialPSF):
    """Thin ring of radius R (bright-rim defocus of a spherically aberrated lens); H = J0(2 pi R rho)."""

    radius_px: float

    def otf(self, rho):
        return j0(2.0 * np.pi * abs(self.radius_px) * np.asarray(rho, float))

    def support_px(self):
        return abs(self.radius_px)

    def variance_px2(self):
        return self.radius_px**2 / 2.0


@dataclass(frozen=True)
class Mixture(RadialPSF):
    """Weighted sum of PSFs (weights sum to 1): e.g. a pillbox with a bright rim."""

    parts: tuple[RadialPSF, ...]
    weights: tuple[float, ...]

    def otf(self, rho):
        return sum(w * p.otf(rho) for p, w in zip(self.parts, self.weights)) / sum(self.weights)

    def support_px(self):
        return max(p.support_px() for p in self.parts)

    def variance_px2(self):
        return sum(w * p.variance_px2() for p, w in zip(self.parts, self.weights)) / sum(self.weights)


@dataclass(frozen=True)
class Convolved(RadialPSF):
    """Convolution of PSFs: the product of their OTFs; variances add."""

    parts: tuple[RadialPSF, ...]

    def otf(self, rho):
        out = np.ones_like(np.asarray(rho, float))
        for p in self.parts:
            out = out * p.otf(rho)
        return out

    def support_px(self):
        return sum(p.support_px() for p in self.parts)

    def variance_px2(self):
        return sum(p.variance_px2() for p in self.parts)


def pillbox_gauss(radius_px: float, sigma_px: float = 0.0) -> RadialPSF:
    """Pillbox of eq. (2) convolved with a Gaussian (aberrations, sensor); plain pillbox if sigma=0."""
    if sigma_px <= 0:
        return Pillbox(radius_px)
    return Convolved((Pillbox(radius_px), Gaussian(sigma_px)))
