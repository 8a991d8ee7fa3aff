"""A lens = a camera plus the PSF it produces at every (distance, f-number).

Everything downstream of the optics (simulator, h3 tables) asks a ``Lens`` for
``psf(distance_m, f_number) -> RadialPSF``; fitted models (dfdcal.optics.families / dfdcal.fit.run)
and the simulator's ground truth both implement it, and tests plug in lenses outside
the fitted families (Gaussian-only, bright rim, diffraction) through the same door.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dfdcal.optics.camera import Camera
from dfdcal.optics.psf import Convolved, Gaussian, Mixture, Pillbox, RadialPSF, Ring, pillbox_gauss


@runtime_checkable
class Lens(Protocol):
    camera: Camera

    def psf(self, distance_m: float, f_number: float) -> RadialPSF:
        """The optical PSF (pixel aperture applied when sampled) at this setting."""


def blur_size_px(camera: Camera, distance_m: float, f_number: float) -> float:
    """|R| in pixels, eq. (7) and (15)."""
    return abs(float(camera.blur_radius_px(distance_m, f_number)))


@dataclass(frozen=True)
class ThinLens:
    """Geometric defocus, eq. (2) with R from eq. (7), convolved with a Gaussian of
    sigma = hypot(sigma_px, sigma_per_px * R) (residual blur growing with defocus)."""

    camera: Camera
    sigma_px: float = 0.0
    sigma_per_px: float = 0.0
    family: str = "pillbox-gauss"

    def psf(self, distance_m, f_number):
        R = blur_size_px(self.camera, distance_m, f_number)
        return pillbox_gauss(R, float(np.hypot(self.sigma_px, self.sigma_per_px * R)))


@dataclass(frozen=True)
class GaussianLens:
    """Pentland's model: a Gaussian with sigma = k R (k = 1/2 matches the pillbox moment)."""

    camera: Camera
    k: float = 0.5
    family: str = "gauss"

    def psf(self, distance_m, f_number):
        R = blur_size_px(self.camera, distance_m, f_number)
        return Gaussian(max(self.k * R, 1e-3))


@dataclass(frozen=True)
class RimLens:
    """Pillbox with a bright rim (spherical aberration): (1-w) disk + w ring at R."""

    camera: Camera
    rim_weight: float = 0.4
    family: str = "rim"

    def psf(self, distance_m, f_number):
        R = blur_size_px(self.camera, distance_m, f_number)
        return Mixture((Pillbox(R), Ring(R)), (1.0 - self.rim_weight, self.rim_weight))


@dataclass(frozen=True)
class AberratedLens:
    """Outside every fitted family: a pillbox with a bright rim (spherical aberration),
    blurred by a Gaussian that grows with defocus, sigma = hypot(sigma_px, sigma_per_px R)."""

    camera: Camera
    rim_weight: float = 0.25
    sigma_px: float = 0.5
    sigma_per_px: float = 0.03
    family: str = "aberrated"

    def psf(self, distance_m, f_number):
        R = blur_size_px(self.camera, distance_m, f_number)
        rim = Mixture((Pillbox(R), Ring(R)), (1.0 - self.rim_weight, self.rim_weight))
        return Convolved((rim, Gaussian(float(np.hypot(self.sigma_px, self.sigma_per_px * R)))))


#: Simulated lens kinds selectable from the CLI (`dfdcal simulate --psf`).
LENS_KINDS = ("pillbox", "pillbox-gauss", "gauss", "rim", "aberrated")


def make_lens(camera: Camera, kind: str = "pillbox-gauss", sigma_px: float = 0.5) -> Lens:
    """A simulated lens by name: geometric pillbox, pillbox + Gaussian, Gaussian, bright rim,
    or an aberrated lens (rim + growing Gaussian)."""
    if kind == "pillbox":
        return ThinLens(camera, family="pillbox")
    if kind == "pillbox-gauss":
        return ThinLens(camera, sigma_px=sigma_px)
    if kind == "gauss":
        return GaussianLens(camera)
    if kind == "rim":
        return RimLens(camera)
    if kind == "aberrated":
        return AberratedLens(camera, sigma_px=sigma_px)
    raise ValueError(f"unknown lens kind {kind!r}; choose one of {', '.join(LENS_KINDS)}")
