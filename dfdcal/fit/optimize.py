"""The MAP of a family by nlopt (Johnson, The NLopt nonlinear-optimization package).

The search runs in box-normalized identified coordinates (dfdcal.fit.identified:
ln F, D_f, ln A_1, ln A_2, shape), with the noise scale profiled (s^2 = chi2 / N):

1. a global search (default GN_CRS2_LM, controlled random search with local mutation,
   Kaelo & Ali 2006: robust on a smooth, bounded, low-dimensional problem within ~1000
   evaluations, and seedable);
2. a local polish (default LN_BOBYQA, Powell 2009: derivative-free quadratic trust region
   with bounds, fast on smooth objectives) and an exact line search along the prior-only
   ln F ridge, repeated after refining the per-edge offsets by Gauss-Newton;
3. a last local run in coordinates whitened by the Hessian.
"""

from __future__ import annotations

from dataclasses import dataclass

import nlopt
import numpy as np
from scipy.optimize import minimize_scalar

from dfdcal.fit.identified import from_identified, identified_box, to_identified
from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.prior import LOG_NOISE_BOUNDS

GLOBAL_ALGORITHMS = ("GN_CRS2_LM", "GN_DIRECT_L", "GN_ISRES", "GN_ESCH", "none")
LOCAL_ALGORITHMS = ("LN_BOBYQA", "LN_SBPLX", "LN_NELDERMEAD", "LN_COBYLA")

#: Evaluation budgets per dimension + 1: the global search needs ~1000 on the 5-7
#: parameters of a family; a local polish converges well within its budget.
GLOBAL_EVALS_PER_DIM = 150
LOCAL_EVALS_PER_DIM = 200
#: Relative x tolerance (box units) of the global search: it only has to find the basin.
GLOBAL_XTOL_REL = 1e-4
#: Relative x tolerance of the local polish.
LOCAL_XTOL_REL = 1e-7
#: Absolute tolerance in ln posterior: far below anything the data resolve.
FTOL_ABS = 1e-4
#: First step of a local method, in box units (2 % of each prior range).
LOCAL_INITIAL_STEP = 0.02
#: The whitened polish searches z in [-50, 50]^d (Hessian sd units), first step one sd.
WHITENED_BOUND = 50.0
WHITENED_INITIAL_STEP = 1.0
#: Whitened polishes of :func:`local_mode`: the second starts near the minimum.
MODE_ROUNDS = 2
#: Objective outside the prior box: a large finite value keeps the bounded local methods stable.
OUTSIDE_BOX = 1e30
#: Rounds of (local polish, offset refinement) after the first.
SHIFT_ROUNDS = 2
#: The rounds stop once no edge offset moves by more than this (px).
SHIFT_CONVERGED_PX = 1e-3
#: Gauss-Newton iterations of the edge offsets per round, the largest step per iteration
#: and the largest offset (px): the measured edge position is good to a small fraction of a pixel.
SHIFT_ITERATIONS = 3
SHIFT_STEP_MAX_PX = 0.25
SHIFT_MAX_PX = 1.0
#: x tolerance (box units) of the line search along the ln F ridge.
RIDGE_XATOL = 1e-7
#: Central-difference step of the Hessian, in box units.
HESSIAN_STEP = 1e-5
#: The Laplace covariance (:func:`laplace_covariance`) differentiates first with steps this
#: many times HESSIAN_STEP, then with LAPLACE_STEP_SD posterior sd per direction: the model
#: is interpolated linearly in its tables, so over steps much smaller than the posterior
#: width the curvature is that of the interpolation's kinks, not of the posterior.
LAPLACE_COARSE_STEPS = 100
LAPLACE_STEP_SD = 0.5
#: Eigenvalues of the Laplace covariance are floored at this fraction of the largest before
#: whitening.
EIGEN_FLOOR_REL = 1e-9
#: A MAP within this fraction of its prior range from a bound is reported at the bound.
AT_BOUND_REL = 1e-3
#: The same for the (profiled) ln noise scale, absolute.
AT_NOISE_BOUND = 1e-6


@dataclass
class MapResult:
    """The MAP of one family: physical parameters, profiled ln s, ln L and ln posterior there."""

    theta: np.ndarray
    log_s: float
    log_like: float
    log_post: float
    evaluations: int
    at_bound: list[str]


def _nlopt_run(algorithm: str, fun, x0, dim, max_eval, seed, tol=LOCAL_XTOL_REL, bounds=(0.0, 1.0),
               initial_step=LOCAL_INITIAL_STEP):
    """Minimize ``fun`` over the box ``bounds``^dim from ``x0``; (minimizer, evaluations)."""
    opt = nlopt.opt(getattr(nlopt, algorithm), dim)
    opt.set_lower_bounds(np.full(dim, bounds[0]))
    opt.set_upper_bounds(np.full(dim, bounds[1]))
    opt.set_min_objective(lambda u, grad: float(fun(u)))
    opt.set_maxeval(int(max_eval))
    opt.set_xtol_rel(tol)
    opt.set_ftol_abs(FTOL_ABS)
    if algorithm.startswith("LN_"):
        opt.set_initial_step(initial_step)
    nlopt.srand(int(seed))
    x0 = np.clip(x0, *bounds)
    try:
        u = opt.optimize(x0)
    except nlopt.RoundoffLimited:
        u = x0
    return np.asarray(u), opt.get_numevals()


def hessian(fun, centre, step):
    """Central-difference Hessian of a vectorized ``fun`` (rows -> values) in one call."""
    d = len(centre)
    E = np.eye(d) * step
    pts = [centre + si * E[i] + sj * E[j] for i in range(d) for j in range(d)
           for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    v = fun(np.array(pts)).reshape(d, d, 4)
    with np.errstate(invalid="ignore"):          # inf - inf next to a prior bound -> nan
        H = (v[..., 0] - v[..., 1] - v[..., 2] + v[..., 3]) / (4 * np.outer(step, step))
    return 0.5 * (H + H.T)


def laplace_covariance(fun, centre, step, lo, hi):
    """Covariance of the Laplace approximation of p = exp(-fun) at ``centre`` (``fun``
    vectorized over rows): the inverse Hessian, differentiated over about half a posterior sd
    per direction (a first pass at LAPLACE_COARSE_STEPS x ``step`` estimates the sd), never
    past the box (lo, hi). A direction without positive curvature, or too close to a bound
    for half an sd (a width parameter at its bound 0, where p depends on it only through its
    square: not Gaussian there), is decoupled, with the sd at which
    ``fun`` has risen by 1/2 towards the roomier side (:func:`_half_unit_scale`). Raises
    numpy.linalg.LinAlgError if the result is not positive definite."""
    centre = np.asarray(centre, float)
    lo, hi = np.broadcast_to(lo, centre.shape), np.broadcast_to(hi, centre.shape)
    room = np.maximum(np.minimum(centre - lo, hi - centre) / 2.0, step)
    coarse = np.clip(LAPLACE_COARSE_STEPS * step, step, room)
    d = np.diag(hessian(fun, centre, coarse))
    curved = np.isfinite(d) & (d > 0)
    h = LAPLACE_STEP_SD / np.sqrt(np.where(curved, d, 1.0))
    curved &= h <= room                      # half an sd must fit inside the box
    H = hessian(fun, centre, np.where(curved, np.maximum(h, step), coarse))
    curved &= np.diag(H) > 0
    H[~curved, :] = 0.0
    H[:, ~curved] = 0.0
    for i in np.flatnonzero(~curved):
        H[i, i] = 1.0 / _half_unit_scale(fun, centre, i, coarse[i], lo, hi) ** 2
    cov = np.linalg.inv(H)
    if not np.all(np.isfinite(cov)):
        raise np.linalg.LinAlgError("non-finite Hessian")
    np.linalg.cholesky(cov)
    return cov


def _half_unit_scale(fun, centre, i, start, lo, hi):
    """Distance along coordinate i (towards the farther bound) at which ``fun`` has risen by
    1/2 (one sd of a Gaussian), by growing ``start`` fourfold (at most to that bound)."""
    sign = 1.0 if hi[i] - centre[i] >= centre[i] - lo[i] else -1.0
    limit = max(hi[i] - centre[i], centre[i] - lo[i])
    f0, t = float(fun(centre[None])[0]), float(start)
    while t < limit:
        x = centre.copy()
        x[i] += sign * t
        if not float(fun(x[None])[0]) - f0 < 0.5:
            break
        t *= 4.0
    return min(t, limit)


def _along_ridge(single, u):
    """Exact 1-D minimization over ln F at fixed identified q: the blur radii do not move,
    only the prior does, a direction too flat for the local methods to follow."""
    def f(t):
        v = u.copy()
        v[0] = t
        return single(v)
    r = minimize_scalar(f, bounds=(0.0, 1.0), method="bounded", options={"xatol": RIDGE_XATOL})
    v = u.copy()
    v[0] = r.x
    return (v if r.fun < single(u) else u), r.nfev


def _whitened_polish(objective, single, u, local_algorithm, seed, indefinite=False):
    """Local run in z with u = u0 + W z, W W^T = H^-1 (the Laplace covariance,
    :func:`laplace_covariance`): the identified combinations are ~1e4 times sharper than
    the prior-only ln F direction, a conditioning on which derivative-free local methods
    otherwise stop early. Where H is not positive definite (on a prior bound, or far from
    the minimum) u is returned unchanged, or with ``indefinite`` whitened by the diagonal
    |H_ii| alone. Returns (u, evaluations)."""
    dim = len(u)
    evals = 8 * dim * dim                        # two Hessians
    step = np.full(dim, HESSIAN_STEP)
    try:
        cov = laplace_covariance(objective, u, step, 0.0, 1.0)
    except np.linalg.LinAlgError:
        if not indefinite:
            return u, evals
        d = np.abs(np.diag(hessian(objective, u, LAPLACE_COARSE_STEPS * step)))
        cov = np.diag(1.0 / np.clip(d, 1e-300, None))
    lam, V = np.linalg.eigh(cov)
    W = V * np.sqrt(np.clip(lam, EIGEN_FLOOR_REL * max(lam.max(), 1e-300), None))
    z, n = _nlopt_run(local_algorithm, lambda z: single(u + W @ z), np.zeros(dim), dim,
                      LOCAL_EVALS_PER_DIM * (dim + 1), seed,
                      bounds=(-WHITENED_BOUND, WHITENED_BOUND), initial_step=WHITENED_INITIAL_STEP)
    if single(u + W @ z) < single(u):
        return u + W @ z, evals + n
    return u, evals + n


def local_mode(fun, x0, lo, hi, seed=0, local_algorithm="LN_BOBYQA", rounds=MODE_ROUNDS):
    """A local minimum of ``fun`` (vectorized over rows, may be inf outside the box) near x0
    inside the box (lo, hi): ``rounds`` whitened polishes in box units (each whitened by the
    Laplace covariance at its start, the first being far from the minimum)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    span = hi - lo

    def objective(U):
        return np.minimum(fun(lo + np.atleast_2d(U) * span), OUTSIDE_BOX)

    single = lambda u: objective(u[None])[0]                               # noqa: E731
    u = (np.asarray(x0, float) - lo) / span
    for _ in range(rounds):
        u = _whitened_polish(objective, single, u, local_algorithm, seed, indefinite=True)[0]
    return lo + u * span


def _sign_starts(single, u, prior, local_algorithm, seed):
    """Polish the global optimum and its mirror images in the shape parameters whose prior
    box is symmetric about 0 (the wavefront family's W040 and colour): a polychromatic
    through-focus series is nearly unchanged when a signed aberration flips, and a global
    search that found one basin rarely visits the mirrored one. Returns (best u, evaluations)."""
    signed = [4 + i for i in range(len(prior.lo) - 4) if prior.lo[4 + i] == -prior.hi[4 + i] != 0]
    if not signed:
        return u, 0
    best, evals = u, 0
    for flips in range(1, 2 ** len(signed)):
        v = u.copy()
        for b, i in enumerate(signed):
            if flips >> b & 1:
                v[i] = 1.0 - v[i]
        v, n = _nlopt_run(local_algorithm, single, v, len(u), LOCAL_EVALS_PER_DIM * (len(u) + 1), seed)
        evals += n
        if single(v) < single(best):
            best = v
    return best, evals


def find_map(lik: Likelihood, global_algorithm="GN_CRS2_LM", local_algorithm="LN_BOBYQA",
             seed=0, global_evals=None, shift_rounds=SHIFT_ROUNDS, start=None) -> MapResult:
    """MAP of the physical parameters (noise scale profiled), then per-edge shifts, repeated.

    The optimizers work in box-normalized identified coordinates (:func:`to_identified`), and
    the final polish in coordinates whitened by the Hessian (see the module docstring).
    ``start`` (physical parameters, e.g. the MAP of a larger data set) replaces the global
    search and its mirrored starts by local runs from that point.
    """
    p = lik.prior
    dim = len(p.center)
    q_lo, q_hi = identified_box(p)
    span = q_hi - q_lo
    to_theta = lambda u: from_identified(q_lo + np.asarray(u) * span)      # noqa: E731

    def objective(U):
        """-ln posterior (noise profiled) for rows of U; OUTSIDE_BOX outside the prior box."""
        th = to_theta(np.atleast_2d(U))
        lp = p.log_prob(th)
        out = np.full(len(th), OUTSIDE_BOX)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = -(lp[ok] + lik.profiled(th[ok])[0])
        return out

    single = lambda u: objective(u[None])[0]                               # noqa: E731
    u = (to_identified(p.center if start is None else start) - q_lo) / span
    evals = 0
    if start is None:
        if global_algorithm != "none":
            u, n = _nlopt_run(global_algorithm, single, u, dim,
                              global_evals or GLOBAL_EVALS_PER_DIM * (dim + 1), seed,
                              GLOBAL_XTOL_REL)
            evals += n
        u, n = _sign_starts(single, u, p, local_algorithm, seed)
        evals += n
    for _ in range(shift_rounds + 1):
        u, n = _nlopt_run(local_algorithm, single, u, dim, LOCAL_EVALS_PER_DIM * (dim + 1), seed)
        u, m = _along_ridge(single, u)
        evals += n + m
        if refine_shifts(lik, to_theta(u)) < SHIFT_CONVERGED_PX:
            break
    u, n = _whitened_polish(objective, single, u, local_algorithm, seed)
    evals += n
    theta = to_theta(u)
    ll, log_s = lik.profiled(theta[None])
    rel = (theta - p.lo) / (p.hi - p.lo)
    at_bound = [name for name, r in zip(p.names, rel) if r < AT_BOUND_REL or r > 1 - AT_BOUND_REL]
    if not LOG_NOISE_BOUNDS[0] + AT_NOISE_BOUND < log_s[0] < LOG_NOISE_BOUNDS[1] - AT_NOISE_BOUND:
        at_bound.append("noise_scale")
    return MapResult(theta, float(log_s[0]), float(ll[0]), float(ll[0] + p.log_prob(theta[None])[0]),
                     evals, at_bound)


def refine_shifts(lik: Likelihood, theta, iterations=SHIFT_ITERATIONS) -> float:
    """Gauss-Newton for the per-edge centre offsets at fixed theta; returns the largest step.

    model(x - delta - d) ~ m - d m', so each edge's step is the weighted least-squares
    d = sum w (y - m) (-m') / sum w m'^2, clipped to SHIFT_STEP_MAX_PX.
    """
    shifts = lik.shifts.copy()
    step = 0.0
    for _ in range(iterations):
        lik.set_shifts(shifts)
        for e, (m, dm) in enumerate(lik.per_edge(theta)):
            w = 1.0 / lik.edges.sigma[e] ** 2
            num, den = np.sum(w * (lik.edges.y[e] - m) * -dm), np.sum(w * dm * dm)
            d = float(np.clip(num / den, -SHIFT_STEP_MAX_PX, SHIFT_STEP_MAX_PX)) if den > 0 else 0.0
            shifts[e] = float(np.clip(shifts[e] + d, -SHIFT_MAX_PX, SHIFT_MAX_PX))
            step = max(step, abs(d))
    lik.set_shifts(shifts)
    return step
