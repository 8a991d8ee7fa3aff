"""Defocus rendering by the scatter model: every scene point spreads with its own PSF.

A surface with a per-pixel depth map is rendered in layers uniform in 1/D: the blur radius
is affine in 1/D_o (eq. 7), so equal steps in 1/D are equal steps in blur. Each pixel's
radiance is split between the two neighbouring layers by hat-function weights in 1/D, and
each layer is convolved with its own PSF (sec. I-C: I = sum_k (w_k L) conv h_k). The PSF
comes from a pluggable ``Lens`` (dfdcal.optics.lens), pixel aperture included.

Charts and fine textures are rendered ``supersample`` times finer than the pixels and
block-averaged (the pixel aperture over the irradiance), so the point sampling of sharp
edges does not add blur of its own beyond 1/(12 s^2) px^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import fftconvolve

from dfdcal.optics.camera import inverse_spaced
from dfdcal.optics.lens import Lens
from dfdcal.optics.psf import RadialPSF
from dfdcal.simulate.sensor import vignetting_gain

#: Largest step in blur radius (px, at the larger aperture) between rendering layers: a pixel
#: half-way between two layers is blurred by an even mix of their PSFs, whose second moment
#: exceeds that of its own pillbox (R^2 / 4) by LAYER_STEP_PX^2 / 16 ~ 0.004 px^2 at most,
#: well below the pixel aperture's own 1/12 px^2.
LAYER_STEP_PX = 0.25
#: Sub-samples across one pixel when a PSF kernel is integrated over each sample's footprint
#: (KERNEL_OVERSAMPLE // supersample per fine sample, at least 2): the kernel is the PSF
#: averaged over the sample, not point-sampled at sharp pillbox rims.
KERNEL_OVERSAMPLE = 8
#: Relative depth span below which a depth map is one layer (a fronto-parallel plane).
FLAT_RTOL = 1e-9


@dataclass(frozen=True)
class Scaled(RadialPSF):
    """A PSF expressed in units ``factor`` times finer than pixels: H_s(rho) = H(factor rho)."""

    base: RadialPSF
    factor: int

    def otf(self, rho):
        return self.base.otf(self.factor * np.asarray(rho, float))

    def support_px(self):
        return self.base.support_px() * self.factor

    def variance_px2(self):
        return self.base.variance_px2() * self.factor**2


def psf_kernel(psf, supersample: int = 1) -> np.ndarray:
    """Unit-sum kernel covering the PSF, sampled at 1/supersample px (sample-integrated).

    The unit sum conserves flux: defocus redistributes the light, it does not absorb it.
    A PSF that is not a RadialPSF (the 2-D pupil PSFs of dfdcal.simulate.pupil) supplies
    its own kernel at this sampling, ``psf.sampled_kernel(supersample)``.
    """
    if not isinstance(psf, RadialPSF):
        k = psf.sampled_kernel(supersample)
        return k / k.sum()
    scaled = psf if supersample == 1 else Scaled(psf, supersample)
    # odd size covering the support, plus one pixel (supersample samples) and a sample of
    # margin on each side for the pixel aperture and the sub-sample integration
    size = 2 * int(np.ceil(scaled.support_px())) + 2 * supersample + 3
    k = scaled.kernel(size, oversample=max(2, KERNEL_OVERSAMPLE // supersample))
    return k / k.sum()


def _blur(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolution with edge replication (the scene continues beyond the frame)."""
    p = kernel.shape[0] // 2
    padded = np.pad(img, p, mode="edge")
    return fftconvolve(padded, kernel, mode="valid")


def _block_mean(img: np.ndarray, s: int) -> np.ndarray:
    """Average s x s blocks: the pixel aperture over supersampled irradiance."""
    if s == 1:
        return img
    h, w = img.shape[0] // s, img.shape[1] // s
    return img[:h * s, :w * s].reshape(h, s, w, s).mean(axis=(1, 3))


def layer_weight(inv_depth: np.ndarray, inv_layers: np.ndarray, k: int) -> np.ndarray:
    """Hat-function weight of layer k (``inv_layers`` ascending) for each pixel's 1/D.

    Linear between neighbouring layers, so the weights of all layers sum to 1 per pixel
    (values outside the layer span go to the end layers); linear in 1/D, so the mixed blur
    radius is the pixel's own to first order (eq. 7 is affine in 1/D_o).
    """
    il = inv_layers
    x = np.clip(inv_depth, il[0], il[-1])
    w = np.zeros_like(x, dtype=float)
    if len(il) == 1:
        return w + 1.0
    if k > 0:
        m = (x >= il[k - 1]) & (x <= il[k])
        w[m] = (x[m] - il[k - 1]) / (il[k] - il[k - 1])
    if k < len(il) - 1:
        m = (x >= il[k]) & (x <= il[k + 1])
        w[m] = (il[k + 1] - x[m]) / (il[k + 1] - il[k])
    return w


def layer_depths(depth_m: np.ndarray, lens: Lens, f_number: float) -> np.ndarray:
    """Layer depths uniform in 1/D, at most LAYER_STEP_PX of blur (eq. 7, 15) apart at the
    larger aperture of the camera (or ``f_number``, if larger still)."""
    cam = lens.camera
    dmin, dmax = float(np.min(depth_m)), float(np.max(depth_m))
    if np.isclose(dmin, dmax, rtol=FLAT_RTOL):
        return np.array([dmin])
    f_big = min(cam.f_numbers + (f_number,))
    span = abs(cam.blur_radius_px(dmin, f_big) - cam.blur_radius_px(dmax, f_big))
    n = max(2, int(np.ceil(span / LAYER_STEP_PX)) + 1)
    return inverse_spaced(dmin, dmax, n)


def render_depth(radiance: np.ndarray, depth_m: np.ndarray, lens: Lens, f_number: float,
                 supersample: int = 1) -> np.ndarray:
    """Scatter-model defocus of a surface: sum_k (w_k L) conv h_k over layers k (sec. I-C).

    Parameters
    ----------
    radiance, depth_m : ndarray
        Scene radiance and depth (m), sampled ``supersample`` times finer than the pixels.
    lens : Lens
        Supplies the PSF h(D_o, f) of every layer.
    f_number : float
        Aperture of this image.
    supersample : int
        Fine samples per pixel along each axis.

    Returns
    -------
    ndarray
        Irradiance at pixel resolution (radiance units: flux is conserved).
    """
    inv_layers = np.sort(1.0 / layer_depths(depth_m, lens, f_number))
    inv_depth = 1.0 / depth_m
    out = np.zeros_like(radiance, dtype=float)
    for k, inv_d in enumerate(inv_layers):
        w = layer_weight(inv_depth, inv_layers, k)
        if w.any():
            out += _blur(w * radiance, psf_kernel(lens.psf(1.0 / inv_d, f_number), supersample))
    return _block_mean(out, supersample)


def render_scene(radiance: np.ndarray, depth_m: np.ndarray, lens: Lens, f_number: float, *,
                 occluders=(), vignetting: float = 0.0) -> np.ndarray:
    """Irradiance of a textured surface with occluders in front of it (scatter model).

    The surface (``radiance`` with a per-pixel ``depth_m``) is rendered by
    :func:`render_depth`; fronto-parallel occluders ``(radiance, coverage alpha in [0, 1],
    depth_m)`` are composited far to near with their blurred coverage,
    I = I_behind (1 - alpha conv h) + (alpha L) conv h, so an occluding edge blurs with the
    occluder's PSF (sec. III-B). ``vignetting`` is the corner fall-off of
    :func:`dfdcal.simulate.sensor.vignetting_gain`.
    """
    img = render_depth(radiance, depth_m, lens, f_number)
    for occ_rad, alpha, occ_depth in sorted(occluders, key=lambda o: -o[2]):
        k = psf_kernel(lens.psf(float(occ_depth), f_number))
        img = img * (1.0 - _blur(alpha, k)) + _blur(alpha * occ_rad, k)
    return img * vignetting_gain(img.shape, f_number, vignetting)
