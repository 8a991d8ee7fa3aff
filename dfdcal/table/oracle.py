"""The oracle table: h3 built from the very PSFs a simulated camera renders with.

Given a simulated lens (a dfdcal.simulate.lenses variant, e.g. a 2-D pupil-diffraction
:class:`~dfdcal.simulate.pupil.PupilLens`), the table of section II-B-3 built from its true
PSFs is the best any calibrated table can do on images of that lens: the runtime's error
with it is the floor the fitted families are measured against (issue 11). The builder is
unchanged: a pupil PSF provides ``kernel``, ``support_px`` and ``variance_px2`` like a
RadialPSF, so h1 and h2 are its pixel-integrated 2-D kernels.
"""

from __future__ import annotations

from dfdcal.io.table import TableData
from dfdcal.table.build import build_table

#: Prefix of /provenance ``family`` for oracle tables.
ORACLE_PREFIX = "true-psf:"


def true_psf_table(lens, near_m: float, far_m: float, **build_kw) -> TableData:
    """The h3 table of ``lens``'s own PSFs over [near, far] (:func:`build_table` keywords
    pass through); /provenance family = "true-psf:<lens family>"."""
    provenance = {"family": ORACLE_PREFIX + str(getattr(lens, "family", type(lens).__name__))}
    provenance |= build_kw.pop("provenance", None) or {}
    return build_table(lens, near_m, far_m, provenance=provenance, **build_kw)
