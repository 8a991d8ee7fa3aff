"""Fast cost volume of the depth runtime: a low-rank kernel basis, window sums on a stride.

Stand-alone (numpy only; the FFT functions are passed in), used by
``runtime.DepthEstimator(mode="fast")``; vendor it beside runtime.py for that mode.

Three approximations of the exact cost of runtime.py (Ens & Lawrence 1993, eq. 72 and its
blur-equalization form) and one exact shortcut, each measured in docs/runtime-speed.md:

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
   G_AB[r, s] = sum over the region of A_r B_s, the same for S_aa and S_bb. The products
   are summed over cells of stride x stride pixels and the cells over the regions (float32:
   windowed sums, no long prefix sums to cancel), so the cost is linear in the pixels and
   in R^2; the quadratic forms around the minimum are float64 (costs there ~1e-5).
3. **Stride.** Windows are evaluated every ``stride`` pixels (their regions are unions of
   cells); the compared regions of neighbours overlap by all but ``stride`` rows, so the
   fields are smooth and are interpolated (Keys cubic convolution) to every pixel.
4. **Coarse-to-fine over entries** (exact where the cost has one basin over
   +-COARSE_STEP entries, which textured windows have: the same argmin as the full search
   at every node measured): the quadratic forms at every COARSE_STEP-th entry (and the
   last; float32: they choose the basin and runner-up only, ~1e-4 apart against errors of
   ~1e-6), then at the 2 COARSE_STEP + 1 entries around the coarse minimum. The runner-up
   of runtime's uniqueness is the lowest of the window's other local minima and the coarse
   local minima outside it (``NodeCosts``).

The compared region of a node is its whole N x N window intersected with the convolution
domain (runtime.window_bounds): the features exist on the domain only, and the cells
outside it -- where a window is cut by the image border -- are zero cells of the Gram sums,
placed per cell (no pixel work), so partial windows cost nothing extra; the contrast is
normalized by the number of domain pixels a region holds (``FastCost.count``).

Laid out for the memory it moves (docs/runtime-speed.md): one inverse FFT at a time, cells
gathered in chunks (``FastCost._layout``), per-cell sums channels last (``_region_sums``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

#: Keys' cubic convolution parameter (-0.5: third-order accurate, interpolating).
KEYS_A = -0.5
#: Coarse entry spacing of the search over entries (module docstring, 4.): the cost is
#: smooth in the entry index (about quadratic over +-8 entries of the minimum), so every
#: 4th entry finds the minimum's basin and the 9 entries around it the minimum itself.
COARSE_STEP = 4
#: Cells per chunk of the per-cell products: the temporaries (s^2 x features x chunk
#: float32, ~4 MB) and the chunk's copy into the channels-last cells stay in cache; not a
#: power of two (cache-set aliasing of the rows).
CHUNK_CELLS = 9000
#: Node rows per chunk of the region sums and the search (``FastCost._band``): the chunk's
#: Gram matrices (~3 MB) stay in cache, and the running sums down the rows restart at
#: each chunk, which bounds their float32 rounding to that of ~2 x 32 additions.
CHUNK_ROWS = 32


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
    r = min(int(np.argmax(np.append(tail, 0.0)[1:] <= tol)) + 1, K)
    basis = (vec[:, :r] / np.sqrt(lam[:r])).T @ kernels.reshape(K, -1)
    return vec[:, :r] * np.sqrt(lam[:r]), basis.reshape(r, k, k)


def _sliding(a: np.ndarray, q: int, n: int, out: np.ndarray) -> None:
    """out = the sums of q consecutive rows of a [rows, channels] for the first n starting
    rows, by doubling (sums of 2, 4, 8, ... rows, then the binary digits of q): about
    log2(q) additions of contiguous blocks, no long prefix sums to cancel."""
    spans, top = {1: a}, 1
    while 2 * top <= q:
        prev = spans[top]
        spans[2 * top] = prev[:-top] + prev[top:]
        top *= 2
    terms, off = [], 0
    for size in sorted(spans, reverse=True):
        if q & size:
            terms.append(spans[size][off:off + n])
            off += size
    np.add(terms[0], terms[1] if len(terms) > 1 else 0.0, out=out)
    for part in terms[2:]:
        out += part


def _region_sums(cells: np.ndarray, partial: np.ndarray | None, q: int,
                 ng: tuple[int, int]) -> np.ndarray:
    """Sums over the compared regions of the grid nodes, [gy, gx, channels] float32, from
    per-cell sums [cell rows, parts, cell cols, channels] (float32).

    The region of node (j, i) is the q x q cells from cell (j, i) on, plus, when the region
    is not a whole number of cells (``partial`` not None), the first r rows and columns of
    the next cells: then ``cells`` holds the parts [whole cells, their first r columns] and
    ``partial`` [their first r rows, first r x r corner]. Down the rows a running sum (two
    additions per node row), along a row ``_sliding``, one node row at a time (in cache);
    channels last: every addition is of contiguous blocks (2.4x faster than channels first).

    float32 throughout: with gy <= CHUNK_ROWS every sum is of at most q + 2 CHUNK_ROWS
    terms of one sign or magnitude (no prefix sums to cancel), ~1e-6 of the region: the
    same costs as float64 sums (docs/runtime-speed.md)."""
    gy, gx = ng
    out = np.empty((gy, gx, cells.shape[-1]), np.float32)
    run = cells[:q].sum(axis=0)
    down = None if partial is None else np.empty_like(run)
    for j in range(gy):
        if j:
            run += cells[j + q - 1]
            run -= cells[j - 1]
        if partial is not None:
            np.add(run, partial[j + q], out=down)
        part = run if partial is None else down
        _sliding(part[0], q, gx, out[j])
        if partial is not None:
            out[j] += part[1, q:q + gx]                 # first r columns of the next cell
    return out


def _overlap(g: int, s: int, lead: int, n: int, size: int) -> np.ndarray:
    """Rows of [0, size) (the convolution domain) inside the n rows from j s - lead, for the
    nodes j = 0 .. g - 1."""
    start = np.arange(g) * s - lead
    return np.clip(start + n, 0, size) - np.clip(start, 0, size)


def _phases(size: int, s: int, off: int) -> tuple:
    """Per cell pixel d along an axis: (c0, m, y0), cells c0 .. c0 + m - 1 hold at pixel d
    the domain pixels y0, y0 + s, ... < size (cell c's pixel d is domain pixel c s + d - off)."""
    firsts = [-((d - off) // s) for d in range(s)]
    return tuple((c0, len(range(c0 * s + d - off, max(size, 0), s)), c0 * s + d - off)
                 for d, c0 in enumerate(firsts))


def keys_weights(s: int) -> np.ndarray:
    """Weights [s, 4] of Keys' cubic convolution for the s output phases between two nodes
    (taps at nodes -1, 0, 1, 2)."""
    t = np.arange(s)[:, None] / s - np.array([-1.0, 0.0, 1.0, 2.0])[None]
    a, x = KEYS_A, np.abs(t)
    return np.where(x <= 1, (a + 2) * x**3 - (a + 3) * x**2 + 1,
                    np.where(x < 2, a * x**3 - 5 * a * x**2 + 8 * a * x - 4 * a, 0.0))


def upsample(g: np.ndarray, s: int, n: tuple[int, int]) -> np.ndarray:
    """Keys cubic interpolation of grid values g [gy, gx] (nodes every s pixels from 0) to
    n[0] x n[1] pixels (C-contiguous); the ends are extended linearly (Keys' boundary
    condition). Along the columns at the nodes' rows first, then along the rows, each pass
    down the first axis of a contiguous array (2x faster than along a strided one)."""
    w = keys_weights(s)
    for size in (n[1], n[0]):
        g = np.ascontiguousarray(g.T)
        ext = (np.concatenate([2 * g[:1] - g[1:2], g, 2 * g[-1:] - g[-2:-1],
                               3 * g[-1:] - 2 * g[-2:-1]]) if len(g) > 1 else np.repeat(g, 4, 0))
        taps = np.lib.stride_tricks.sliding_window_view(ext, 4, axis=0)    # [gn, cols, 4]
        g = np.einsum("pt,jct->jpc", w, taps).reshape(len(g) * s, -1)[:size]
    return g


def _cell_parts(r: int, out) -> tuple:
    """(cell pixels [dy, dx], destination, channel offset) of each per-cell sum of
    ``_region_sums``: the whole cell; when r > 0 (``out`` = (cells, partial)) also its first
    r columns (``cells``' second half), first r rows and r x r corner (``partial``)."""
    if not r:
        return ((np.s_[:, :], out, 0),)
    (cells, partial), half = out, out[0].shape[1] // 2
    return ((np.s_[:, :], cells, 0), (np.s_[:, :r], cells, half),
            (np.s_[:r, :], partial, 0), (np.s_[:r, :r], partial, half))


def _cell_products(x: np.ndarray, parts, ranks: tuple[int, int], chunk: int) -> None:
    """Per-cell sums of the products of the features x [s, s, F, cell rows, cell cols] (the
    s x s pixels of each cell first; float32), written (float32) into the ``parts`` of
    ``_cell_parts`` ([cell rows, channels, cell cols]) in the packed pair order of
    ``FastCost._forms`` (A-A upper triangle, B-B upper triangle, all A-B).

    Feature i times features i.. summed over the cell's pixels by one einsum over ``chunk``
    cell rows (in cache; cells contiguous): (R1 + R2)(R1 + R2 + 1) / 2 products a pixel,
    4x faster than a matrix product per cell.
    """
    r1, r2 = ranks
    nf, ncy, ncx = x.shape[2:]
    na, nb = r1 * (r1 + 1) // 2, r2 * (r2 + 1) // 2
    dest = []       # (first product, last, packed column) of feature i times features i..
    for i in range(nf):
        if i < r1:
            dest.append(((0, r1 - i, i * r1 - i * (i - 1) // 2),
                         (r1 - i, nf - i, na + nb + i * r2)))
        else:
            b = i - r1
            dest.append(((0, nf - i, na + b * r2 - b * (b - 1) // 2),))
    red = np.empty((nf, min(chunk, ncy) * ncx), np.float32)
    for y0 in range(0, ncy, chunk):
        h = min(chunk, ncy - y0)
        for pixels, o, base in parts:
            xp = x[pixels][..., y0:y0 + h, :].reshape(-1, nf, h * ncx)
            for i in range(nf):
                rd = red[:nf - i, :h * ncx]
                np.einsum("pic,pc->ic", xp[:, i:], xp[:, i], out=rd)
                rd = rd.reshape(nf - i, h, ncx).transpose(1, 0, 2)
                for lo, hi, col in dest[i]:
                    o[y0:y0 + h, base + col:base + col + hi - lo] = rd[:, lo:hi]


@dataclass(frozen=True)
class NodeCosts:
    """The fast cost at the grid nodes [gy, gx]: the entries first .. first + L - 1 around
    the coarse minimum (``cost``, ``gain`` [L, gy, gx]), and of the rest of the table the
    lowest coarse local minimum (``other``, inf if none) and the largest coarse cost
    (``peak``), for the uniqueness of runtime's confidence; ``contrast2`` of image 2."""

    cost: np.ndarray
    gain: np.ndarray
    first: np.ndarray
    other: np.ndarray
    peak: np.ndarray
    contrast2: np.ndarray

    @classmethod
    def empty(cls, L: int, ng: tuple[int, int]) -> NodeCosts:
        """Fields to be written node row by node row (``FastCost._band``)."""
        e = np.empty
        return cls(e((L,) + ng), e((L,) + ng), e(ng, np.intp), e(ng), e(ng), e(ng))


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
    rfft2, irfft2 : callables (x, shape, threads=None): the 2-D real FFTs over the last two
        axes (numpy.fft or scipy.fft), with up to ``threads`` threads (None: the caller's
        default)
    """

    def __init__(self, kern1, kern2, other1, other2, shape, window, stride, tol,
                 rfft2, irfft2, fast_len=lambda n: n):
        self.K, self.k = kern1.shape[0], kern1.shape[-1]
        self.n, self.s = int(window), int(stride)
        self.m = self.n                                     # compared region side (whole window)
        self.q, self.r = divmod(self.m, self.s)
        self.shape = tuple(shape)
        self.rfft2, self.irfft2 = rfft2, irfft2
        H, W = shape
        self.fft_shape = (fast_len(H), fast_len(W))
        self.nout = (H, W)                                  # every pixel has a node near it
        self.ng = (-(-(H - 1) // self.s) + 1, -(-(W - 1) // self.s) + 1)
        # Node j's region starts at domain row j s - lead (window N // 2 above the pixel,
        # domain k // 2 rows into the image): the features start `lead % s` zero rows into
        # their first cell, which is node-grid cell lead // s (``_layout``, ``_grid_cells``).
        self.lead = self.n // 2 + self.k // 2
        domain = (H - self.k + 1, W - self.k + 1)
        z, off = divmod(self.lead, self.s)
        self.data_cells = tuple(max(0, min(-(-(off + v) // self.s), g + self.q - z))
                                for v, g in zip(domain, self.ng))
        self.phases = tuple(_phases(min(v, c * self.s - off), self.s, off)
                            for v, c in zip(domain, self.data_cells))
        # Domain pixels in each node's region (the contrast's normalization).
        self.count = np.outer(*(_overlap(g, self.s, self.lead, self.n, v)
                                for g, v in zip(self.ng, domain)))
        self.coef1, basis1 = weighted_basis(kern1, other1, tol, rfft2)
        self.spec1 = rfft2(basis1, self.fft_shape).astype(np.complex64)
        if kern2 is None:
            self.coef2, self.spec2 = np.ones((self.K, 1)), None
        else:
            self.coef2, basis2 = weighted_basis(kern2, other2, tol, rfft2)
            self.spec2 = rfft2(basis2, self.fft_shape).astype(np.complex64)
        self.rank = (self.coef1.shape[1], self.coef2.shape[1])
        self._forms()
        # Coarse-to-fine over entries (module docstring, 4.): every COARSE_STEP-th entry and
        # the last, then the window of 2 COARSE_STEP + 1 entries around the coarse minimum.
        self.coarse = np.unique(np.append(np.arange(0, self.K, COARSE_STEP), self.K - 1))
        self.L = min(self.K, 2 * COARSE_STEP + 1)

    def _forms(self):
        """Index pairs of the packed Gram (the upper triangles of the A-A and B-B blocks, then
        all A-B pairs) and the coefficient products of the K quadratic forms."""
        r1, r2 = self.rank
        ia, ja = np.triu_indices(r1)
        ib, jb = np.triu_indices(r2)
        pa, pb = np.meshgrid(np.arange(r1), np.arange(r2), indexing="ij")
        self.pairs = (np.concatenate([ia, r1 + ib, pa.ravel()]),
                      np.concatenate([ja, r1 + jb, r1 + pb.ravel()]))
        c1, c2 = self.coef1, self.coef2
        sym = lambda c, i, j: c[:, i] * c[:, j] * np.where(i == j, 1.0, 2.0)  # noqa: E731
        na, nb = len(ia), len(ib)
        # S_aa, S_bb, S_ab: (coefficient products [K, pairs], their slice of the packed Gram)
        self.forms = ((sym(c1, ia, ja), slice(0, na)), (sym(c2, ib, jb), slice(na, na + nb)),
                      ((c1[:, :, None] * c2[:, None, :]).reshape(self.K, -1),
                       slice(na + nb, na + nb + r1 * r2)))
        self.forms32 = tuple((c.astype(np.float32), sl) for c, sl in self.forms)
        self.npairs = len(self.pairs[0])

    def _features(self, i1, i2, threads: int = 1) -> tuple:
        """Float32 [n, rows, cols] on the convolution domain (valid region): the basis
        responses of image 1 (R1) and image 2 (R2; image 2 itself for ``ratio``), and image
        2 (1, the contrast's); the two stacks' inverse FFTs in ``threads`` threads."""
        (H, W), k = self.shape, self.k
        images = np.array([i1, i2], np.float32)
        f = self.rfft2(images, self.fft_shape, threads)
        centre = images[1:, k // 2:H - (k - 1 - k // 2), k // 2:W - (k - 1 - k // 2)]

        def response(stack):              # one basis kernel at a time: in cache
            spec, image = stack
            if spec is None:
                return centre             # ratio: image 2 itself is the B side
            out = np.empty((len(spec), H - k + 1, W - k + 1), np.float32)
            for plane, sp in zip(out, spec):
                plane[...] = self.irfft2(sp * f[image], self.fft_shape, 1)[k - 1:H, k - 1:W]
            return out

        with ThreadPoolExecutor(max(1, min(threads, 2))) as pool:
            a, b = pool.map(response, [(self.spec1, 0), (self.spec2, 1)])
        return a, b, centre

    def _layout(self, features, y0: int, y1: int) -> np.ndarray:
        """The data cells y0 .. y1 - 1 (all columns) of the ``features``: [s, s, R1 + R2 + 1,
        y1 - y0, cell cols] float32, each cell's pixels first (zeros off the domain): pixel
        (dy, dx) of the cells is every s-th domain pixel (``_phases``), a strided copy."""
        s = self.s
        sizes = [len(v) for v in features]
        x = np.zeros((s, s, sum(sizes), y1 - y0, self.data_cells[1]), np.float32)
        (rows, cols), starts = self.phases, np.cumsum([0] + sizes)
        for dy, (c0, m, start) in enumerate(rows):
            a, b = max(c0, y0), min(c0 + m, y1)
            if b <= a:
                continue
            src = slice(start + (a - c0) * s, start + (b - 1 - c0) * s + 1, s)
            for dx, (cx0, mx, xstart) in enumerate(cols):
                if mx:
                    for v, f0, f1 in zip(features, starts[:-1], starts[1:]):
                        x[dy, dx, f0:f1, a - y0:b - y0, cx0:cx0 + mx] = (
                            v[:, src, xstart:xstart + (mx - 1) * s + 1:s])
        return x

    def _grid_cells(self, features, c0: int, c1: int):
        """Per-cell sums (cells, partial) [rows, parts, cols, channels] of the node grid's
        cell rows c0 .. c1 - 1, all columns (``_region_sums``): those of the data cells
        (``_layout``, ``cells``) among zero cells (partial windows cost no pixel work)."""
        z, (ncy, ncx) = self.lead // self.s, self.data_cells
        a = min(max(c0 - z, 0), ncy)
        b = max(a, min(c1 - z, ncy))
        nparts = 2 if self.r else 1
        shape = (c1 - c0, nparts, self.ng[1] + self.q, self.npairs + 2)
        out = (np.zeros(shape, np.float32), np.zeros(shape, np.float32) if self.r else None)
        step = max(1, CHUNK_CELLS // ncx)
        for y0 in range(a, b, step):        # a chunk of cell rows at a time, in cache
            y1 = min(y0 + step, b)
            for o, v in zip(out, self.cells(self._layout(features, y0, y1))):
                if o is not None:           # channels last (``_region_sums``)
                    o[y0 + z - c0:y1 + z - c0, :, z:z + ncx] = (
                        v.reshape(y1 - y0, nparts, -1, ncx).transpose(0, 1, 3, 2))
        return out

    def cells(self, x: np.ndarray):
        """Per-cell sums of the cells x (``_layout``): (cells, partial) [cell rows, channels,
        cell cols] float32 (partial None when r = 0), channels the packed Gram pairs, t, t^2."""
        p, nf = self.npairs, sum(self.rank)
        ncy, ncx = x.shape[3:]
        shape = (ncy, (p + 2) * (2 if self.r else 1), ncx)
        cells = np.empty(shape, np.float32)
        partial = np.empty(shape, np.float32) if self.r else None
        parts = _cell_parts(self.r, (cells, partial) if self.r else cells)
        _cell_products(x[:, :, :nf], parts, self.rank, max(1, CHUNK_CELLS // ncx))
        for pixels, o, base in parts:                    # contrast: sums of t and t^2
            t = x[pixels][:, :, nf].reshape(-1, ncy, ncx)
            o[:, base + p] = t.sum(axis=0)
            o[:, base + p + 1] = np.einsum("pyx,pyx->yx", t, t)
        return cells, partial

    def _sums(self, g: np.ndarray, rows: np.ndarray | slice, forms) -> tuple:
        """(S_aa, S_bb, S_ab) [len(rows), nodes] of the entries ``rows`` from the packed Gram
        g [nodes, pairs]: coefficients @ Gram per form (``forms``: ``self.forms``, or
        ``self.forms32`` for a float32 g). Entries first, so that the reductions over them
        are along whole rows of nodes."""
        return tuple(c[rows] @ g[:, sl].T for c, sl in forms)

    def _band(self, features, j0: int, j1: int, out: NodeCosts) -> None:
        """The NodeCosts ``out`` of the node rows j0 .. j1 - 1: per-cell sums once, then
        region sums and search CHUNK_ROWS node rows at a time (in cache)."""
        cells, partial = self._grid_cells(features, j0, min(j1, self.ng[0] - 1) + self.q + 1)
        for c0 in range(0, j1 - j0, CHUNK_ROWS):
            c1 = min(c0 + CHUNK_ROWS, j1 - j0)
            sel = np.s_[c0:c1 + self.q + 1]
            G = _region_sums(cells[sel], None if partial is None else partial[sel], self.q,
                             (c1 - c0, self.ng[1]))
            self._search(G, j0 + c0, out)

    def _search(self, G: np.ndarray, j0: int, out: NodeCosts) -> None:
        """The NodeCosts ``out`` of the node rows from j0 on from their region sums G: the
        coarse entries, runner-up and peak, the window around the minimum, the contrast."""
        rows = np.s_[j0:j0 + G.shape[0]]
        g = G.reshape(-1, G.shape[-1])
        K, L, coarse = self.K, self.L, self.coarse
        cc = _cost(*self._sums(g, coarse, self.forms32))
        centre = coarse[np.argmin(cc, axis=0)]
        first = np.clip(centre - COARSE_STEP, 0, K - L)
        local = np.ones(cc.shape, bool)
        np.less_equal(cc[1:], cc[:-1], out=local[1:])
        local[:-1] &= cc[:-1] <= cc[1:]
        local &= (coarse[:, None] < first) | (coarse[:, None] >= first + L)
        flat = lambda v: v[rows].reshape(-1)  # noqa: E731
        flat(out.first)[:] = first
        np.min(np.where(local, cc, np.inf), axis=0, out=flat(out.other))
        np.max(cc, axis=0, out=flat(out.peak))
        self._windows(g, first, out.cost[:, rows].reshape(L, -1),
                      out.gain[:, rows].reshape(L, -1))
        with np.errstate(divide="ignore", invalid="ignore"):
            mean, mean2 = (g[:, -2:] / self.count[rows].reshape(-1, 1)).T      # float64
            c2 = np.maximum(mean2 - mean**2, 0.0) / mean**2
        flat(out.contrast2)[:] = np.where(np.isfinite(c2), c2, 0.0)

    def _windows(self, g: np.ndarray, first: np.ndarray, cost, gain) -> None:
        """cost, gain [L, nodes] of the entries first .. first + L - 1 from the region sums
        g [nodes, channels] (float32; forms float64): nodes grouped by first entry (one group
        per coarse entry at most), a matrix product per group and form, costs at once."""
        if self.L == self.K:
            s = self._sums(g.astype(np.float64), slice(None), self.forms)
            cost[...], gain[...] = _cost(*s), _gain(*s)
            return
        order = np.argsort(first, kind="stable")
        gs = g[order].astype(np.float64)
        bounds = np.searchsorted(first[order], np.arange(self.K - self.L + 2))
        s = np.empty((3, self.L, len(first)))
        for e in np.flatnonzero(np.diff(bounds)):
            a, b = bounds[e], bounds[e + 1]
            for (c, sl), part in zip(self.forms, s):
                np.matmul(c[e:e + self.L], gs[a:b, sl].T, out=part[:, a:b])
        unsorted = np.empty_like(order)
        unsorted[order] = np.arange(len(order))
        np.take(_cost(*s), unsorted, axis=1, out=cost, mode="clip")
        np.take(_gain(*s), unsorted, axis=1, out=gain, mode="clip")

    def cost(self, i1, i2, threads: int = 1) -> NodeCosts:
        """The NodeCosts of one pair; the node rows are split between ``threads`` threads
        (numpy releases the GIL in the array work), each writing its rows."""
        features = self._features(i1, i2, threads)
        edges = np.linspace(0, self.ng[0], min(threads, self.ng[0]) + 1).astype(int)
        out = NodeCosts.empty(self.L, self.ng)
        run = lambda j: self._band(features, edges[j], edges[j + 1], out)  # noqa: E731
        with ThreadPoolExecutor(len(edges) - 1) as pool:
            list(pool.map(run, range(len(edges) - 1)))
        return out


def _cost(s_aa, s_bb, s_ab):
    """runtime.py's normalized cost 1 - S_ab^2 / (S_aa S_bb) in [0, 1]; a black window
    (S_aa S_bb = 0): cost 1."""
    den = s_aa * s_bb
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = np.clip(1.0 - s_ab * s_ab / den, 0.0, 1.0)
    cost[~(den > 0)] = 1.0
    return cost


def _gain(s_aa, s_bb, s_ab):
    """runtime.py's least-squares gain S_ab / S_aa; NaN for a black window."""
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = s_ab / s_aa
    gain[~(s_aa * s_bb > 0)] = np.nan
    return gain
