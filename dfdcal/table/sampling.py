"""The PSFs h1, h2 of a lens on the pixel grid: the inputs of eq. (73)-(81).

h1 is the PSF at the smaller aperture (``camera.f_numbers[0]``, image 1), h2 at the larger
one (image 2). Both are pixel-integrated and normalized to unit sum, as the runtime sees
them; their projections (the LSFs, eq. 75) are the 1-D problem's inputs.
"""

from __future__ import annotations

import numpy as np

#: Margin of the stored h1/h2 kernels beyond the widest PSF's support, in pixels: room for
#: the Gaussian tail and the pixel integration, so no PSF is cropped.
PSF_MARGIN_PX = 3.0


def psf_size(lens, depths_m) -> int:
    """Odd size m of the stored h1/h2 kernels: covers the widest PSF's support
    + ``PSF_MARGIN_PX``."""
    f1, f2 = lens.camera.f_numbers
    s = max(max(lens.psf(d, f1).support_px(), lens.psf(d, f2).support_px()) for d in depths_m)
    return 2 * int(np.ceil(s + PSF_MARGIN_PX)) + 1


def psf_pair(lens, depth_m: float, m: int):
    """Pixel-integrated unit-sum m x m PSFs (h1 at f_number_1, h2 at f_number_2)."""
    f1, f2 = lens.camera.f_numbers
    hs = [lens.psf(depth_m, f).kernel(m) for f in (f1, f2)]
    return tuple(h / h.sum() for h in hs)


def line_spread(psf, x) -> np.ndarray:
    """Pixel-integrated LSF sampled at integer pixel offsets ``x``, unit sum (eq. 75)."""
    y = psf.lsf(x)
    return y / y.sum()


def lsf_pair(lens, depth_m: float, x):
    """(h1y, h2y): the unit-sum LSFs of ``lens`` at ``depth_m`` at its own f-numbers."""
    f1, f2 = lens.camera.f_numbers
    return line_spread(lens.psf(depth_m, f1), x), line_spread(lens.psf(depth_m, f2), x)
