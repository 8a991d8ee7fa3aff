"""`dfdcal fit`: one PSF model per family fitted jointly to every measured edge (docs/fit.md).

The stage, in order (one module each):

- dfdcal.fit.edges: the used edges of measurements.h5 and the coverage check;
- dfdcal.fit.prior: priors from the nominal camera of the manifest;
- dfdcal.fit.likelihood: ln L of a family over all edges (eq. 74-77, eq. 7);
- dfdcal.fit.optimize: the MAP by nlopt in identified coordinates (dfdcal.fit.identified);
- dfdcal.fit.compare: leave-one-distance-out PSIS-LOO between the families (`--model auto`),
  BIC and WAIC as diagnostics;
- dfdcal.fit.posterior: the emcee posterior of the chosen family;
- dfdcal.fit.measured: the non-parametric `measured` model;
- dfdcal.fit.smooth: the non-parametric `smooth` model (penalized OTF surfaces).

This module runs them and assembles the psf.h5 record (dfdcal.io.psffile). It draws
nothing: the CLI passes the returned :class:`FitOutput` to dfdcal.plots.fit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from dfdcal.errors import InputError
from dfdcal.fit.compare import (ELPD_TIE_NATS, compare, describe, distance_groups,
                                family_candidate, waic)
from dfdcal.fit.edges import check_coverage, collect_edges
from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.measured import measured_table
from dfdcal.fit.optimize import GLOBAL_ALGORITHMS, LOCAL_ALGORITHMS, MapResult, find_map
from dfdcal.fit.posterior import MIN_CHAIN_TAU, SAMPLER, Posterior, sample_posterior
from dfdcal.fit.prior import NOISE_PRIOR_TEXT, Prior
from dfdcal.fit.smooth import describe_smooth, smooth_candidate, smooth_table
from dfdcal.io.measurements import MeasurementSet, read_measurements
from dfdcal.io.psffile import PSFRecord, write_psf_file
from dfdcal.optics.families import FAMILY_NAMES, get_family, param_names
from dfdcal.progress import Progress

#: A noise scale outside this band means the measured lsf_sigma is wrong by more than 2x
#: (model misfit, or a wrong noise estimate in `dfdcal measure`): warned about.
NOISE_SCALE_OK = (0.5, 2.0)
#: Shortest posterior run accepted (besides 0 = MAP only): fewer steps cannot hold
#: MIN_CHAIN_TAU autocorrelation times.
MIN_STEPS = 100
#: The models fitted without a parametric family (the best family supplies the camera).
NON_PARAMETRIC = ("measured", "smooth")
#: How `--model auto` chooses (psf.h5 ``chosen_by``).
CHOSEN_BY = (f"highest leave-one-distance-out elpd over the interior calibration distances, "
             f"every family and the smooth model (within {ELPD_TIE_NATS:g} nats: fewest "
             "parameters)")


@dataclass
class FitOutput:
    """What :func:`fit_measurements` returns: the psf.h5 record plus objects for the plots."""

    record: PSFRecord
    likelihood: Likelihood            # of the fitted (or, for `measured`, the camera) family
    map: MapResult
    posterior: Posterior | None = None
    report: list[str] = field(default_factory=list)


def _check_options(model, n_steps, global_algorithm, local_algorithm):
    if model not in ("auto",) + FAMILY_NAMES + NON_PARAMETRIC:
        raise InputError(f"--model {model!r}: choose auto, {', '.join(FAMILY_NAMES)}, measured "
                         "or smooth")
    for name, value, allowed in (("global algorithm", global_algorithm, GLOBAL_ALGORITHMS),
                                 ("local algorithm", local_algorithm, LOCAL_ALGORITHMS)):
        if value not in allowed:
            raise InputError(f"{name} {value!r}: choose one of {', '.join(allowed)}")
    if n_steps != 0 and n_steps < MIN_STEPS:
        raise InputError(f"--steps {n_steps}: use 0 (MAP only) or at least {MIN_STEPS} (more "
                         f"than {MIN_CHAIN_TAU} autocorrelation times are needed for a converged "
                         "chain)")


def edges_n_points(fits) -> int:
    """LSF samples of the fitted edges (the N of BIC)."""
    return next(iter(fits.values()))[0].n_points


def _warnings(chosen: str, mp: MapResult) -> list[str]:
    """MAP parameters on their prior bound, and a noise scale outside NOISE_SCALE_OK."""
    warns = [f"MAP of {chosen} is at the prior bound of {p}: the data push it outside its prior "
             "box (check the manifest's nominal camera, or the model family)"
             for p in mp.at_bound]
    noise = math.exp(mp.log_s)
    if not NOISE_SCALE_OK[0] < noise < NOISE_SCALE_OK[1]:
        warns.append(f"noise scale {noise:.2f}: the measured lsf_sigma "
                     f"{'under' if noise > 1 else 'over'}estimates the scatter about the model by "
                     f"{noise:.2f}x (model misfit or a wrong noise estimate in `dfdcal measure`)")
    return warns


def _residuals(lik: Likelihood, mp: MapResult) -> list[dict]:
    """Per-edge chi2 and normalized residuals (y - m) / (s sigma) at the MAP."""
    s = math.exp(mp.log_s)
    out = []
    for e, (m, _) in enumerate(lik.per_edge(mp.theta)):
        r = (lik.edges.y[e] - m) / (s * lik.edges.sigma[e])
        out.append({"capture": lik.edges.capture[e], "edge": lik.edges.edge_index[e],
                    "distance_m": float(lik.edges.distance_m[e]),
                    "f_number": float(lik.edges.camera.f_numbers[lik.edges.f_index[e]]),
                    "chi2": float(np.sum(r * r)), "n_samples": int(r.size),
                    "shift_px": float(lik.shifts[e]), "normalized": r})
    return out


def _sample(out: FitOutput, n_walkers, n_steps, seed, progress) -> None:
    """The emcee posterior of the chosen family (offsets marginalized), into ``out``."""
    lik, mp, rec = out.likelihood, out.map, out.record
    lik_post = Likelihood(lik.edges, lik.family, lik.prior, near_theta=mp.theta)
    lik_post.set_shifts(lik.shifts)
    lik_post.marginalize_shifts()
    post = sample_posterior(lik_post, mp, n_walkers, n_steps, seed, progress)
    rec.samples, rec.sample_noise_scale = post.samples[:, :-1], np.exp(post.samples[:, -1])
    rec.sample_log_prob = post.log_prob
    w = waic(lik_post, post.samples, seed=seed)
    next(r for r in rec.comparison if r["family"] == lik.family.name)["waic"] = w
    rec.diagnostics.update(sampler=SAMPLER, n_walkers=post.n_walkers,
                           n_steps=post.n_steps, burn_in=post.burn_in, thin=post.thin,
                           acceptance_fraction=post.acceptance_fraction, converged=post.converged,
                           message=post.message, tau=post.tau, ess=post.ess, waic=w)
    out.report.append(f"emcee: {post.n_walkers} walkers x {post.n_steps} steps, acceptance "
                      f"{post.acceptance_fraction:.2f}, tau max {np.max(post.tau):.1f}, "
                      f"min ESS {np.min(post.ess):.0f}, WAIC {w:.1f}")
    out.report.append(post.message)
    if not post.converged:
        rec.warnings.append(post.message)
    out.posterior = post


def _with_smooth(fits, candidates, camera: str, n_points: int):
    """`--model auto`'s comparison with the `smooth` model (on the ``camera`` family's
    camera) among the ``candidates``, on the interior calibration distances
    (dfdcal.fit.compare): (rows, chosen name, distances, its SmoothTable); None when no
    distance is interior for both apertures (the smooth model cannot be scored)."""
    lik, mp = fits[camera]
    candidate, table = smooth_candidate(lik, mp.theta)
    inner = candidate.score().distances_m
    if not len(inner):
        return None
    return (*compare(candidates + [candidate], n_points, inner), inner, table)


def _measured(out: FitOutput, chosen: str, smooth=None) -> None:
    """Turn ``out`` into the `measured` or `smooth` model (``out.record.family``), with the
    ``chosen`` family's camera (``smooth``: its SmoothTable, if already made)."""
    lik, mp, rec = out.likelihood, out.map, out.record
    rec.param_names, rec.map_theta = param_names(lik.family)[:4], mp.theta[:4]
    rec.family_config = {"camera_family": chosen}
    if rec.family == "smooth":
        # the whole family, not only its camera: its OTF above Nyquist (optics.surface)
        rec.param_names, rec.map_theta = param_names(lik.family), mp.theta.copy()
        rec.family_config |= lik.family.config()
        rec.smooth = smooth_table(lik, mp.theta) if smooth is None else smooth
        rec.diagnostics.update(sampler="bootstrap over the edges of each setting, surfaces "
                               "refitted", converged=True, message="non-parametric")
        out.report += describe_smooth(rec.smooth, chosen)
        return
    rec.diagnostics.update(sampler="bootstrap over the edges of each setting", converged=True,
                           message="non-parametric: posterior draws resample edges")
    out.report.append(f"measured model: {len(rec.measured.distances_m)} settings, blur-radius "
                      f"interpolation with the {chosen} camera")


def fit_measurements(ms: MeasurementSet, model: str = "auto", n_walkers: int = 16,
                     n_steps: int = 2500, seed: int = 0, global_algorithm: str = "GN_CRS2_LM",
                     local_algorithm: str = "LN_BOBYQA", wavelength_m: float | None = None,
                     progress: Progress | None = None, source: str = "measurements") -> FitOutput:
    """Fit ``model`` ('auto' = every parametric family and the `smooth` model, keep the
    highest elpd of the leave-one-distance-out LOO) to all used edges.

    MAP (global then local nlopt) for each candidate family, grouped PSIS-LOO comparison
    (dfdcal.fit.compare) over every calibration distance, whose best family is the camera of
    the non-parametric models; for 'auto' the comparison again with the `smooth` model, on
    the interior distances (:func:`_with_smooth`). Then the emcee posterior of the chosen
    family (skipped when n_steps == 0). For ``model='measured'`` (or 'smooth') the best
    family supplies the camera for blur-radius interpolation (the reduced frequency) and
    the measured LSFs become the model (posterior: bootstrap over edges). ``progress``
    receives the emcee steps (dfdcal.progress).
    """
    _check_options(model, n_steps, global_algorithm, local_algorithm)
    t0 = time.perf_counter()
    edges = collect_edges(ms, source)
    kw = {} if wavelength_m is None else {"wavelength_m": wavelength_m}
    names = FAMILY_NAMES if model in ("auto",) + NON_PARAMETRIC else (model,)
    fits = {}
    for name in names:
        fam = get_family(name, **kw).for_camera(ms.camera)
        prior = Prior.for_family(fam, ms.camera)
        check_coverage(edges, source, len(prior.names) + 1)
        lik = Likelihood(edges, fam, prior)
        fits[name] = (lik, find_map(lik, global_algorithm, local_algorithm, seed))
    candidates = [family_candidate(lk, m, seed) for lk, m in fits.values()]
    comparison, camera = compare(candidates, edges_n_points(fits))
    distances, smooth = distance_groups(edges)[0], None
    picked = camera if model == "auto" else model
    if model == "auto" and (joint := _with_smooth(fits, candidates, camera,
                                                  edges_n_points(fits))) is not None:
        comparison, picked, distances, smooth = joint
    chosen = camera if picked in NON_PARAMETRIC else picked
    lik, mp = fits[chosen]
    rec = PSFRecord(family=picked,
                    param_names=param_names(lik.family), map_theta=mp.theta,
                    noise_scale=math.exp(mp.log_s),
                    nominal_camera=ms.camera, family_config=lik.family.config(),
                    chosen_by=f"auto: {CHOSEN_BY}" if model == "auto" else "user",
                    log_likelihood=mp.log_like, log_posterior=mp.log_post, comparison=comparison,
                    residuals=_residuals(lik, mp), warnings=_warnings(chosen, mp),
                    capture=ms.settings, measurements_content_sha256=ms.content_sha256)
    rec.comparison_distances_m = distances
    rec.diagnostics = {
        "global_algorithm": global_algorithm, "local_algorithm": local_algorithm,
        "map_evaluations": int(sum(m.evaluations for _, m in fits.values())), "seed": int(seed),
        "priors": "; ".join(lik.prior.describe() + [NOISE_PRIOR_TEXT])}
    out = FitOutput(rec, lik, mp, None, describe(comparison))
    # the measured LSFs of every setting: the model of `measured`, the camera of `smooth`, the misfit evidence of a
    # parametric family (dfdcal.table.depth_sigma)
    rec.measured = measured_table(lik, mp.theta)
    if picked in NON_PARAMETRIC:
        _measured(out, chosen, smooth)
    elif n_steps > 0:
        _sample(out, n_walkers, n_steps, seed, progress)
    else:
        rec.diagnostics.update(sampler="none (--steps 0)", converged=False,
                               message="no posterior sampled")
    rec.diagnostics["seconds"] = time.perf_counter() - t0
    out.report.insert(0, f"chosen family: {rec.family}"
                      + (f" ({CHOSEN_BY})" if model == "auto" else ""))
    return out


def fit_file(measurements_path, output_path, model="auto", n_walkers=16, n_steps=2500, seed=0,
             global_algorithm="GN_CRS2_LM", local_algorithm="LN_BOBYQA", wavelength_m=None,
             command_line="", progress: Progress | None = None) -> FitOutput:
    """`dfdcal fit`: read measurements.h5, fit, write psf.h5 atomically; returns the fit
    (draw it with :func:`dfdcal.plots.fit.write_plots`)."""
    ms = read_measurements(measurements_path)
    out = fit_measurements(ms, model, n_walkers, n_steps, seed, global_algorithm, local_algorithm,
                           wavelength_m, progress, source=str(measurements_path))
    write_psf_file(output_path, out.record, measurements_path, command_line)
    return out
