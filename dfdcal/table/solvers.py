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
              (the same annuli): 2-D data term and operators, k // 2 + 1 unknowns.
``"2d"``      solve the 2-D eq. (81) for all k^2 pixels (normal matrix from the
              autocorrelation of h1); slow, and it overfits the pixel grid.

The default (``regularization.DEFAULT_SOLVER`` = "radial") and the lambdas were chosen by the runtime's
depth error on simulated slanted scenes, with hold-out validation
(benchmarks/h3_regularization.py, docs/h3-regularization.md).  Every entry is checked by
eq. (82): the relative residual ||h1 (x) h3 - h2|| / ||h2|| is computed for the 1-D profile
and for the 2-D kernel.  A table should not be judged by its residual alone: a compact h3
cannot reproduce a pillbox ratio, and the regularization that gives the best *depth*
leaves residuals of 10-30 %.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from dfdcal.table.regularization import Regularization

#: Smallest kernel size: an odd k has a centre pixel, and the second difference of eq. (80)
#: needs three taps.
MIN_KERNEL_SIZE = 3
#: Sub-samples per pixel side when the 1-px annuli are integrated over the pixels: 8 x 8
#: resolves the annulus boundaries well enough that the lift reproduces the profile to
#: rounding. Every table depends on it: changing it changes every table_id.
ANNULUS_SUPERSAMPLE = 8
#: Kernel sizes whose annulus basis and 2-D penalties are cached (a table uses one k; the
#: benchmarks compare a few).
_CACHED_SIZES = 8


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


def laplacian_2d(k: int) -> np.ndarray:
    """The 2-D analogue of [C_C]: the circulant 5-point Laplacian on a k x k grid."""
    D, I = smoothness_operator(k), np.eye(k)
    return np.kron(I, D) + np.kron(D, I)


def tail_weight(r: np.ndarray, k: int, power: float) -> np.ndarray:
    """Diagonal of [T_D] in eq. (80): w(r) = (r / c)^p with c = k // 2, so the penalty is 0
    at the centre, 1 at the kernel border, and grows with the distance from the centre."""
    c = max(k // 2, 1)
    return (np.abs(r) / c) ** power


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


@functools.lru_cache(maxsize=_CACHED_SIZES)
def _annulus_basis(k: int, supersample: int = ANNULUS_SUPERSAMPLE) -> np.ndarray:
    """Pixel-integrated unit-density annuli [c+1, k, k]: annulus i covers i-1/2 <= r < i+1/2."""
    c = k // 2
    s = (np.arange(supersample) + 0.5) / supersample - 0.5
    fine = (np.arange(k)[:, None] - c + s[None, :]).ravel()
    r = np.hypot(fine[:, None], fine[None, :])
    ring = np.floor(r + 0.5).astype(int)
    B = np.stack([(ring == i) for i in range(c + 1)]).astype(float)
    return B.reshape(c + 1, k, supersample, k, supersample).sum(axis=(2, 4)) / supersample**2


def lift_profile(profile: np.ndarray) -> np.ndarray:
    """Circularly symmetric k x k kernel whose projection (eq. 77) is ``profile``.

    Inverse Abel transform by onion peeling: the radial function is constant on 1-px annuli;
    annulus i reaches columns |x| <= i, so the projections form a triangular system that is
    solved exactly. The result stays inside the disc r <= c + 1/2 (no cropping)."""
    k = len(profile)
    B = _annulus_basis(k)
    P = B.sum(axis=1)                      # projections, [c+1, k]
    g = linalg.lstsq(P.T, profile)[0]
    return np.tensordot(g, B, axes=1)


# --- "radial" and "2d": the 2-D problem ----------------------------------------------------

def _symmetrize(h: np.ndarray) -> np.ndarray:
    """Average over the 8 symmetries of the square (the problem is D4-symmetric)."""
    hs = [h, h.T]
    hs = hs + [a[::-1] for a in hs]
    hs = hs + [a[:, ::-1] for a in hs]
    return sum(hs) / len(hs)


def _normal_2d(h1, h2, k: int, reg: Regularization):
    """Penalized normal matrix and right-hand side of eq. (81) in 2-D, over k^2 pixels.

    (A'A)[j, j'] = R[j - j'] with R the autocorrelation of h1, and (A'b)[j] the correlation
    of h2 with h1, so the (m+k-1)^2 x k^2 matrix A is never formed."""
    m = h1.shape[0]
    R = signal.correlate(h1, h1, mode="full")          # index d + (m - 1)
    R = np.pad(R, max(0, k - m))
    off = R.shape[0] // 2
    yy, xx = np.divmod(np.arange(k * k), k)
    AtA = R[off + yy[:, None] - yy[None, :], off + xx[:, None] - xx[None, :]]
    Atb = signal.correlate(np.pad(h2, k // 2), h1, mode="valid").ravel()
    LtL, TtT = _penalties_2d(k, reg.tail_power)
    return _penalized(AtA, [(reg.lambda_smooth, LtL), (reg.lambda_tail, TtT)]), Atb


@functools.lru_cache(maxsize=_CACHED_SIZES)
def _penalties_2d(k: int, tail_power: float):
    """(L'L, T'T) on the k x k grid: the same for every entry of a table, so computed once."""
    yy, xx = np.divmod(np.arange(k * k), k)
    L = laplacian_2d(k)
    T = tail_weight(np.hypot(yy - k // 2, xx - k // 2), k, tail_power)
    return L.T @ L, np.diag(T**2)


def solve_kernel_2d(h1: np.ndarray, h2: np.ndarray, k: int, reg: Regularization) -> np.ndarray:
    """eq. (81) in 2-D: the k x k kernel h3 with h1 (x) h3 ~ h2 (eq. 73), k^2 unknowns."""
    M, Atb = _normal_2d(h1, h2, k, reg)
    return _symmetrize(_solve_unit_sum(M, Atb).reshape(k, k))


def solve_kernel_radial(h1: np.ndarray, h2: np.ndarray, k: int, reg: Regularization) -> np.ndarray:
    """eq. (81) in 2-D restricted to circularly symmetric kernels h3 = sum_i g_i B_i, B_i the
    pixel-integrated 1-px annuli of ``lift_profile``: the 2-D data term and operators of
    ``solve_kernel_2d``, but only k // 2 + 1 unknowns (exact circular symmetry)."""
    M, Atb = _normal_2d(h1, h2, k, reg)
    B = _annulus_basis(k).reshape(k // 2 + 1, k * k).T      # [k^2, c+1]
    g = _solve_unit_sum(B.T @ M @ B, B.T @ Atb, B.sum(axis=0))
    return (B @ g).reshape(k, k)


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
