"""The h3 table of section II-B-3: a depth grid, one regularized h3 per depth (eq. 81).

``build_table`` samples h1/h2 for each depth (dfdcal.table.sampling), solves eq. (81) with
the chosen solver (dfdcal.table.solvers), checks it by eq. (82), optionally chooses
lambda_smooth by the L-curve (dfdcal.table.regularization) and propagates PSF posterior
samples and the model's misfit to the measured LSFs to /depth_sigma_m
(dfdcal.table.depth_sigma). It returns a dfdcal.io.table.TableData;
``dfdcal.table.request.build_table_file`` is the `dfdcal build-table` recipe around it.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from dfdcal.io.table import TableData
from dfdcal.optics.camera import inverse_spaced
from dfdcal.progress import Progress, report
from dfdcal.table.depth_sigma import depth_sigma, misfit_sigma
from dfdcal.table.lcurve import choose_lambda_lcurve
from dfdcal.table.regularization import Regularization
from dfdcal.table.sampling import psf_pair, psf_size
from dfdcal.table.solvers import Entry, check_kernel_size, ratio_from_psfs
from dfdcal.table.source import describe_sha256

#: Default number of entries K and depth spacing of a table.
DEFAULT_ENTRIES = 64
DEFAULT_SPACING = "inverse"
#: Default half-width of h3 in units of s3 = sqrt(var2 - var1), the rms width of the true
#: ratio (variances add under convolution), at the end of the range farthest from focus.
DEFAULT_HALF_WIDTH_S3 = 2.2
#: Floor of var2 - var1 in px^2 (s3 >= 0.5 px) for the default kernel size: where the two
#: PSFs are nearly equally wide the ratio is nearly a delta, which still needs a few pixels.
MIN_RATIO_VARIANCE_PX2 = 0.25


def depth_grid(near_m: float, far_m: float, entries: int, spacing: str) -> np.ndarray:
    """Increasing depths: uniform in 1/D (default, blur is affine in 1/D_o) or in D."""
    if entries < 2:
        raise ValueError(f"a table needs at least 2 entries, got {entries}")
    if spacing == "inverse":
        return np.sort(inverse_spaced(near_m, far_m, entries))
    if spacing == "linear":
        return np.linspace(near_m, far_m, entries)
    raise ValueError(f"spacing must be 'inverse' or 'linear', got {spacing!r}")


def default_kernel_size(lens, near_m: float, far_m: float) -> int:
    """Default k = 2 ceil(2.2 s3) + 1, s3 = sqrt(var2 - var1) the rms width of the true
    ratio at the end of the range farthest from focus (37 for the reference camera).
    Chosen by depth error with a 65-px window (docs/h3-regularization.md): larger kernels
    fit h2 better but leave fewer valid pixels in the window. ``table_sizes`` caps it at the
    PSF size m: h3 is no wider than h2 = h1 (x) h3 (supports add under convolution)."""
    f1, f2 = lens.camera.f_numbers
    s3 = max(np.sqrt(max(lens.psf(d, f2).variance_px2() - lens.psf(d, f1).variance_px2(),
                         MIN_RATIO_VARIANCE_PX2))
             for d in (near_m, far_m))
    return 2 * int(np.ceil(DEFAULT_HALF_WIDTH_S3 * s3)) + 1


def table_sizes(lens, near_m: float, far_m: float, entries: int, spacing: str,
                kernel_size: int | None = None):
    """(depths, k, m) of a table: the depth grid, the h3 size k (None ->
    ``default_kernel_size``, at most m) and the h1/h2 size m (``psf_size``). Cheap: no PSF
    is sampled, so a request can be checked before any work."""
    depths = depth_grid(near_m, far_m, entries, spacing)
    m = psf_size(lens, depths)
    k = kernel_size if kernel_size is not None else min(default_kernel_size(lens, near_m, far_m), m)
    return depths, k, m


def ratio_entry(lens, depth_m: float, k: int, reg: Regularization, m: int) -> Entry:
    """h3 for one depth of ``lens`` by eq. (81), checked by eq. (82) in 1-D and 2-D."""
    check_kernel_size(k)
    h1, h2 = psf_pair(lens, depth_m, m)
    return ratio_from_psfs(h1, h2, k, reg, depth_m)


def build_table(lens, near_m: float, far_m: float, entries: int = DEFAULT_ENTRIES,
                spacing: str = DEFAULT_SPACING, kernel_size: int | None = None,
                reg: Regularization = Regularization(), auto_lambda: bool = False,
                posterior_lenses=None, measured_lens=None, measured_resamples=(),
                source_sha256: str | None = None,
                provenance: dict | None = None, progress: Progress | None = None) -> TableData:
    """The h3 table of section II-B-3 for ``lens`` over [near, far].

    Parameters
    ----------
    lens : dfdcal.optics.lens.Lens
        Anything with ``.camera`` and ``.psf(distance_m, f_number) -> RadialPSF``.
    near_m, far_m : float
        Range, entirely on one side of the focus distance (else OpticsError: ambiguous).
    entries, spacing : int, "inverse" | "linear"
        Number of depths and their spacing (uniform in 1/D by default).
    kernel_size : odd int or None
        k; None -> ``default_kernel_size`` capped at the PSF size (``table_sizes``).
    reg : Regularization
        The explicit trade-offs of eq. (81) (defaults: docs/h3-regularization.md).
    auto_lambda : bool
        Replace ``reg.lambda_smooth`` by the L-curve choice (``choose_lambda_lcurve``, with
        ``reg``'s tail settings); its explanation is stored in /regularization ``auto``.
    posterior_lenses : sequence of Lens, optional
        PSF posterior samples; adds /depth_sigma_m (``depth_sigma``).
    measured_lens : Lens, optional
        The measured LSFs of the calibration distances (psf.h5 /measured); with
        ``posterior_lenses`` the misfit term (``misfit_sigma``) is added in quadrature.
    measured_resamples : sequence of Lens
        Bootstrap resamples of ``measured_lens`` (their spread is removed from the misfit).
    source_sha256 : str, optional
        sha256 of the psf.h5 the lens came from; default: sha256 of the lens description.
    provenance : dict, optional
        Overrides of the /provenance attributes (``family``, ``command_line``).
    progress : callable (done, total, what), optional
        Called after each entry (dfdcal.progress).
    """
    lens.camera.range_side(near_m, far_m)   # OpticsError when the range straddles focus
    depths, k, m = table_sizes(lens, near_m, far_m, entries, spacing, kernel_size)
    check_kernel_size(k)
    auto = choose_lambda_lcurve(lens, depths, k, reg.lambda_tail, reg.tail_power) if auto_lambda else None
    if auto:
        reg = dataclasses.replace(reg, lambda_smooth=auto.lambda_smooth)
    ents = []
    for d in depths:
        ents.append(ratio_entry(lens, d, k, reg, m))
        report(progress, len(ents), len(depths), f"{d:.4f} m")
    profiles = np.stack([e.profile for e in ents])
    sigma, misfit = None, None
    if posterior_lenses:
        sigma = depth_sigma(lens, list(posterior_lenses), depths, profiles, m)
        if measured_lens is not None:
            misfit = misfit_sigma(lens, measured_lens, depths, profiles,
                                  np.stack([e.h3 for e in ents]), m, list(measured_resamples))
    if misfit is not None:
        sigma = np.hypot(sigma, misfit)
    reg_attrs = reg.attrs() | {"kernel_size": int(k),
                               "auto": auto.explain() if auto else "no (explicit lambdas)"}
    prov = {"family": str(getattr(lens, "family", type(lens).__name__)),
            "parameters": json.dumps({"near_m": near_m, "far_m": far_m, "entries": entries,
                                      "spacing": spacing, "psf_size": m,
                                      "posterior_samples": len(posterior_lenses or ()),
                                      "depth_sigma_misfit": misfit is not None}),
            "command_line": ""} | (provenance or {})
    return TableData(
        depth_m=depths, h3=np.stack([e.h3 for e in ents]).astype(np.float32),
        h3_profile=profiles.astype(np.float32),
        residual=np.array([e.residual for e in ents], np.float32),
        residual_profile=np.array([e.residual_profile for e in ents], np.float32),
        camera=lens.camera, regularization=reg_attrs, provenance=prov,
        source_sha256=source_sha256 or describe_sha256(lens),
        h1=np.stack([e.h1 for e in ents]).astype(np.float32),
        h2=np.stack([e.h2 for e in ents]).astype(np.float32),
        depth_sigma_m=sigma)
