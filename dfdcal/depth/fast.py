"""Fast cost volume of the depth runtime: a low-rank kernel basis, window sums on a stride.

Stand-alone (numpy only; the FFT functions are passed in), used by
``runtime.DepthEstimator(mode="fast")``; vendor it beside runtime.py for that mode.

Three approximations of the exact cost of runtime.py (Ens & Lawrence 1993, eq. 72 and its
blur-equalization form), each measured in docs/runtime-speed.md:

1. **Low-rank kernels.** The kernels of a table vary smoothly with depth, so
   h[e] ~ sum_r C[e, r] u_r with a few basis kernels u_r. The basis is the truncated
   eigen-decomposition of the kernels' Gram matrix in a *weighted* spectral inner product,
   <h_i, h_j> = sum_f w(f)^2 H_i(f) conj(H_j(f)), w(f)^2 = |f|^-2 mean_e |H_o,e(f)|^2: the
   expected power spectrum of the image the kernel is applied to (a natural scene, 1/f^2,
   blurred by the other aperture's PSF, which the table's other kernels stand for). The
   truncation error is thus measured where the images have energy. Image 1 is convolved with
   the R basis kernels only (R inverse FFTs instead of K), a[e] = sum_r C[e, r] A_r.
2. **Quadratic forms.** The window sums of the cost are then quadratic forms in the basis
   coefficients: S_ab[e] = C1[e]^T G_AB C2[e] with the local Gram matrix
   G_AB[r, s] = sum over the region of A_r B_s, the same for S_aa and S_bb. The Gram matrices
   are summed over cells of stride x stride pixels by one batched matrix product and over
   the regions by prefix sums of the cells, so the cost is linear in the pixels and in R^2,
   and the K entries cost one matrix product per window position.
3. **Stride.** Windows are evaluated every ``stride`` pixels (their regions are unions of
   cells); the compared regions of neighbours overlap by all but ``stride`` rows, so the
   fields are smooth and are interpolated (Keys cubic convolution) to every pixel.

The compared region of a node is its whole N x N window intersected with the convolution
domain (runtime.window_bounds): the features exist on the domain only, and the cells
outside it -- where a window is cut by the image border -- are zero cells of the Gram sums,
added per cell (no pixel work), so partial windows cost nothing extra.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: Keys' cubic convolution parameter (-0.5: third-order accurate, interpolating).
KEYS_A = -0.5


def _weight2(shape_fft, other: np.ndarray | None, rfft2) -> np.ndarray:
    """w(f)^2 = |f|^-2 mean_e |H_other,e(f)|^2 on an rfft grid (module docstring); the
    frequency is clipped at the grid's lowest nonzero one (f = 0 would be infinite)."""
    fy = np.fft.fftfreq(shape_fft[0])[:, None]
    fx = np.fft.rfftfreq(shape_fft[1])[None, :]
    f2 = np.maximum(fx**2 + fy**2, 1.0 / max(shape_fft) ** 2)
    w2 = 1.0 / f2
    if other is not None:
        w2 = w2 * np.mean(np.abs(rfft2(other, shape_fft)) ** 2, axis=0)
    return w2


def weighted_basis(kernels: np.ndarray, other: np.ndarray | None, tol: float, rfft2):
    """(coef [K, R], basis [R, k, k]) with kernels ~ coef @ basis, R the smallest rank whose
    relative weighted error sqrt(sum of the dropped eigenvalues / sum of all) <= tol.

    The basis is orthonormal in the weighted inner product of the module docstring
    (evaluated on a 2^n >= 2 k grid, enough for the kernels' autocorrelation), so coef are
    the weighted least-squares coefficients of each kernel.
    """
    K, k = kernels.shape[0], kernels.shape[-1]
    n = 1 << int(np.ceil(np.log2(2 * k)))
    spec = rfft2(kernels, (n, n)).reshape(K, -1)
    w2 = _weight2((n, n), other, rfft2).ravel()
    half = np.full(w2.shape, 2.0)              # the rfft grid holds each +-f pair once
    half.reshape(n, -1)[:, 0] = half.reshape(n, -1)[:, -1] = 1.0
    gram = np.real((spec * (w2 * half)) @ spec.conj().T)
    lam, vec = np.linalg.eigh(gram)
    lam, vec = np.maximum(lam[::-1], 0.0), vec[:, ::-1]
    tail = np.sqrt(np.cumsum(lam[::-1])[::-1] / lam.sum())      # error at rank r (index r)
    r = int(np.argmax(np.append(tail, 0.0)[1:] <= tol)) + 1
    r = min(r, K)
    basis = (vec[:, :r] / np.sqrt(lam[:r])).T @ kernels.reshape(K, -1)
    return vec[:, :r] * np.sqrt(lam[:r]), basis.reshape(r, k, k)


def _blocks(x: np.ndarray, s: int, r: int) -> dict:
    """The pixels of each s x s cell of x [n, rows, cols] (rows, cols multiples of s), as
    [ncy, ncx, pixels, n] arrays: the whole cell, its first r rows, its first r columns and
    its first r x r corner (the last three only when r > 0)."""
    n, hy, wx = x.shape
    t = np.ascontiguousarray(x.reshape(n, hy // s, s, wx // s, s).transpose(1, 3, 2, 4, 0))
    ncy, ncx = t.shape[:2]
    out = {"full": t.reshape(ncy, ncx, s * s, n)}
    if r:
        out["rows"] = t[:, :, :r].reshape(ncy, ncx, r * s, n)
        out["cols"] = t[:, :, :, :r].reshape(ncy, ncx, s * r, n)
        out["corner"] = t[:, :, :r, :r].reshape(ncy, ncx, r * r, n)
    return out


def _window(a: np.ndarray, q: int, n: int, axis: int) -> np.ndarray:
    """Sums of q consecutive cells along ``axis`` for the first n starting cells, by float64
    prefix sums (the windows are differences of sums up to n / q times larger). The prefix
    sums are a loop of whole-slice additions: numpy's cumsum along an axis is ~5x slower."""
    a = np.moveaxis(a, axis, 0)
    c = np.empty((a.shape[0] + 1,) + a.shape[1:])
    c[0] = 0.0
    for i in range(a.shape[0]):
        np.add(c[i], a[i], out=c[i + 1])
    return np.moveaxis(c[q:q + n] - c[:n], 0, axis)


def _region_sums(cells: dict, q: int, r: int, ng: tuple[int, int]) -> np.ndarray:
    """Sums over the compared regions of the grid nodes [gy, gx, n], from the per-cell sums
    of the parts of ``_blocks`` (each [ncy, ncx, n]). The region of node (j, i) is the q x q
    cells from cell (j, i) on plus the first r rows and columns of the next cells; summed
    down the rows first (whole cells and first-r-column strips together), then along the
    columns."""
    gy, gx = ng
    if not r:
        return _window(_window(cells["full"], q, gy, 0), q, gx, 1)
    n = cells["full"].shape[-1]
    down = _window(np.concatenate([cells["full"], cells["cols"]], axis=-1), q, gy, 0)
    down += np.concatenate([cells["rows"], cells["corner"]], axis=-1)[q:q + gy]
    out = _window(down[..., :n], q, gx, 1)
    out += down[:, q:q + gx, n:]                            # + first r columns of the next
    return out


def keys_weights(s: int) -> np.ndarray:
    """Weights [s, 4] of Keys' cubic convolution for the s output phases between two nodes
    (taps at nodes -1, 0, 1, 2)."""
    t = np.arange(s)[:, None] / s - np.array([-1.0, 0.0, 1.0, 2.0])[None]
    a, x = KEYS_A, np.abs(t)
    return np.where(x <= 1, (a + 2) * x**3 - (a + 3) * x**2 + 1,
                    np.where(x < 2, a * x**3 - 5 * a * x**2 + 8 * a * x - 4 * a, 0.0))


def upsample(g: np.ndarray, s: int, n: tuple[int, int]) -> np.ndarray:
    """Keys cubic interpolation of grid values g [gy, gx] (nodes every s pixels from 0) to
    n[0] x n[1] pixels; the ends are extended linearly (Keys' boundary condition)."""
    w = keys_weights(s)
    for axis, size in ((0, n[0]), (1, n[1])):
        g = np.moveaxis(g, axis, 0)
        ext = np.concatenate([2 * g[:1] - g[1:2], g, 2 * g[-1:] - g[-2:-1],
                              3 * g[-1:] - 2 * g[-2:-1]]) if len(g) > 1 else np.repeat(g, 4, 0)
        taps = np.stack([ext[t:t + len(g)] for t in range(4)])     # [4, gn, ...]
        up = np.einsum("pt,tj...->jp...", w, taps).reshape((len(g) * s,) + g.shape[1:])
        g = np.moveaxis(up[:size], 0, axis)
    return g


class FastCost:
    """The cost volume of runtime.py's ``ratio`` / ``equalize`` on a grid of stride ``s``.

    Parameters
    ----------
    kern1, kern2 : [K, k, k] arrays, kern2 None for ``ratio``
        Kernels applied to image 1 and image 2 (runtime.Table.kernels).
    other1, other2 : arrays or None
        The kernels whose mean spectrum weights the basis of kern1 / kern2 (the PSFs of the
        image each is applied to: h1 for image 1, h2 for image 2).
    shape : (H, W)
        Image size; window : N; stride : s; tol : basis error (``weighted_basis``).
    rfft2, irfft2 : callables (numpy.fft or scipy.fft signatures, axes=(-2, -1))
    """

    def __init__(self, kern1, kern2, other1, other2, shape, window, stride, tol,
                 rfft2, irfft2, fast_len=lambda n: n):
        self.k = kern1.shape[-1]
        self.K = kern1.shape[0]
        self.n, self.s = int(window), int(stride)
        self.m = self.n                                     # compared region side (whole window)
        self.q, self.r = divmod(self.m, self.s)
        self.shape = tuple(shape)
        self.irfft2 = irfft2
        self.rfft2 = rfft2
        H, W = shape
        self.fft_shape = (fast_len(H), fast_len(W))
        self.nout = (H, W)                                  # every pixel has a node near it
        self.ng = (-(-(H - 1) // self.s) + 1, -(-(W - 1) // self.s) + 1)
        # Node j's region starts at domain row j s - lead (window N // 2 above the pixel,
        # domain k // 2 rows into the image): the features start `lead % s` zero rows
        # before their first cell, and lead // s zero cells precede them (``_zero_cells``).
        self.lead = self.n // 2 + self.k // 2
        self.coef1, basis1 = weighted_basis(kern1, other1, tol, rfft2)
        self.spec1 = rfft2(basis1, self.fft_shape).astype(np.complex64)
        if kern2 is None:
            self.coef2, self.spec2 = np.ones((self.K, 1)), None
        else:
            self.coef2, basis2 = weighted_basis(kern2, other2, tol, rfft2)
            self.spec2 = rfft2(basis2, self.fft_shape).astype(np.complex64)
        self.rank = (self.coef1.shape[1], self.coef2.shape[1])
        self._forms()

    def _forms(self):
        """Index pairs of the packed Gram (the upper triangles of the A-A and B-B blocks, then
        all A-B pairs) and the coefficient products of the K quadratic forms."""
        r1, r2 = self.rank
        ia, ja = np.triu_indices(r1)
        ib, jb = np.triu_indices(r2)
        pa, pb = np.meshgrid(np.arange(r1), np.arange(r2), indexing="ij")
        self.pairs = (np.concatenate([ia, r1 + ib, pa.ravel()]),
                      np.concatenate([ja, r1 + jb, r1 + pb.ravel()]))
        self.flat_pairs = self.pairs[0] * (r1 + r2) + self.pairs[1]
        c1, c2 = self.coef1, self.coef2
        sym = lambda c, i, j: c[:, i] * c[:, j] * np.where(i == j, 1.0, 2.0)  # noqa: E731
        na, nb = len(ia), len(ib)
        # S_aa, S_bb, S_ab: (coefficient products [K, pairs], their slice of the packed Gram)
        self.forms = ((sym(c1, ia, ja), slice(0, na)), (sym(c2, ib, jb), slice(na, na + nb)),
                      ((c1[:, :, None] * c2[:, None, :]).reshape(self.K, -1),
                       slice(na + nb, None)))

    def _features(self, i1, i2) -> np.ndarray:
        """[R1 + R2, rows, cols] float32: the basis responses of image 1 (and 2) on the
        convolution domain (valid region), placed on whole cells (``_pad``)."""
        H, W = self.shape
        k = self.k
        f1 = self.rfft2(i1.astype(np.float32), self.fft_shape)
        a = self.irfft2(self.spec1 * f1, self.fft_shape)[:, k - 1:H, k - 1:W]
        if self.spec2 is None:
            b = i2[None, k // 2:H - (k - 1 - k // 2), k // 2:W - (k - 1 - k // 2)]
            b = b.astype(np.float32)
        else:
            f2 = self.rfft2(i2.astype(np.float32), self.fft_shape)
            b = self.irfft2(self.spec2 * f2, self.fft_shape)[:, k - 1:H, k - 1:W]
        return self._pad(np.concatenate([a, b]))

    def _pad(self, x: np.ndarray) -> np.ndarray:
        """The domain features x [n, rows, cols] on whole cells of the node grid: lead % s
        zero rows (columns) before them, zeros after them to a whole cell, at most the
        (ng + q) - lead // s cells any region reaches (the rest is never compared)."""
        s, off, z = self.s, self.lead % self.s, self.lead // self.s
        cells = [max(0, min(-(-(off + v) // s), g + self.q - z))
                 for v, g in zip(x.shape[-2:], self.ng)]
        out = np.zeros(x.shape[:1] + tuple(c * s for c in cells), np.float32)
        h, w = (max(0, min(v, c * s - off)) for v, c in zip(x.shape[-2:], cells))
        out[:, off:off + h, off:off + w] = x[:, :h, :w]
        return out

    def _zero_cells(self, cells: dict, c0: int, c1: int, data_rows: tuple[int, int]) -> dict:
        """Per-cell sums of the data cells data_rows (feature cell rows) placed among the
        node grid's cell rows c0 .. c1 - 1 and columns 0 .. gx + q - 1, zeros elsewhere:
        the regions outside the convolution domain (module docstring)."""
        z = self.lead // self.s
        a, b = data_rows
        before, after = (a + z - c0, c1 - (b + z)) if b > a else (c1 - c0, 0)
        cols = self.ng[1] + self.q
        out = {}
        for key, v in cells.items():
            right = cols - z - v.shape[1]
            out[key] = np.pad(v, ((before, after), (z, right)) + ((0, 0),) * (v.ndim - 2))
        return out

    def _cell_rows(self, c0: int, c1: int, feats: np.ndarray) -> tuple[int, int]:
        """The feature cell rows (a, b) that fall among node-grid cell rows c0 .. c1 - 1."""
        z, n = self.lead // self.s, feats.shape[-2] // self.s
        a = min(max(c0 - z, 0), n)
        return a, max(a, min(c1 - z, n))

    def gram(self, feats: np.ndarray, j0: int = 0, j1: int | None = None) -> np.ndarray:
        """Packed local Gram matrices [j1 - j0, gx, pairs] (float64) over the compared regions
        of the node rows j0 .. j1 - 1 (default all) of the padded features ``feats``: per
        cell one batched matrix product (pixels x features), then ``_region_sums``."""
        j1 = self.ng[0] if j1 is None else j1
        a, b = self._cell_rows(j0, j1 + self.q, feats)
        cells = {}
        for key, x in _blocks(feats[:, a * self.s:b * self.s], self.s, self.r).items():
            g = np.matmul(np.swapaxes(x, -1, -2), x)
            cells[key] = g.reshape(g.shape[:2] + (-1,))[..., self.flat_pairs]
        cells = self._zero_cells(cells, j0, j1 + self.q, (a, b))
        return _region_sums(cells, self.q, self.r, (j1 - j0, self.ng[1]))

    def contrast2(self, i2: np.ndarray) -> np.ndarray:
        """Squared contrast var / mean^2 of image 2 over each grid node's compared region
        (the texture factor of the confidence)."""
        k, (H, W) = self.k, self.shape
        c = i2[None, k // 2:H - (k - 1 - k // 2), k // 2:W - (k - 1 - k // 2)]
        c = self._pad(np.concatenate([c, c * c, np.ones_like(c)])).astype(np.float64)
        cells = {key: v.sum(axis=2) for key, v in _blocks(c, self.s, self.r).items()}
        cells = self._zero_cells(cells, 0, self.ng[0] + self.q, (0, c.shape[-2] // self.s))
        s = _region_sums(cells, self.q, self.r, self.ng)
        with np.errstate(divide="ignore", invalid="ignore"):
            mean = s[..., 0] / s[..., 2]
            c2 = np.maximum(s[..., 1] / s[..., 2] - mean**2, 0.0) / mean**2
        return np.where(np.isfinite(c2), c2, 0.0)

    def _cost_rows(self, feats, j0: int, j1: int):
        """(cost, gain) [K, j1 - j0, gx] of the node rows j0 .. j1 - 1 (cells j0 .. j1 + q - 1)."""
        gx = self.ng[1]
        g = self.gram(feats, j0, j1).reshape((j1 - j0) * gx, -1)
        s_aa, s_bb, s_ab = ((c @ g[:, sl].T).reshape(self.K, j1 - j0, gx) for c, sl in self.forms)
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = s_ab / s_aa
            den = s_aa * s_bb
            cost = np.clip(1.0 - s_ab * s_ab / den, 0.0, 1.0)
        black = ~(den > 0)
        cost[black] = 1.0
        gain[black] = np.nan
        return cost, gain

    def cost(self, i1, i2, threads: int = 1):
        """(cost [K, gy, gx] float64, gain [K, gy, gx]) at the grid nodes; the node rows
        are split between ``threads`` threads (numpy releases the GIL in the array work)."""
        feats = self._features(i1, i2)
        edges = np.linspace(0, self.ng[0], min(threads, self.ng[0]) + 1).astype(int)
        with ThreadPoolExecutor(len(edges) - 1) as pool:
            parts = list(pool.map(lambda j: self._cost_rows(feats, edges[j], edges[j + 1]),
                                  range(len(edges) - 1)))
        return tuple(np.concatenate(p, axis=1) for p in zip(*parts))
