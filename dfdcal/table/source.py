"""Where a table's PSFs come from: a psf.h5 written by `dfdcal fit`, or the reference lens.

The SOURCE argument of `dfdcal build-table` is either a psf.h5 (dfdcal.io.psffile: the
MAP lens, the file's sha256 and its posterior samples) or ``"reference"``, the built-in
reference camera with a thin-lens pillbox PSF (no file behind it; its identity is the
sha256 of the lens description). A psf.h5 also gives the range of distances its fit was
measured at (the /residuals ``distance_m`` of its edges); the reference lens has none.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

import numpy as np

#: SOURCE value of `dfdcal build-table` for the built-in reference camera (no psf.h5).
REFERENCE_SOURCE = "reference"
#: The reference lens: thin-lens pillbox of the reference camera, Gaussian sigma 0.5 px.
REFERENCE_SIGMA_PX = 0.5


@dataclass(frozen=True)
class Source:
    """Where a table's PSFs come from: a lens, its identity and (optionally) its posterior."""

    lens: object
    family: str
    source_sha256: str
    posterior: object = None      # callable (m, seed) -> list of lenses, or None
    content_sha256: str = ""      # the psf.h5's content hash ("" for a built-in lens)
    capture: object = None        # its capture settings (dfdcal.io.settings), or None
    calibrated_m: tuple[float, float] | None = None   # measured distances' range; None: none
    measured: object = None       # the measured LSFs of the calibration settings as a lens
    measured_resamples: object = None   # callable (m, seed) -> bootstrap lenses, or None


def describe_sha256(lens) -> str:
    """sha256 of a canonical JSON description of a built-in lens (no psf.h5 behind it)."""
    desc = dataclasses.asdict(lens) if dataclasses.is_dataclass(lens) else {"repr": repr(lens)}
    blob = json.dumps({"type": type(lens).__name__, **desc}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def open_source(source: str) -> Source:
    """A psf.h5 written by `dfdcal fit` (dfdcal.io.psffile), or "reference" for the built-in
    reference camera with a thin-lens PSF (ThinLens, sigma 0.5 px)."""
    if source == REFERENCE_SOURCE:
        from dfdcal.optics.camera import REFERENCE_CAMERA
        from dfdcal.optics.lens import ThinLens
        lens = ThinLens(REFERENCE_CAMERA, REFERENCE_SIGMA_PX)
        return Source(lens, lens.family, describe_sha256(lens))
    from dfdcal.io.psffile import read_psf_file
    p = read_psf_file(source)
    distances = p.residuals.get("distance_m")
    calibrated = ((float(np.min(distances)), float(np.max(distances)))
                  if distances is not None and len(distances) else None)
    return Source(p.lens, p.family, p.source_sha256, p.posterior_lenses, p.content_sha256,
                  p.capture, calibrated, p.measured_lens(),
                  p.measured_resamples if p.measured is not None else None)
