"""Synthetic slanted edges with an exactly known blur, for tests and benchmarks of the
slanted-edge measurement (independent of any chart rendering)."""

from __future__ import annotations

import numpy as np

#: Samples per pixel of the ESF integral along the edge normal.
ESF_SAMPLES_PER_PX = 64
#: The ESF is integrated this far (px) beyond the PSF's support either way.
ESF_MARGIN_PX = 10.0


def edge_image(shape, psf, normal_angle_deg, centre_xy, lo=0.1, hi=0.9):
    """Exact image of a straight edge (dark ``lo`` behind, light ``hi`` ahead of the normal)
    blurred by ``psf`` with the pixel aperture: each pixel is the ESF, the integral of
    ``psf.lsf`` along the normal, at its centre's signed distance from the edge line.
    ``psf``: a :class:`dfdcal.optics.psf.RadialPSF` (anything with ``lsf``, ``support_px``)."""
    th = np.radians(normal_angle_deg)
    half = psf.support_px() + ESF_MARGIN_PX
    u = np.arange(-half, half + 1e-9, 1.0 / ESF_SAMPLES_PER_PX)
    lsf = psf.lsf(u, th)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (lsf[1:] + lsf[:-1])) / ESF_SAMPLES_PER_PX])
    cdf /= cdf[-1]
    y, x = np.mgrid[:shape[0], :shape[1]]
    dist = (x - centre_xy[0]) * np.cos(th) + (y - centre_xy[1]) * np.sin(th)
    return lo + (hi - lo) * np.interp(dist, u, cdf, left=0.0, right=1.0)
