"""The dense k^2 x k^2 reference solver of eq. (81) in 2-D (the implementation before the
matrix-free operators), for comparisons at small k only: tests and
benchmarks/build_table_scaling.py. Its matrices need 8 k^4 bytes (3 GB at k = 141)."""

import numpy as np
from scipy import linalg, signal

from dfdcal.table.operators import annulus_basis, tail_weight
from dfdcal.table.solvers import _penalized  # the eq. (81) weighting both solvers share


def _circulant_second_difference(k):
    return linalg.circulant(np.r_[-2.0, 1.0, np.zeros(k - 3), 1.0])


def _solve_unit_sum(M, rhs, ones=None):
    ones = np.ones_like(rhs) if ones is None else ones
    cf = linalg.cho_factor(M)
    u, v = linalg.cho_solve(cf, rhs), linalg.cho_solve(cf, ones)
    return u + v * (1.0 - ones @ u) / (ones @ v)


def normal_2d(h1, h2, k, reg):
    """Dense penalized normal matrix [k^2, k^2] and right-hand side of eq. (81)."""
    m = h1.shape[0]
    R = np.pad(signal.correlate(h1, h1, mode="full"), max(0, k - m))
    off = R.shape[0] // 2
    yy, xx = np.divmod(np.arange(k * k), k)
    AtA = R[off + yy[:, None] - yy[None, :], off + xx[:, None] - xx[None, :]]
    Atb = signal.correlate(np.pad(h2, k // 2), h1, mode="valid").ravel()
    D, I = _circulant_second_difference(k), np.eye(k)
    L = np.kron(I, D) + np.kron(D, I)
    T = tail_weight(np.hypot(yy - k // 2, xx - k // 2), k, reg.tail_power)
    M = _penalized(AtA, [(reg.lambda_smooth, L.T @ L), (reg.lambda_tail, np.diag(T**2))])
    return M, Atb


def _symmetrize(h):
    hs = [h, h.T]
    hs = hs + [a[::-1] for a in hs]
    hs = hs + [a[:, ::-1] for a in hs]
    return sum(hs) / len(hs)


def dense_2d(h1, h2, k, reg):
    """The k x k h3 of eq. (81) by a Cholesky solve of the dense normal equations."""
    M, Atb = normal_2d(h1, h2, k, reg)
    return _symmetrize(_solve_unit_sum(M, Atb).reshape(k, k))


def dense_radial(h1, h2, k, reg):
    """The circularly symmetric h3 of eq. (81) from the dense normal matrix."""
    M, Atb = normal_2d(h1, h2, k, reg)
    B = annulus_basis(k).toarray().T                        # [k^2, c+1]
    g = _solve_unit_sum(B.T @ M @ B, B.T @ Atb, B.sum(axis=0))
    return (B @ g).reshape(k, k)
