"""The automatic choice of lambda_smooth of eq. (81) by the L-curve.

``choose_lambda_lcurve`` picks lambda_smooth by the L-curve of the 1-D problem (Hansen,
"Analysis of discrete ill-posed problems by means of the L-curve", SIAM Review 34, 1992):
the corner of (log residual, log roughness), one value for the whole table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dfdcal.table.regularization import DEFAULT_LAMBDA_TAIL, DEFAULT_TAIL_POWER, Regularization
from dfdcal.table.sampling import lsf_pair, psf_size
from dfdcal.table.solvers import residual_1d, smoothness_operator, solve_profile

#: Grid of lambda_smooth values scanned by the automatic (L-curve) choice: 6 decades, from
#: practically unregularized to a smoothness term as heavy as the data term.
AUTO_LAMBDA_GRID = np.logspace(-6, 0, 25)
#: Depths, spread over the table's range, whose profiles make up the L-curve (medians over
#: them): enough to follow the change of the ratio across the range, few enough to be quick.
AUTO_LAMBDA_PROBES = 5
#: Floor of the curve's speed^3 in the curvature: a flat stretch of the L-curve (zero speed)
#: gives curvature 0 instead of 0 / 0.
_MIN_CURVE_SPEED3 = 1e-300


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
                         n_probe: int = AUTO_LAMBDA_PROBES) -> AutoChoice:
    """L-curve choice of lambda_smooth for the 1-D problem of eq. (81), one value per table.

    For each lambda on ``grid`` the profiles of ``n_probe`` depths spread over the range are
    solved; the L-curve is (log median eq.-82 residual, log median relative roughness
    ||C h3y|| / ||h3y||), and the chosen lambda is the point of maximum curvature (the two
    ends of the grid excluded: their differences are one-sided). One value for the whole
    table keeps neighbouring entries comparably regularized."""
    grid = np.asarray(grid, float)
    probe = np.asarray(depths_m)[np.linspace(0, len(depths_m) - 1, n_probe).round().astype(int)]
    m = psf_size(lens, probe)
    x = np.arange(m) - m // 2
    C = smoothness_operator(k)
    pairs = [lsf_pair(lens, d, x) for d in probe]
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
    return (du * ddv - dv * ddu) / np.maximum((du**2 + dv**2) ** 1.5, _MIN_CURVE_SPEED3)
