"""The `smooth` model's OTF surface: one penalized surface over (frequency, 1/D) per aperture.

The measured radial OTFs of one aperture (eq. 74-77: the FT of an edge's LSF is a radial
slice of the OTF) form a surface H(rho, u) over frequency rho (cy/px) and u = 1/D_o. It is
represented on a *reduced* frequency nu = rho * w(u), with w the rms width of the
thin-lens blur seen through the pixel box,

    w(u) = sqrt(R(u)^2 / 4 + 1/12),   R(u) affine in u (eq. 7 with eq. 15),

so that G(nu, u) = H(nu / w(u), u). At fixed rho the OTF of a blur of radius R oscillates
in u (the pillbox's jinc(2 pi R rho), eq. 13, runs through one period per 1/(2 rho) px of
blur radius: ~10 periods over a typical calibration range at 0.5 cy/px, sampled by ~11
distances); at fixed nu a pillbox is invariant (R / w -> 2) and what remains, the pixel box
near focus, a fixed residual blur, the shape changes of aberrations across focus, varies
slowly. In u, G is a cubic P-spline (Eilers & Marx 1996, "Flexible smoothing with
B-splines and penalties", Statist. Sci. 11): equally spaced cubic B-splines on the
calibrated range of u and a second-difference penalty on their coefficients, fitted
column by column in nu by weighted penalized least squares,

    min_c  sum_s W_s (G_s - B(u_s) c)^2 + lam * mean_s(W_s) * ||D2 c||^2,

whose limit lam -> inf is G linear in u (the null space of D2). The penalty is scaled by
each column's mean weight, so ``lam`` is dimensionless and one value suits every column.

Above the sensor's Nyquist frequency (0.5 cy/px) an OTF reaches the pixel-sampled kernels
of a table only by aliasing (Goodman, Introduction to Fourier Optics, sec. 2.4), folded onto
the lowest frequencies, which carry most of a natural scene's energy and so of the depth
signal. There the measured OTFs are noisiest relative to what they carry (the OTF of a
blur of several pixels is down to a few 1e-2) and the edge method's own sampling acts, so
the lens blends the surface into the best parametric family's OTF (the camera it already
uses; smooth in 1/D by construction) over HIGH_BAND_CY_PX: the surface keeps the band the
depth is measured in, the physics supplies the aliased remainder.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BSpline, CubicSpline

from dfdcal.optics.camera import Camera
from dfdcal.optics.families import MeasuredPSF, _effective_f, band_taper, rms_width_px
from dfdcal.optics.psf import RadialPSF

#: Degree of the B-splines in u (cubic: continuous curvature, Eilers & Marx's default).
DEGREE = 3
#: B-spline segments per calibration interval in u: enough freedom for the penalty, not
#: the knot count, to set the smoothness (Eilers & Marx 1996, sec. 3).
SEGMENTS_PER_INTERVAL = 2
#: Frequencies (cy/px) over which the lens passes from its surface to the parametric
#: family's OTF (a raised cosine): from Nyquist, where aliasing begins, to 1.5x Nyquist,
#: one sample spacing of a 1/4-px LSF's band short of the pixel box's first zero.
HIGH_BAND_CY_PX = (0.5, 0.75)
#: Relative tolerance on a distance at the ends of the calibrated range: distances are
#: compared to 1 um at 1 m (dfdcal.fit.edges rounds them so).
DISTANCE_RTOL = 1e-6


def basis(u, u_range, n_segments: int) -> np.ndarray:
    """Cubic B-spline design matrix (len(u), n_segments + DEGREE) on equally spaced knots
    over ``u_range`` (Eilers & Marx 1996). ``u`` must lie inside the range."""
    lo, hi = u_range
    inner = np.linspace(lo, hi, n_segments + 1)
    step = inner[1] - inner[0]
    knots = np.concatenate([lo - step * np.arange(DEGREE, 0, -1), inner,
                            hi + step * np.arange(1, DEGREE + 1)])
    u = np.clip(np.atleast_1d(np.asarray(u, float)), lo, hi)
    return BSpline.design_matrix(u, knots, DEGREE).toarray()


def aperture_basis(u_settings) -> tuple[tuple[float, float], int]:
    """(u range, number of B-spline segments) for one aperture's calibration distances."""
    u = np.unique(np.asarray(u_settings, float))
    return (float(u.min()), float(u.max())), SEGMENTS_PER_INTERVAL * max(len(u) - 1, 1)


def penalty(n_basis: int) -> np.ndarray:
    """D2' D2 for the second differences of ``n_basis`` coefficients."""
    d = np.diff(np.eye(n_basis), n=2, axis=0)
    return d.T @ d


def normal_matrices(B, W, lam):
    """Per nu column j the system matrix B' diag(W[:, j]) B + lam mean(W[:, j]) D2'D2,
    shape (J, nb, nb); B (n, nb), W (n, J)."""
    A = np.einsum("sj,sa,sb->jab", W, B, B)
    return A + (lam * W.mean(axis=0))[:, None, None] * penalty(B.shape[1])[None]


def solve_columns(B, G, W, lam) -> np.ndarray:
    """P-spline coefficients (nb, J) of the data G (n, J) with weights W (n, J): the
    penalized weighted least squares of the module docstring, one column of nu at a time."""
    rhs = np.einsum("sj,sa,sj->ja", W, B, G)
    return np.linalg.solve(normal_matrices(B, W, lam), rhs[..., None])[..., 0].T


def otf_from_reduced(nu, G, width_px: float, rho) -> np.ndarray:
    """H(rho) = G(rho * w) by cubic interpolation in nu, times :func:`band_taper` (the
    surface is sampled finely enough in nu that the cubic's error is << its noise)."""
    rho = np.asarray(rho, float)
    H = CubicSpline(nu, G, bc_type=((1, 0.0), "not-a-knot"))(np.minimum(rho * width_px, nu[-1]))
    return H * band_taper(rho)


def high_band_weight(rho) -> np.ndarray:
    """Weight of the parametric family's OTF at ``rho``: 0 below HIGH_BAND_CY_PX[0], 1 above
    HIGH_BAND_CY_PX[1], a raised cosine between (no step, no ringing in the kernel)."""
    lo, hi = HIGH_BAND_CY_PX
    t = np.clip((np.asarray(rho, float) - lo) / (hi - lo), 0.0, 1.0)
    return np.sin(0.5 * np.pi * t) ** 2


def blend_high_band(surface_otf, family_otf, rho) -> np.ndarray:
    """The surface's OTF below HIGH_BAND_CY_PX, the family's above (:func:`high_band_weight`);
    both edge OTFs (the pixel box along the edge normal included)."""
    b = high_band_weight(rho)
    return (1.0 - b) * surface_otf + b * family_otf


def fit_surface(u, mean, weight, lam: float, nu) -> OTFSurface:
    """The P-spline surface of one aperture through its settings' mean reduced OTFs
    ``mean`` (n, J) at 1/D ``u`` (n,) with weights ``weight`` (n, J)."""
    u_range, n_seg = aperture_basis(u)
    coef = solve_columns(basis(u, u_range, n_seg), mean, weight, lam)
    return OTFSurface(u_range, n_seg, np.asarray(nu, float), coef)


@dataclass(frozen=True)
class OTFSurface:
    """G(nu, u) of one aperture: P-spline coefficients over the calibrated range of u."""

    u_range: tuple[float, float]
    n_segments: int
    nu: np.ndarray = field(compare=False)       # (J,) reduced frequency, cycles per width
    coef: np.ndarray = field(compare=False)     # (nb, J)

    def reduced_otf(self, u: float) -> np.ndarray:
        """G(nu, u) at one u inside the calibrated range, (J,)."""
        return (basis(u, self.u_range, self.n_segments) @ self.coef)[0]

    def contains(self, u: float) -> bool:
        """Whether 1/D = ``u`` lies in the calibrated range, to DISTANCE_RTOL."""
        lo, hi = self.u_range
        return lo * (1.0 - DISTANCE_RTOL) <= u <= hi * (1.0 + DISTANCE_RTOL)


@dataclass(frozen=True)
class SmoothLens:
    """The `smooth` model (dfdcal.optics.lens protocol): the PSF at any distance inside the
    calibrated range read from its aperture's :class:`OTFSurface`, at the reduced frequency
    of the thin-lens blur of ``camera`` (eq. 7, 15; the best parametric camera). A distance
    outside the calibrated distances of that aperture is refused (ValueError): the surface
    is not checked against measurements there. ``high_band``: the parametric family's lens
    whose OTF takes over above Nyquist (:func:`blend_high_band`); None (files written before
    it) keeps the surface over the whole band."""

    camera: Camera
    surfaces: tuple[OTFSurface, OTFSurface]
    rho: np.ndarray = field(compare=False)          # (K,) the band the PSFs are tabulated on
    distances_m: np.ndarray = field(compare=False)  # (n,) calibration settings
    f_index: np.ndarray = field(compare=False)      # (n,)
    supports_px: np.ndarray = field(compare=False)  # (n,) half-width of their LSFs
    nominal_f_numbers: tuple[float, float] | None = None
    family: str = "smooth"
    high_band: object = field(default=None, compare=False)

    def psf(self, distance_m, f_number) -> RadialPSF:
        f = _effective_f(f_number, self.camera, self.nominal_f_numbers or self.camera.f_numbers)
        a = int(np.isclose(f, self.camera.f_numbers[1], rtol=1e-9, atol=0))
        u, surface = 1.0 / float(distance_m), self.surfaces[a]
        if not surface.contains(u):
            lo, hi = (1.0 / v for v in surface.u_range[::-1])
            raise ValueError(f"distance {float(distance_m):.4g} m is outside the calibrated "
                             f"distances {lo:.4g}-{hi:.4g} m of the smooth model at f/{f:.3g}: "
                             "it does not extrapolate; calibrate over the whole working range")
        width = float(rms_width_px(self.camera.blur_radius_px(distance_m, f)))
        values = otf_from_reduced(surface.nu, surface.reduced_otf(u), width, self.rho)
        if self.high_band is not None:
            family_otf = self.high_band.psf(distance_m, f_number).transfer(self.rho, 0.0)
            values = blend_high_band(values, family_otf, self.rho)
        return MeasuredPSF(self.rho, values, width * self._scaled_support(a, u))

    def _scaled_support(self, a: int, u: float) -> float:
        """Support / width interpolated linearly in 1/D between the aperture's settings."""
        rows = np.flatnonzero(self.f_index == a)
        inv = 1.0 / self.distances_m[rows]
        widths = rms_width_px(self.camera.blur_radius_px(self.distances_m[rows],
                                                         self.camera.f_numbers[a]))
        order = np.argsort(inv)
        return float(np.interp(u, inv[order], (self.supports_px[rows] / widths)[order]))
