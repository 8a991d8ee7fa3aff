"""The `smooth` model: per aperture one penalized OTF surface over (frequency, 1/D).

Every used edge's LSF, centred (:func:`edge_centres`) and folded about its centre by inverse
variance (:func:`dfdcal.fit.measured.folded_lsf`), becomes a radial OTF slice (eq. 74-77)
read at the reduced frequencies nu / w_s of its setting (dfdcal.optics.surface: w from the
thin-lens blur radius of eq. 7 of the best parametric camera); per setting the mean over
its edges, weighted by the inverse variance of that mean (the scatter of the edges about
it, smoothed over a few nu samples), is the datum G_s(nu) of a cubic P-spline in u = 1/D
with a second-difference penalty (Eilers & Marx 1996). The penalty lam is chosen per
aperture by leave-one-distance-out cross-validation: each interior calibration distance in
turn is left out, the surface refitted from the others predicts its mean OTF, and the score
is the squared depth error that prediction error would cause (:func:`depth_projections`:
the first-order shift of the runtime's eq. 72 root for a natural scene spectrum, below
Nyquist), the loss the table is judged by. Above Nyquist, where an OTF reaches the table's
pixel-sampled kernels only by aliasing, the lens takes the parametric family's OTF
(dfdcal.optics.surface.blend_high_band), so psf.h5 stores that family's whole MAP. The
posterior (dfdcal.io.psffile) is a bootstrap
over the edges of each setting, refitted with the chosen lam and weights.

:func:`held_out_score` gives the same held-out predictive score at the chosen lam, per
interior calibration distance, as a log density in the families' noise model (the edges'
centre offsets integrated out, the noise scale fitted out of fold), and
:func:`smooth_candidate` enters it into `--model auto` (dfdcal.fit.compare) with its
effective degrees of freedom (the trace of the hat matrix) as its parameter count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter, uniform_filter1d

from dfdcal.fit.compare import Candidate, DistanceScore
from dfdcal.fit.edges import DISTANCE_DECIMALS
from dfdcal.fit.likelihood import Likelihood, edge_stride
from dfdcal.fit.measured import (
    CENTRE_TOLERANCE_PX,
    MEASURED_RHO,
    edge_settings,
    energy_halfwidth,
    folded_lsf,
    symmetry_centre,
)
from dfdcal.io.psffile import SmoothTable
from dfdcal.optics.families import blur_radius_px, family_lens, lsf_to_otf, rms_width_px
from dfdcal.optics.surface import (aperture_basis, basis, blend_high_band, normal_matrices,
                                   otf_from_reduced, solve_columns)

#: Candidate penalties (dimensionless, relative to each column's mean weight): from ~1e-3,
#: nearly interpolating, to 1e7, the linear-in-1/D limit for any calibration set.
LAMBDAS = np.logspace(-3.0, 7.0, 21)
#: Reduced-frequency samples per unit of rho * (w_max / w_min): the narrowest setting's OTF
#: is then sampled every 1/32 cy/px (its features are >= 1/4 cy/px wide), the widest finer.
NU_DENSITY = 32
#: Bounds on the number of reduced-frequency samples (memory of the per-column systems).
NU_POINTS = (256, 4096)
#: Width (nu samples) of the moving average of the variance of a setting's mean OTF: the
#: variance from a handful of edges is itself noisy (chi^2 with n-1 dof).
VARIANCE_WINDOW = 9
#: Floor of that variance relative to its largest value per setting: keeps rho = 0 (where
#: every edge is normalized to exactly 1) from an infinite weight.
VARIANCE_FLOOR = 1e-6
#: Beyond a setting's band (rho > 2 cy/px, past the 1/4-px sampling of its LSF) its OTF is
#: taken as 0 with this fraction of its median weight: the surface there is read only at
#: the top of the band, where the taper is ~0, but every column needs two settings to
#: fix the line (the penalty's null space) through them.
BEYOND_BAND_WEIGHT = 1e-3
#: Degree in 1/D of the correction of the family's edge offsets (:func:`edge_centres`):
#: the misfit of a family changes slowly with defocus; three coefficients from ~50-100
#: edges per aperture keep the correction's noise to a few hundredths of a pixel.
CENTRE_DEGREE = 2
#: Fraction of a setting's LSF area inside the support of its kernels (folded_supports).
SUPPORT_ENERGY = 0.999
#: Tolerance (m) matching a setting to a held-out distance: half the rounding step of the
#: calibration distances (dfdcal.fit.edges.DISTANCE_DECIMALS).
DISTANCE_ATOL_M = 0.5 * 10.0**-DISTANCE_DECIMALS
#: Upper frequency (cy/px) of the cross-validation's depth score: a sampled image carries
#: nothing above Nyquist, so the runtime's depth rests on the kernels below it.
IMAGE_BAND = 0.5
#: Power of the scene spectrum |S|^2 ~ rho^-p the depth score weights frequencies by:
#: natural images fall off as 1/f in amplitude (Field 1987, J. Opt. Soc. Am. A 4).
SCENE_SPECTRUM_POWER = 2.0
#: Step of the family's OTF derivative in distance, relative to the distance: the blur
#: changes by ~0.1 % of its radius, far above rounding and well inside the linear range.
DEPTH_STEP = 1e-3
#: Sampling (px) of the common grid the folded LSFs of a setting are averaged on (the
#: measured LSFs' 1/4 px).
SUPPORT_STEP_PX = 0.25


@dataclass(frozen=True)
class ReducedData:
    """Per setting (the likelihood's order) and edge: the inputs of the surfaces."""

    u: np.ndarray            # (n,) 1/D of each setting
    f_index: np.ndarray      # (n,)
    width_px: np.ndarray     # (n,) rms_width_px of the camera's blur radius
    centre_px: np.ndarray    # (E,) each edge's folding centre (edge_centres)
    nu: np.ndarray           # (J,)
    edge_g: np.ndarray       # (E, J) each edge's OTF at rho = nu / w of its setting
    setting: np.ndarray      # (E,)
    mean: np.ndarray         # (n, J) mean over a setting's edges
    weight: np.ndarray       # (n, J) inverse variance of the mean (BEYOND_BAND_WEIGHT past it)


def nu_grid(width_px) -> np.ndarray:
    """Reduced frequencies 0 .. rho_band * w_max, dense enough for the narrowest setting."""
    w = np.asarray(width_px, float)
    band = MEASURED_RHO[-1]
    n = int(np.clip(np.ceil(band * NU_DENSITY * w.max() / w.min()), *NU_POINTS))
    return np.linspace(0.0, band * w.max(), n)


def mean_weights(edge_g, setting, n_settings) -> tuple[np.ndarray, np.ndarray]:
    """Per setting the mean of its edges' OTFs and the inverse of its variance (edge scatter
    / n, smoothed over VARIANCE_WINDOW samples, floored); a setting with a single edge takes
    the pooled per-edge scatter of all settings."""
    means = np.array([edge_g[setting == s].mean(axis=0) for s in range(n_settings)])
    resid = edge_g - means[setting]
    counts = np.bincount(setting, minlength=n_settings)
    pooled = (resid**2).sum(axis=0) / max(len(setting) - n_settings, 1)
    var = np.array([(resid[setting == s] ** 2).sum(axis=0) / (counts[s] - 1)
                    if counts[s] > 1 else pooled for s in range(n_settings)]) / counts[:, None]
    var = uniform_filter1d(var, VARIANCE_WINDOW, axis=1, mode="nearest")
    var = np.maximum(var, VARIANCE_FLOOR * var.max(axis=1, keepdims=True) + np.finfo(float).tiny)
    return means, 1.0 / var


def edge_centres(lik: Likelihood, setting) -> np.ndarray:
    """Each edge's centre for folding: its offset profiled against the parametric family
    (lik.shifts: precise, the dark side's flank locates it) plus, per aperture, a weighted
    polynomial of degree CENTRE_DEGREE in 1/D through the edges' (centre of symmetry -
    offset). A family that misfits the lens biases the offsets by a few tenths of a pixel,
    smoothly with defocus; the centres of symmetry are unbiased but, limited by the noisy
    bright side, scatter by up to 0.25 px per edge, too much to fold about (a folding centre
    off by delta changes a blur of radius R's variance by ~2 delta / R)."""
    ed = lik.edges
    shift = np.asarray(lik.shifts, float)
    gap = np.array([symmetry_centre(ed.x[e], ed.y[e], shift[e])
                    for e in range(ed.n_edges)]) - shift
    u = 1.0 / np.asarray(ed.distance_m, float)
    # polyfit weights are 1 / sd: the scatter of a setting's gaps (a lone edge: no weight)
    spread = np.array([np.std(gap[setting == s]) if np.sum(setting == s) > 1 else np.inf
                       for s in range(setting.max() + 1)])
    weight = 1.0 / np.maximum(spread[setting], CENTRE_TOLERANCE_PX)
    out = shift.copy()
    for a in (0, 1):
        rows = np.flatnonzero(ed.f_index == a)
        w = weight[rows]
        degree = min(CENTRE_DEGREE, len(np.unique(u[rows][w > 0])) - 1)
        if degree >= 0:
            out[rows] += np.polyval(np.polyfit(u[rows], gap[rows], degree, w=w), u[rows])
    return out


def reduced_data(lik: Likelihood, theta) -> ReducedData:
    """Every edge's OTF slice (eq. 74-77) on the reduced-frequency grid of its setting."""
    ed, pitch = lik.edges, lik.pitch
    f_eff = np.where(lik.s_f_index == 0, theta[2], theta[3])
    width = rms_width_px(blur_radius_px(theta[0], theta[1], f_eff, lik.s_distance, pitch))
    nu = nu_grid(width)
    setting = edge_settings(lik)
    band = MEASURED_RHO[-1]
    centre = edge_centres(lik, setting)
    edge_g = np.array([lsf_to_otf(ed.x[e] - centre[e],
                                  folded_lsf(ed.x[e] - centre[e], ed.y[e], ed.sigma[e])[0],
                                  nu / width[setting[e]]) for e in range(ed.n_edges)])
    means, weight = mean_weights(edge_g, setting, len(width))
    inside = nu[None, :] <= band * width[:, None]        # the LSF's 1/4-px sampling band
    beyond = BEYOND_BAND_WEIGHT * np.array([np.median(w[i]) for w, i in zip(weight, inside)])
    return ReducedData(1.0 / lik.s_distance, lik.s_f_index.copy(), width, centre, nu, edge_g,
                       setting,
                       np.where(inside, means, 0.0), np.where(inside, weight, beyond[:, None]))


def folded_supports(lik: Likelihood, data: ReducedData) -> np.ndarray:
    """Half-width (px) of each setting's mean folded LSF holding SUPPORT_ENERGY of its
    area (:func:`dfdcal.fit.measured.energy_halfwidth`). The folded mean's tails are as
    quiet as the dark sides of its edges, so the bound can be tighter on energy than
    `measured`'s per-edge 99.5 %: a kernel cropped at 99.5 % and renormalized is narrower
    than the lens by a few tenths of a px^2 in variance, a depth bias of ~1 mm on the demo."""
    ed = lik.edges
    out = np.zeros(len(data.u))
    for s in range(len(data.u)):
        rows = np.flatnonzero(data.setting == s)
        reach = min(float(np.max(np.abs(ed.x[e] - data.centre_px[e]))) for e in rows)
        x = np.arange(-reach, reach + SUPPORT_STEP_PX / 2, SUPPORT_STEP_PX)
        folded = [np.interp(x, ed.x[e] - data.centre_px[e],
                            folded_lsf(ed.x[e] - data.centre_px[e], ed.y[e], ed.sigma[e])[0])
                  for e in rows]
        # unclipped: the tails' noise then averages out of the area instead of adding to it
        out[s] = energy_halfwidth(x, np.mean(folded, axis=0), SUPPORT_ENERGY)
    return median_supports(out, data.width_px, data.u, data.f_index)


def median_supports(support_px, width_px, u, f_index) -> np.ndarray:
    """Per aperture, support / w replaced by its median over three neighbouring settings in
    1/D: support / w changes slowly with defocus, and the median keeps one setting's noisy
    tail from doubling the kernels (and the runtime's window) of a table. At the ends of the
    range the window mirrors about the end setting (its neighbour counts twice): padding by
    repetition would count an outlying end twice and keep it."""
    out = np.asarray(support_px, float).copy()
    for a in (0, 1):
        rows = np.flatnonzero(f_index == a)
        rows = rows[np.argsort(u[rows])]
        if len(rows) >= 2:
            scaled = median_filter(out[rows] / width_px[rows], size=3, mode="mirror")
            out[rows] = scaled * width_px[rows]
    return out


class _HeldOut:
    """The edges of one setting as a linear map from a predicted OTF on MEASURED_RHO to
    their whitened LSF residuals: LSF(x) = 2 int_0^band H(rho) cos(2 pi rho x) drho (the
    inverse of the projection-slice transform, eq. 74-77, trapezoid rule), and to the
    whitened slopes dLSF/dx that a centre offset of each edge acts through."""

    def __init__(self, lik: Likelihood, edges, centre_px):
        ed = lik.edges
        dr = np.gradient(MEASURED_RHO)
        dr[[0, -1]] *= 0.5
        rows, target, norm, sub, strides, offset = [], [], 0.0, [], [], 0
        for e in edges:
            x = ed.x[e] - centre_px[e]
            rows.append(2.0 * np.cos(2.0 * np.pi * np.outer(x, MEASURED_RHO)) * dr
                        / ed.sigma[e][:, None])
            target.append(ed.y[e] / ed.sigma[e])
            norm -= float(np.sum(np.log(np.sqrt(2.0 * np.pi) * ed.sigma[e])))
            # the families' estimator of the offset terms: every s_e-th sample, weighted s_e
            strides.append(edge_stride(ed.x[e], ed.y[e]))
            sub.append(offset + np.arange(0, x.size, strides[-1]))
            offset += x.size
        self.matrix, self.target = np.concatenate(rows), np.concatenate(target)
        self.n_samples, self.n_edges, self.log_norm = self.target.size, len(strides), norm
        self.sub = np.concatenate(sub)
        self.starts = np.concatenate([[0], np.cumsum([len(s) for s in sub])[:-1]])
        self.strides = np.array(strides, float)
        x = np.concatenate([ed.x[e] - centre_px[e] for e in edges])[self.sub]
        sigma = np.concatenate([ed.sigma[e] for e in edges])[self.sub]
        self.slope = (-4.0 * np.pi * MEASURED_RHO * np.sin(2.0 * np.pi * np.outer(x, MEASURED_RHO))
                      * dr / sigma[:, None])

    def offset_terms(self, H) -> tuple[float, float, float]:
        """(chi2, sum_e g_e^2 / H_e, sum_e ln H_e) of one predicted OTF H (K,): per edge the
        gradient g_e = sum w (y - m) m' and curvature H_e = sum w m'^2 of chi2 in its centre
        offset, the terms of the offsets' Laplace integral in
        :meth:`dfdcal.fit.likelihood.Likelihood.marginalize_shifts`, estimated as there
        from every s_e-th sample weighted by s_e (:func:`dfdcal.fit.likelihood.edge_stride`):
        the subsample inflates g_e^2 by the noise of the skipped samples, about (s_e - 1) / 2
        nats per edge for any model of the same edges, so the two sides share that bias."""
        r = self.target - self.matrix @ H
        d = self.slope @ H
        g = self.strides * np.add.reduceat(r[self.sub] * d, self.starts)
        h = np.maximum(self.strides * np.add.reduceat(d * d, self.starts), np.finfo(float).tiny)
        return float(r @ r), float(np.sum(g * g / h)), float(np.sum(np.log(h)))


def _fold_reduced(data: ReducedData, rows, held, u_range, n_segments, lambdas):
    """Reduced OTF at setting ``held`` from the surfaces fitted without it, per lambda: (L, J)."""
    keep = rows[rows != held]
    B = basis(data.u[keep], u_range, n_segments)
    b_held = basis(data.u[held], u_range, n_segments)
    return np.array([(b_held @ solve_columns(B, data.mean[keep], data.weight[keep], lam))[0]
                     for lam in lambdas])


def _fold_predictions(data: ReducedData, rows, held, u_range, n_segments, lambdas,
                      high_band_otf):
    """OTF on MEASURED_RHO at setting ``held`` predicted by the surfaces fitted without it,
    one per lambda, above Nyquist the family's ``high_band_otf`` (K,) as in the lens: (L, K)."""
    return np.array([blend_high_band(otf_from_reduced(data.nu, G, data.width_px[held],
                                                      MEASURED_RHO), high_band_otf, MEASURED_RHO)
                     for G in _fold_reduced(data, rows, held, u_range, n_segments, lambdas)])


def _edge_otfs(lens, distance_m, f_numbers, rho) -> list[np.ndarray]:
    """The edge OTFs (pixel box along the normal included) of ``lens`` at both apertures."""
    return [lens.psf(distance_m, f).transfer(rho, 0.0) for f in f_numbers]


def depth_projections(lik: Likelihood, theta, data: ReducedData) -> np.ndarray:
    """Per setting s the row p_s (J,) that turns an error r(nu) of its reduced OTF into the
    depth error (m) it causes, p_s @ r, to first order: (n, J).

    The runtime picks the distance D at which K1(D) I2 = K2(D) I1 (eq. 72, in the Fourier
    domain), for images I_a = T_a S of a scene S. An error r of aperture 1's OTF at D shifts
    that root by dD = <r T2, g> / <g, g> (aperture 2: -<r T1, g> / <g, g>), with
    g = T1 dT2/dD - T2 dT1/dD and <a, b> = int a b |S|^2 d^2 rho over the sampled band
    |rho| <= IMAGE_BAND; T_a the best parametric family's edge OTFs (``lik.family`` at
    ``theta``, the pixel box along the edge normal included, as the data have it), close
    enough to the lens for a first-order sensitivity. |S|^2 ~ rho^-SCENE_SPECTRUM_POWER (a
    natural image, Field 1987), so the measure |S|^2 2 pi rho d rho ~ d nu / nu at
    rho = nu / w."""
    nominal = lik.edges.camera.f_numbers
    lens = family_lens(lik.family, theta, lik.pitch, nominal)
    dnu = np.gradient(data.nu)
    out = np.zeros((len(data.u), len(data.nu)))
    for s, (u, a, w) in enumerate(zip(data.u, data.f_index, data.width_px)):
        rho = data.nu / w
        band = (rho > 0) & (rho <= IMAGE_BAND)
        measure = np.where(band, dnu * np.power(np.maximum(data.nu, dnu[0]),
                                                1.0 - SCENE_SPECTRUM_POWER), 0.0)
        d, step = 1.0 / u, DEPTH_STEP / u
        T1, T2 = _edge_otfs(lens, d, nominal, rho)
        (p1, p2), (q1, q2) = (_edge_otfs(lens, d + h, nominal, rho) for h in (step, -step))
        g = (T1 * (p2 - q2) - T2 * (p1 - q1)) / (2.0 * step)
        partner = T2 if a == 0 else -T1
        out[s] = measure * partner * g / max(float(np.sum(measure * g * g)), np.finfo(float).tiny)
    return out


def interior_settings(data: ReducedData, a: int) -> np.ndarray:
    """Settings of aperture ``a`` strictly inside its calibrated range of 1/D: the ones a
    refit without them predicts by interpolation (the smooth lens never extrapolates)."""
    rows = np.flatnonzero(data.f_index == a)
    return rows[(data.u[rows] > data.u[rows].min()) & (data.u[rows] < data.u[rows].max())]


def cross_validate(data: ReducedData, projections, a: int, lambdas=LAMBDAS):
    """Leave-one-distance-out score of aperture ``a`` for every lambda: the sum over its
    interior settings of the squared depth error (m^2) that the surface fitted without each
    would cause there, ``projections`` (:func:`depth_projections`) applied to its error
    against the held-out setting's mean OTF: (L,). All zeros when fewer than 3 distances
    leave no interior one. The loss is the one the table is judged by (the LSFs' chi2 weighs
    every frequency to 2 cy/px alike and chose nearly interpolating surfaces, which pass
    each setting's noise into the table); the held-out mean's own noise adds the same
    amount at every lambda, so the minimum is unbiased."""
    rows = np.flatnonzero(data.f_index == a)
    u_range, n_seg = aperture_basis(data.u[rows])
    score = np.zeros(len(lambdas))
    for s in interior_settings(data, a):
        G = _fold_reduced(data, rows, s, u_range, n_seg, lambdas)
        score += ((data.mean[s][None, :] - G) @ projections[s]) ** 2
    return score


def smooth_table(lik: Likelihood, theta, lambdas=LAMBDAS,
                 data: ReducedData | None = None) -> SmoothTable:
    """The `smooth` model of the used edges: per aperture the surface at the lambda of lowest
    leave-one-distance-out depth error (:func:`cross_validate`; the largest lambda, i.e.
    linear in 1/D, when an aperture has no interior distance to hold out). ``theta``: the best parametric MAP (camera);
    ``data``: its :func:`reduced_data`, if already made."""
    data = reduced_data(lik, theta) if data is None else data
    lambdas = np.asarray(lambdas, float)
    projections = depth_projections(lik, theta, data)
    cv = np.array([cross_validate(data, projections, a, lambdas) for a in (0, 1)])
    lam = np.array([lambdas[int(np.argmin(c))] if np.any(c) else lambdas[-1] for c in cv])
    f_eff = np.where(data.f_index == 0, theta[2], theta[3])
    return SmoothTable(lik.s_distance.copy(), data.f_index, f_eff, data.nu, MEASURED_RHO.copy(),
                       lam, folded_supports(lik, data), data.weight, data.edge_g,
                       data.setting, lambdas, cv)


@dataclass(frozen=True)
class HeldOutScore:
    """Leave-one-distance-out predictive score of a model, one entry per held-out distance,
    in the families' noise model (dfdcal.fit.likelihood with the offsets marginalized).

    ``chi2[i]``: sum over every used edge at ``distance_m[i]`` (both apertures) of
    ((y - m) / lsf_sigma)^2, m the LSF predicted by the model fitted without that distance,
    centred at the model's own edge centre; ``shift_gain[i]`` = sum_e g_e^2 / H_e and
    ``log_curvature[i]`` = sum_e ln H_e, the Laplace integral of each edge's centre offset
    against a flat prior (:meth:`_HeldOut.offset_terms`); ``n_samples[i]`` LSF samples of
    ``n_edges[i]`` edges, ``log_norm[i]`` = -sum ln(sqrt(2 pi) lsf_sigma) over them."""

    distance_m: np.ndarray
    chi2: np.ndarray
    shift_gain: np.ndarray
    log_curvature: np.ndarray
    n_samples: np.ndarray
    n_edges: np.ndarray
    log_norm: np.ndarray

    def log_density(self, noise_scale=1.0) -> np.ndarray:
        """ln p(held-out LSF samples) per distance with the offsets integrated out, exactly
        the marginal ln L of :meth:`dfdcal.fit.likelihood.Likelihood.log_like`:
        -(chi2 - gain) / (2 s^2) - (N - E) ln s - sum ln H_e / 2 + log_norm. A plug-in offset
        (chi2 alone at the fitted centre) would overstate the fit by the offsets' freedom."""
        s = np.asarray(noise_scale, float)
        return (-0.5 * (self.chi2 - self.shift_gain) / s**2
                - (self.n_samples - self.n_edges) * np.log(s)
                - 0.5 * self.log_curvature + self.log_norm)

    def noise_scales(self) -> np.ndarray:
        """The noise scale s for each held-out distance, fitted out of fold: s_i^2 =
        sum_{j != i} (chi2 - gain)_j / sum_{j != i} (N - E)_j, the predictive scatter of the
        other held-out distances (as a family's s comes from data other than the held-out
        group). A single held-out distance has only its own (a plug-in, ~1/2 nat optimistic)."""
        resid, dof = self.chi2 - self.shift_gain, (self.n_samples - self.n_edges).astype(float)
        if len(resid) < 2:
            return np.sqrt(resid / dof)
        return np.sqrt((resid.sum() - resid) / (dof.sum() - dof))

    def elpd(self) -> float:
        """Sum of :meth:`log_density` at :meth:`noise_scales` (higher is better)."""
        return float(np.sum(self.log_density(self.noise_scales())))


def scored_distances(data: ReducedData) -> np.ndarray:
    """The calibration distances interior for both apertures (:func:`interior_settings`):
    the held-out groups the smooth model can be scored on, increasing."""
    inner = [set(np.round(1.0 / data.u[interior_settings(data, a)], DISTANCE_DECIMALS))
             for a in (0, 1)]
    return np.array(sorted(inner[0] & inner[1]))


def held_out_score(lik: Likelihood, theta, lam, data: ReducedData | None = None) -> HeldOutScore:
    """Leave-one-distance-out score of the `smooth` model at penalties ``lam`` (one per
    aperture, e.g. SmoothTable.lam): for every calibration distance that is interior for
    both apertures (:func:`scored_distances`), the surfaces refitted without it predict its
    edges' LSFs (above Nyquist the family's OTF at ``theta``, as the smooth lens has it).
    ``data``: :func:`reduced_data` of ``lik`` at ``theta``, if already made.

    Distances at the ends of the calibrated range are not scored: the smooth model does not
    extrapolate, and a table is built inside the calibrated range. Optimism left in the
    score: lambda was chosen by the same folds (about one parameter per aperture), and the
    reduced-frequency camera ``theta`` and the edge centres' smooth correction
    (:func:`edge_centres`) were fitted with the held-out edges among all the others (a few
    parameters per aperture; the offsets themselves are integrated out). Each is worth about
    half a nat, against thousands of LSF samples per distance.
    """
    data = reduced_data(lik, theta) if data is None else data
    distances = scored_distances(data)
    nominal = lik.edges.camera.f_numbers
    lens = family_lens(lik.family, theta, lik.pitch, nominal)
    terms = np.zeros((6, len(distances)))   # chi2, gain, ln H, samples, edges, log_norm
    for i, d in enumerate(distances):
        for s in np.flatnonzero(np.isclose(1.0 / data.u, d, rtol=0, atol=DISTANCE_ATOL_M)):
            a = data.f_index[s]
            rows = np.flatnonzero(data.f_index == a)
            u_range, n_seg = aperture_basis(data.u[rows])
            held = _HeldOut(lik, np.flatnonzero(data.setting == s), data.centre_px)
            high = lens.psf(1.0 / data.u[s], nominal[a]).transfer(MEASURED_RHO, 0.0)
            H = _fold_predictions(data, rows, s, u_range, n_seg, [lam[a]], high)[0]
            terms[:, i] += (*held.offset_terms(H), held.n_samples, held.n_edges, held.log_norm)
    return HeldOutScore(distances, *terms[:3], terms[3].astype(int), terms[4].astype(int),
                        terms[5])


def effective_dof(data: ReducedData, lam) -> float:
    """Effective number of parameters of the surfaces: the trace of the hat matrix of the
    penalized least squares (Eilers & Marx 1996, sec. 6; Hastie & Tibshirani 1990), summed
    over both apertures and every reduced-frequency column, tr[(B'W B + lam mean(W) D2'D2)^-1
    B'W B] per column. The columns sample nu more finely than the data resolve, so this
    overstates the independent parameters; it ranks the model among the families (a few
    parameters each) all the same."""
    total = 0.0
    for a in (0, 1):
        rows = np.flatnonzero(data.f_index == a)
        u_range, n_seg = aperture_basis(data.u[rows])
        B, W = basis(data.u[rows], u_range, n_seg), data.weight[rows]
        gram = np.einsum("sj,sa,sb->jab", W, B, B)
        total += float(np.trace(np.linalg.solve(normal_matrices(B, W, lam[a]), gram),
                                axis1=1, axis2=2).sum())
    return total


def smooth_candidate(lik: Likelihood, theta) -> tuple[Candidate, SmoothTable]:
    """The `smooth` model as a :class:`dfdcal.fit.compare.Candidate` (its held-out groups are
    :func:`scored_distances`; ``n_params`` its :func:`effective_dof` plus the noise scale),
    and its SmoothTable. ``lik``, ``theta``: the camera family's likelihood (its MAP
    offsets) and MAP, as for :func:`smooth_table`."""
    data = reduced_data(lik, theta)
    table = smooth_table(lik, theta, data=data)
    score = held_out_score(lik, theta, table.lam, data)

    def distance_score() -> DistanceScore:
        n = len(score.distance_m)
        return DistanceScore(score.distance_m, score.log_density(score.noise_scales()),
                             np.full(n, np.nan), np.ones(n, bool),
                             f"exact refits without each of {n} interior calibration distances "
                             "(offsets integrated out, noise scale from the other folds)")

    return Candidate("smooth", effective_dof(data, table.lam) + 1.0, np.nan,
                     distance_score), table


def describe_smooth(table: SmoothTable, camera_family: str) -> list[str]:
    """Report lines: the penalty chosen per aperture and what the cross-validation saw (the
    rms over the held-out distances of the depth error, mm)."""
    lines = [f"smooth model: {len(table.distances_m)} settings, reduced frequency from the "
             f"{camera_family} camera"]
    for a, (lam, cv) in enumerate(zip(table.lam, table.cv_chi2)):
        if not np.any(cv):
            lines.append(f"  aperture {a + 1}: no interior distance to hold out; lambda "
                         f"{lam:.3g} (linear in 1/D)")
            continue
        u = 1.0 / table.distances_m[table.f_index == a]
        held = int(np.sum((u > u.min()) & (u < u.max())))
        mm = 1e3 * np.sqrt(np.asarray(cv) / held)
        lines.append(f"  aperture {a + 1}: lambda {lam:.3g} by leave-one-distance-out depth "
                     f"error {mm.min():.2f} mm rms (nearly interpolating {mm[0]:.2f}, linear "
                     f"in 1/D {mm[-1]:.2f})")
    return lines
