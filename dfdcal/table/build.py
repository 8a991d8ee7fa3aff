"""The regularized convolution ratio h3 (Ens & Lawrence 1993, eq. 73-82) and h3 tables.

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

Three ways to the 2-D kernel the runtime needs (``Regularization.method``):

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

The default ("radial") and the lambdas were chosen by the runtime's depth error on
simulated slanted scenes, with hold-out validation (benchmarks/h3_regularization.py,
docs/h3-regularization.md).  Every entry is checked by eq. (82): the relative residual
||h1 (x) h3 - h2|| / ||h2|| is computed for the 1-D profile and for the 2-D kernel.  A table
should not be judged by its residual alone: a compact h3 cannot reproduce a pillbox ratio,
and the regularization that gives the best *depth* leaves residuals of 10-30 %.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from dfdcal.optics.camera import inverse_spaced
from dfdcal.io.table import TableData as Table

#: Defaults chosen by the depth error on a simulated slanted scene, not by the residual
#: (benchmarks/h3_regularization.py, docs/h3-regularization.md).
DEFAULT_LAMBDA_SMOOTH = 1e-3
DEFAULT_LAMBDA_TAIL = 1e-2
DEFAULT_TAIL_POWER = 2.0
DEFAULT_METHOD = "radial"
#: Default half-width of h3 in units of s3 = sqrt(var2 - var1), the rms width of the true
#: ratio (variances add under convolution), at the end of the range farthest from focus.
DEFAULT_HALF_WIDTH_S3 = 2.2
#: "lift": 1-D solve + inverse-Abel lift; "radial": 2-D solve over circularly symmetric
#: kernels; "2d": 2-D solve over all k^2 pixels.
METHODS = ("lift", "radial", "2d")
#: Grid of lambda_smooth values scanned by the automatic (L-curve) choice.
AUTO_LAMBDA_GRID = np.logspace(-6, 0, 25)


@dataclass(frozen=True)
class Regularization:
    """The explicit trade-offs of eq. (81) (section I-B-3: they stay the user's choice)."""

    lambda_smooth: float = DEFAULT_LAMBDA_SMOOTH
    lambda_tail: float = DEFAULT_LAMBDA_TAIL
    tail_power: float = DEFAULT_TAIL_POWER
    method: str = DEFAULT_METHOD

    def __post_init__(self):
        if not (self.lambda_smooth >= 0 and self.lambda_tail >= 0):
            raise ValueError(f"lambdas must be >= 0, got {self.lambda_smooth}, {self.lambda_tail}")
        if not self.tail_power > 0:
            raise ValueError(f"tail_power must be positive, got {self.tail_power}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")

    def attrs(self) -> dict:
        """What the table's /regularization group records (docs/table-format.md)."""
        return {"lambda_smooth": float(self.lambda_smooth), "lambda_tail": float(self.lambda_tail),
                "tail_power": float(self.tail_power), "method": self.method,
                "smooth_operator": ("circulant second difference [1, -2, 1]" if self.method == "lift"
                                    else "circulant 2-D Laplacian (5-point) on the k x k kernel"),
                "tail_operator": f"diagonal w(r) = (r / c)^{self.tail_power:g}, c = k // 2",
                "lambda_scaling": "relative: l = lambda * tr(A'A) / tr(B'B) for B = C, T"}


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


# --- operators of eq. (78)-(81) ---------------------------------------------------------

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


@functools.lru_cache(maxsize=8)
def _annulus_basis(k: int, supersample: int = 8) -> np.ndarray:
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


@functools.lru_cache(maxsize=8)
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


# --- entries and tables ----------------------------------------------------------------

def psf_size(lens, depths_m) -> int:
    """Odd size m of the stored h1/h2 kernels: covers the widest PSF's support + 3 px."""
    f1, f2 = lens.camera.f_numbers
    s = max(max(lens.psf(d, f1).support_px(), lens.psf(d, f2).support_px()) for d in depths_m)
    return 2 * int(np.ceil(s + 3.0)) + 1


def psf_pair(lens, depth_m: float, m: int):
    """Pixel-integrated unit-sum m x m PSFs (h1 at f_number_1, h2 at f_number_2)."""
    f1, f2 = lens.camera.f_numbers
    hs = [lens.psf(depth_m, f).kernel(m) for f in (f1, f2)]
    return tuple(h / h.sum() for h in hs)


def ratio_entry(lens, depth_m: float, k: int, reg: Regularization, m: int) -> Entry:
    """h3 for one depth by eq. (81), checked by eq. (82) in 1-D and 2-D."""
    if k < 3 or k % 2 == 0:
        raise ValueError(f"kernel size must be odd and >= 3, got {k}")
    h1, h2 = psf_pair(lens, depth_m, m)
    return ratio_from_psfs(h1, h2, k, reg, depth_m)


def ratio_from_psfs(h1, h2, k: int, reg: Regularization, depth_m: float = float("nan")) -> Entry:
    """h3 from given unit-sum m x m PSFs (eq. 81), checked by eq. (82) in 1-D and 2-D."""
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


def default_kernel_size(lens, near_m: float, far_m: float) -> int:
    """Default k = 2 ceil(2.2 s3) + 1, s3 = sqrt(var2 - var1) the rms width of the true
    ratio at the end of the range farthest from focus (37 for the reference camera).
    Chosen by depth error with a 65-px window (docs/h3-regularization.md): larger kernels
    fit h2 better but leave fewer valid pixels in the window."""
    f1, f2 = lens.camera.f_numbers
    s3 = max(np.sqrt(max(lens.psf(d, f2).variance_px2() - lens.psf(d, f1).variance_px2(), 0.25))
             for d in (near_m, far_m))
    return 2 * int(np.ceil(DEFAULT_HALF_WIDTH_S3 * s3)) + 1


def depth_grid(near_m: float, far_m: float, entries: int, spacing: str) -> np.ndarray:
    """Increasing depths: uniform in 1/D (default, blur is affine in 1/D_o) or in D."""
    if entries < 2:
        raise ValueError(f"a table needs at least 2 entries, got {entries}")
    if spacing == "inverse":
        return np.sort(inverse_spaced(near_m, far_m, entries))
    if spacing == "linear":
        return np.linspace(near_m, far_m, entries)
    raise ValueError(f"spacing must be 'inverse' or 'linear', got {spacing!r}")


@dataclass(frozen=True)
class AutoChoice:
    """What the automatic lambda choice picked, and why (printed by the CLI)."""

    lambda_smooth: float
    lambda_tail: float
    grid: np.ndarray
    residual: np.ndarray    # median 1-D residual per grid value
    roughness: np.ndarray   # median ||C h3y|| / ||h3y|| per grid value
    curvature: np.ndarray

    def explain(self) -> str:
        i = int(np.argmin(np.abs(self.grid - self.lambda_smooth)))
        return (f"auto-lambda (L-curve on the 1-D problem): scanned lambda_smooth over "
                f"{len(self.grid)} values {self.grid[0]:.0e}..{self.grid[-1]:.0e} with "
                f"lambda_tail={self.lambda_tail:g}; "
                f"the curve (log median residual, log median roughness) bends most at "
                f"lambda_smooth={self.lambda_smooth:.3g} (residual {self.residual[i]:.3f}, "
                f"roughness {self.roughness[i]:.3g}); smaller values roughen h3 with little "
                f"residual gain, larger ones raise the residual")


def choose_lambda_lcurve(lens, depths_m, k: int, lambda_tail: float = DEFAULT_LAMBDA_TAIL,
                         tail_power: float = DEFAULT_TAIL_POWER, grid=AUTO_LAMBDA_GRID,
                         n_probe: int = 5) -> AutoChoice:
    """L-curve choice of lambda_smooth for the 1-D problem of eq. (81), one value per table.

    For each lambda on ``grid`` the profiles of ``n_probe`` depths spread over the range are
    solved; the L-curve is (log median eq.-82 residual, log median relative roughness
    ||C h3y|| / ||h3y||), and the chosen lambda is the point of maximum curvature. One value
    for the whole table keeps neighbouring entries comparably regularized."""
    grid = np.asarray(grid, float)
    probe = np.asarray(depths_m)[np.linspace(0, len(depths_m) - 1, n_probe).round().astype(int)]
    f1, f2 = lens.camera.f_numbers
    m = psf_size(lens, probe)
    x = np.arange(m) - m // 2
    C = smoothness_operator(k)
    pairs = [(_lsf(lens.psf(d, f1), x), _lsf(lens.psf(d, f2), x)) for d in probe]
    res, rough = np.zeros(len(grid)), np.zeros(len(grid))
    for i, lam in enumerate(grid):
        reg = Regularization(lam, lambda_tail, tail_power, "lift")
        rs, gs = [], []
        for h1y, h2y in pairs:
            p = solve_profile(h1y, h2y, k, reg)
            rs.append(residual_1d(h1y, p, h2y))
            gs.append(np.linalg.norm(C @ p) / np.linalg.norm(p))
        res[i], rough[i] = np.median(rs), np.median(gs)
    curv = _curvature(np.log(res), np.log(rough), np.log(grid))
    best = int(np.argmax(curv[1:-1])) + 1
    return AutoChoice(float(grid[best]), float(lambda_tail), grid, res, rough, curv)


def _curvature(u, v, t) -> np.ndarray:
    """Signed curvature of the parametric curve (u(t), v(t)); positive for an L-corner."""
    du, dv = np.gradient(u, t), np.gradient(v, t)
    ddu, ddv = np.gradient(du, t), np.gradient(dv, t)
    return (du * ddv - dv * ddu) / np.maximum((du**2 + dv**2) ** 1.5, 1e-300)


def _lsf(psf, x) -> np.ndarray:
    """Pixel-integrated LSF sampled at integer pixel offsets, unit sum (eq. 75)."""
    y = psf.lsf(x)
    return y / y.sum()


def depth_sigma(lens, lens_samples, depths_m, profiles, m: int) -> np.ndarray:
    """Depth uncertainty per entry propagated from PSF posterior samples.

    For a lens and each entry depth D_e, the table is searched as the runtime would for a
    point scene: the entry minimizing the 1-D cost ||h1y (x) h3y_e' - h2y||^2 (eq. 72 for an
    impulse), refined by a parabola through the minimum and its neighbours and converted to
    depth by interpolation in 1/D. sigma_e is the rms over the posterior lenses of
    (D_j - D_MAP), D_MAP the depth the same search gives for the MAP ``lens`` (this removes
    the small bias of the parabola refinement, which is not posterior uncertainty). At the
    two end entries the search can extrapolate by at most one entry, so sigma is a lower
    bound there when the posterior is wider than that."""
    depths_m = np.asarray(depths_m, float)
    x = np.arange(m) - m // 2

    def found(ln):
        """Depth the table reports for a point at each entry depth, imaged by lens ``ln``
        (at its own f-numbers: posterior samples carry their own effective f-numbers)."""
        f1, f2 = ln.camera.f_numbers
        out = np.zeros(len(depths_m))
        for e, d in enumerate(depths_m):
            h1y, h2y = _lsf(ln.psf(d, f1), x), _lsf(ln.psf(d, f2), x)
            pred = convolution_matrix(h1y, profiles.shape[1]) @ profiles.T      # [m+k-1, K]
            cost = ((pred - np.pad(h2y, profiles.shape[1] // 2)[:, None]) ** 2).sum(axis=0)
            out[e] = _index_to_depth(_subentry(cost), depths_m)
        return out

    ref = found(lens)
    err = np.stack([found(ln) - ref for ln in lens_samples])
    return np.sqrt((err**2).mean(axis=0))


def _subentry(cost: np.ndarray) -> float:
    """Fractional index of the minimum of ``cost``: a parabola through the three nearest
    entries, allowed to extrapolate up to one entry beyond the ends of the table (so that
    a depth just outside the range is not clipped onto the last entry)."""
    i = int(np.clip(np.argmin(cost), 1, len(cost) - 2))
    a, b, c = cost[i - 1], cost[i], cost[i + 1]
    den = a - 2 * b + c
    t = i + (0.5 * (a - c) / den if den > 0 else 0.0)
    return float(np.clip(t, -1.0, len(cost)))


def _index_to_depth(t: float, depths_m: np.ndarray) -> float:
    """Depth at fractional index t, linear in 1/D (extrapolated beyond the ends)."""
    inv = 1.0 / depths_m
    i = int(np.clip(np.floor(t), 0, len(inv) - 2))
    return float(1.0 / (inv[i] + (t - i) * (inv[i + 1] - inv[i])))


def build_table(lens, near_m: float, far_m: float, entries: int = 64, spacing: str = "inverse",
                kernel_size: int | None = None, reg: Regularization = Regularization(),
                auto_lambda: bool = False, posterior_lenses=None, source_sha256: str | None = None,
                provenance: dict | None = None, progress: bool = False) -> Table:
    """The h3 table of section II-B-3 for ``lens`` over [near, far].

    Parameters
    ----------
    lens : dfdcal.optics.lens.Lens
        Anything with ``.camera`` and ``.psf(distance_m, f_number) -> RadialPSF``.
    near_m, far_m : float
        Range, entirely on one side of the focus distance (else OpticsError: ambiguous).
    entries, spacing : int, "inverse" | "linear"
        Number of depths and their spacing (uniform in 1/D by default).
    kernel_size : odd int or None
        k; None -> ``default_kernel_size``.
    reg : Regularization
        The explicit trade-offs of eq. (81) (defaults: docs/h3-regularization.md).
    auto_lambda : bool
        Replace ``reg.lambda_smooth`` by the L-curve choice (``choose_lambda_lcurve``, with
        ``reg``'s tail settings); its explanation is stored in /regularization ``auto``.
    posterior_lenses : sequence of Lens, optional
        PSF posterior samples; adds /depth_sigma_m (``depth_sigma``).
    source_sha256 : str, optional
        sha256 of the psf.h5 the lens came from; default: sha256 of the lens description.
    """
    lens.camera.range_side(near_m, far_m)   # OpticsError when the range straddles focus
    depths = depth_grid(near_m, far_m, entries, spacing)
    k = kernel_size if kernel_size is not None else default_kernel_size(lens, near_m, far_m)
    if k < 3 or k % 2 == 0:
        raise ValueError(f"kernel size must be odd and >= 3, got {k}")
    auto = choose_lambda_lcurve(lens, depths, k, reg.lambda_tail, reg.tail_power) if auto_lambda else None
    if auto:
        reg = dataclasses.replace(reg, lambda_smooth=auto.lambda_smooth)
    m = psf_size(lens, depths)
    it = depths
    if progress:
        from tqdm import tqdm
        it = tqdm(depths, desc="h3 entries", unit="entry", file=__import__("sys").stderr)
    ents = [ratio_entry(lens, d, k, reg, m) for d in it]
    sigma = None
    if posterior_lenses:
        sigma = depth_sigma(lens, list(posterior_lenses), depths,
                            np.stack([e.profile for e in ents]), m)
    reg_attrs = reg.attrs() | {"kernel_size": int(k),
                               "auto": auto.explain() if auto else "no (explicit lambdas)"}
    prov = {"family": str(getattr(lens, "family", type(lens).__name__)),
            "parameters": json.dumps({"near_m": near_m, "far_m": far_m, "entries": entries,
                                      "spacing": spacing, "psf_size": m,
                                      "posterior_samples": len(posterior_lenses or ())}),
            "command_line": ""} | (provenance or {})
    return Table(
        depth_m=depths, h3=np.stack([e.h3 for e in ents]).astype(np.float32),
        h3_profile=np.stack([e.profile for e in ents]).astype(np.float32),
        residual=np.array([e.residual for e in ents], np.float32),
        residual_profile=np.array([e.residual_profile for e in ents], np.float32),
        camera=lens.camera, regularization=reg_attrs, provenance=prov,
        source_sha256=source_sha256 or _describe_sha256(lens),
        h1=np.stack([e.h1 for e in ents]).astype(np.float32),
        h2=np.stack([e.h2 for e in ents]).astype(np.float32),
        depth_sigma_m=sigma)


def _describe_sha256(lens) -> str:
    """sha256 of a canonical JSON description of a built-in lens (no psf.h5 behind it)."""
    import hashlib
    desc = dataclasses.asdict(lens) if dataclasses.is_dataclass(lens) else {"repr": repr(lens)}
    blob = json.dumps({"type": type(lens).__name__, **desc}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()




# --- what the CLI needs: sources, summaries, plots -----------------------------------------

#: SOURCE value of `dfdcal build-table` for the built-in reference camera (no psf.h5).
REFERENCE_SOURCE = "reference"
#: The reference lens: thin-lens pillbox of the reference camera, Gaussian sigma 0.5 px.
REFERENCE_SIGMA_PX = 0.5


@dataclass(frozen=True)
class Source:
    """Where a table's PSFs come from: a lens, its identity and (optionally) its posterior."""

    lens: object
    family: str
    source_sha256: str
    posterior: object = None      # callable (m, seed) -> list of lenses, or None


def open_source(source: str) -> Source:
    """A psf.h5 written by `dfdcal fit` (dfdcal.io.psffile), or "reference" for the built-in
    reference camera with a thin-lens PSF (ThinLens, sigma 0.5 px)."""
    if source == REFERENCE_SOURCE:
        from dfdcal.optics.lens import ThinLens
        from dfdcal.optics.camera import REFERENCE_CAMERA
        lens = ThinLens(REFERENCE_CAMERA, REFERENCE_SIGMA_PX)
        return Source(lens, lens.family, _describe_sha256(lens))
    from dfdcal.io.psffile import read_psf_file
    p = read_psf_file(source)
    return Source(p.lens, p.family, p.source_sha256, p.posterior_lenses)


def summarize(table: Table) -> str:
    """Human summary for `dfdcal inspect`: camera, range, K, k, residual and kernel stats."""
    c, d, h = table.camera, table.depth_m, table.h3.astype(np.float64)
    neg = -np.where(h < 0, h, 0).reshape(len(h), -1).sum(axis=1)
    reg = table.regularization
    lines = [
        f"table_id {table.table_id}",
        f"format {table.format_version}, dfdcal {table.dfdcal_version}, created {table.created_utc}",
        f"source sha256 {table.source_sha256} ({table.provenance.get('family', '?')})",
        f"camera: F = {c.focal_length_m * 1e3:g} mm, focus {c.focus_distance_m:g} m, pixel "
        f"{c.pixel_pitch_m * 1e6:g} um, f/{c.f_numbers[0]:g} (image 1) and f/{c.f_numbers[1]:g} (image 2)",
        f"range: {d[0]:.4f}-{d[-1]:.4f} m, K = {len(d)} entries, h3 k = {table.kernel_size}, "
        f"h1/h2 m = {table.h1.shape[-1] if table.h1 is not None else '-'}",
        f"regularization: method {reg.get('method')}, lambda_smooth {reg.get('lambda_smooth')}, "
        f"lambda_tail {reg.get('lambda_tail')}, tail power {reg.get('tail_power')}",
        f"residual eq. (82), 2-D: median {np.median(table.residual):.3f}, max "
        f"{table.residual.max():.3f} (entry {int(table.residual.argmax())}); 1-D: median "
        f"{np.median(table.residual_profile):.3f}, max {table.residual_profile.max():.3f}",
        f"h3 negative mass: median {np.median(neg):.3f}, max {neg.max():.3f}; kernel sums "
        f"{h.sum(axis=(1, 2)).min():.6f}..{h.sum(axis=(1, 2)).max():.6f}",
    ]
    if table.depth_sigma_m is not None:
        s = table.depth_sigma_m
        lines.append(f"depth sigma (posterior): {s.min() * 1e3:.2f}-{s.max() * 1e3:.2f} mm")
    return "\n".join(lines)


def plot_montage(table: Table, png_path, n: int = 8) -> None:
    """PNG montage of ``n`` h3 kernels across the range, with their profiles below."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dfdcal.io.atomic import atomic_path

    idx = np.unique(np.linspace(0, len(table.depth_m) - 1, n).round().astype(int))
    fig, ax = plt.subplots(2, len(idx), figsize=(2.0 * len(idx), 4.2), squeeze=False)
    x = np.arange(table.kernel_size) - table.kernel_size // 2
    for j, i in enumerate(idx):
        h = table.h3[i]
        v = np.abs(h).max()
        ax[0, j].imshow(h, cmap="RdBu_r", vmin=-v, vmax=v)
        ax[0, j].set_title(f"{table.depth_m[i]:.4f} m\nres {table.residual[i]:.3f}", fontsize=8)
        ax[0, j].axis("off")
        ax[1, j].plot(x, table.h3_profile[i], lw=1)
        ax[1, j].axhline(0, color="k", lw=0.5)
        ax[1, j].tick_params(labelsize=6)
    fig.suptitle(f"h3 kernels (k = {table.kernel_size}) and 1-D profiles", fontsize=9)
    fig.tight_layout()
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
