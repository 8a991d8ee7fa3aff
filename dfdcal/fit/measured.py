"""The non-parametric `measured` model: per setting the mean measured OTF of its edges.

Each edge's LSF, centred by its fitted offset, becomes a radial OTF slice by the
projection-slice theorem (eq. 74-77, :func:`dfdcal.optics.families.lsf_to_otf`); a setting's
operator is the mean over its edges, and every edge's OTF is kept for the bootstrap posterior
(dfdcal.io.psffile). Between settings :class:`dfdcal.optics.families.MeasuredLens`
interpolates in blur radius with the best parametric camera.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from dfdcal.fit.likelihood import Likelihood
from dfdcal.io.psffile import MeasuredTable
from dfdcal.optics.families import lsf_to_otf

#: Frequencies of the measured OTFs (cy/px): the 1/4-px measured LSF resolves up to 2 cy/px.
MEASURED_RHO = np.linspace(0.0, 2.0, 513)
#: Fraction of an LSF's area inside its support half-width.
ENERGY_FRACTION = 0.995
#: Margin (px) added to the energy half-width.
SUPPORT_MARGIN_PX = 1.0
#: Half-width (px) of the search for an LSF's centre of symmetry about the fitted offset:
#: offsets profiled against a misfitting family are off by a few tenths of a pixel at most.
CENTRE_SEARCH_PX = 1.0
#: Its tolerance (px): a centre off by delta changes a folded LSF's variance by ~2 delta R,
#: 1e-4 of R^2 / 4 at R = 10 px for 1e-3 px.
CENTRE_TOLERANCE_PX = 1e-3


def energy_halfwidth(x_px, lsf, fraction: float = ENERGY_FRACTION) -> float:
    """Half-width |x| outside which at most (1 - fraction) / 2 of the LSF's area lies on
    each side, plus SUPPORT_MARGIN_PX of margin."""
    x_px, lsf = np.asarray(x_px, float), np.asarray(lsf, float)
    cum = np.cumsum(lsf * np.gradient(x_px))
    cum /= cum[-1]
    tail = (1.0 - fraction) / 2.0
    lo = x_px[np.searchsorted(cum, tail)]
    hi = x_px[min(np.searchsorted(cum, 1.0 - tail), x_px.size - 1)]
    return float(max(abs(lo), abs(hi))) + SUPPORT_MARGIN_PX


def folded_lsf(x_px, lsf, sigma):
    """The symmetric part of a centred LSF, each sample averaged with its mirror image at
    -x by inverse variance: (w(x) y(x) + w(-x) y(-x)) / (w(x) + w(-x)), w = 1 / sigma^2
    (the mirror linearly interpolated). A circularly symmetric PSF has an even LSF, so the
    odd part is noise; and the bright side of an edge is far noisier than the dark side
    (photon noise), which an unweighted cosine transform (eq. 74-77) would pass into the
    OTF at full strength. Returns (folded LSF, its sigma)."""
    x_px, lsf, sigma = (np.asarray(v, float) for v in (x_px, lsf, sigma))
    w = 1.0 / sigma**2
    inside = (-x_px >= x_px[0]) & (-x_px <= x_px[-1])
    w_m = np.where(inside, np.interp(-x_px, x_px, w), 0.0)
    y_m = np.interp(-x_px, x_px, lsf)
    total = w + w_m
    return (w * lsf + w_m * y_m) / total, 1.0 / np.sqrt(total)


def symmetry_centre(x_px, lsf, guess: float = 0.0) -> float:
    """The centre delta about which a sampled LSF is most nearly even: its Fourier transform
    Y(rho) = sum_j y_j exp(-2 pi i rho x_j) dx is then |Y| exp(-2 pi i rho delta), so delta
    minimizes sum_rho Im(Y(rho) exp(2 pi i rho delta))^2 (rho on MEASURED_RHO), searched
    within CENTRE_SEARCH_PX of ``guess``. The transform is exact for any delta, so, unlike
    a comparison with an interpolated mirror image, no sample grid pulls the centre. A
    circularly symmetric PSF has an even LSF about its centre whatever its shape, so unlike
    an offset profiled against a model family this one is not biased by the family's misfit."""
    x_px, lsf = np.asarray(x_px, float), np.asarray(lsf, float)
    rho = MEASURED_RHO[1:]
    Y = np.exp(-2j * np.pi * np.outer(rho, x_px)) @ (lsf * np.gradient(x_px))

    def odd(delta):
        return float(np.sum(np.imag(Y * np.exp(2j * np.pi * rho * delta)) ** 2))

    res = minimize_scalar(odd, bounds=(guess - CENTRE_SEARCH_PX, guess + CENTRE_SEARCH_PX),
                          method="bounded", options={"xatol": CENTRE_TOLERANCE_PX})
    return float(res.x)


def edge_settings(lik: Likelihood) -> np.ndarray:
    """Index into the likelihood's settings (lik.s_distance, lik.s_f_index) of every edge."""
    ed = lik.edges
    s_keys = list(zip(lik.s_distance, lik.s_f_index))
    return np.array([s_keys.index(k) for k in zip(np.round(ed.distance_m, 9), ed.f_index)])


def setting_supports(lik: Likelihood, setting: np.ndarray) -> np.ndarray:
    """Half-width (px) of each setting's LSFs from where the energy is, not from the
    measurement strip (which is 2.25 R wide so as to see the whole blur): the median over
    a setting's edges of :func:`energy_halfwidth` resists noise."""
    ed = lik.edges
    halfwidth = np.array([energy_halfwidth(ed.x[e] - lik.shifts[e], ed.y[e])
                          for e in range(ed.n_edges)])
    return np.array([float(np.median(halfwidth[setting == s]))
                     for s in range(len(lik.s_distance))])


def measured_table(lik: Likelihood, theta) -> MeasuredTable:
    """The `measured` model: per setting the mean OTF (eq. 74-77) of its edges, each centred
    by its fitted offset; every edge's OTF is kept for the bootstrap posterior.

    ``theta`` (the best parametric MAP) supplies the effective f-number of each setting.
    """
    ed = lik.edges
    setting = edge_settings(lik)
    edge_otf = np.array([lsf_to_otf(ed.x[e] - lik.shifts[e], ed.y[e], MEASURED_RHO)
                         for e in range(ed.n_edges)])
    n = len(lik.s_distance)
    otf = np.array([edge_otf[setting == s].mean(axis=0) for s in range(n)])
    f_eff = np.where(lik.s_f_index == 0, theta[2], theta[3])
    return MeasuredTable(lik.s_distance.copy(), f_eff, MEASURED_RHO.copy(), otf,
                         setting_supports(lik, setting), edge_otf, setting)
