"""A written fit replayed from its files, without optimizing or sampling again: the
likelihood over the same used edges of measurements.h5 with the MAP, per-edge offsets and
posterior samples stored in psf.h5 -- the :class:`dfdcal.fit.run.FitOutput` that
:mod:`dfdcal.plots.fit` draws (`dfdcal report`)."""

from __future__ import annotations

import math

import numpy as np

from dfdcal.errors import InputError
from dfdcal.fit.edges import collect_edges
from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.optimize import MapResult
from dfdcal.fit.posterior import Posterior
from dfdcal.fit.prior import Prior
from dfdcal.fit.run import FitOutput
from dfdcal.io.measurements import MeasurementSet
from dfdcal.io.psffile import PSFFile, PSFRecord
from dfdcal.optics.families import get_family


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _shifts(psf: PSFFile, edges, source) -> np.ndarray:
    """The fitted centre offset of every used edge, from psf.h5's /residuals."""
    res = psf.residuals
    stored = {(_text(c), int(k)): float(s)
              for c, k, s in zip(res["capture"], res["edge"], res["shift_px"])}
    try:
        return np.array([stored[(c, int(k))] for c, k in zip(edges.capture, edges.edge_index)])
    except KeyError as e:
        raise InputError(f"{source}: edge {e.args[0]} of the measurements is not among the "
                         f"fitted edges of {psf.path}; re-run `dfdcal fit` on this file") from None


def _posterior(psf: PSFFile) -> Posterior | None:
    """The stored thinned samples (ln s last) with their diagnostics, None without any."""
    if len(psf.samples) == 0:
        return None
    d = psf.diagnostics
    get = lambda k, default=float("nan"): d.get(k, default)  # noqa: E731
    samples = np.column_stack([psf.samples, np.log(psf.sample_noise_scale)])
    return Posterior(samples, np.full(len(samples), np.nan), float(get("acceptance_fraction")),
                     np.asarray(get("tau", [])), np.asarray(get("ess", [])),
                     int(get("n_walkers", 0)), int(get("n_steps", 0)), int(get("burn_in", 0)),
                     int(get("thin", 1)), bool(get("converged", False)),
                     _text(get("message", "")), float(get("seconds")))


def replay_fit(ms: MeasurementSet, psf: PSFFile, source: str = "measurements") -> FitOutput:
    """The :class:`FitOutput` of the fit stored in ``psf`` of the measurements ``ms``.

    InputError when ``psf`` was fitted to other measurements (content hashes differ), or
    holds a non-parametric model (`measured`, `smooth`: no parametric fit of its own)."""
    if psf.measurements_content_sha256 and psf.measurements_content_sha256 != ms.content_sha256:
        raise InputError(f"{psf.path}: fitted to other measurements than {source} (content "
                         "hashes differ); pass the measurements.h5 it was fitted to")
    if psf.family in ("measured", "smooth"):
        raise InputError(f"{psf.path}: the `{psf.family}` model is not a parametric fit to "
                         "replay (its LSFs are the measured ones)")
    edges = collect_edges(ms, source)
    family = get_family(psf.family, **psf.family_config)
    lik = Likelihood(edges, family, Prior.for_family(family, ms.camera))
    lik.set_shifts(_shifts(psf, edges, source))
    mp = MapResult(np.asarray(psf.map_theta, float), math.log(psf.noise_scale), float("nan"),
                   float("nan"), 0, [])
    rec = PSFRecord(psf.family, psf.param_names, mp.theta, psf.noise_scale, psf.nominal_camera,
                    psf.family_config, psf.chosen_by, samples=psf.samples,
                    sample_noise_scale=psf.sample_noise_scale, comparison=psf.comparison,
                    warnings=list(psf.warnings))
    return FitOutput(rec, lik, mp, _posterior(psf))
