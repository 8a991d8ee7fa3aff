"""Depth uncertainty of a table (/depth_sigma_m): PSF posterior and model misfit.

The table is searched for a point scene as the runtime searches it: the entry minimizing
the 1-D eq.-(72) cost, refined to a fractional entry by a parabola and converted to depth
linearly in 1/D. (The runtime's own search, dfdcal.depth.runtime, refines the same way.)
Two independent terms are added in quadrature by dfdcal.table.build:

- the posterior term (:func:`depth_sigma`): how far the depth moves over PSF posterior
  draws -- the uncertainty of the parameters *if the family were right*;
- the misfit term (:func:`misfit_sigma`): the depth error the table makes on the measured
  PSFs of each calibration distance, searched with its 2-D kernels -- the bias of a family
  that cannot represent the lens, which the posterior of that family does not see (it
  narrows with more data).
"""

from __future__ import annotations

import numpy as np

from scipy.signal import fftconvolve

from dfdcal.depth.runtime import parabola_offset
from dfdcal.table.sampling import lsf_pair, psf_pair
from dfdcal.table.solvers import convolution_matrix

#: Calibration distances within this relative tolerance of the table's ends count as inside
#: its range (float rounding of two ranges written separately).
RANGE_TOL = 1e-6


def found_depths(lens, at_m, depths_m, profiles, m: int) -> np.ndarray:
    """Depth the table (``depths_m``, ``profiles``) reports for a point scene at each depth of
    ``at_m`` imaged by ``lens``: the entry minimizing the 1-D cost ||h1y (x) h3y_e - h2y||^2
    (eq. 72 for an impulse), refined by a parabola through the minimum and its neighbours and
    converted to depth by interpolation in 1/D (as dfdcal.depth.runtime refines)."""
    x = np.arange(m) - m // 2
    out = np.zeros(len(at_m))
    for e, d in enumerate(at_m):
        h1y, h2y = lsf_pair(lens, d, x)
        pred = convolution_matrix(h1y, profiles.shape[1]) @ profiles.T      # [m+k-1, K]
        cost = ((pred - np.pad(h2y, profiles.shape[1] // 2)[:, None]) ** 2).sum(axis=0)
        out[e] = _index_to_depth(_subentry(cost), depths_m)
    return out


def depth_sigma(lens, lens_samples, depths_m, profiles, m: int) -> np.ndarray:
    """Depth uncertainty per entry propagated from PSF posterior samples.

    For a lens and each entry depth D_e, the table is searched as the runtime would for a
    point scene (:func:`found_depths`). sigma_e is the rms over the posterior lenses of
    (D_j - D_MAP), D_MAP the depth the same search gives for the MAP ``lens`` (this removes
    the small bias of the parabola refinement, which is not posterior uncertainty). At the
    two end entries the search can extrapolate by at most one entry, so sigma is a lower
    bound there when the posterior is wider than that.

    Parameters
    ----------
    lens : Lens
        The MAP lens the table was built from.
    lens_samples : sequence of Lens
        Posterior samples (each at its own effective f-numbers).
    depths_m : array, [K]
        The table's depths, increasing.
    profiles : array, [K, k]
        The table's 1-D h3 profiles.
    m : int
        Length of the sampled LSFs (the table's h1/h2 size).
    """
    depths_m = np.asarray(depths_m, float)
    ref = found_depths(lens, depths_m, depths_m, profiles, m)
    err = np.stack([found_depths(ln, depths_m, depths_m, profiles, m) - ref
                    for ln in lens_samples])
    return np.sqrt((err**2).mean(axis=0))


def found_depths_2d(lens, at_m, depths_m, kernels, m: int) -> np.ndarray:
    """Depth the table reports for a point scene at each depth of ``at_m`` imaged by
    ``lens``, searched with the 2-D kernels h3 [K, k, k] as the runtime convolves them: the
    entry minimizing ||h1 (x) h3_e - h2||^2 over the plane (eq. 72 for an impulse), refined
    by a parabola and converted to depth in 1/D. In 2-D every spatial frequency rho counts
    with the circumference 2 pi rho of its ring, in the 1-D search of :func:`found_depths`
    once: a lens whose OTF departs from the model at high frequencies (a bright rim) shows
    its misfit in 2-D (the scenes' depth errors) far more than in its LSFs."""
    k = kernels.shape[-1]
    out = np.zeros(len(at_m))
    for e, d in enumerate(at_m):
        h1, h2 = psf_pair(lens, d, m)
        pred = fftconvolve(h1[None], kernels, axes=(1, 2))                 # [K, m+k-1, ...]
        cost = ((pred - np.pad(h2, k // 2)[None]) ** 2).sum(axis=(1, 2))
        out[e] = _index_to_depth(_subentry(cost), depths_m)
    return out


def misfit_errors(lens, measured, depths_m, profiles, kernels, m: int, resamples=()):
    """(calibration distances inside the table's range, depth errors there [2, C], their
    noise variances [2, C]) of the model's misfit, row 0 by the 1-D search of the LSFs
    (:func:`found_depths`, ``profiles``), row 1 by the 2-D search with the kernels
    (:func:`found_depths_2d`, ``kernels``).

    At each calibration distance D_c the table is searched for a point imaged by the
    *measured* LSFs of D_c (``measured``, dfdcal.optics.families.MeasuredLens, whose OTFs are
    radial slices of the 2-D OTF by the projection-slice theorem) and by the model ``lens``
    the table was built from; the difference is the depth error the runtime makes on the
    real lens where the model cannot represent it. (Subtracting the model's own result
    removes the parabola refinement's bias, as in :func:`depth_sigma`.) The two searches
    weight spatial frequencies as two kinds of scene would: the 2-D one as a white scene
    (each frequency with its ring), the 1-D one as a scene whose power falls as 1/rho (a
    natural image falls as 1/rho^2): a lens whose OTF departs from the model at high
    frequencies (a bright rim) shows its misfit in 2-D, one that departs at low frequencies
    (strong spherical aberration) in 1-D. The measured LSFs are a mean over the edges of a
    setting and carry its noise: the variance of the error over bootstrap ``resamples`` of
    those edges (lenses like ``measured``) estimates it (0 without resamples)."""
    depths_m = np.asarray(depths_m, float)
    cal = np.unique(np.asarray(measured.distances_m, float))
    cal = cal[(cal >= depths_m[0] * (1 - RANGE_TOL)) & (cal <= depths_m[-1] * (1 + RANGE_TOL))]
    if cal.size == 0:
        return cal, np.zeros((2, 0)), np.zeros((2, 0))
    searches = (lambda ln: found_depths(ln, cal, depths_m, np.asarray(profiles, float), m),
                lambda ln: found_depths_2d(ln, cal, depths_m, np.asarray(kernels, float), m))
    err = np.array([f(measured) - f(lens) for f in searches])
    var = np.array([np.var([f(r) for r in resamples], axis=0, ddof=1) if len(resamples) > 1
                    else np.zeros(cal.size) for f in searches])
    return cal, err, var


def misfit_sigma(lens, measured, depths_m, profiles, kernels, m: int,
                 resamples=()) -> np.ndarray | None:
    """Misfit depth uncertainty per entry: at each calibration distance the squared bias of
    the search that sees it more (1-D or 2-D, :func:`misfit_errors`: the scene is unknown
    when the table is built), err^2 - var (the noise of the measured mean removed, floored
    at 0), interpolated linearly in 1/D (along which blur is affine, eq. 7) over the entries
    and held constant beyond the outermost calibration distances; None without a calibration
    distance inside the table's range. Interpolating the square (not the signed error) keeps
    a bias that changes sign between two distances from vanishing between them."""
    cal, err, var = misfit_errors(lens, measured, depths_m, profiles, kernels, m, resamples)
    if cal.size == 0:
        return None
    inv = 1.0 / cal
    order = np.argsort(inv)
    bias2 = np.maximum(err**2 - var, 0.0).max(axis=0)
    return np.sqrt(np.interp(1.0 / np.asarray(depths_m, float), inv[order], bias2[order]))


def _subentry(cost: np.ndarray) -> float:
    """Fractional index of the minimum of ``cost``: a parabola through the three nearest
    entries, allowed to extrapolate up to one entry beyond the ends of the table (so that
    a depth just outside the range is not clipped onto the last entry)."""
    i = int(np.clip(np.argmin(cost), 1, len(cost) - 2))
    t = i + float(parabola_offset(cost[i - 1], cost[i], cost[i + 1]))
    return float(np.clip(t, -1.0, len(cost)))


def _index_to_depth(t: float, depths_m: np.ndarray) -> float:
    """Depth at fractional index t, linear in 1/D (extrapolated beyond the ends)."""
    inv = 1.0 / depths_m
    i = int(np.clip(np.floor(t), 0, len(inv) - 2))
    return float(1.0 / (inv[i] + (t - i) * (inv[i + 1] - inv[i])))
