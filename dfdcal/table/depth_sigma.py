"""Depth uncertainty of a table propagated from PSF posterior samples (/depth_sigma_m).

The table is searched for a point scene as the runtime searches it: the entry minimizing
the 1-D eq.-(72) cost, refined to a fractional entry by a parabola and converted to depth
linearly in 1/D. (The runtime's own search, dfdcal.depth.runtime, refines the same way.)
"""

from __future__ import annotations

import numpy as np

from dfdcal.depth.runtime import parabola_offset
from dfdcal.table.sampling import lsf_pair
from dfdcal.table.solvers import convolution_matrix


def depth_sigma(lens, lens_samples, depths_m, profiles, m: int) -> np.ndarray:
    """Depth uncertainty per entry propagated from PSF posterior samples.

    For a lens and each entry depth D_e, the table is searched as the runtime would for a
    point scene: the entry minimizing the 1-D cost ||h1y (x) h3y_e' - h2y||^2 (eq. 72 for an
    impulse), refined by a parabola through the minimum and its neighbours and converted to
    depth by interpolation in 1/D. sigma_e is the rms over the posterior lenses of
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
    x = np.arange(m) - m // 2

    def found(ln):
        """Depth the table reports for a point at each entry depth, imaged by lens ``ln``."""
        out = np.zeros(len(depths_m))
        for e, d in enumerate(depths_m):
            h1y, h2y = lsf_pair(ln, d, x)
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
    t = i + float(parabola_offset(cost[i - 1], cost[i], cost[i + 1]))
    return float(np.clip(t, -1.0, len(cost)))


def _index_to_depth(t: float, depths_m: np.ndarray) -> float:
    """Depth at fractional index t, linear in 1/D (extrapolated beyond the ends)."""
    inv = 1.0 / depths_m
    i = int(np.clip(np.floor(t), 0, len(inv) - 2))
    return float(1.0 / (inv[i] + (t - i) * (inv[i + 1] - inv[i])))
