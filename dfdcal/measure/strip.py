"""Step 1 of the slanted-edge method: the pixels across an edge and the edge's fitted line.

Per pixel row across a near-vertical edge (columns for near-horizontal edges, by
transposing) the centroid of the row derivative, weighted by a Hamming window centred on
the current estimate (ISO 12233:2014), gives the edge position. A line, or a quadratic when
its curvature is significant (lens distortion), is fitted with outlier rejection; three
passes re-centre the windows. The rest of the method (ESF, LSF, MTF) is
:mod:`dfdcal.measure.edge`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Passes of centroid + fit, each re-centring the Hamming windows on the last fit.
FIT_PASSES = 3
#: Rows whose centroid is farther than this many (normal-equivalent) MADs from the fit are
#: dropped (dust, a defect); at most OUTLIER_PASSES rounds.
OUTLIER_MADS, OUTLIER_PASSES = 4.0, 3
#: The quadratic term is kept only when it exceeds this many sigma (a curved edge).
CURVATURE_SIGMAS = 3.0
#: What a label of the ``blocked`` image of :func:`extract_strip` stands for (0 = clear);
#: rows whose strip runs out of the image are counted under IMAGE_BORDER.
IMAGE_BORDER = 1
BLOCKED_LABELS = {IMAGE_BORDER: "the image border", 2: "another rectangle", 3: "a marker",
                  4: "the chart's border", 5: "its rectangle's other sides"}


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
    n_nominal: int = 0                # rows of the segment before any was dropped
    cut: dict = field(default_factory=dict)   # label -> rows dropped (BLOCKED_LABELS)


def extract_strip(img, var, clipped, p0, p1, half_width_px, box=None, blocked=None) -> Strip:
    """Sheared strip of pixels within ``half_width_px`` (normal distance) of segment p0-p1.

    ``p0``, ``p1`` are (x, y) image px; ``box`` = (x, y, w, h) limits the pixels used.
    ``blocked`` (int image, 0 = clear, else a key of BLOCKED_LABELS) marks pixels disturbed
    by something other than the edge (another rectangle, a marker, the chart's border, each
    grown by the blur): a row whose strip touches one is dropped, so the strip is trimmed to
    its clean part; ``Strip.cut`` counts the dropped rows per label.
    Near-horizontal edges are handled by transposing, so rows always cross the edge.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    transposed = abs(p1[0] - p0[0]) > abs(p1[1] - p0[1])
    if transposed:
        img, p0, p1 = img.T, p0[::-1], p1[::-1]
        var = None if var is None else var.T
        clipped = clipped.T
        blocked = None if blocked is None else blocked.T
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
    r0, r1 = int(np.ceil(p0[1])), int(np.floor(p1[1]))
    rows = np.arange(max(r0, y_lo), min(r1, y_hi) + 1)
    half_cols = int(np.ceil(half_width_px * np.hypot(1.0, slope))) + 1
    centre = np.rint(p0[0] + (rows - p0[1]) * slope).astype(int)
    cols = centre[:, None] + np.arange(-half_cols, half_cols + 1)[None, :]
    complete = (cols[:, 0] >= x_lo) & (cols[:, -1] <= x_hi)   # rows crossing the whole strip
    n_nominal = max(r1 - r0 + 1, 0)
    cut = {IMAGE_BORDER: n_nominal - int(complete.sum())} if n_nominal > complete.sum() else {}
    rows, cols = rows[complete], cols[complete]
    rr = rows[:, None]
    if blocked is not None and rows.size:
        worst = blocked[rr, cols].max(axis=1)
        for label in np.unique(worst[worst > 0]):
            cut[int(label)] = cut.get(int(label), 0) + int(np.sum(worst == label))
        rows, cols = rows[worst == 0], cols[worst == 0]
        rr = rows[:, None]
    return Strip(rows, cols, img[rr, cols], None if var is None else var[rr, cols],
                 clipped[rr, cols], transposed, n_nominal, cut)


def describe_cut(strip: Strip) -> str:
    """'cut by the image border (12 rows), a marker (5 rows)' or '' if nothing was cut."""
    return ", ".join(f"{BLOCKED_LABELS[k]} ({n} rows)" for k, n in sorted(strip.cut.items()))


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
    """The fitted edge ``x(row)`` (a polynomial of degree 1 or 2 in the working frame), the
    rms of the rows' centroids about it and the rms their noise alone predicts."""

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
    """Polynomial fit, dropping points beyond OUTLIER_MADS MAD (rows disturbed by dust or a
    defect)."""
    keep = np.isfinite(y)
    for _ in range(OUTLIER_PASSES):
        c = np.polyfit(t[keep], y[keep], deg)
        r = y - np.polyval(c, t)
        mad = 1.4826 * np.median(np.abs(r[keep]))
        new = np.isfinite(y) & (np.abs(r) <= max(OUTLIER_MADS * mad, 1e-6))
        if new.sum() < deg + 3 or np.array_equal(new, keep):
            break
        keep = new
    return c, keep


def fit_edge(strip: Strip, line0) -> EdgeFit:
    """Edge position per row (derivative centroid) and a polynomial fit of degree 1 or 2;
    the quadratic is kept only when its coefficient exceeds CURVATURE_SIGMAS sigma (a curved
    edge)."""
    rows = strip.rows.astype(float)
    half_cols = (strip.cols.shape[1] - 1) / 2.0
    row_mid, row_half = 0.5 * (rows[0] + rows[-1]), max(0.5 * (rows[-1] - rows[0]), 1.0)
    t = (rows - row_mid) / row_half
    line = line0
    for _ in range(FIT_PASSES):
        cen, cvar = _row_centroids(strip, line, half_cols)
        c, keep = _robust_polyfit(t, cen, 1)
        c2, keep2 = _robust_polyfit(t, cen, 2)
        r2 = cen[keep2] - np.polyval(c2, t[keep2])
        # sigma of the quadratic coefficient from the residual scatter
        A = np.vander(t[keep2], 3)
        cov = np.linalg.pinv(A.T @ A) * np.mean(r2**2)
        if abs(c2[0]) > CURVATURE_SIGMAS * np.sqrt(cov[0, 0]):
            c, keep = c2, keep2
        line = EdgeFit(np.asarray(c), row_mid, row_half, 0.0, 0.0, 0).x
    res = cen[keep] - np.polyval(c, t[keep])
    expected = float(np.sqrt(np.nanmean(cvar[keep]))) if np.isfinite(cvar).any() else np.nan
    return EdgeFit(np.asarray(c), row_mid, row_half, float(np.sqrt(np.mean(res**2))), expected,
                   int(keep.sum()))

