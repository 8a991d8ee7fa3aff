"""The regularized convolution ratio h3 (Ens & Lawrence 1993, eq. 73-82): operators and solvers.

For a depth D the two apertures blur a scene with h1 (image 1, smaller aperture) and h2
(image 2, larger aperture); the convolution ratio h3 satisfies h1 (x) h3 = h2, eq. (73).
Dividing the OTFs (H3 = H2 / H1) is ill-posed: a pillbox-like H1 has zeros where H2 has
none, and the cropped inverse rings (section II-A). We therefore solve for h3 in the
*spatial* domain, with its k x k support as a hard constraint, by the regularized least
squares of eq. (80)-(81):

    || A h3 - h2 ||^2 + l1 || C h3 ||^2 + l2 || T h3 ||^2 = minimum,   sum(h3) = 1,

A the convolution matrix of h1 (the paper's circulant [h1C] on a grid long enough that the
circulant and the linear convolution agree), C the circulant second difference (Laplacian
in 2-D) and T the diagonal tail weight w(r) = (r / c)^p, c = k // 2 (1 at the kernel border,
0 at the centre).  The weights are *relative*: l1 = lambda_smooth * tr(A'A) / tr(C'C) and
l2 = lambda_tail * tr(A'A) / tr(T'T), so lambda = 1 weighs a term like the data term on
average, at every depth and in 1-D and 2-D alike.  The unit-sum constraint is exact
(a Lagrange multiplier), because the runtime compares absolute brightness.

Three ways to the 2-D kernel the runtime needs (``Regularization.method``, one of
``SOLVERS``):

``"lift"``    solve eq. (81) for the 1-D profile h3y (the projection of eq. 74-77) and lift
              it to a circularly symmetric k x k kernel by inverse Abel "onion peeling":
              piecewise-constant annuli of width 1 px, pixel-integrated, whose projections
              reproduce the profile exactly.  The lift stays inside the support (unlike a
              radial-OTF lift, which is band-limited and must be cropped).  Fastest, and the
              paper's own 1-D formulation; it controls only the axis-aligned frequencies.
``"radial"``  solve the 2-D eq. (81) over circularly symmetric kernels h3 = sum g_i B_i
              (the same annuli): 2-D data term and operators, k // 2 + 1 unknowns, a
              small dense system built one annulus at a time.
``"2d"``      solve the 2-D eq. (81) for all k^2 pixels by conjugate gradients, warm-
              started from the radial kernel; slower, and it overfits the pixel grid.

The 2-D operators are applied, never stored (dfdcal.table.operators: FFT, stencil,
diagonal): memory O((m + k)^2) per entry, not the O(k^4) of a dense normal matrix
(docs/build-table-scaling.md).

The default (``regularization.DEFAULT_SOLVER`` = "radial") and the lambdas were chosen by the runtime's
depth error on simulated slanted scenes, with hold-out validation
(benchmarks/h3_regularization.py, docs/h3-regularization.md).  Every entry is checked by
eq. (82): the relative residual ||h1 (x) h3 - h2|| / ||h2|| is computed for the 1-D profile
and for the 2-D kernel.  A table should not be judged by its residual alone: a compact h3
cannot reproduce a pillbox ratio, and the regularization that gives the best *depth*
leaves residuals of 10-30 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal, sparse
from scipy.sparse.linalg import LinearOperator, cg

from dfdcal.table.operators import NormalOperator, annulus_basis, tail_weight

from dfdcal.table.regularization import Regularization

#: Smallest kernel size: an odd k has a centre pixel, and the second difference of eq. (80)
#: needs three taps.
MIN_KERNEL_SIZE = 3
#: Relative residual ||P (b - M h)|| / ||P (b - M h0)|| at which the conjugate gradients of
#: the "2d" solver stop: with the default lambdas the kernel then matches the direct
#: (Cholesky) solution to 1e-9 of its peak at k = 21-37, below the float32 rounding
#: (6e-8) of the stored table; tests/table/test_scaling.py checks 1e-5.
CG_RTOL = 1e-10
#: Iteration cap of the conjugate gradients, in units of k (the square root of the number
#: of unknowns): CG converges in at most k^2 steps in exact arithmetic; the regularized
#: systems of eq. (81) need far fewer. At the cap the iterate is kept: it has unit sum and
#: its eq. (82) residual is stored like any other.
CG_MAXITER_PER_K = 50


@dataclass(frozen=True)
class Entry:
    """One depth's kernels: h3 (k x k), its 1-D profile, h1/h2 (m x m) and eq. (82) residuals."""

    depth_m: float
    h3: np.ndarray
    profile: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    residual: float          # 2-D, ||h1 (x) h3 - h2|| / ||h2||
    residual_profile: float  # 1-D, eq. (82) on the projections

    @property
    def negative_mass(self) -> float:
        """Sum of the negative kernel values' magnitudes (0 for a non-negative kernel)."""
        return float(-self.h3[self.h3 < 0].sum())


def check_kernel_size(k: int) -> None:
    """ValueError unless k is odd and at least ``MIN_KERNEL_SIZE``."""
    if k < MIN_KERNEL_SIZE or k % 2 == 0:
        raise ValueError(f"kernel size must be odd and >= {MIN_KERNEL_SIZE}, got {k}")


# --- operators of eq. (75)-(80) ---------------------------------------------------------

def project(h2d: np.ndarray) -> np.ndarray:
    """eq. (75)-(77): the 1-D projection h_y(y) = sum_x h(x, y) of a 2-D kernel [y, x]."""
    return np.asarray(h2d, float).sum(axis=1)


def convolution_matrix(h1y: np.ndarray, k: int) -> np.ndarray:
    """[h1C] of eq. (78): (A h)[i] = sum_j h1y[i - j] h[j], the full linear convolution of
    h1y (length n) with a length-k h3 (output n + k - 1, centred). It equals the paper's
    circulant matrix on any grid of at least n + k - 1 samples (no wrap-around)."""
    n = len(h1y)
    A = np.zeros((n + k - 1, k))
    for j in range(k):
        A[j:j + n, j] = h1y
    return A


def smoothness_operator(k: int) -> np.ndarray:
    """[C_C] of eq. (80): the circulant second difference, (C h)[i] = h[i-1] - 2 h[i] + h[i+1]."""
    return linalg.circulant(np.r_[-2.0, 1.0, np.zeros(k - 3), 1.0]) if k >= 3 else np.zeros((k, k))


def _penalized(AtA, penalties) -> np.ndarray:
    """A'A + sum l B'B of eq. (81), each lambda scaled relative to the data term (module docs)."""
    scale = np.trace(AtA)
    M = AtA.copy()
    for lam, BtB in penalties:
        tr = np.trace(BtB)
        if lam > 0 and tr > 0:
            M += lam * scale / tr * BtB
    return M


def _solve_unit_sum(M, rhs, ones=None) -> np.ndarray:
    """Minimize h'Mh - 2 h'rhs subject to ones'h = 1 (Lagrange multiplier, exact)."""
    ones = np.ones_like(rhs) if ones is None else ones
    cf = linalg.cho_factor(M)
    u = linalg.cho_solve(cf, rhs)
    v = linalg.cho_solve(cf, ones)
    return u + v * (1.0 - ones @ u) / (ones @ v)


# --- "lift": the 1-D problem and the inverse-Abel lift ------------------------------------

def solve_profile(h1y: np.ndarray, h2y: np.ndarray, k: int, reg: Regularization) -> np.ndarray:
    """eq. (81) in 1-D: the length-k profile h3y with h1y (x) h3y ~ h2y (eq. 74).

    h1y and h2y are unit-sum projections sampled on the same centred grid of odd length."""
    A = convolution_matrix(h1y, k)
    b = np.pad(h2y, k // 2)
    x = np.arange(k) - k // 2
    C, T = smoothness_operator(k), np.diag(tail_weight(x, k, reg.tail_power))
    AtA = A.T @ A
    p = _solve_unit_sum(_penalized(AtA, [(reg.lambda_smooth, C.T @ C), (reg.lambda_tail, T.T @ T)]),
                        A.T @ b)
    return 0.5 * (p + p[::-1])  # exact mirror symmetry (the problem is symmetric)


def lift_profile(profile: np.ndarray) -> np.ndarray:
    """Circularly symmetric k x k kernel whose projection (eq. 77) is ``profile``.

    Inverse Abel transform by onion peeling: the radial function is constant on 1-px annuli;
    annulus i reaches columns |x| <= i, so the projections form a triangular system that is
    solved exactly. The result stays inside the disc r <= c + 1/2 (no cropping)."""
    k = len(profile)
    B = annulus_basis(k)
    columns = sparse.kron(np.ones((k, 1)), sparse.eye(k), format="csr")   # sum over y
    P = (B @ columns).toarray()                               # projections, [c+1, k]
    g = linalg.lstsq(P.T, profile)[0]
    return (B.T @ g).reshape(k, k)


# --- "radial" and "2d": the 2-D problem ----------------------------------------------------

def _symmetrize(h: np.ndarray) -> np.ndarray:
    """Average over the 8 symmetries of the square (the problem is D4-symmetric)."""
    hs = [h, h.T]
    hs = hs + [a[::-1] for a in hs]
    hs = hs + [a[:, ::-1] for a in hs]
    return sum(hs) / len(hs)


def _radial(op: NormalOperator, k: int) -> np.ndarray:
    """The circularly symmetric minimizer h3 = sum g_i B_i of eq. (81), B the annuli."""
    B = annulus_basis(k)
    G = op.gram(B)
    g = _solve_unit_sum(0.5 * (G + G.T), B @ op.rhs.ravel(), np.asarray(B.sum(axis=1)).ravel())
    return (B.T @ g).reshape(k, k)


def solve_kernel_radial(h1: np.ndarray, h2: np.ndarray, k: int, reg: Regularization) -> np.ndarray:
    """eq. (81) in 2-D restricted to circularly symmetric kernels h3 = sum_i g_i B_i, B_i the
    pixel-integrated 1-px annuli of ``lift_profile``: the 2-D data term and operators of
    ``solve_kernel_2d``, but only k // 2 + 1 unknowns (exact circular symmetry). The small
    (c+1) x (c+1) system B M B' is built one annulus at a time (``NormalOperator.gram``)."""
    op = NormalOperator(h1, h2, k, reg.lambda_smooth, reg.lambda_tail, reg.tail_power)
    return _radial(op, k)


def solve_kernel_2d(h1: np.ndarray, h2: np.ndarray, k: int, reg: Regularization) -> np.ndarray:
    """eq. (81) in 2-D: the k x k kernel h3 with h1 (x) h3 ~ h2 (eq. 73), k^2 unknowns.

    Matrix-free: conjugate gradients on the normal equations M h = A'b restricted to the
    affine set sum(h) = 1 (h = h0 + z, z projected onto sum(z) = 0 at every product, so the
    constraint holds exactly), warm-started from the radial solution h0, which already has
    unit sum. M is applied by ``NormalOperator`` (FFT, stencil, diagonal)."""
    op = NormalOperator(h1, h2, k, reg.lambda_smooth, reg.lambda_tail, reg.tail_power)
    h0 = _radial(op, k)

    def projected(v):
        z = v.reshape(k, k) - v.mean()
        y = op(z).ravel()
        return y - y.mean()

    inverse = op.preconditioner()

    def preconditioned(v):
        y = inverse(v.reshape(k, k)).ravel()
        return y - y.mean()

    r0 = (op.rhs - op(h0)).ravel()
    r0 -= r0.mean()
    M = LinearOperator((k * k, k * k), matvec=projected, dtype=float)
    C = LinearOperator((k * k, k * k), matvec=preconditioned, dtype=float)
    z, _ = cg(M, r0, rtol=CG_RTOL, atol=0.0, maxiter=CG_MAXITER_PER_K * k, M=C)
    return _symmetrize(h0 + (z - z.mean()).reshape(k, k))


# --- eq. (82) and one entry -------------------------------------------------------------

def residual_1d(h1y, profile, h2y) -> float:
    """eq. (82) on the projections: ||h1y (x) h3y - h2y|| / ||h2y||."""
    h2_hat = np.convolve(h1y, profile)
    b = np.pad(h2y, (len(h2_hat) - len(h2y)) // 2)
    return float(np.linalg.norm(h2_hat - b) / np.linalg.norm(b))


def residual_2d(h1, h3, h2) -> float:
    """eq. (82) in 2-D: ||h1 (x) h3 - h2|| / ||h2|| (full convolution, h2 zero-padded)."""
    h2_hat = signal.fftconvolve(h1, h3, mode="full")
    b = np.pad(h2, (h2_hat.shape[0] - h2.shape[0]) // 2)
    return float(np.linalg.norm(h2_hat - b) / np.linalg.norm(b))


def ratio_from_psfs(h1, h2, k: int, reg: Regularization, depth_m: float = float("nan")) -> Entry:
    """h3 from given unit-sum m x m PSFs by eq. (81) with ``reg.method``, checked by
    eq. (82) in 1-D and 2-D; normalized to unit sum."""
    h1y, h2y = project(h1), project(h2)
    if reg.method == "lift":
        profile = solve_profile(h1y, h2y, k, reg)
        h3 = lift_profile(profile)
    else:
        h3 = (solve_kernel_2d if reg.method == "2d" else solve_kernel_radial)(h1, h2, k, reg)
        profile = project(h3)
    h3 = h3 / h3.sum()
    return Entry(float(depth_m), h3, profile, h1, h2, residual_2d(h1, h3, h2),
                 residual_1d(h1y, profile, h2y))
