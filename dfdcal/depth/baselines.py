"""Constrained inverse filtering, Ens & Lawrence 1993 eq. (41)-(62): the paper's baseline.

For a local region, both images are windowed (a Gaussian window, eq. 37) and Fourier
transformed; the ratio H3 = I2 / I1 is found by the regularized division of eq. (41),

    || [I1DS] H3S - I2S ||^2 + lambda || [C] H3S ||^2 = minimum,

with [C] = I - Q (Q'Q)^-1 Q' (eq. 50) penalizing departures from the quadratic
H3 = a (fx^2 + fy^2) + b (eq. 42-45), solved by eq. (51) and projected on the quadratic by
eq. (52). The downturned quadratic's zero crossing rho = sqrt(-b/a) (eq. 60) is matched to
the first zero of J1 in the pillbox ratio (eq. 53-57): R2 = 3.83 / (2 pi rho) pixels
(eq. 61), and the distance follows from eq. (62) (eq. 8 at f_number_2).

Only frequencies inside a valid circle are used (the quadratic holds only near the origin,
footnote 12): rho <= 0.61 / R2, the expected zero crossing, starting from the middle of the
table's range and refined with each window's own estimate (``iterations``), never fewer
than three DFT rings. The regularized solve (E - lambda Q G Q')^-1 with E = diag(|I1|^2) +
lambda I and G = (Q'Q)^-1 is done in closed form by the Woodbury identity (a 2 x 2 system
per window), vectorized over windows.

Windows are centred on a grid with ``stride`` (default N / 4, the paper used one value per
64 x 64 region) and each output pixel takes the value of the nearest window centre.
"""

from __future__ import annotations

import numpy as np

from dfdcal.depth.runtime import DepthResult, Table
from dfdcal.optics.camera import blur_radius, distance_from_blur
from dfdcal.progress import report

J1_ZERO = 3.8317  # first zero of J1 (eq. 56)


def gaussian_window(n: int, sigma: float | None = None) -> np.ndarray:
    """Separable Gaussian window of eq. (37), sigma = n / 6 by default, unit peak."""
    s = n / 6.0 if sigma is None else sigma
    x = np.arange(n) - (n - 1) / 2.0
    g = np.exp(-0.5 * (x / s) ** 2)
    return np.outer(g, g)


def _spectra(patches: np.ndarray, w: np.ndarray) -> np.ndarray:
    """DFT of windowed patches [P, n, n] after removing each patch's window-weighted mean
    (the pedestal's transform would otherwise dominate the lowest frequencies)."""
    mean = np.einsum("pij,ij->p", patches, w) / w.sum()
    return np.fft.fft2((patches - mean[:, None, None]) * w)


def quadratic_fit(I1: np.ndarray, I2: np.ndarray, rho2: np.ndarray, mask: np.ndarray,
                  lam: float) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) per window from eq. (52) over the frequencies in ``mask`` [P, n, n].

    I1, I2 : [P, n, n] spectra; rho2 : [n, n] fx^2 + fy^2; lam : lambda relative to the mean
    |I1|^2 of the window's used frequencies.
    """
    Q = np.stack([rho2, np.ones_like(rho2)], axis=-1)              # [n, n, 2], eq. (44)
    m = mask.astype(float)
    D = np.abs(I1) ** 2 * m                                        # diag [I1DS]' [I1DS]
    y = np.conj(I1) * I2 * m                                       # [I1DS]' I2S
    flat = D.sum(axis=(1, 2)) == 0          # a flat window: nothing to divide (result NaN)
    D[flat] = m[flat]                       # any non-singular stand-in
    lam_p = lam * D.sum(axis=(1, 2)) / np.maximum(m.sum(axis=(1, 2)), 1)
    QtQ = np.einsum("pij,ijk,ijl->pkl", m, Q, Q)                   # G^-1 on the used points
    Einv = m / (D + lam_p[:, None, None])                          # E = D + lambda I
    QtEQ = np.einsum("pij,ijk,ijl->pkl", Einv, Q, Q)
    Ey = Einv * y
    QtEy = np.einsum("pij,ijk->pk", Ey, Q)
    # Woodbury: x = E^-1 y + E^-1 Q (G^-1 / lambda - Q' E^-1 Q)^-1 Q' E^-1 y   (eq. 51)
    inner = QtQ / lam_p[:, None, None] - QtEQ
    corr = np.linalg.solve(inner, QtEy[..., None])[..., 0]
    x = Ey + Einv * np.einsum("ijk,pk->pij", Q, corr)
    # eq. (52): A = (Q'Q)^-1 Q' H3S, on the used points
    A = np.linalg.solve(QtQ, np.einsum("pij,ijk->pk", x * m, Q)[..., None])[..., 0]
    A[flat] = np.nan
    return A[:, 0].real, A[:, 1].real


def _distance(table: Table, r2_px: np.ndarray) -> np.ndarray:
    """eq. (62) = eq. (8) for image 2: depth from R_2, signed by the table's side of focus."""
    c = table.camera
    sign = 1.0 if np.median(table.depth_m) < c.focus_distance_m else -1.0  # R > 0 in front (eq. 7)
    return distance_from_blur(c.focal_length_m, c.focus_distance_m, c.f_number_2,
                              sign * r2_px * c.pixel_pitch_m)


def _blur2_px(table: Table, depth_m) -> float:
    """|R_2| in pixels at depth_m by eq. (7), for the starting valid circle."""
    c = table.camera
    R = blur_radius(c.focal_length_m, c.focus_distance_m, c.f_number_2, depth_m)
    return float(abs(R)) / c.pixel_pitch_m


def inverse_filter_depth(table: Table, image1, image2, window: int = 64, stride: int | None = None,
                         lam: float = 1.0, iterations: int = 2, progress=None) -> DepthResult:
    """Depth by constrained inverse filtering (eq. 41-62) on a grid of windows.

    Returns a ``runtime.DepthResult`` at the input resolution: depth (NaN where the fit is
    not a downturned quadratic or outside the windows' reach), confidence 1 for a valid fit
    and 0 otherwise, cost = relative misfit of the quadratic to the regularized H3, index =
    the depth's fractional position in the table (for comparison; entry = nearest), at_end = depth outside
    the table's range. The table supplies only the camera and the starting valid circle.
    ``progress(done, total, what)`` is called after each row of windows (dfdcal.progress).
    """
    i1 = np.asarray(image1, float)
    i2 = np.asarray(image2, float)
    if i1.shape != i2.shape or i1.ndim != 2:
        raise ValueError(f"images must be 2-D and the same size, got {i1.shape} and {i2.shape}")
    n = int(window)
    if n < 8 or n > min(i1.shape):
        raise ValueError(f"window {n} must be between 8 and the image size {min(i1.shape)}")
    s = int(stride or max(1, n // 4))
    H, W = i1.shape
    ys = np.arange(0, H - n + 1, s)
    xs = np.arange(0, W - n + 1, s)
    w = gaussian_window(n)
    f = np.fft.fftfreq(n)
    rho2 = f[None, :] ** 2 + f[:, None] ** 2
    r2_start = _blur2_px(table, float(np.median(table.depth_m)))

    grid = np.full((len(ys), len(xs)), np.nan)
    misfit = np.full_like(grid, np.nan)
    view1 = np.lib.stride_tricks.sliding_window_view(i1, (n, n))
    view2 = np.lib.stride_tricks.sliding_window_view(i2, (n, n))
    for row, y in enumerate(ys):      # one row of windows at a time bounds the memory
        I1 = _spectra(view1[y, xs], w)
        I2 = _spectra(view2[y, xs], w)
        r2 = np.full(len(xs), r2_start)
        for _ in range(iterations):
            rho_max = np.maximum(0.61 / np.clip(r2, 1e-3, None), 3.0 / n)
            mask = rho2[None] <= rho_max[:, None, None] ** 2
            mask[:, 0, 0] = False                                  # DC removed with the mean
            a, b = quadratic_fit(I1, I2, rho2, mask, lam)
            ok = (a < 0) & (b > 0)
            with np.errstate(invalid="ignore", divide="ignore"):
                r2 = np.where(ok, J1_ZERO / (2 * np.pi * np.sqrt(-b / a)), np.nan)  # eq. (60-61)
            r2 = np.where(np.isfinite(r2), r2, r2_start)
        grid[row] = np.where(ok, _distance(table, r2), np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(mask, I2 / np.where(I1 == 0, np.nan, I1), 0).real
            fit = (a[:, None, None] * rho2 + b[:, None, None]) * mask
            misfit[row] = np.sqrt(np.nansum(np.abs(I1) ** 2 * (ratio - fit) ** 2, axis=(1, 2))
                                  / np.nansum(np.abs(I1) ** 2 * ratio**2 * mask, axis=(1, 2)))
        report(progress, row + 1, len(ys), "window rows")
    return _to_pixels(table, grid, misfit, ys + n // 2, xs + n // 2, s, (H, W), n)


def _to_pixels(table, grid, misfit, cy, cx, s, shape, n) -> DepthResult:
    """Nearest-window-centre fill of the grid values, within half a stride of a centre."""
    H, W = shape
    iy = np.clip(np.rint((np.arange(H) - cy[0]) / s).astype(int), 0, len(cy) - 1)
    ix = np.clip(np.rint((np.arange(W) - cx[0]) / s).astype(int), 0, len(cx) - 1)
    near = ((np.abs(np.arange(H) - cy[iy]) <= s / 2)[:, None]
            & (np.abs(np.arange(W) - cx[ix]) <= s / 2)[None, :])
    depth = np.where(near, grid[np.ix_(iy, ix)], np.nan)
    cost = np.where(near, misfit[np.ix_(iy, ix)], np.nan)
    inv = 1.0 / table.depth_m
    order = np.argsort(inv)
    with np.errstate(divide="ignore"):
        index = np.interp(1.0 / depth, inv[order], np.arange(len(inv))[order].astype(float),
                          left=np.nan, right=np.nan)
    index[~np.isfinite(depth)] = np.nan
    lo, hi = table.depth_m.min(), table.depth_m.max()
    at_end = np.isfinite(depth) & ((depth < lo) | (depth > hi))
    conf = np.isfinite(depth).astype(float)
    entry = np.where(np.isfinite(index), np.rint(np.nan_to_num(index)), -1).astype(np.intp)
    return DepthResult(depth=depth, confidence=conf, cost=cost, index=index, entry=entry,
                       gain=np.full(shape, np.nan), at_end=at_end,
                       partial=np.zeros(shape, bool),       # whole windows only
                       method="inverse-filter", window=n, threshold=0.5)
