"""The sampler's pieces that need no fit: the independence move (dfdcal.fit.moves) keeps a
known Gaussian invariant although its proposal is off-centre and too narrow, and the Laplace
covariance (dfdcal.fit.optimize.laplace_covariance) is the inverse Hessian of a quadratic,
also with a coordinate pinned at a bound."""

import emcee
import numpy as np

from dfdcal.fit.moves import LaplaceMove
from dfdcal.fit.optimize import laplace_covariance

D, WALKERS, STEPS = 4, 16, 1500


def _gaussian(seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(D, D))
    cov = A @ A.T + 0.5 * np.eye(D)
    return rng.normal(size=D), cov


def test_independence_move_samples_the_target_not_the_proposal():
    mean, cov = _gaussian()
    prec = np.linalg.inv(cov)

    def log_p(x):
        z = np.atleast_2d(x) - mean
        return -0.5 * np.einsum("ij,jk,ik->i", z, prec, z)

    sd = np.sqrt(np.diag(cov))
    # proposal 0.5 sd off and 0.7 x too narrow: its draws alone would be biased by both
    move = LaplaceMove(mean + 0.5 * sd, 0.49 * cov)
    sampler = emcee.EnsembleSampler(WALKERS, D, log_p, vectorize=True, moves=[(move, 1.0)])
    sampler.random_state = np.random.RandomState(1).get_state()
    rng = np.random.default_rng(2)
    sampler.run_mcmc(rng.multivariate_normal(mean, cov, WALKERS), STEPS)
    chain = sampler.get_chain()
    tau = np.max(emcee.autocorr.integrated_time(chain, quiet=True))
    flat = chain.reshape(-1, D)
    ess = WALKERS * STEPS / tau
    # 5 Monte Carlo standard errors: sd / sqrt(ESS) for the mean, sd / sqrt(2 ESS) for the sd
    np.testing.assert_array_less(np.abs(flat.mean(0) - mean), 5 * sd / np.sqrt(ess))
    np.testing.assert_array_less(np.abs(flat.std(0) / sd - 1), 5 / np.sqrt(2 * ess))


def test_laplace_covariance_of_a_quadratic_and_at_a_bound():
    mean, cov = _gaussian(3)
    prec = np.linalg.inv(cov)

    def fun(x):                                   # -ln p, exactly quadratic
        z = np.atleast_2d(x) - mean
        return 0.5 * np.einsum("ij,jk,ik->i", z, prec, z)

    lo, hi = mean - 100.0, mean + 100.0
    step = np.full(D, 1e-5)
    # central differences of a quadratic are exact up to rounding
    np.testing.assert_allclose(laplace_covariance(fun, mean, step, lo, hi), cov, rtol=1e-6)

    # a width-like coordinate at its bound 0, entering only as its square with no curvature
    # there: decoupled, with the sd where -ln p has risen by 1/2 (found within a factor 4)
    sd = np.sqrt(np.diag(cov))

    def pinned(x):
        x = np.atleast_2d(x)
        return 0.5 * np.sum(((x[:, :-1] - mean[:-1]) / sd[:-1]) ** 2, axis=1) + x[:, -1] ** 4

    centre = np.append(mean[:-1], 0.0)
    lo2, hi2 = np.append(lo[:-1], 0.0), np.append(hi[:-1], 10.0)
    out = laplace_covariance(pinned, centre, step, lo2, hi2)
    half = 0.5 ** 0.25                            # x^4 = 1/2
    assert half / 4 <= np.sqrt(out[-1, -1]) <= 4 * half
    np.testing.assert_allclose(out[-1, :-1], 0.0)
    np.testing.assert_allclose(np.sqrt(np.diag(out)[:-1]), sd[:-1], rtol=1e-6)
