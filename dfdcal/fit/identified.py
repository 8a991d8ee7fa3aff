"""The identified parametrization in which the MAP search and the sampler work.

Blur against distance, eq. (7) with eq. (6) and (15),

    R_p(D_o, f_i) = P F^2 / (2 f_i (D_f - F)) * (1/D_o - 1/D_f),

identifies only the focus distance D_f and the two slopes A_i = F^2 / (f_i (D_f - F)); F and
the f-numbers are degenerate along F^2 / f_i = const (dfdcal.optics.families). In
q = (ln F, D_f, ln A_1, ln A_2, shape...) that ridge is the ln F axis, which only the prior
constrains, and the posterior is close to Gaussian.
"""

from __future__ import annotations

import numpy as np

from dfdcal.fit.prior import Prior


def to_identified(theta):
    """theta (..., d) -> q = (ln F, D_focus, ln A_1, ln A_2, shape...), A_i = F^2 / (f_i (D_f - F))
    the two slopes of blur vs 1/D_o (eq. 7) that the data identify; the ridge F^2 / f_i = const
    becomes the ln F axis, which only the prior constrains."""
    theta = np.asarray(theta, float)
    F, Df = theta[..., 0], theta[..., 1]
    q = theta.copy()
    q[..., 0] = np.log(F)
    q[..., 2] = np.log(F * F / (theta[..., 2] * (Df - F)))
    q[..., 3] = np.log(F * F / (theta[..., 3] * (Df - F)))
    return q


def from_identified(q):
    """Inverse of :func:`to_identified`."""
    q = np.asarray(q, float)
    theta = q.copy()
    F, Df = np.exp(q[..., 0]), q[..., 1]
    theta[..., 0] = F
    theta[..., 2] = F * F / (np.exp(q[..., 2]) * (Df - F))
    theta[..., 3] = F * F / (np.exp(q[..., 3]) * (Df - F))
    return theta


def log_jacobian(theta):
    """ln |d theta / d q| = ln (F f_1 f_2) (triangular Jacobian of :func:`from_identified`)."""
    theta = np.asarray(theta, float)
    return np.log(theta[..., 0] * theta[..., 2] * theta[..., 3])


def identified_box(prior: Prior):
    """(lo, hi) of q over the prior box: the image of its camera corners (and of lo, hi)."""
    corners = np.array(np.meshgrid(*[(prior.lo[i], prior.hi[i]) for i in range(4)])).reshape(4, -1).T
    full = np.tile(prior.center, (len(corners), 1))
    full[:, :4] = corners
    q = to_identified(full)
    return (np.minimum(q.min(axis=0), to_identified(prior.lo)),
            np.maximum(q.max(axis=0), to_identified(prior.hi)))
