"""The likelihood (dfdcal.fit.likelihood): the offset-marginalized ln L stays proper."""

import numpy as np
from _fit_sets import NOMINAL, TRUE_CAM

from dfdcal.fit.edges import collect_edges
from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.optimize import refine_shifts
from dfdcal.fit.prior import Prior
from dfdcal.fit.run import fit_measurements
from dfdcal.optics.camera import inverse_spaced
from dfdcal.optics.families import get_family
from dfdcal.optics.lens import AberratedLens
from dfdcal.simulate.measurements import simulate_measurements


def test_offset_marginalization_keeps_the_posterior_proper():
    """The marginal ln L with the edge offsets integrated out must fall, like the profile
    ln L, far from the data's optimum: by Cauchy-Schwarz each edge's correction is at most
    its own misfit. (A correction linearized at the MAP grew quadratically instead, and on a
    lens outside the family the walkers ran to the prior corners.)"""
    cal = inverse_spaced(0.79, 0.96, 7)
    ms = simulate_measurements(AberratedLens(TRUE_CAM), cal, nominal=NOMINAL, edges_per_capture=4,
                               seed=2)
    theta = np.asarray(fit_measurements(ms, model="pillbox-gauss", n_steps=0).record.map_theta)
    fam = get_family("pillbox-gauss")
    lik = Likelihood(collect_edges(ms), fam, Prior.for_family(fam, NOMINAL), near_theta=theta)
    refine_shifts(lik, theta)
    corner = np.array([0.046, 0.75, 2.38, 1.556, 0.05, 0.24])   # where the walkers went
    path = theta + np.linspace(0, 1, 6)[:, None] * (corner - theta)
    profile = lik.log_like(path, np.zeros(6))
    lik.marginalize_shifts()
    marginal = lik.log_like(path, np.zeros(6))
    assert np.all(profile[1:] < profile[0] - 1e3)
    assert np.all(marginal[1:] < marginal[0] - 1e3)
