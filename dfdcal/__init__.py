"""dfdcal: lens PSF calibration and h3 tables for depth from defocus (Ens & Lawrence 1993).

The pipeline, one subpackage per stage (docs/architecture.md)::

    optics   camera (eq. 6-8, 15), plan, PSFs and lens families
    measure  chart design, detection, slanted-edge ESF -> LSF -> MTF
    fit      PSF families fitted to the LSFs: nlopt MAP + emcee posterior
    table    regularized h3 tables (eq. 73-82)
    depth    the stand-alone runtime (eq. 72) and the paper's baselines
    io       every on-disk format; simulate: a simulated camera; plots; cli

The names below are the API a script needs; they are imported on first use, so
``import dfdcal`` stays fast and pulls in neither OpenCV nor nlopt.

References
----------
J. Ens and P. Lawrence, "An Investigation of Methods for Determining Depth from Focus",
IEEE Trans. PAMI 15(2), 97-108, 1993.
"""

from __future__ import annotations

import importlib

__version__ = "0.2.0"

#: public name -> module that defines it
_API = {
    "Camera": "dfdcal.optics.camera",
    "REFERENCE_CAMERA": "dfdcal.optics.camera",
    "plan_range": "dfdcal.optics.plan",
    "design_for_camera": "dfdcal.measure.chart",
    "measure_manifest": "dfdcal.measure.capture",
    "fit_measurements": "dfdcal.fit.run",
    "fit_file": "dfdcal.fit.run",
    "build_table": "dfdcal.table.build",
    "TableRequest": "dfdcal.table.request",
    "build_table_file": "dfdcal.table.request",
    "load_table": "dfdcal.depth.runtime",
    "estimate_depth": "dfdcal.depth.runtime",
    "InputError": "dfdcal.errors",
}

__all__ = sorted(_API) + ["__version__"]


def __getattr__(name: str):
    """Import a public name on first use (PEP 562)."""
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dfdcal' has no attribute {name!r}")


def __dir__():
    return __all__
