"""Where a window measures depth: the sensitivity-weighted centre of its compared region.

Stand-alone (numpy only; the FFT functions are passed in), used by ``runtime.DepthEstimator``
in both modes; vendor it beside runtime.py.

A window's estimate is the entry at which its cost (Ens & Lawrence 1993, eq. 72, and its
blur-equalization form) is least. The cost is the window sum of the squared residual
r_e(x) = (i1 (x) kern1_e)(x) - g (i2 (x) kern2_e)(x) (g the window's gain). On a surface whose
entry e(x) varies across the window, r_e(x) ~ J_e(x) (e - e(x)) to first order, with
J_e = d r_e / d e the residual's sensitivity to the entry (Gauss-Newton; Nocedal & Wright,
Numerical Optimization, 2nd ed., sec. 10.3), so the window's least-squares estimate is the
sensitivity-weighted mean

    e_hat(p) = sum_x w(x) e(x) / sum_x w(x),   w = J_e^2,

which for e(x) affine across the window is e at the weighted centre
c(p) = sum_x w(x) x / sum_x w(x). Texture of uneven contrast (an alphabet, a natural scene)
puts c(p) pixels away from the region's centre c_0(p), and on a slant the estimate belongs
to c(p), not to p. ``Placement.shift`` returns the move grad e . (c(p) - c_0(p)) that takes
each estimate back to c_0(p); runtime's ``Recentring`` then takes a partial window's c_0(p)
to its pixel. Measured on the true-PSF tables of the lens variants (docs/runtime-accuracy.md):
the whole windows' rms on a slanted 1/f texture falls from 0.12 to 0.02-0.03 % of distance.

The weights are needed only as sums over regions, so they are computed on cells of
``CELL`` x ``CELL`` pixels: the images' cell means convolved with the cell sums of the
derivative kernels (d kern / d e by central differences of the table's entries), at every
``ENTRY_SPACING``-th entry, linear in the entry between those (to first order about each
cell's own window's entry, so that a window's sums are two region sums per moment read from
cumulative sums), at the cell centres. The gradient of the index map is taken over
``GRADIENT_BASELINE_PER_WINDOW`` N with the monotonized-central limiter (the central
difference, bounded by twice each one-sided difference, zero where they disagree in sign;
van Leer 1977, J. Comput. Phys. 23, 276): on a smooth surface the slope, across an
occlusion the flat side's, so a window that straddles a step is not moved along it.
"""

from __future__ import annotations

import numpy as np

#: Cell side (pixels, odd: a cell has a centre pixel) of the weights' sums. The sensitivity
#: J lies in the band where the kernels change with depth, below ~1 / (blur diameter);
#: 3 x 3 cell means keep it for blurs down to a few pixels. Measured (lens sa+0.5, 64
#: entries, whole windows, slanted sheet): cells of 3 / 5 / 7 px gave 0.020 / 0.047 / 0.074
#: % rms (0.067 % unplaced); every pixel, 0.018 %.
CELL = 3
#: Entries between the ones whose weights are computed (linear between them): the
#: kernels' band moves smoothly with depth. Measured (as above, each window's weights
#: interpolated at its own entry): spacings of 8 / 12 / 16 gave 0.020 / 0.020 / 0.027 % rms;
#: taken about each cell's own window's entry instead (``Placement.centres_moved``: six sums
#: instead of three per computed entry, half the cost), 0.026 % at 12 (a cubic in the entry:
#: 0.031 %).
ENTRY_SPACING = 12
#: Baseline of the index map's gradient over the window side N: the map is an average over
#: N x N windows, smooth on that scale, and its noise divided by the baseline stays small.
GRADIENT_BASELINE_PER_WINDOW = 0.25
#: Passes of the gradient: the first is taken from the estimates as placed by the windows
#: (their slope includes that of c(p) - c_0(p)), the second from the estimates moved by the
#: first, which removes most of that (measured: 0.031 -> 0.023 % rms on a 1/f texture).
GRADIENT_PASSES = 2
#: Entries the depth may span across half a window for the estimate to be placed (fully up
#: to this, tapered to none at twice it): the cost is about quadratic over +-8 entries of
#: its minimum (fast.py, COARSE_STEP), the premise of the weighted mean; a window whose
#: depths span more straddles an occlusion, where moving it along the slope adds error.
#: Measured (lens sa+0.5, step scene, the 40 px before the step): 0.45 % rms unplaced,
#: 0.92 / 0.76 / 0.67 / 0.56 % placed without a limit / at 8 / 6 / 4 entries; the slanted
#: sheet's 4 entries (0.1 entry per pixel) unchanged down to 6, 1.5 % worse at 4.
LINEAR_ENTRIES = 6.0


def _base(window: int) -> int:
    """The gradient's baseline in cells for the window side N."""
    return max(1, int(round(GRADIENT_BASELINE_PER_WINDOW * window / CELL)))


def reach(window: int) -> int:
    """Pixels beyond a pixel's compared region whose estimates its move depends on: the
    gradient passes' baselines, the interpolation between cell centres and the cell alignment."""
    return (GRADIENT_PASSES * _base(window) + 2) * CELL


def _padded_side(k: int) -> int:
    """The smallest odd multiple of CELL >= k: a kernel padded to it has its centre pixel at
    the centre of its middle cell (the cell grid's centres are pixels CELL m + CELL // 2)."""
    m = -(-k // CELL)
    return CELL * (m + (m % 2 == 0))


def _cell_sums(a: np.ndarray, cells: tuple[int, int]) -> np.ndarray:
    """Sums of a [..., rows, cols] over CELL x CELL blocks from pixel 0 (the last partial
    cells dropped): down the rows first (contiguous), then along them."""
    ny, nx = cells
    a = a[..., :ny * CELL, :nx * CELL]
    rows = a.reshape(a.shape[:-2] + (ny, CELL, nx * CELL)).sum(axis=-2)
    return rows.reshape(rows.shape[:-1] + (nx, CELL)).sum(axis=-1)


def _derivatives(kern: np.ndarray, entries: np.ndarray) -> np.ndarray:
    """d kern / d e [len(entries), k, k] by central differences (one-sided at the ends)."""
    K = kern.shape[0]
    lo, hi = np.maximum(entries - 1, 0), np.minimum(entries + 1, K - 1)
    return (kern[hi] - kern[lo]) / (hi - lo)[:, None, None]


def _region_rows(c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Sums over the rows [lo, hi) (image rows, fractional) of per-cell values ``c`` [n, ...]
    (rows of cells, each uniform over its CELL rows): the cumulative sum at the cell
    boundaries, read linearly between them."""
    n = c.shape[0]
    cum = np.concatenate([np.zeros((1,) + c.shape[1:]), np.cumsum(c, axis=0)])

    def at(y):
        b = np.clip(y / CELL, 0.0, n)
        j = np.minimum(b.astype(np.intp), n - 1)
        t = (b - j).reshape((-1,) + (1,) * (c.ndim - 1))
        return cum[j] * (1.0 - t) + cum[j + 1] * t

    return at(hi) - at(lo)


def limited_gradient(v: np.ndarray, x: np.ndarray, base: int, axis: int) -> np.ndarray:
    """Slope of v along ``axis`` (samples at the positions ``x``) over ``base`` samples: the
    central difference, limited to twice each one-sided difference and zero where they
    disagree in sign (monotonized central limiter, module docstring); one-sided within
    ``base`` of the ends and beside NaN."""
    v = np.moveaxis(np.asarray(v, dtype=float), axis, 0)
    n = v.shape[0]
    b = max(1, min(int(base), n - 1)) if n > 1 else 0
    if b == 0:
        return np.zeros_like(np.moveaxis(v, 0, axis))
    x = np.asarray(x, dtype=float).reshape((-1,) + (1,) * (v.ndim - 1))
    d = (v[b:] - v[:-b]) / (x[b:] - x[:-b])      # the slope over samples [i, i + b]
    fwd = np.full_like(v, np.nan)
    bwd = np.full_like(v, np.nan)
    fwd[:-b], bwd[b:] = d, d
    both = np.isfinite(fwd) & np.isfinite(bwd)
    central = 0.5 * (fwd + bwd)
    bound = 2.0 * np.minimum(np.abs(fwd), np.abs(bwd))
    limited = np.where(fwd * bwd > 0, np.sign(central) * np.minimum(np.abs(central), bound), 0.0)
    g = np.where(both, limited, np.where(np.isfinite(fwd), fwd, bwd))
    return np.moveaxis(np.nan_to_num(g), 0, axis)


class Placement:
    """The sensitivity weights' region sums for one table, image shape, window N and kernel
    side k (module docstring), computed once: the derivative kernels' spectra on the cell
    grid, the cells' centres and their compared regions in cells.

    Parameters
    ----------
    kern1, kern2 : [K, k, k] arrays, kern2 None for ``ratio``
        The kernels applied to image 1 and image 2 (runtime.Table.kernels).
    shape : (H, W); window : N
    rfft2, irfft2 : callables (x, shape): the 2-D real FFTs over the last two axes.
    fast_len : callable n -> an FFT length >= n that is fast (default n).
    offset : (row, column) of the first cell's first pixel (< CELL): a tile's cells aligned
        to those of the image it is part of.
    """

    def __init__(self, kern1, kern2, shape, window: int, rfft2, irfft2,
                 fast_len=lambda n: n, offset=(0, 0)):
        K, k = kern1.shape[0], kern1.shape[-1]
        self.K, self.shape = K, tuple(shape)
        self.rfft2, self.irfft2 = rfft2, irfft2
        self.offset = tuple(int(o) for o in offset)
        self.cells = tuple(max(0, v - o) // CELL for v, o in zip(self.shape, self.offset))
        self.entries = np.unique(np.append(np.arange(0, K, ENTRY_SPACING), K - 1))
        side = _padded_side(k)
        self.reach = side // CELL // 2              # cells of kernel support on each side
        self.fft_shape = tuple(fast_len(c + 2 * self.reach) for c in self.cells)
        pad = (side - k) // 2
        self.spectra = [None if kern is None else rfft2(_cell_sums(
            np.pad(_derivatives(kern, self.entries), ((0, 0), (pad, pad), (pad, pad))),
            (side // CELL, side // CELL)), self.fft_shape)
            for kern in (kern1, kern2)]
        # Cell centres (pixel CELL m + CELL // 2); cells whose centre lies in the convolution
        # domain hold a residual (window_bounds).
        centres = [o + CELL * np.arange(c) + CELL // 2 for c, o in zip(self.cells, self.offset)]
        self.coords = [c.astype(float) for c in centres]
        self.domain = np.outer(*[((c >= k // 2) & (c < v - k // 2)) for c, v in
                                 zip(centres, self.shape)]).astype(float)
        self.centres = centres
        # A cell centre's window in cells, [i + a, i + b) (the same for every cell; the
        # domain's mask clips it as window_bounds does), rounded alike for c and c_0.
        a = int(np.rint((CELL // 2 - window // 2) / CELL))
        self.span = (a, int(np.rint((CELL // 2 - window // 2 + window) / CELL)))
        self.base, self.window = _base(window), int(window)
        ones = self._moments(self.domain)                                  # w = 1: c_0
        self.area = ones[0]
        self.centre0 = [_ratio(m, ones[0]) for m in ones[1:]]

    def _weights(self, i1, i2, field) -> np.ndarray:
        """w = J_e^2 [entries, cells] on the domain's cells, zero elsewhere; image 2 divided
        by the brightness ``field`` [H, W] (runtime.GainField) at the cell centres, as the
        cost sees it (the field is smooth over a cell)."""
        r = self.reach
        spec = None
        at = np.ix_(*self.centres)
        for image, kern, scale in zip((i1, i2), self.spectra, (None, field)):
            if kern is not None:
                cells = _cell_sums(image[self.offset[0]:, self.offset[1]:], self.cells)
                if scale is not None:
                    cells = cells / scale[at]
                f = kern * self.rfft2(cells, self.fft_shape)
                spec = f if spec is None else spec - f
        J = self.irfft2(spec, self.fft_shape)[:, r:r + self.cells[0], r:r + self.cells[1]]
        return J * J * self.domain

    def _moments(self, w: np.ndarray) -> np.ndarray:
        """Sums [..., 3, cy, cx] of w, w y, w x (y, x the cells' centres in image pixels)
        over the cells' compared regions, separably: w and w x summed along the rows, then
        those and y times the first down the columns, each a box sum from a cumulative sum
        (float64: a tile's sums round as the whole image's)."""
        cy, cx = self.coords
        s, sx = (_box(m, m.ndim - 1, self.span) for m in (w, w * cx))
        return np.stack([_box(m, m.ndim - 2, self.span) for m in (s, s * cy[:, None], sx)],
                        axis=-3)

    def centres_moved(self, i1, i2, field, index_cells: np.ndarray) -> tuple:
        """(dy, dx) [cells]: c(p) - c_0(p) in pixels at the cell centres, for the windows'
        entries ``index_cells`` (fractional); 0 where a region holds no weight. ``field``:
        the brightness ratio image 2 is divided by (``_weights``).

        A window p weights its cells x at its own entry e(p); each cell's weight is linear
        in the entry between the computed ones, so about the entry e(x) of the cell's own
        window (within a few entries of e(p)) w_e(p)(x) = w_0(x) + g(x) (e(p) - e(x)), with
        g its slope there, and the window's sums are A + e(p) B with A, B the region sums of
        (w_0 - g e) phi and g phi for phi = 1, y, x: six sums, whatever the entries."""
        w = self._weights(i1, i2, field)                               # [E, cells]
        e = np.clip(index_cells, 0.0, self.K - 1.0)
        j = np.clip(np.searchsorted(self.entries, e, side="right") - 1, 0,
                    len(self.entries) - 2)
        step = (self.entries[j + 1] - self.entries[j]).astype(float)
        w0, w1 = (np.take_along_axis(w, i[None], 0)[0] for i in (j, j + 1))
        g = (w1 - w0) / step
        at_e = w0 + g * (e - self.entries[j])
        sums = self._moments(np.stack([at_e - g * e, g]))               # [2, 3, cells]
        s, sy, sx = sums[0] + e * sums[1]
        ok = (s > 0) & (self.area > 0)
        return tuple(np.where(ok, _ratio(a, s) - c0, 0.0)
                     for a, c0 in ((sy, self.centre0[0]), (sx, self.centre0[1])))

    def shift(self, i1, i2, field, index: np.ndarray, fixed: np.ndarray) -> np.ndarray:
        """[H, W] grad e . (c(p) - c_0(p)) in entries: subtracted from ``index`` it moves each
        window's estimate to its region's centre c_0(p). ``i2`` is image 2 as taken, ``field``
        its brightness ratio to image 1 [H, W] (``_weights``). ``fixed`` [H, W] (the table ends,
        where the index is saturated, not affine in position) are neither moved nor used
        for the gradient."""
        ny, nx = self.centres
        if min(len(ny), len(nx), len(self.entries)) < 2:   # no slope to take
            return np.zeros(self.shape)
        e = index[np.ix_(ny, nx)]
        dy, dx = self.centres_moved(i1, i2, field, e)
        e = np.where(fixed[np.ix_(ny, nx)], np.nan, e)
        move = np.zeros_like(e)
        for _ in range(GRADIENT_PASSES):
            at = e - move       # the estimates placed at the regions' centres so far
            gy, gx = (limited_gradient(at, c, self.base, axis) for axis, c in ((0, ny), (1, nx)))
            move = gy * dy + gx * dx
        # the span of entries across half a window: beyond the cost's quadratic basin the
        # estimate is not a weighted mean of the window's depths (it straddles a step)
        span = np.maximum(np.abs(gy), np.abs(gx)) * (self.window / 2.0)
        keep = np.clip(2.0 - span / LINEAR_ENTRIES, 0.0, 1.0)
        move = np.where(np.isfinite(e), move * keep, 0.0)
        return _to_pixels(move, self.centres, self.shape)


def _box(m: np.ndarray, axis: int, span: tuple[int, int]) -> np.ndarray:
    """Sums of m over [i + a, i + b) along ``axis`` for every i (zero beyond the ends)."""
    a, b = span
    n = m.shape[axis]
    pad = [(0, 0)] * m.ndim
    pad[axis] = (max(0, -a) + 1, max(0, b))
    c = np.cumsum(np.pad(m, pad), axis=axis)
    at = lambda j: c[(slice(None),) * axis + (slice(j + pad[axis][0] - 1,  # noqa: E731
                                                    j + pad[axis][0] - 1 + n),)]
    return at(b) - at(a)


def _ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a / b where b > 0, else 0."""
    ok = b > 0
    return np.where(ok, a / np.where(ok, b, 1.0), 0.0)


def _to_pixels(v: np.ndarray, centres, shape) -> np.ndarray:
    """Values [cy, cx] at the cell centres -> [H, W] at every pixel (separable linear
    interpolation, constant beyond the outermost centres)."""
    for axis, (c, n) in enumerate(zip(centres, shape)):
        p = np.arange(n, dtype=float)
        j = np.clip(np.searchsorted(c, p, side="right") - 1, 0, len(c) - 2)
        t = np.clip((p - c[j]) / (c[j + 1] - c[j]), 0.0, 1.0)
        t = t[:, None] if axis == 0 else t[None, :]
        v = np.take(v, j, axis=axis) * (1.0 - t) + np.take(v, j + 1, axis=axis) * t
    return v
