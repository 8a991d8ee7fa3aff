"""The posterior of a family by emcee (Foreman-Mackey et al. 2013, affine-invariant ensemble).

Sampled in the identified coordinates of dfdcal.fit.identified plus ln s, with the per-edge
offsets integrated out (:meth:`dfdcal.fit.likelihood.Likelihood.marginalize_shifts`). Walkers
start from the Laplace approximation (:func:`dfdcal.fit.optimize.laplace_covariance`) at the
mode of the sampled density, found from the MAP (:func:`dfdcal.fit.optimize.local_mode`),
where it holds. Burn-in (the first fifth, at most WARMUP_STEPS after a Laplace start):
differential evolution (DEMove 0.8, ter Braak 2006) and its snooker update (DESnookerMove
0.2, ter Braak & Vrugt 2008). After it, most moves
are independence proposals from a Student t fitted to the burn-in's second half
(dfdcal.fit.moves.LaplaceMove, 0.8), the rest DEMove (0.2): a two-stage adaptive sampler whose
proposal is fixed once sampling starts, so the kept chain is a valid Markov chain. The sampler
is seeded (emcee's own RandomState). The chain counts as converged only if its kept part is at
least MIN_CHAIN_TAU integrated autocorrelation times long (Sokal 1997; the emcee
documentation recommends 50); the rule is checked every CHECK_EVERY steps and the chain stops
as soon as it holds (``n_steps`` is the most it runs).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import emcee
import numpy as np
from scipy.stats import chi2

from dfdcal.fit.identified import from_identified, identified_box, log_jacobian, to_identified
from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.moves import LaplaceMove
from dfdcal.fit.optimize import HESSIAN_STEP, MapResult, laplace_covariance, local_mode
from dfdcal.fit.prior import LOG_NOISE_BOUNDS
from dfdcal.progress import Progress, report

#: A chain shorter than this many autocorrelation times (after burn-in) is not converged.
MIN_CHAIN_TAU = 50
#: The first 1 / BURN_IN_DIVISOR of the chain is burn-in (its second half fits the
#: proposal); at most WARMUP_STEPS when the walkers start in the bulk (a Laplace start that
#: held: DE equilibrates within ~100 steps of it).
BURN_IN_DIVISOR = 5
WARMUP_STEPS = 200
#: Convergence is checked every CHECK_EVERY steps after burn-in (each check is one
#: autocorrelation estimate, cheap beside the steps).
CHECK_EVERY = 100
#: Kept samples per autocorrelation time (thinning by tau / 2: nearly independent draws).
SAMPLES_PER_TAU = 2
#: The advice for an unconverged chain asks for this much more than 50 tau (tau estimates
#: grow with the chain length), rounded up to STEPS_ROUNDING steps.
TAU_GROWTH_MARGIN = 1.1
STEPS_ROUNDING = 100.0
#: Walkers start from N(centre, START_COV_SCALE x the Laplace covariance): inside the bulk.
START_COV_SCALE = 0.25
#: The Laplace start is used only if its draws drop ln p by less than this many times what a
#: Gaussian would (mean START_COV_SCALE d / 2); within it the walkers are in the bulk.
START_MISMATCH = 10.0
#: Walkers start at the mode of the sampled density instead of the MAP only if the MAP lies
#: outside the mode's MODE_LEVEL region under a Gaussian (ln p lower by chi2_d(level) / 2):
#: within it the MAP is as good a start, and a polish along a flat, prior-bounded direction
#: would only push the start to a bound.
MODE_LEVEL = 0.95
#: A MAP on a bound (e.g. no residual blur, sigma0 = 0) starts this many Hessian steps inside.
START_INSIDE_STEPS = 3
#: emcee moves and their weights during burn-in: DE explores the correlated ridge, the
#: snooker update jumps along it; after burn-in: the independence proposal and DE (which
#: keeps the chain moving where the t proposal fits the posterior poorly).
MOVE_WEIGHTS = (("DEMove", 0.8), ("DESnookerMove", 0.2))
SAMPLE_MOVE_WEIGHTS = (("LaplaceMove", 0.8), ("DEMove", 0.2))
#: How the sampler is described in psf.h5.
SAMPLER = ("emcee " + " + ".join(f"{m} {w:g}" for m, w in MOVE_WEIGHTS) + " (burn-in), then "
           + " + ".join(f"{m} {w:g}" for m, w in SAMPLE_MOVE_WEIGHTS))


@dataclass
class Posterior:
    """Thinned emcee samples (physical parameters, ln s last) and their diagnostics."""

    samples: np.ndarray          # thinned, (n, d + 1), ln s last
    log_prob: np.ndarray
    acceptance_fraction: float
    tau: np.ndarray              # integrated autocorrelation time per parameter, in steps
    ess: np.ndarray
    n_walkers: int
    n_steps: int
    burn_in: int
    thin: int
    converged: bool
    message: str
    seconds: float


def _q_log_posterior(lik: Likelihood):
    """ln posterior density in the sampled coordinates (q of :func:`to_identified`, ln s):
    the theta-space posterior plus ln |d theta / d q|."""
    def target(fq):
        fq = np.atleast_2d(fq)
        theta = from_identified(fq[:, :-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            jac = log_jacobian(theta)
        out = lik.log_posterior(np.column_stack([np.nan_to_num(theta, nan=-1.0), fq[:, -1]]))
        return np.where(np.isfinite(jac), out + jac, -np.inf)
    return target


def _laplace_start(target, centre, step, lo, hi, n_walkers, rng):
    """Walkers from N(centre, START_COV_SCALE x the Laplace covariance of target), all with a
    finite target; a tight ball of Hessian steps instead where that approximation does not
    hold at the centre (the draws fall START_MISMATCH x further in ln p than a Gaussian's
    START_COV_SCALE d / 2: a misfit family whose offset-marginalized mode is far from the
    profiled MAP). The ensemble then expands during burn-in. Returns (walkers, whether the
    Laplace start held)."""
    try:
        cov = laplace_covariance(lambda x: -target(x), centre, step, lo, hi)
    except np.linalg.LinAlgError:
        cov = None
    if cov is not None:
        x = rng.multivariate_normal(centre, START_COV_SCALE * cov, size=n_walkers)
        drop = target(centre[None])[0] - target(x)
        if not np.mean(drop[np.isfinite(drop)]) < START_MISMATCH * START_COV_SCALE * len(centre) / 2:
            cov = None
    held = cov is not None
    cov = cov if held else np.diag(step**2)
    start = np.empty((0, len(centre)))
    while len(start) < n_walkers:
        x = rng.multivariate_normal(centre, START_COV_SCALE * cov, size=n_walkers)
        start = np.vstack([start, x[np.isfinite(target(x))]])
    return start[:n_walkers], held


def sampling_centre(lik: Likelihood, mp: MapResult):
    """(centre, Hessian step, lo, hi) of the sampled coordinates (identified q, ln s): the MAP,
    moved START_INSIDE_STEPS Hessian steps inside the box (lo, hi) when it lies on a bound
    (e.g. no residual blur, sigma0 = 0)."""
    q_lo, q_hi = identified_box(lik.prior)
    lo, hi = np.append(q_lo, LOG_NOISE_BOUNDS[0]), np.append(q_hi, LOG_NOISE_BOUNDS[1])
    step = HESSIAN_STEP * (hi - lo)
    inside = START_INSIDE_STEPS * step
    centre = np.clip(np.append(to_identified(mp.theta), mp.log_s), lo + inside, hi - inside)
    return centre, step, lo, hi


def laplace_draws(lik: Likelihood, mp: MapResult, n: int, seed: int = 0):
    """``n`` draws from the Laplace approximation of the posterior at the MAP, in the sampled
    coordinates (identified q, ln s) where it is close to Gaussian (Tierney & Kadane 1986),
    returned as physical (theta, ln s) rows with ln q(theta, ln s), the proposal's density in
    the physical coordinates (ln N(q) - ln |d theta / d q|): the importance weight of a draw
    is posterior / proposal (for PSIS, dfdcal.fit.compare). Where the Laplace covariance does
    not exist, a tight diagonal ball of Hessian steps (PSIS's Pareto k then flags the
    groups it cannot weight, and they are refitted)."""
    target = _q_log_posterior(lik)
    centre, step, lo, hi = sampling_centre(lik, mp)
    try:
        cov = laplace_covariance(lambda x: -target(x), centre, step, lo, hi)
    except np.linalg.LinAlgError:
        cov = np.diag(step**2)
    rng = np.random.default_rng(seed)
    q = rng.multivariate_normal(centre, cov, size=int(n))
    diff = np.linalg.solve(np.linalg.cholesky(cov), (q - centre).T)
    log_n = (-0.5 * np.sum(diff * diff, axis=0) - 0.5 * np.linalg.slogdet(2 * np.pi * cov)[1])
    theta = from_identified(q[:, :-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        log_q = log_n - log_jacobian(theta)
    return np.column_stack([theta, q[:, -1]]), log_q


def _autocorr_time(chain):
    """Integrated autocorrelation time per parameter, quietly: emcee would log its own
    "chain too short" warning; :func:`_convergence` says what to do instead."""
    log = logging.getLogger("emcee.autocorr")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with np.errstate(invalid="ignore", divide="ignore"):
            tau = np.asarray(emcee.autocorr.integrated_time(chain, quiet=True), float)
    finally:
        log.setLevel(level)
    # a walker that never moved has no autocorrelation (0 / 0): no independent draw at all
    return np.where(np.isfinite(tau), tau, float(len(chain)))


def _convergence(kept: int, tau_max: float) -> tuple[bool, str]:
    """The MIN_CHAIN_TAU rule, and a message that says how many steps would pass it."""
    if kept >= MIN_CHAIN_TAU * tau_max:
        return True, (f"converged: {kept} steps after burn-in = {kept / tau_max:.0f} x the largest "
                      f"autocorrelation time ({tau_max:.1f} steps)")
    kept_fraction = 1 - 1 / BURN_IN_DIVISOR
    need = int(math.ceil(MIN_CHAIN_TAU * tau_max * TAU_GROWTH_MARGIN / kept_fraction
                         / STEPS_ROUNDING) * STEPS_ROUNDING)
    return False, (f"NOT converged: {kept} steps after burn-in is only {kept / tau_max:.1f} "
                   f"autocorrelation times (tau = {tau_max:.1f} steps, need {MIN_CHAIN_TAU}); "
                   f"re-run with --steps {need} or more")


def sample_posterior(lik: Likelihood, mp: MapResult, n_walkers=16, n_steps=2500, seed=0,
                     progress: Progress | None = None) -> Posterior:
    """emcee ensemble from around the MAP; diagnostics and the MIN_CHAIN_TAU convergence rule.

    Samples (ln F, D_focus, ln A_1, ln A_2, shape, ln s) (:func:`to_identified`): the posterior
    is close to Gaussian there, which shortens the autocorrelation time of the F / f ridge.
    ``progress(step, n_steps, "emcee <family>")`` is called after every step.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    target = _q_log_posterior(lik)
    centre, step, lo, hi = sampling_centre(lik, mp)
    inside = START_INSIDE_STEPS * step
    # the mode of the sampled (offset-marginalized) density: next to the profiled MAP when the
    # family fits, far from it when it does not (the offsets then absorb part of the misfit)
    mode = np.clip(local_mode(lambda x: -target(x), centre, lo, hi, seed), lo + inside,
                   hi - inside)
    gain = np.diff(target(np.array([centre, mode])))[0]
    d = len(centre)
    if gain > 0.5 * chi2.ppf(MODE_LEVEL, d):     # the MAP lies outside the mode's bulk
        centre = mode
    n_walkers = max(int(n_walkers), 2 * d + 2)      # emcee's ensemble moves want > 2 d walkers
    p0, held = _laplace_start(target, centre, step, lo, hi, n_walkers, rng)
    burn = max(1, n_steps // BURN_IN_DIVISOR)
    burn = min(burn, WARMUP_STEPS) if held else burn
    warm = _sampler(n_walkers, d, target, MOVE_WEIGHTS, None, seed)
    what = f"emcee {lik.family.name}"
    for k, _ in enumerate(warm.sample(p0, iterations=burn), 1):
        report(progress, k, n_steps, what)
    second_half = warm.get_chain(discard=burn // 2, flat=True)
    sampler = _sampler(n_walkers, d, target, SAMPLE_MOVE_WEIGHTS,
                       (np.mean(second_half, axis=0), np.cov(second_half.T)), seed + 1)
    kept = 0
    for kept, _ in enumerate(sampler.sample(warm.get_last_sample(), iterations=n_steps - burn), 1):
        report(progress, burn + kept, n_steps, what)
        if kept % CHECK_EVERY == 0 or kept == n_steps - burn:
            tau = _autocorr_time(sampler.get_chain())
            converged, message = _convergence(kept, float(np.max(tau)))
            if converged:
                break
    tau_max = float(np.max(tau))
    ess = n_walkers * kept / tau
    thin = max(1, int(tau_max / SAMPLES_PER_TAU))
    flat = sampler.get_chain(thin=thin, flat=True)
    flat[:, :-1] = from_identified(flat[:, :-1])
    lp = sampler.get_log_prob(thin=thin, flat=True) - log_jacobian(flat[:, :-1])
    return Posterior(flat, lp, float(np.mean(sampler.acceptance_fraction)), tau, ess, n_walkers,
                     burn + kept, burn, thin, converged, message, time.perf_counter() - t0)


def _sampler(n_walkers, d, target, weights, proposal, seed):
    """A seeded emcee ensemble with the named moves; ``proposal`` = (mean, cov) of LaplaceMove
    (the burn-in moves instead if that covariance is singular: walkers that never moved)."""
    try:
        moves = [(LaplaceMove(*proposal) if m == "LaplaceMove" else getattr(emcee.moves, m)(), w)
                 for m, w in weights]
    except np.linalg.LinAlgError:
        moves = [(getattr(emcee.moves, m)(), w) for m, w in MOVE_WEIGHTS]
    sampler = emcee.EnsembleSampler(n_walkers, d, target, vectorize=True, moves=moves)
    sampler.random_state = np.random.RandomState(seed).get_state()
    return sampler
