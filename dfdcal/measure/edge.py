"""The slanted-edge method on one edge of a linear image: ESF -> LSF -> MTF, with quality flags.

The method follows ISO 12233 slanted-edge practice (as in sfrmat and MTF Mapper) and the
LSF measurement of Lei & Tiziani (1988; ref. [18] of Ens & Lawrence), sized for *defocus*
rather than for sharp lenses:

1. **Edge line.** Per pixel row across a near-vertical edge (columns for near-horizontal
   edges, by transposing) the centroid of the row derivative, weighted by a Hamming window
   centred on the current estimate (ISO 12233:2014), gives the edge position. A line, or a
   quadratic when its curvature is significant (lens distortion), is fitted with outlier
   rejection; three passes re-centre the windows (:mod:`dfdcal.measure.strip`).
2. **ESF.** Every pixel centre is projected onto the local edge normal (distance to the
   fitted curve, positive on the light side) and binned at 1/4 px (4x oversampling). The
   bin mean is the ESF convolved with a 1/4-px box.
3. **LSF.** Forward difference of adjacent bins (a second 1/4-px box; the LSF samples sit
   at the bin midpoints, where the ESF is stored too), then the 3-tap correction
   ``[-1/12, 7/6, -1/12]``, which cancels the second moment of the two boxes exactly
   (so the LSF's rms width is unbiased) and their transfer to O(f^4). The ESF is first
   normalized by its dark and light plateaus beyond the window, each a line when it spans
   8 px or more: I = D(x) + (L(x) - D(x)) ESF(x), so a brightness
   gradient across the edge (vignetting, uneven light) does not leak into the LSF.
4. **Window.** A Tukey window, flat over the LSF's support and cosine-tapered just beyond
   it: the support is where the ESF has risen from ``ESF_TAIL`` to ``1 - ESF_TAIL``
   (or the noise level), times 1.1, plus 1 px. A defocused LSF has hard edges at +-R; a
   window that is flat over them leaves the MTF lobes intact (a Hamming window over the
   whole region would smear the 0.03-cy/px lobes of a 20-px blur).
5. **MTF.** |FFT| of the windowed LSF, zero-padded to a 1/256-cy/px grid (finer than the
   1/64 needed to resolve a 20-px blur's lobes), normalized at zero frequency and divided by
   the residual transfer of step 2-3, ``sinc(f/4)^2 (7/6 - cos(pi f / 2) / 6)``;
   frequencies in cycles/pixel, 0..1.
6. **rms width** of the LSF inside the same window (the noisy tails of a wide LSF would
   otherwise dominate the second moment); the window keeps > 99.5 % of a pillbox-Gaussian
   LSF, so it agrees with the full-support truth ``sqrt(psf.lsf_variance_px2())``.
7. **Uncertainty.** Per-pixel noise variance (frame-to-frame variance / n, or for a single
   frame from the flat ESF regions, linear in the signal as shot noise is) propagated
   exactly through bin means, the difference and the correction filter: ``lsf_sigma``.
   Neighbouring LSF samples are correlated (they share ESF bins).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from dfdcal.io.measurements import EdgeMeasurement
from dfdcal.measure import sharpness
from dfdcal.measure.strip import EdgeFit, Strip, describe_cut, extract_strip, fit_edge

#: ESF bins per pixel along the edge normal (ISO 12233's 4x oversampling).
ESF_OVERSAMPLE = 4
BIN_PX = 1.0 / ESF_OVERSAMPLE
#: LSF correction filter: cancels the second moment of the bin box and the difference box.
CORRECTION = np.array([-1.0 / 12.0, 7.0 / 6.0, -1.0 / 12.0])
#: Fraction of the edge step below/above which the ESF counts as settled (window support).
ESF_TAIL = 0.002
#: Window: flat to WINDOW_SCALE x support + WINDOW_PAD_PX, taper over max(pad, 25 %).
WINDOW_SCALE, WINDOW_PAD_PX = 1.1, 1.0
#: MTF grid: zero-padding gives this frequency step or finer (cycles/pixel).
MTF_STEP = 1.0 / 256.0
MTF_MAX = 1.0
#: Quality limits.
MIN_ROWS = 20
MIN_CNR = 10.0
MIN_SLANT_DEG, MAX_SLANT_DEG = 1.0, 44.0
#: Slants where the pixel phases repeat after few rows (tan = 0, 1/4, 1/2, 1): binning
#: at 4x leaves bins empty or unevenly filled (ISO 12233 practice).
BAD_SLANTS_DEG = (0.0, np.degrees(np.arctan(0.25)), np.degrees(np.arctan(0.5)), 45.0)
SLANT_WARN_DEG = 1.5
MAX_EMPTY_BINS = 0.05
#: Plateaus at least this long (px) are fitted with a line (illumination gradient).
PLATEAU_SLOPE_PX = 8.0
STRAIGHTNESS_CHI = 3.0
STRAIGHTNESS_FLOOR_PX = 0.2


def correction_transfer(freq):
    """Transfer of bin box x difference box x correction filter at ``freq`` (cy/px)."""
    f = np.asarray(freq, float)
    return np.sinc(f * BIN_PX) ** 2 * (7.0 / 6.0 - np.cos(2 * np.pi * f * BIN_PX) / 6.0)


def tukey(x, flat, end):
    """1 for |x| <= flat, cosine taper to 0 at |x| = end."""
    ax = np.abs(np.asarray(x, float))
    t = np.clip((ax - flat) / max(end - flat, 1e-9), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * t))

@dataclass
class EdgeAnalysis:
    """Everything measured on one edge (the arrays go to measurements.h5)."""

    measurement: EdgeMeasurement
    rms_width_px: float
    mtf50: float
    warnings: list[str] = field(default_factory=list)


def _bin(d, values, var, half_width):
    nb = int(np.ceil(half_width / BIN_PX)) * 2
    lo = -nb / 2 * BIN_PX
    idx = np.floor((d - lo) / BIN_PX).astype(int)
    ok = (idx >= 0) & (idx < nb) & np.isfinite(values)
    idx, vals = idx[ok], values[ok]
    n = np.bincount(idx, minlength=nb).astype(float)
    s = np.bincount(idx, vals, minlength=nb)
    centres = lo + (np.arange(nb) + 0.5) * BIN_PX
    filled = n > 0
    esf = np.interp(centres, centres[filled], s[filled] / n[filled])
    if var is not None:
        vs = np.bincount(idx, var[ok], minlength=nb)
        evar = np.interp(centres, centres[filled], vs[filled] / n[filled] ** 2)
    else:
        evar = None
    return centres, esf, evar, n, idx, vals, d[ok]


def _support(x, e, noise):
    """Half-width where the normalized ESF has settled: outermost |x| of the rise from
    max(ESF_TAIL, 3 noise) to 1 - that (searched outwards from the edge)."""
    k = np.ones(ESF_OVERSAMPLE) / ESF_OVERSAMPLE
    es = np.convolve(e, k, mode="same")
    tail = max(ESF_TAIL, 3.0 * noise)
    left = np.where((x < 0) & (es <= tail))[0]
    right = np.where((x > 0) & (es >= 1.0 - tail))[0]
    xl = -x[left[-1]] if left.size else -x[0]
    xr = x[right[0]] if right.size else x[-1]
    return max(xl, xr, BIN_PX)


def _plateau(x, esf, sel):
    """A flat ESF side as a line over x when it spans PLATEAU_SLOPE_PX or more (so
    vignetting or uneven light across the edge does not tilt the LSF), else a constant.
    (A parabola would follow vignetting better but extrapolates the tails of a wide
    Gaussian LSF into the window: +6 % rms at sigma = 7 px.)"""
    xs = x[sel]
    deg = 1 if xs.max() - xs.min() >= PLATEAU_SLOPE_PX else 0
    return np.polyval(np.polyfit(xs, esf[sel], deg), x)


@dataclass
class _Binned:
    """The 1/4-px ESF of a strip: bin centres, means, variances of the means, counts."""

    x: np.ndarray
    esf: np.ndarray
    var: np.ndarray
    counts: np.ndarray
    pixel_sigma: float


def _bin_strip(strip: Strip, fit: EdgeFit, half_width_px) -> tuple[_Binned, float]:
    """Steps 2 and 7: distances to the fitted curve (positive on the light side), bin means
    and their variances; returns the bins and the polarity (+1 if light is at +columns)."""
    v = strip.values
    pol = np.sign(np.mean(v[:, -3:]) - np.mean(v[:, :3])) or 1.0
    slope = fit.slope(strip.rows)[:, None]
    d = pol * (strip.cols - fit.x(strip.rows)[:, None]) / np.sqrt(1.0 + slope**2)
    x, esf, evar, counts, idx, vals, dk = _bin(d.ravel(), v.ravel(),
                                               None if strip.var is None else strip.var.ravel(),
                                               half_width_px)
    if evar is not None:
        return _Binned(x, esf, evar, counts, float(np.sqrt(np.median(strip.var)))), pol
    # one frame: the noise of the flat parts, linear in the signal between them (shot noise)
    resid = vals - np.interp(dk, x, esf)
    far = np.abs(dk) > 0.75 * half_width_px
    s_lo, s_hi = (np.var(resid[far & side]) if (far & side).sum() > 5 else np.var(resid)
                  for side in (dk < 0, dk > 0))
    lo, hi = np.mean(vals[far & (dk < 0)]), np.mean(vals[far & (dk > 0)])
    pix_var = s_lo + (s_hi - s_lo) * np.clip((vals - lo) / ((hi - lo) or 1.0), 0, 1)
    filled = counts > 0
    vs = np.bincount(idx, pix_var, minlength=x.size)
    evar = np.interp(x, x[filled], vs[filled] / counts[filled] ** 2)
    return _Binned(x, esf, evar, counts, float(np.sqrt(max(np.mean(pix_var), 1e-30)))), pol


def _window_and_plateaus(bins: _Binned, half_width_px):
    """Steps 3-4: the window (flat half-width a, end b) and the dark/light plateau lines
    D(x), L(x), found alternately (plateaus start where the ESF has settled)."""
    x, esf = bins.x, bins.esf
    outer = np.abs(x) > 0.75 * half_width_px
    dark, light = outer & (x < 0), outer & (x > 0)
    D, L = _plateau(x, esf, dark), _plateau(x, esf, light)
    noise = float(np.sqrt(np.median(bins.var))) / abs(float(np.mean(L - D))) * 2.0 / ESF_OVERSAMPLE
    for _ in range(3):
        a = WINDOW_SCALE * _support(x, (esf - D) / (L - D), noise) + WINDOW_PAD_PX
        dark = x < -a if (x < -a).sum() >= 4 else (outer & (x < 0))
        light = x > a if (x > a).sum() >= 4 else (outer & (x > 0))
        D, L = _plateau(x, esf, dark), _plateau(x, esf, light)
    return a, min(a + max(WINDOW_PAD_PX, 0.25 * a), x[-1]), D, L


def _lsf(e, ev):
    """Step 3: LSF at the bin midpoints (forward difference + CORRECTION) and its variance
    propagated exactly from the independent bin variances ``ev`` (4 bins per sample)."""
    lsf = np.convolve(np.pad(np.diff(e) / BIN_PX, 1, mode="edge"), CORRECTION[::-1], mode="valid")
    c = np.array([1 / 12, -5 / 4, 5 / 4, -1 / 12]) / BIN_PX   # weights of e[k-1 .. k+2]
    evp = np.pad(ev, 1, mode="edge")
    return lsf, sum(c[i] ** 2 * evp[i:i + lsf.size] for i in range(4))


def _geometry(strip: Strip, fit: EdgeFit, pol):
    """Normal angle (dark -> light, degrees from the image x axis), a centre point on the
    edge (image px), the slant from the nearest pixel axis and the fitted edge's ends at
    the first and last row used (image px, 2 x 2: x, y per row)."""
    mid = strip.rows[len(strip.rows) // 2]
    sl = float(fit.slope(mid))
    nx, ny = pol / np.hypot(1, sl), -pol * sl / np.hypot(1, sl)
    centre = (float(fit.x(mid)), float(mid))
    ends = np.array([[fit.x(r), r] for r in (strip.rows[0], strip.rows[-1])], float)
    if strip.transposed:
        nx, ny, centre, ends = ny, nx, centre[::-1], ends[:, ::-1]
    return (float(np.degrees(np.arctan2(ny, nx))), centre, abs(float(np.degrees(np.arctan(sl)))),
            ends)


def _quality(strip: Strip, fit: EdgeFit, bins: _Binned, a, cnr, slant, half_width_px):
    """Reasons to reject the edge (all that apply) and warnings."""
    warnings = [f"edge slant {slant:.1f} deg is near {bad:.1f} deg: pixel phases repeat "
                "(ISO 12233 binning problem)"
                for bad in BAD_SLANTS_DEG if abs(slant - bad) < SLANT_WARN_DEG]
    reasons = []
    n_clip = int(np.sum(strip.clipped))
    if n_clip:
        reasons.append(f"clipped: {n_clip} pixels at or above the white level")
    if cnr < MIN_CNR:
        reasons.append(f"contrast too low for the noise: step/sigma = {cnr:.1f} < {MIN_CNR:g}")
    if fit.n_rows < MIN_ROWS:
        reasons.append(f"region too short: {fit.n_rows} rows < {MIN_ROWS}")
    if a >= bins.x[-1] - 1.0:
        reasons.append(f"region too short for the blur width: the ESF has not settled within "
                       f"+-{half_width_px:.0f} px (needs about +-{a:.0f} px)")
    empty = float(np.mean(bins.counts[np.abs(bins.x) <= a] == 0))
    if not (MIN_SLANT_DEG <= slant <= MAX_SLANT_DEG):
        reasons.append(f"edge angle outside the range the method handles: slant {slant:.2f} deg "
                       f"not in [{MIN_SLANT_DEG:g}, {MAX_SLANT_DEG:g}]")
    elif empty > MAX_EMPTY_BINS:
        reasons.append(f"edge angle/length give too few pixel phases: {100 * empty:.0f} % of the "
                       "1/4-px bins empty")
    limit = max(STRAIGHTNESS_CHI * fit.expected_rms_px, STRAIGHTNESS_FLOOR_PX)
    if np.isfinite(fit.expected_rms_px) and fit.residual_rms_px > limit:
        reasons.append(f"poor straightness: rms deviation {fit.residual_rms_px:.2f} px from the "
                       f"fitted curve > {limit:.2f} px")
    return reasons, warnings


def analyse_strip(strip: Strip, line0, half_width_px) -> EdgeAnalysis:
    """Steps 1-7 of the module docstring on one strip; quality flags set ``used``/reason."""
    fit = fit_edge(strip, line0)
    bins, pol = _bin_strip(strip, fit, half_width_px)
    a, b, D, L = _window_and_plateaus(bins, half_width_px)
    centre_bin = np.argmin(np.abs(bins.x))
    lo, hi = float(D[centre_bin]), float(L[centre_bin])
    e, ev = (bins.esf - D) / (L - D), bins.var / (L - D) ** 2
    lsf, lsf_var = _lsf(e, ev)
    xm = 0.5 * (bins.x[1:] + bins.x[:-1])
    w = tukey(xm, a, b)
    area = float(np.sum(w * lsf) * BIN_PX)
    lsf, lsf_sigma = lsf / area, np.sqrt(lsf_var) / abs(area)
    mu = float(np.sum(w * lsf * xm) * BIN_PX)
    rms = float(np.sqrt(max(np.sum(w * lsf * (xm - mu) ** 2) * BIN_PX, 0.0)))
    freq, mtf = lsf_mtf(lsf * w)
    mtf50 = sharpness.mtf50(freq, mtf)
    angle, centre, slant, ends = _geometry(strip, fit, pol)
    cnr = abs(hi - lo) / max(bins.pixel_sigma, 1e-12)
    reasons, warnings = _quality(strip, fit, bins, a, cnr, slant, half_width_px)
    extra = {"rms_width_px": rms, "mtf50_cy_per_px": mtf50, "window_flat_px": float(a),
             "window_end_px": float(b), "slant_deg": slant, "dark_level": lo,
             "light_level": hi, "contrast_to_noise": float(cnr), "n_rows": fit.n_rows,
             "edge_poly_degree": len(fit.coef) - 1, "straightness_rms_px": fit.residual_rms_px,
             "lsf_filter": "forward difference of 1/4-px bins, then [-1/12, 7/6, -1/12]",
             "warnings": json.dumps(warnings), "edge_ends_xy_px": ends.ravel()}
    m = EdgeMeasurement(x_px=xm, lsf=lsf, lsf_sigma=lsf_sigma, esf=0.5 * (e[1:] + e[:-1]),
                        freq_cy_per_px=freq, mtf=mtf, angle_deg=angle, center_xy_px=centre,
                        orientation="horizontal" if strip.transposed else "vertical",
                        used=not reasons, reject_reason="; ".join(reasons), extra=extra)
    return EdgeAnalysis(m, rms, mtf50, warnings)


def lsf_mtf(windowed_lsf):
    """MTF (normalized at 0, corrected for the filters of step 3) on a MTF_STEP grid."""
    n = max(int(2 ** np.ceil(np.log2(windowed_lsf.size))), int(np.ceil(1.0 / (MTF_STEP * BIN_PX))))
    spec = np.abs(np.fft.rfft(windowed_lsf, n))
    freq = np.fft.rfftfreq(n, BIN_PX)
    keep = freq <= MTF_MAX + 1e-12
    mtf = spec[keep] / spec[0] / correction_transfer(freq[keep])
    return freq[keep], mtf


def measure_edge(img, var, clipped, p0, p1, half_width_px, box=None,
                 blocked=None) -> EdgeAnalysis:
    """Measure one edge predicted along p0-p1 (image px) within ``half_width_px`` of it.
    ``blocked`` marks pixels disturbed by other features (:func:`extract_strip`): the strip
    is trimmed to its clean rows (a warning), or rejected if fewer than MIN_ROWS remain."""
    if clipped is None:
        clipped = np.zeros(img.shape, bool)
    strip = extract_strip(img, var, clipped, p0, p1, half_width_px, box, blocked)
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    roi = roi_corners(a, b, half_width_px, box).ravel()     # HDF5 attributes are 1-D
    cut = describe_cut(strip)
    if len(strip.rows) < MIN_ROWS:
        centre = tuple(float(v) for v in 0.5 * (a + b))
        why = (f"strip cut by {cut}: {len(strip.rows)} clean rows < {MIN_ROWS}" if cut else
               f"region too short: {len(strip.rows)} complete rows inside the image < {MIN_ROWS}")
        res = _unmeasured(why, centre, strip.transposed)
        res.measurement.extra["roi_corners_px"] = roi
        return res
    if strip.transposed:
        a, b = a[::-1], b[::-1]
    slope = (b[0] - a[0]) / (b[1] - a[1])
    line0 = lambda r: a[0] + (np.asarray(r, float) - a[1]) * slope  # noqa: E731
    res = analyse_strip(strip, line0, half_width_px)
    res.measurement.extra["roi_corners_px"] = roi
    if cut:
        res.warnings.append(f"strip trimmed to {len(strip.rows)} of {strip.n_nominal} rows: "
                            f"cut by {cut}")
        res.measurement.extra["warnings"] = json.dumps(res.warnings)
    return res


def roi_corners(p0, p1, half_width_px, box=None) -> np.ndarray:
    """The analysed region of an edge predicted along p0-p1 (4 x 2 image px, in drawing
    order): the pixel box (x, y, w, h) it was measured in (ROI mode), else the rectangle
    within ``half_width_px`` of the segment."""
    if box is not None:
        x, y, w, h = (float(v) for v in box)
        return np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]) - 0.5  # pixel edges
    u = (p1 - p0) / max(float(np.linalg.norm(p1 - p0)), 1e-12)
    n = half_width_px * np.array([-u[1], u[0]])
    return np.array([p0 - n, p1 - n, p1 + n, p0 + n], float)


def _unmeasured(reason, centre, transposed) -> EdgeAnalysis:
    empty = np.zeros(0)
    m = EdgeMeasurement(empty, empty, empty, empty, empty, empty, float("nan"), centre,
                        "horizontal" if transposed else "vertical", False, reason)
    return EdgeAnalysis(m, float("nan"), float("nan"))

