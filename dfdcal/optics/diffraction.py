"""Defocused diffraction: Hopkins' OTF of a circular pupil (Hopkins 1955; Born & Wolf,
Principles of Optics), tabulated once and looked up bilinearly.

Hopkins' OTF of a defocused circular pupil is the pupil autocorrelation. With the pupil
radius as unit, normalized frequency s = 2 rho / rho_c in [0, 2] (rho_c = p / (lambda f)
the incoherent cutoff in cycles/pixel for pitch p) and w waves of defocus (W020 / lambda):

    H(s) = (4/pi) int_0^{1-s/2} sqrt(1 - (x + s/2)^2) cos(4 pi w s x) dx .

Substituting x = (1 - s/2) xi gives H = (4/pi) a int_0^1 sqrt(1-(a xi + s/2)^2) cos(4 pi v xi)
with a = 1 - s/2 and v = w s a, a cosine transform in xi: one FFT per s gives H on a
uniform v grid, and H(s, v) is smooth in s at fixed v (the oscillation is all in v), so a
bilinear table is accurate. For large w it tends to the pillbox (eq. 13) with
R = 4 f W020, i.e. w = R p / (4 lambda f) and w s = R rho / 2 (independent of lambda, f).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import fft as sfft

_S_STEP = 0.005      # table step in s
_V_STEP = 0.01       # table step in v (H oscillates with period ~0.5 in v)
_XI_SAMPLES = 2000   # samples of the pupil overlap profile per unit xi


@lru_cache(maxsize=4)
def _hopkins_table(v_max: float) -> np.ndarray:
    """H(s, v) on s = 0.._S_STEP..2, v = 0.._V_STEP..v_max (rows s, columns v)."""
    s = np.arange(0.0, 2.0 + _S_STEP / 2, _S_STEP)
    n_v = int(round(v_max / _V_STEP)) + 1
    n_fft = int(round(1.0 / (2.0 * _V_STEP) * _XI_SAMPLES))   # N dxi = 1 / (2 dv)
    xi = np.arange(_XI_SAMPLES + 1) / _XI_SAMPLES
    w = np.ones_like(xi)
    w[[0, -1]] = 0.5                                            # trapezoid weights
    table = np.empty((s.size, n_v))
    for i, si in enumerate(s):
        a = 1.0 - si / 2.0
        g = np.sqrt(np.clip(1.0 - (a * xi + si / 2.0) ** 2, 0.0, None)) * w / _XI_SAMPLES
        table[i] = (4.0 / np.pi) * a * sfft.rfft(g, n_fft).real[:n_v]
    table[-1] = 0.0
    return table


def hopkins_otf(s, v):
    """Defocused diffraction OTF H(s, v) by bilinear lookup (see the module docstring)."""
    s = np.clip(np.asarray(s, float), 0.0, 2.0)
    v = np.abs(np.asarray(v, float))
    v_max = float(2.0 ** np.ceil(np.log2(max(float(np.max(v, initial=0.0)), 8.0))))
    table = _hopkins_table(v_max)
    fs, fv = s / _S_STEP, v / _V_STEP
    i = np.minimum(fs.astype(int), table.shape[0] - 2)
    j = np.minimum(fv.astype(int), table.shape[1] - 2)
    ts, tv = fs - i, fv - j
    return ((1 - ts) * ((1 - tv) * table[i, j] + tv * table[i, j + 1])
            + ts * ((1 - tv) * table[i + 1, j] + tv * table[i + 1, j + 1]))
