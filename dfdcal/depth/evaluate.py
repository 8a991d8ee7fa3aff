"""Depth-map accuracy in the paper's two metrics, and the paper's published figures.

Ens & Lawrence report rms depth error (sec. III) as a percentage of the *expected range*
(far - near) and as a percentage of the *distance from the camera*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The paper's results: (rms % of expected range, rms % of distance); None = no valid result.
PAPER = {
    "alphabet": {"inverse filtering": (42.0, 6.8), "table, geometric optics": (10.0, 1.7),
                 "table, measured operators": (7.4, 1.3)},
    "Table II (inverse filtering)": {"shadow edge": (34.8, 5.86), "occlusion edge": None,
                                     "printed grey edge": (71.3, 11.16), "total": (49.7, 8.1)},
    "Table III (table method)": {"shadow edge": (2.99, 0.50), "occlusion edge": (2.83, 0.50),
                                 "printed grey edge": (4.90, 0.86), "total": (3.70, 0.64)},
}


@dataclass(frozen=True)
class DepthError:
    rms_range_pct: float      # rms error / (far - near) * 100
    rms_distance_pct: float   # rms of (error / true distance) * 100
    n_points: int
    coverage: float           # fraction of requested points with an estimate

    def row(self) -> str:
        return f"{self.rms_range_pct:7.2f} {self.rms_distance_pct:7.2f} {self.n_points:6d} {self.coverage:6.1%}"


def depth_error(estimate, truth, near_m: float, far_m: float, mask=None) -> DepthError:
    """rms depth error over the points in ``mask`` (all if None) that have an estimate."""
    est, tru = np.asarray(estimate, float), np.asarray(truth, float)
    sel = np.ones(est.shape, bool) if mask is None else np.asarray(mask, bool)
    ok = sel & np.isfinite(est)
    n_req = int(sel.sum())
    if not ok.any():
        return DepthError(float("nan"), float("nan"), 0, 0.0)
    err = est[ok] - tru[ok]
    return DepthError(100 * float(np.sqrt(np.mean(err**2))) / (far_m - near_m),
                      100 * float(np.sqrt(np.mean((err / tru[ok]) ** 2))), int(ok.sum()),
                      ok.sum() / max(n_req, 1))
