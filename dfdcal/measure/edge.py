"""Slanted-edge measurement: captures -> linear images -> ESF -> LSF -> MTF per edge.

The method follows ISO 12233 slanted-edge practice (as in sfrmat and MTF Mapper) and the
LSF measurement of Lei & Tiziani (1988; ref. [18] of Ens & Lawrence), sized for *defocus*
rather than for sharp lenses:

1. **Edge line.** Per pixel row across a near-vertical edge (columns for near-horizontal
   edges, by transposing) the centroid of the row derivative, weighted by a Hamming window
   centred on the current estimate (ISO 12233:2014), gives the edge position. A line, or a
   quadratic when its curvature is significant (lens distortion), is fitted with outlier
   rejection; three passes re-centre the windows.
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

import cv2
import numpy as np

from dfdcal.errors import InputError
from dfdcal.io.measurements import EdgeMeasurement, MeasurementSet

#: ESF oversampling factor along the edge normal (ISO 12233).
OVERSAMPLE = 4
BIN_PX = 1.0 / OVERSAMPLE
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
class Strip:
    """Pixels across an edge, in the working frame where the edge is near-vertical:
    ``values[i, j]`` is the pixel at row ``rows[i]``, column ``cols[i, j]``; only rows whose
    whole strip lies inside the image (and the box) are kept."""

    rows: np.ndarray
    cols: np.ndarray
    values: np.ndarray
    var: np.ndarray | None
    clipped: np.ndarray
    transposed: bool


def extract_strip(img, var, clipped, p0, p1, half_width_px, box=None) -> Strip:
    """Sheared strip of pixels within ``half_width_px`` (normal distance) of segment p0-p1.

    ``p0``, ``p1`` are (x, y) image px; ``box`` = (x, y, w, h) limits the pixels used.
    Near-horizontal edges are handled by transposing, so rows always cross the edge.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    transposed = abs(p1[0] - p0[0]) > abs(p1[1] - p0[1])
    if transposed:
        img, p0, p1 = img.T, p0[::-1], p1[::-1]
        var = None if var is None else var.T
        clipped = clipped.T
        if box is not None:
            box = (box[1], box[0], box[3], box[2])
    if p0[1] > p1[1]:
        p0, p1 = p1, p0
    h, w = img.shape
    x_lo, y_lo, x_hi, y_hi = 0, 0, w - 1, h - 1
    if box is not None:
        x_lo, y_lo = max(0, box[0]), max(0, box[1])
        x_hi, y_hi = min(w - 1, box[0] + box[2] - 1), min(h - 1, box[1] + box[3] - 1)
    slope = (p1[0] - p0[0]) / (p1[1] - p0[1])
    rows = np.arange(max(int(np.ceil(p0[1])), y_lo), min(int(np.floor(p1[1])), y_hi) + 1)
    half_cols = int(np.ceil(half_width_px * np.hypot(1.0, slope))) + 1
    centre = np.rint(p0[0] + (rows - p0[1]) * slope).astype(int)
    cols = centre[:, None] + np.arange(-half_cols, half_cols + 1)[None, :]
    complete = (cols[:, 0] >= x_lo) & (cols[:, -1] <= x_hi)   # rows crossing the whole strip
    rows, cols = rows[complete], cols[complete]
    rr = rows[:, None]
    return Strip(rows, cols, img[rr, cols], None if var is None else var[rr, cols],
                 clipped[rr, cols], transposed)


def _row_centroids(strip: Strip, line, half_cols):
    """Hamming-weighted centroid of each row's derivative around ``line(rows)``, and the
    variance of each centroid propagated from the pixel noise (NaN if unknown)."""
    v = strip.values
    d = np.diff(v, axis=1)
    x = strip.cols[:, :-1] + 0.5
    sign = np.sign(np.nansum(d))
    d = d * (sign if sign != 0 else 1.0)
    c0 = line(strip.rows)[:, None]
    u = (x - c0) / half_cols
    w = np.where(np.abs(u) <= 1, 0.54 + 0.46 * np.cos(np.pi * u), 0.0)
    wd = np.where(np.isfinite(d), w * d, 0.0)
    s = np.where(wd.sum(axis=1) > 0, wd.sum(axis=1), np.nan)   # NaN: no edge in this row
    cen = (wd * x).sum(axis=1) / s
    if strip.var is None:
        return cen, np.full(cen.shape, np.nan)
    # d_j = v_{j+1} - v_j: centroid = sum(g_j d_j) / S with g_j = w_j (x_j - cen)
    g = np.where(np.isfinite(d), w * (x - cen[:, None]), 0.0)
    coef = np.zeros(v.shape)
    coef[:, 1:] += g
    coef[:, :-1] -= g
    cvar = np.nansum(coef**2 * strip.var, axis=1) / s**2
    return cen, cvar


@dataclass
class EdgeFit:
    coef: np.ndarray          # polynomial in t = (row - row_mid) / row_half, highest first
    row_mid: float
    row_half: float
    residual_rms_px: float
    expected_rms_px: float
    n_rows: int

    def x(self, rows):
        return np.polyval(self.coef, (np.asarray(rows, float) - self.row_mid) / self.row_half)

    def slope(self, rows):
        return np.polyval(np.polyder(self.coef), (np.asarray(rows, float) - self.row_mid)
                          / self.row_half) / self.row_half


def _robust_polyfit(t, y, deg):
    """Polynomial fit, dropping points beyond 4 MAD (rows disturbed by dust or a defect)."""
    keep = np.isfinite(y)
    for _ in range(3):
        c = np.polyfit(t[keep], y[keep], deg)
        r = y - np.polyval(c, t)
        mad = 1.4826 * np.median(np.abs(r[keep]))
        new = np.isfinite(y) & (np.abs(r) <= max(4 * mad, 1e-6))
        if new.sum() < deg + 3 or np.array_equal(new, keep):
            break
        keep = new
    return c, keep


def fit_edge(strip: Strip, line0) -> EdgeFit:
    """Edge position per row (derivative centroid) and a polynomial fit of degree 1 or 2;
    the quadratic is kept only when its coefficient exceeds 3 sigma (a curved edge)."""
    rows = strip.rows.astype(float)
    half_cols = (strip.cols.shape[1] - 1) / 2.0
    row_mid, row_half = 0.5 * (rows[0] + rows[-1]), max(0.5 * (rows[-1] - rows[0]), 1.0)
    t = (rows - row_mid) / row_half
    line = line0
    for _ in range(3):
        cen, cvar = _row_centroids(strip, line, half_cols)
        c, keep = _robust_polyfit(t, cen, 1)
        c2, keep2 = _robust_polyfit(t, cen, 2)
        r2 = cen[keep2] - np.polyval(c2, t[keep2])
        # sigma of the quadratic coefficient from the residual scatter
        A = np.vander(t[keep2], 3)
        cov = np.linalg.pinv(A.T @ A) * np.mean(r2**2)
        if abs(c2[0]) > 3.0 * np.sqrt(cov[0, 0]):
            c, keep = c2, keep2
        line = EdgeFit(np.asarray(c), row_mid, row_half, 0.0, 0.0, 0).x
    res = cen[keep] - np.polyval(c, t[keep])
    expected = float(np.sqrt(np.nanmean(cvar[keep]))) if np.isfinite(cvar).any() else np.nan
    return EdgeFit(np.asarray(c), row_mid, row_half, float(np.sqrt(np.mean(res**2))), expected,
                   int(keep.sum()))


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
    k = np.ones(OVERSAMPLE) / OVERSAMPLE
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
    noise = float(np.sqrt(np.median(bins.var))) / abs(float(np.mean(L - D))) * 2.0 / OVERSAMPLE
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
    edge (image px) and the slant from the nearest pixel axis."""
    mid = strip.rows[len(strip.rows) // 2]
    sl = float(fit.slope(mid))
    nx, ny = pol / np.hypot(1, sl), -pol * sl / np.hypot(1, sl)
    centre = (float(fit.x(mid)), float(mid))
    if strip.transposed:
        nx, ny, centre = ny, nx, centre[::-1]
    return float(np.degrees(np.arctan2(ny, nx))), centre, abs(float(np.degrees(np.arctan(sl))))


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
    mtf50 = _mtf50(freq, mtf)
    angle, centre, slant = _geometry(strip, fit, pol)
    cnr = abs(hi - lo) / max(bins.pixel_sigma, 1e-12)
    reasons, warnings = _quality(strip, fit, bins, a, cnr, slant, half_width_px)
    extra = {"rms_width_px": rms, "mtf50_cy_per_px": mtf50, "window_flat_px": float(a),
             "window_end_px": float(b), "slant_deg": slant, "dark_level": lo,
             "light_level": hi, "contrast_to_noise": float(cnr), "n_rows": fit.n_rows,
             "edge_poly_degree": len(fit.coef) - 1, "straightness_rms_px": fit.residual_rms_px,
             "lsf_filter": "forward difference of 1/4-px bins, then [-1/12, 7/6, -1/12]",
             "warnings": json.dumps(warnings)}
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


def _mtf50(freq, mtf):
    below = np.where(mtf < 0.5)[0]
    if not below.size or below[0] == 0:
        return float("nan")
    i = below[0]
    return float(freq[i - 1] + (mtf[i - 1] - 0.5) / (mtf[i - 1] - mtf[i]) * (freq[i] - freq[i - 1]))


def measure_edge(img, var, clipped, p0, p1, half_width_px, box=None) -> EdgeAnalysis:
    """Measure one edge predicted along p0-p1 (image px) within ``half_width_px`` of it."""
    if clipped is None:
        clipped = np.zeros(img.shape, bool)
    strip = extract_strip(img, var, clipped, p0, p1, half_width_px, box)
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    if len(strip.rows) < MIN_ROWS:
        centre = tuple(float(v) for v in 0.5 * (a + b))
        return _unmeasured(f"region too short: {len(strip.rows)} complete rows inside the image "
                           f"< {MIN_ROWS}", centre, strip.transposed)
    if strip.transposed:
        a, b = a[::-1], b[::-1]
    slope = (b[0] - a[0]) / (b[1] - a[1])
    line0 = lambda r: a[0] + (np.asarray(r, float) - a[1]) * slope  # noqa: E731
    return analyse_strip(strip, line0, half_width_px)


def _unmeasured(reason, centre, transposed) -> EdgeAnalysis:
    empty = np.zeros(0)
    m = EdgeMeasurement(empty, empty, empty, empty, empty, empty, float("nan"), centre,
                        "horizontal" if transposed else "vertical", False, reason)
    return EdgeAnalysis(m, float("nan"), float("nan"))


# --------------------------------------------------------------------------- captures


@dataclass
class CaptureImage:
    """Averaged linear frames of one capture, with the per-pixel noise variance of the mean."""

    mean: np.ndarray
    var: np.ndarray | None      # None for a single frame (then estimated per edge)
    clipped: np.ndarray          # any frame at or above the white level
    n_frames: int


def load_capture(files, response="linear", black_level=0.0, white_level=65535.0,
                 channel="luma") -> CaptureImage:
    """Read, check, linearize and average the frames of one capture."""
    from dfdcal.io.images import read_frame
    from dfdcal.io.response import linearize

    frames, clipped, shape = [], None, None
    for f in files:
        raw = read_frame(f, channel)
        if shape is None:
            shape = raw.shape
        elif raw.shape != shape:
            raise InputError(f"{f}: frame is {raw.shape[1]}x{raw.shape[0]} px, the capture's first "
                             f"frame {files[0]} is {shape[1]}x{shape[0]}; all frames of a capture "
                             "must have the same size")
        if raw.max() <= black_level:
            raise InputError(f"{f}: frame is all black (max {raw.max():g} DN <= black_level "
                             f"{black_level:g}); check the exposure or remove the file")
        c = raw >= white_level
        clipped = c if clipped is None else clipped | c
        frames.append(linearize(raw, response, black_level, white_level))
    stack = np.asarray(frames)
    n = len(frames)
    var = None
    if n > 1:
        # floor: quantization noise of one DN (1/12 DN^2), so that pixels that never change
        # (a dark level clipped at 0 DN) still carry an honest, non-zero uncertainty
        q2 = 1.0 / 12.0 / (white_level - black_level) ** 2
        var = np.maximum(stack.var(axis=0, ddof=1), q2) / n
    return CaptureImage(stack.mean(axis=0), var, clipped, n)


def roi_edge_line(img, roi):
    """Initial line of the one straight edge inside ``roi`` = (x, y, w, h): direction from
    the doubled-angle mean of the gradient, position from the gradient-energy centroid.
    Returns (p0, p1, half_width_px): the edge clipped to the box and the normal half-width
    that keeps every row's strip inside the box."""
    x, y, w, h = roi
    sub = img[y:y + h, x:x + w].astype(np.float32)
    if sub.shape != (h, w) or min(h, w) < 16:
        raise InputError(f"roi {list(roi)} is not inside the {img.shape[1]}x{img.shape[0]} image "
                         "or smaller than 16 px")
    gy, gx = np.gradient(cv2.GaussianBlur(sub, (0, 0), 1.0))
    e = gx**2 + gy**2
    theta = 0.5 * np.arctan2(2 * np.sum(gx * gy), np.sum(gx**2 - gy**2))   # normal direction
    yy, xx = np.mgrid[:h, :w]
    c = np.array([np.sum(e * xx), np.sum(e * yy)]) / np.sum(e)
    n = np.array([np.cos(theta), np.sin(theta)])
    u = np.array([-n[1], n[0]])
    # extent of the line inside the box, 2 px from its sides
    lo, hi = -np.inf, np.inf
    for k in range(2):
        if abs(u[k]) > 1e-9:
            t0, t1 = (2 - c[k]) / u[k], ((w, h)[k] - 3 - c[k]) / u[k]
            lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
    p0, p1 = c + lo * u, c + hi * u
    # normal half-width such that each row/column across the edge stays in the box
    vertical = abs(u[1]) >= abs(u[0])
    k = 0 if vertical else 1
    span = min(min(p0[k], p1[k]), (w, h)[k] - 1 - max(p0[k], p1[k]))
    half = span * abs(n[k]) - 2.0
    off = np.array([x, y], float)
    return p0 + off, p1 + off, half


@dataclass
class CaptureReport:
    name: str
    distance_m: float
    f_number: float
    n_used: int
    n_rejected: int
    rms_width_px: float          # median over used edges
    mtf50: float                 # median over used edges
    located_by: str
    notes: list[str] = field(default_factory=list)


def measure_capture(cap, image: CaptureImage, chart=None, camera=None):
    """All edges of one capture: chart mode (``chart`` spec) or ROI mode (``cap.roi``).
    ``camera`` gives the expected chart scale at ``cap.distance_m`` (a size check).
    Returns (CaptureMeasurement, CaptureReport, detection or None)."""
    from dfdcal.io.measurements import CaptureMeasurement

    analyses, det = [], None
    if cap.roi is not None:
        p0, p1, half = roi_edge_line(image.mean, cap.roi)
        analyses.append(measure_edge(image.mean, image.var, image.clipped, p0, p1, half, cap.roi))
        located = f"roi {list(cap.roi)}"
    else:
        from dfdcal.measure.chart import ChartNotFound, detect_chart

        try:
            scale = None if camera is None else float(
                camera.magnification(cap.distance_m) / camera.pixel_pitch_m * 1e-3)
            det = detect_chart(image.mean, chart, scale)
        except ChartNotFound as e:
            raise InputError(f"{cap.images[0]}: chart not found: {e}") from None
        located = "; ".join([f"{det.method}, {det.n_rects}/{len(chart['rectangles'])} rectangles, "
                             f"markers {det.marker_ids or 'none decoded'}, corner rms "
                             f"{det.reprojection_rms_px:.2f} px", *det.notes])
        for edge in chart["edges"]:
            p0, p1 = det.to_px([edge["roi_p0_mm"], edge["roi_p1_mm"]])
            mid = 0.5 * (np.asarray(edge["roi_p0_mm"]) + np.asarray(edge["roi_p1_mm"]))
            W = chart["roi_half_width_mm"]
            q = det.to_px([mid, mid + W * np.asarray(edge["normal_to_light"])])
            half = float(np.linalg.norm(q[1] - q[0]))
            analyses.append(measure_edge(image.mean, image.var, image.clipped, p0, p1, half))
    edges = [a.measurement for a in analyses]
    used = [a for a in analyses if a.measurement.used]
    notes = [f"edge {k}: rejected: {a.measurement.reject_reason}"
             for k, a in enumerate(analyses) if not a.measurement.used]
    notes += [f"edge {k}: warning: {w}" for k, a in enumerate(analyses) for w in a.warnings]
    med = lambda v: float(np.median(v)) if len(v) else float("nan")  # noqa: E731
    report = CaptureReport(cap.name, cap.distance_m, cap.f_number, len(used),
                           len(analyses) - len(used), med([a.rms_width_px for a in used]),
                           med([a.mtf50 for a in used]), located, notes)
    cm = CaptureMeasurement(cap.name, cap.distance_m, cap.f_number, image.n_frames,
                            [str(p) for p in cap.images], edges)
    return cm, report, det


@dataclass
class MeasureResult:
    measurements: MeasurementSet
    reports: list[CaptureReport]
    skipped: list[tuple[str, str]]

    def table(self) -> str:
        """The summary printed at the end of `dfdcal measure`."""
        lines = [f"{'capture':<24} {'D [m]':>7} {'f':>5} {'used':>5} {'rej':>4} "
                 f"{'LSF rms [px]':>12} {'MTF50 [cy/px]':>13}"]
        for r in self.reports:
            lines.append(f"{r.name:<24} {r.distance_m:7.4f} {r.f_number:5.2g} {r.n_used:5d} "
                         f"{r.n_rejected:4d} {r.rms_width_px:12.3f} {r.mtf50:13.4f}")
        for name, why in self.skipped:
            lines.append(f"{name:<24} skipped: {why}")
        return "\n".join(lines)


def measure_manifest(manifest_path, channel="luma", plots_dir=None, skip_bad=False,
                     progress=True, log=None) -> MeasureResult:
    """`dfdcal measure`: every capture of a manifest -> MeasurementSet (not yet written).

    A capture that cannot be measured (unreadable or inconsistent frames, chart not found)
    raises InputError naming the file, unless ``skip_bad``: then it is reported and left out.
    """
    import sys

    from tqdm import tqdm

    from dfdcal.io.manifest import load_manifest

    man = load_manifest(manifest_path)
    chart = None
    if man.target is not None:
        from dfdcal.measure.chart import load_spec
        chart = load_spec(man.target)
    ms = MeasurementSet(man.camera, man.response, man.black_level, man.white_level,
                        chart["chart_id"] if chart else "")
    if log and progress:
        log = lambda m: tqdm.write(m, file=sys.stderr)  # noqa: E731  (keeps the bar intact)
    reports, skipped = [], []
    for cap in tqdm(man.captures, desc="measure captures", unit="capture", file=sys.stderr,
                    disable=not progress):
        try:
            image = load_capture(cap.images, man.response, man.black_level, man.white_level,
                                 channel)
            cm, rep, det = measure_capture(cap, image, chart, man.camera)
        except InputError as e:
            if not skip_bad:
                raise
            skipped.append((cap.name, str(e)))
            if log:
                log(f"skipped {cap.name}: {e}")
            continue
        ms.captures.append(cm)
        reports.append(rep)
        if log:
            for note in rep.notes:
                log(f"{cap.name}: {note}")
        if plots_dir is not None:
            plot_capture(plots_dir, cap.name, image.mean, cm, det)
    if not ms.captures:
        raise InputError(f"{manifest_path}: no capture could be measured "
                         f"({len(skipped)} skipped); nothing written")
    return MeasureResult(ms, reports, skipped)


def plot_capture(plots_dir, name, img, cm, det=None) -> None:
    """<plots_dir>/<name>.png: the capture with its edge regions, and ESF, LSF, MTF per edge."""
    import matplotlib
    matplotlib.use("Agg")
    from pathlib import Path

    from matplotlib.figure import Figure

    from dfdcal.io.atomic import atomic_path

    fig = Figure(figsize=(11, 8))
    ax = fig.add_subplot(2, 2, 1)
    ax.imshow(img, cmap="gray")
    ax.set_title(f"{name}: {cm.distance_m:g} m, f/{cm.f_number:g}")
    for k, e in enumerate(cm.edges):
        ax.text(*e.center_xy_px, str(k), color="lime" if e.used else "red", fontsize=9,
                ha="center", va="center")
    axes = [fig.add_subplot(2, 2, i) for i in (2, 3, 4)]
    for k, e in enumerate(cm.edges):
        if not e.x_px.size:
            continue
        style = dict(lw=0.8, alpha=1.0 if e.used else 0.3, label=f"{k}{'' if e.used else ' (rej)'}")
        axes[0].plot(e.x_px, e.esf, **style)
        axes[1].plot(e.x_px, e.lsf, **style)
        axes[2].plot(e.freq_cy_per_px, e.mtf, **style)
    for a, t, xl in zip(axes, ("ESF", "LSF (unit area)", "MTF"),
                        ("px from edge", "px from edge", "cycles/pixel")):
        a.set_title(t)
        a.set_xlabel(xl)
        a.grid(alpha=0.3)
    axes[2].set_xlim(0, 0.5)
    axes[2].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    out = Path(plots_dir) / f"{name}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=80)


# --------------------------------------------------------------------------- test images


def edge_image(shape, psf, normal_angle_deg, centre_xy, lo=0.1, hi=0.9):
    """Exact image of a straight edge (dark ``lo`` behind, light ``hi`` ahead of the normal)
    blurred by ``psf`` with the pixel aperture: each pixel is the ESF, the integral of
    ``psf.lsf`` along the normal, at its centre's signed distance from the edge line.
    For tests and benchmarks, independent of any chart rendering."""
    th = np.radians(normal_angle_deg)
    half = psf.support_px() + 10.0
    u = np.arange(-half, half + 1e-9, 1.0 / 64.0)
    lsf = psf.lsf(u, th)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (lsf[1:] + lsf[:-1])) / 64.0])
    cdf /= cdf[-1]
    y, x = np.mgrid[:shape[0], :shape[1]]
    dist = (x - centre_xy[0]) * np.cos(th) + (y - centre_xy[1]) * np.sin(th)
    return lo + (hi - lo) * np.interp(dist, u, cdf, left=0.0, right=1.0)
