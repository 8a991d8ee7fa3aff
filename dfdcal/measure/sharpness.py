"""The figures people compare lenses by, read off a measured MTF (ISO 12233:2017 sec. 6;
Burns, "Slanted-edge MTF for digital camera and scanner analysis", PICS 2000):

- **MTF50**: the first frequency where the MTF falls to 0.5 of its zero-frequency value;
- **MTF50P**: the first frequency *above the MTF peak* where it falls to half the peak
  (Imatest's definition, for sharpened curves whose MTF rises above 1 before falling; for
  an unsharpened curve the peak is the value 1 at zero frequency and MTF50P = MTF50);
- **MTF at Nyquist/2**: the MTF at 0.25 cycles/pixel.

Frequencies in cycles/pixel of the analysed frame and in line pairs per millimetre on the
sensor, lp/mm = (cycles/pixel) / (pixel pitch in mm): one cycle is one line pair.
"""

from __future__ import annotations

import numpy as np

#: Nyquist frequency of a sampled image (cycles/pixel).
NYQUIST_CY_PER_PX = 0.5
#: The MTF50P peak is sought up to Nyquist: above it the measured MTF of a sampled edge is
#: aliased (ISO 12233 reports to Nyquist), and a rise there is no lens sharpening.
PEAK_SEARCH_MAX_CY_PER_PX = NYQUIST_CY_PER_PX
#: Edge attributes in measurements.h5 (docs/measurements-format.md), name -> unit.
FIGURES = {"mtf50_cy_per_px": "cycles/px", "mtf50_lp_per_mm": "lp/mm",
           "mtf50p_cy_per_px": "cycles/px", "mtf50p_lp_per_mm": "lp/mm",
           "mtf_half_nyquist": "1", "half_nyquist_lp_per_mm": "lp/mm"}


def falls_to(freq, mtf, level: float, start: int = 0) -> float:
    """First frequency at or after ``freq[start]`` where ``mtf`` drops below ``level``,
    linearly interpolated between the samples on either side; NaN if it never does (or
    is already below at ``start``)."""
    below = np.flatnonzero(np.asarray(mtf[start:]) < level) + start
    if not below.size or below[0] == start:
        return float("nan")
    i = below[0]
    f0, f1, m0, m1 = freq[i - 1], freq[i], mtf[i - 1], mtf[i]
    return float(f0 + (m0 - level) / (m0 - m1) * (f1 - f0))


def mtf50(freq, mtf) -> float:
    """MTF50 (cycles/pixel) of an MTF normalized to 1 at zero frequency."""
    return falls_to(freq, mtf, 0.5)


def mtf50p(freq, mtf) -> float:
    """MTF50P (cycles/pixel): where the MTF falls to half its peak, searched above the peak
    (the peak taken up to :data:`PEAK_SEARCH_MAX_CY_PER_PX`)."""
    freq, mtf = np.asarray(freq, float), np.asarray(mtf, float)
    upto = np.flatnonzero(freq <= PEAK_SEARCH_MAX_CY_PER_PX + 1e-12)
    if not upto.size:
        return float("nan")
    peak = int(np.argmax(mtf[upto]))
    return falls_to(freq, mtf, 0.5 * mtf[peak], peak)


def mtf_at(freq, mtf, f: float) -> float:
    """The MTF at ``f`` cycles/pixel (linear interpolation; NaN outside the samples)."""
    freq = np.asarray(freq, float)
    if not freq.size or not freq[0] <= f <= freq[-1]:
        return float("nan")
    return float(np.interp(f, freq, mtf))


def sharpness_figures(freq, mtf, pixel_pitch_m: float | None) -> dict:
    """The :data:`FIGURES` of one MTF; lp/mm from ``pixel_pitch_m`` (the pitch of the
    analysed frame's pixels, NaN when unknown)."""
    per_mm = 1e-3 / pixel_pitch_m if pixel_pitch_m else float("nan")
    f50, f50p = mtf50(freq, mtf), mtf50p(freq, mtf)
    half = 0.5 * NYQUIST_CY_PER_PX
    return {"mtf50_cy_per_px": f50, "mtf50_lp_per_mm": f50 * per_mm,
            "mtf50p_cy_per_px": f50p, "mtf50p_lp_per_mm": f50p * per_mm,
            "mtf_half_nyquist": mtf_at(freq, mtf, half), "half_nyquist_lp_per_mm": half * per_mm}
