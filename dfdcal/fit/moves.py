"""An independence Metropolis-Hastings move for emcee from the Laplace approximation.

The posterior of a fit is close to Gaussian in the identified coordinates
(dfdcal.fit.identified), so a proposal drawn independently of the current walker from a
multivariate Student t about the MAP with the Laplace covariance (the inverse Hessian of
-ln p there) is accepted most of the time and decorrelates a walker in a few steps
(Tierney 1994, "Markov chains for exploring posterior distributions", Ann. Stat. 22, 1701,
sec. 2.3.3; Robert & Casella, Monte Carlo Statistical Methods, sec. 7.4). The t tails
(heavier than the target's) keep the importance ratio p / q bounded in the tails, the
condition for a uniformly ergodic independence sampler (Mengersen & Tweedie 1996).
"""

from __future__ import annotations

import numpy as np
from emcee.moves import MHMove

#: Degrees of freedom of the Student-t proposal: heavy enough tails to cover a posterior a
#: little wider or more skewed than its Laplace approximation, yet most draws in the bulk.
PROPOSAL_DF = 5.0
#: The proposal's scale over the Laplace covariance's (in sd): a slightly wider proposal
#: than the target keeps p / q bounded where the Laplace approximation is too narrow.
PROPOSAL_SCALE = 1.2


class LaplaceMove(MHMove):
    """Independence proposals x' ~ t_df(centre, scale^2 cov), with the Hastings factor
    ln q(x) - ln q(x') (the proposal does not depend on the current state)."""

    def __init__(self, centre, cov, df=PROPOSAL_DF, scale=PROPOSAL_SCALE):
        self.centre = np.asarray(centre, float)
        self.chol = np.linalg.cholesky(np.asarray(cov, float)) * scale
        self.df = float(df)
        super().__init__(self._propose, ndim=len(self.centre))

    def log_q(self, x):
        """ln of the proposal density up to a constant: -(df + d)/2 ln(1 + m^2 / df)."""
        z = np.linalg.solve(self.chol, (np.atleast_2d(x) - self.centre).T)
        return -0.5 * (self.df + len(self.centre)) * np.log1p(np.sum(z * z, axis=0) / self.df)

    def _propose(self, x0, random):
        n, d = np.shape(x0)
        z = random.standard_normal((n, d)) * np.sqrt(self.df / random.chisquare(self.df, n))[:, None]
        x = self.centre + z @ self.chol.T
        return x, self.log_q(x0) - self.log_q(x)
