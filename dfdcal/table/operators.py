"""Structure-aware operators of the 2-D eq. (80)-(81): no k^2 x k^2 matrix is ever formed.

The penalized normal matrix of eq. (81) in 2-D, M = A'A + l1 L'L + l2 T'T over the k x k
kernel, is applied to a kernel instead of stored (a dense M has k^4 entries: 3 GB at
k = 141, 13 GB at k = 201):

* A'A is convolution by the autocorrelation of h1 (A is linear convolution by h1, the
  paper's circulant [h1C] on a grid long enough not to wrap): one FFT product on an
  N x N grid, N >= m + k - 1, so the circular product equals the linear one.
* L'L is the circulant 5-point Laplacian of eq. (80) applied twice (L is symmetric), by
  its stencil (``np.roll``): 2 x 5 multiply-adds per pixel.
* T'T is the diagonal tail weight w(r)^2, elementwise.

The weights are relative, l = lambda tr(A'A) / tr(B'B) (dfdcal.table.solvers); the traces
follow from the structure: tr(A'A) = k^2 sum(h1^2) (every diagonal entry is the zero lag of
the autocorrelation), tr(L'L) = k^2 ||L e_0||^2 (circulant), tr(T'T) = sum(w^2).

The circularly symmetric basis of the "radial" solver (pixel-integrated 1-px annuli) is
kept sparse: a pixel meets at most a few annuli, so it has ~k^2 non-zeros instead of
(k/2) k^2, and it is integrated in row blocks so no supersampled grid is held whole.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import fft, signal, sparse

#: Sub-samples per pixel side when the 1-px annuli are integrated over the pixels: 8 x 8
#: resolves the annulus boundaries well enough that the lift reproduces the profile to
#: rounding. Every table depends on it: changing it changes every table_id.
ANNULUS_SUPERSAMPLE = 8
#: Supersampled points integrated at once when the annulus basis is built: bounds that
#: step's memory (~10 arrays of this many int64) to ~100 MB at any k.
BASIS_BLOCK_SAMPLES = 1 << 20
#: Floor of the preconditioner's symbol relative to its maximum: keeps it invertible where
#: the unregularized symbol of h1 vanishes (a pillbox OTF has zeros).
_PRECONDITIONER_FLOOR = 1e-12
#: Kernel sizes whose annulus basis is cached (a table uses one k; the benchmarks a few).
_CACHED_SIZES = 8


@functools.lru_cache(maxsize=_CACHED_SIZES)
def annulus_basis(k: int, supersample: int = ANNULUS_SUPERSAMPLE) -> sparse.csr_matrix:
    """Pixel-integrated unit-density annuli as a sparse [c+1, k^2] matrix, c = k // 2:
    annulus i covers i - 1/2 <= r < i + 1/2 (r from the kernel centre), pixel value = the
    fraction of its supersample points inside. The counts are integers, so the values
    (count / supersample^2) are exact whatever the summation order."""
    c = k // 2
    s = (np.arange(supersample) + 0.5) / supersample - 0.5
    fine = (np.arange(k)[:, None] - c + s[None, :]).ravel()             # [k * supersample]
    rows = max(1, BASIS_BLOCK_SAMPLES // fine.size)
    keys, counts = [], []
    for y0 in range(0, fine.size, rows):
        fy = fine[y0:y0 + rows]
        ring = np.floor(np.hypot(fy[:, None], fine[None, :]) + 0.5).astype(np.int64)
        pix = ((np.arange(y0, y0 + len(fy)) // supersample)[:, None] * k
               + np.arange(fine.size)[None, :] // supersample)
        inside = ring <= c
        key, n = np.unique(pix[inside] * (c + 1) + ring[inside], return_counts=True)
        keys.append(key)
        counts.append(n)
    key, n = np.concatenate(keys), np.concatenate(counts)
    pix, ring = np.divmod(key, c + 1)
    B = sparse.coo_matrix((n / supersample**2, (ring, pix)), shape=(c + 1, k * k))
    return B.tocsr()


def laplacian(x: np.ndarray) -> np.ndarray:
    """The circulant 5-point Laplacian of eq. (80) on a k x k kernel, by its stencil:
    (L x)[i, j] = x[i-1, j] + x[i+1, j] + x[i, j-1] + x[i, j+1] - 4 x[i, j], indices mod k."""
    return (np.roll(x, 1, 0) + np.roll(x, -1, 0) + np.roll(x, 1, 1) + np.roll(x, -1, 1)
            - 4.0 * x)


def tail_weight(r: np.ndarray, k: int, power: float) -> np.ndarray:
    """Diagonal of [T_D] in eq. (80): w(r) = (r / c)^p with c = k // 2, so the penalty is 0
    at the centre, 1 at the kernel border, and grows with the distance from the centre."""
    c = max(k // 2, 1)
    return (np.abs(r) / c) ** power


def tail_weight_2d(k: int, power: float) -> np.ndarray:
    """w(r) on the k x k grid, r the distance from the centre pixel."""
    yy, xx = np.indices((k, k)) - k // 2
    return tail_weight(np.hypot(yy, xx), k, power)


def fft_size(m: int, k: int) -> int:
    """Side N of the FFT grid on which circular convolution by the (2m-1)-wide
    autocorrelation of an m x m h1 equals the linear one on a k x k kernel: N >= m + k - 1."""
    return fft.next_fast_len(m + k - 1, real=True)


class NormalOperator:
    """x -> M x for the penalized normal matrix M of eq. (81) in 2-D, and its right-hand
    side A'b, for unit-sum m x m PSFs h1, h2 and a k x k kernel.

    ``lambda_smooth``, ``lambda_tail`` are the relative weights (module docstring); the
    absolute ones are ``l1`` and ``l2``."""

    def __init__(self, h1, h2, k: int, lambda_smooth: float, lambda_tail: float,
                 tail_power: float):
        h1 = np.asarray(h1, float)
        self.k, self.n = k, fft_size(h1.shape[0], k)
        self._w = np.abs(fft.rfft2(h1, (self.n, self.n))) ** 2     # FFT of the autocorrelation
        self._t2 = tail_weight_2d(k, tail_power) ** 2
        delta = np.zeros((k, k))
        delta[0, 0] = 1.0
        tr_data = k * k * float(np.sum(h1 * h1))
        tr_smooth = k * k * float(np.sum(laplacian(delta) ** 2))
        tr_tail = float(self._t2.sum())
        self.l1 = lambda_smooth * tr_data / tr_smooth if lambda_smooth > 0 else 0.0
        self.l2 = lambda_tail * tr_data / tr_tail if lambda_tail > 0 and tr_tail > 0 else 0.0
        self._h1 = h1
        self.rhs = signal.correlate(np.pad(np.asarray(h2, float), k // 2), h1, mode="valid")

    def data(self, x: np.ndarray) -> np.ndarray:
        """A'A x: convolution by the autocorrelation of h1, wrap-free on the N x N grid."""
        n, k = self.n, self.k
        return fft.irfft2(fft.rfft2(x, (n, n)) * self._w, (n, n))[:k, :k]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """M x for a k x k kernel x."""
        y = self.data(x)
        if self.l1:
            y += self.l1 * laplacian(laplacian(x))
        if self.l2:
            y += self.l2 * self._t2 * x
        return y

    def preconditioner(self):
        """v -> C^-1 v for the circulant approximation C of M on the k-periodic grid (T. Chan's
        preconditioner for Toeplitz systems): A'A by the k-periodic autocorrelation of h1
        (symbol |DFT_k(h1 folded mod k)|^2), L'L exactly (L is circulant on k x k), T'T by
        its mean. C is circulant, so it maps sum-zero kernels to sum-zero kernels."""
        k, h1 = self.k, self._h1
        folded = np.zeros((k, k))
        idx = np.arange(h1.shape[0]) % k
        np.add.at(folded, (idx[:, None], idx[None, :]), h1)
        w = np.abs(fft.rfft2(folded)) ** 2
        cu = 2.0 * np.cos(2.0 * np.pi * np.arange(k) / k)
        lam = (cu[:, None] + cu[None, : k // 2 + 1]) - 4.0
        symbol = w + self.l1 * lam**2 + self.l2 * float(self._t2.mean())
        symbol = np.maximum(symbol, symbol.max() * _PRECONDITIONER_FLOOR)
        return lambda v: fft.irfft2(fft.rfft2(v) / symbol, (k, k))

    def gram(self, B: sparse.csr_matrix) -> np.ndarray:
        """B M B' for a sparse basis B [n_basis, k^2] (rows are kernels), one basis kernel
        at a time: memory O(N^2), never O(k^4)."""
        k = self.k
        cols = [B @ self(B[i].toarray().reshape(k, k)).ravel() for i in range(B.shape[0])]
        return np.stack(cols, axis=1)
