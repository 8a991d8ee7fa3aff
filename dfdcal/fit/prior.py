"""Priors of a fit, from the nominal camera of the measurements file (i.e. the manifest).

    focal length  N(F_nom, 2 %), box +-8 %; focus distance N(D_nom, 5 %), box +-25 %;
    each f-number N(f_nom, 5 %) (a sixth of a stop), box +-20 %; shape parameters uniform
    over the family's box; noise scale log-uniform on [0.1, 10].

Blur against distance identifies D_focus and the two slopes P F^2 / (2 f_i (D_f - F)),
eq. (7); only this prior splits F from the f-numbers (see dfdcal.optics.families and
docs/fit.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dfdcal.optics.camera import Camera
from dfdcal.optics.families import Family, param_names

#: Relative prior sd of (F, D_focus, f_1, f_2): a lens's marked focal length is good to a
#: few %, a focus scale to ~5 %, an f-number to a sixth of a stop.
CAMERA_REL_SD = (0.02, 0.05, 0.05, 0.05)
#: Relative half-width of the prior box of (F, D_focus, f_1, f_2): 4-5 sd, so the
#: truncation matters only for a wrong manifest (the MAP is then reported at the bound).
CAMERA_REL_BOX = (0.08, 0.25, 0.20, 0.20)
#: The focus distance stays at least this many focal lengths away (eq. 6 diverges at D = F).
MIN_FOCUS_OVER_F = 1.5
#: ln of the noise-scale box [0.1, 10]: a measured lsf_sigma wrong by more than 10x is a
#: broken measurement, not a nuisance parameter.
LOG_NOISE_BOUNDS = (math.log(0.1), math.log(10.0))
#: How the noise-scale prior is described in psf.h5.
NOISE_PRIOR_TEXT = "noise_scale: log-uniform on [0.1, 10]"


@dataclass(frozen=True)
class Prior:
    """Truncated-normal priors on the camera, uniform on the shape, from the nominal camera."""

    names: tuple[str, ...]
    center: np.ndarray
    sd: np.ndarray            # inf: uniform inside the box
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def for_family(cls, family: Family, nominal: Camera) -> "Prior":
        """The prior of ``family``'s parameters (order of :func:`param_names`) about ``nominal``."""
        F, Df = nominal.focal_length_m, nominal.focus_distance_m
        f1, f2 = nominal.f_numbers
        center = [F, Df, f1, f2]
        lo = [c * (1 - b) for c, b in zip(center, CAMERA_REL_BOX)]
        hi = [c * (1 + b) for c, b in zip(center, CAMERA_REL_BOX)]
        lo[1] = max(lo[1], MIN_FOCUS_OVER_F * hi[0])     # keep D_focus well beyond F
        sd = [c * r for c, r in zip(center, CAMERA_REL_SD)]
        for b in family.shape_bounds:
            center.append(0.5 * (b[0] + b[1]))
            sd.append(np.inf)
            lo.append(b[0])
            hi.append(b[1])
        return cls(param_names(family), *(np.array(v, float) for v in (center, sd, lo, hi)))

    def log_prob(self, theta):
        """Log prior (up to a constant) for theta of shape (..., d); -inf outside the box."""
        theta = np.asarray(theta, float)
        inside = np.all((theta >= self.lo) & (theta <= self.hi), axis=-1)
        z = np.where(np.isfinite(self.sd), (theta - self.center) / self.sd, 0.0)
        return np.where(inside, -0.5 * np.sum(z * z, axis=-1), -np.inf)

    def describe(self) -> list[str]:
        """One line per parameter: its distribution and box (stored in psf.h5)."""
        out = []
        for n, c, s, lo, hi in zip(self.names, self.center, self.sd, self.lo, self.hi):
            kind = f"normal({c:.6g}, sd {s:.3g})" if np.isfinite(s) else "uniform"
            out.append(f"{n}: {kind} on [{lo:.6g}, {hi:.6g}]")
        return out


def log_noise_inside(log_s):
    """True where ln s lies in :data:`LOG_NOISE_BOUNDS` (the log-uniform noise prior)."""
    log_s = np.asarray(log_s, float)
    return (log_s >= LOG_NOISE_BOUNDS[0]) & (log_s <= LOG_NOISE_BOUNDS[1])
