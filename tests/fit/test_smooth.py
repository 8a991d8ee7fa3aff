"""The `smooth` model (dfdcal.fit.smooth, dfdcal.optics.surface): penalized OTF surfaces over
(frequency, 1/D), chosen by leave-one-distance-out cross-validation, stored in psf.h5."""

import h5py
import numpy as np
import pytest
from _fit_sets import NOMINAL, TRUE_CAM

from dfdcal.errors import InputError
from dfdcal.fit.edges import collect_edges
from dfdcal.fit.likelihood import Likelihood
from dfdcal.fit.measured import MEASURED_RHO, edge_settings, symmetry_centre
from dfdcal.fit.prior import Prior
from dfdcal.fit.smooth import (
    HeldOutScore,
    _HeldOut,
    depth_projections,
    edge_centres,
    held_out_score,
    median_supports,
    nu_grid,
    reduced_data,
    smooth_table,
)
from dfdcal.io.psffile import PSFRecord, read_psf_file, write_psf_file
from dfdcal.optics.camera import Camera, inverse_spaced
from dfdcal.optics.families import family_lens, get_family, rms_width_px
from dfdcal.optics.lens import RimLens, ThinLens
from dfdcal.optics.surface import HIGH_BAND_CY_PX, SmoothLens, fit_surface
from dfdcal.simulate.measurements import VERTICAL_DEG, simulate_measurements
from dfdcal.table.request import TableRequest, build_table_file

#: Another camera than the paper's: 35 mm focused at 2 m, f/4 and f/2.8, 6 um pixels.
CAM35 = Camera(0.035, 2.0, 6e-6, (4.0, 2.8))


def _theta(cam):
    return np.array([cam.focal_length_m, cam.focus_distance_m, *cam.f_numbers])


def _likelihood(lens, nominal, distances, noise, seed=0, shift_sd_px=0.03):
    ms = simulate_measurements(lens, distances, nominal=nominal, edges_per_capture=3,
                               noise=noise, shift_sd_px=shift_sd_px, seed=seed)
    family = get_family("pillbox")
    return Likelihood(collect_edges(ms), family, Prior.for_family(family, ms.camera))


@pytest.mark.parametrize("lens", [ThinLens(TRUE_CAM, sigma_px=0.6, sigma_per_px=0.04),
                                  RimLens(CAM35, rim_weight=0.4)], ids=["pillbox-gauss", "rim"])
def test_surface_through_exact_otfs_predicts_a_held_out_distance(lens):
    cam = lens.camera
    near, far = (0.80, 0.95) if cam is TRUE_CAM else (1.2, 1.7)
    D = inverse_spaced(near, far, 7)            # equally spaced in 1/D
    f = cam.f_numbers[1]
    w = rms_width_px(cam.blur_radius_px(D, f))
    nu = nu_grid(w)
    G = np.array([lens.psf(d, f).transfer(nu / wi, 0.0) for d, wi in zip(D, w)])
    keep, held = np.arange(7) != 3, 3
    # nearly interpolating penalty, exact data (unit weights): the error at the held-out
    # distance is interpolation error only. Its scale is the chord across the gap,
    # |G(u-) + G(u+) - 2 G(u)| / 2 = h^2 |G_uu| / 2 of the reduced surface; a cubic through
    # smooth data does no worse than that chord
    surface = fit_surface(1 / D[keep], G[keep], np.ones_like(G[keep]), 1e-3, nu)
    smooth = SmoothLens(cam, (surface, surface), np.linspace(0, 2, 513), D, np.ones(7, int),
                        np.full(7, 30.0))
    rho = np.linspace(0, 1.0, 101)
    predicted = smooth.psf(D[held], f).otf(rho)
    exact = lens.psf(D[held], f).transfer(rho, 0.0)
    chord = np.max(np.abs(0.5 * (G[held - 1] + G[held + 1]) - G[held]))
    assert np.max(np.abs(predicted - exact)) <= chord
    # at fixed rho the same chord is far larger (the OTF oscillates in 1/D): this is why the
    # surface lives on the reduced frequency
    fixed = np.array([lens.psf(d, f).transfer(rho, 0.0) for d in D[held - 1:held + 2]])
    assert np.max(np.abs(0.5 * (fixed[0] + fixed[2]) - fixed[1])) > 10 * chord


def test_smooth_lens_takes_the_family_otf_above_nyquist():
    lens = ThinLens(CAM35, sigma_px=0.6, sigma_per_px=0.04)
    D = inverse_spaced(1.2, 1.7, 5)
    f = CAM35.f_numbers[1]
    w = rms_width_px(CAM35.blur_radius_px(D, f))
    nu = nu_grid(w)
    G = np.array([lens.psf(d, f).transfer(nu / wi, 0.0) for d, wi in zip(D, w)])
    surface = fit_surface(1 / D, G, np.ones_like(G), 1.0, nu)
    family = family_lens(get_family("pillbox"), _theta(CAM35), CAM35.pixel_pitch_m)
    args = (CAM35, (surface, surface), np.linspace(0, 2, 513), D, np.ones(5, int),
            np.full(5, 30.0))
    plain, blended = SmoothLens(*args), SmoothLens(*args, high_band=family)
    lo, hi = HIGH_BAND_CY_PX
    # the lens's OTF table is read by a cubic spline, whose every point feels its neighbours
    below, above = np.linspace(0.0, lo - 0.01, 40), np.linspace(hi + 0.01, 1.9, 40)
    d = 0.5 * (D[1] + D[2])
    np.testing.assert_allclose(blended.psf(d, f).otf(below), plain.psf(d, f).otf(below),
                               atol=1e-6)
    # above: the family's OTF, to the cubic interpolation of the lens's 1/256 cy/px table
    np.testing.assert_allclose(blended.psf(d, f).otf(above),
                               family.psf(d, f).transfer(above, 0.0), atol=1e-6)


def test_depth_projections_turn_a_distance_shift_into_that_depth_error():
    """Kernels of distance D + delta labelled D: a scene at D + delta is read as D, a depth
    error of -delta, and the projections of both apertures' OTF errors add up to it. First
    order: the second-order term is ~delta / D = 0.1 % of it."""
    lens = ThinLens(TRUE_CAM, sigma_px=0.6, sigma_per_px=0.04)
    lik = _likelihood(lens, NOMINAL, inverse_spaced(0.80, 0.95, 4), 0.002)
    theta = _theta(TRUE_CAM)
    data = reduced_data(lik, theta)
    P = depth_projections(lik, theta, data)
    family = family_lens(lik.family, theta, lik.pitch, NOMINAL.f_numbers)
    delta = 1e-3
    for d in np.unique(np.round(1.0 / data.u, 6)):
        shift = 0.0
        for s in np.flatnonzero(np.isclose(1.0 / data.u, d)):
            f, rho = NOMINAL.f_numbers[data.f_index[s]], data.nu / data.width_px[s]
            error = (family.psf(d + delta, f).transfer(rho, 0.0)
                     - family.psf(d, f).transfer(rho, 0.0))
            shift += P[s] @ error
        assert shift == pytest.approx(-delta, rel=0.02)


def test_edge_centres_remove_a_smooth_bias_of_the_family_offsets():
    # edges centred at 0 exactly; the "family" offsets biased by 0.2-0.4 px smoothly in 1/D
    lens = RimLens(TRUE_CAM, rim_weight=0.4)
    D = inverse_spaced(0.80, 0.95, 7)
    lik = _likelihood(lens, NOMINAL, D, 0.002, shift_sd_px=0.0)
    u = 1.0 / lik.edges.distance_m
    lik.set_shifts(0.2 + 0.2 * (u - u.min()) / np.ptp(u))
    centre = edge_centres(lik, edge_settings(lik))
    ed = lik.edges
    own = np.array([symmetry_centre(ed.x[e], ed.y[e]) for e in range(ed.n_edges)])
    # a quadratic through n edges per aperture: error ~ sd(centres of symmetry) sqrt(3 / n);
    # 4 of those, which must be well below the 0.2 px bias for the test to tell
    n = ed.n_edges / 2
    tolerance = 4.0 * np.std(own) * np.sqrt(3.0 / n)
    assert tolerance < 0.1
    assert np.max(np.abs(centre)) < tolerance


def test_cross_validation_picks_a_larger_penalty_for_noisier_data():
    lens = RimLens(TRUE_CAM, rim_weight=0.4)
    D = inverse_spaced(0.80, 0.95, 7)
    # almost noiseless LSFs: the held-out depth error is the surface's interpolation error
    # (~0.05 mm), a penalty near interpolating; at 2e-3 per sample (3 edges a setting) the
    # settings' means scatter by ~1 mm of depth, and the linear limit predicts best
    lam = {}
    for noise in (1e-5, 2e-3):
        lik = _likelihood(lens, NOMINAL, D, noise)
        table = smooth_table(lik, _theta(TRUE_CAM))
        lam[noise] = table.lam
        # the choice is an interior minimum of the held-out score or the linear limit
        assert np.all(table.cv_chi2.min(axis=1) <= table.cv_chi2[:, [0, -1]].min(axis=1))
    assert np.all(lam[2e-3] > lam[1e-5])


def test_held_out_score_is_the_likelihood_of_the_held_out_lsfs():
    lens = RimLens(TRUE_CAM, rim_weight=0.4)
    D = inverse_spaced(0.80, 0.95, 6)
    lik = _likelihood(lens, NOMINAL, D, 0.002)
    table = smooth_table(lik, _theta(TRUE_CAM))
    score = held_out_score(lik, _theta(TRUE_CAM), table.lam)
    np.testing.assert_allclose(score.distance_m, D[1:-1], atol=1e-6)   # interior only
    # noise-limited prediction: chi2 per LSF sample within a few tenths of 1 (the chi^2 of
    # the noise alone is 1 +- sqrt(2 / N), N ~ 1e3 per distance); misfit would be >> 1
    assert np.all(score.chi2 / score.n_samples < 2.0)
    # the noise scale of each distance comes from the others' residuals, never its own
    s = score.noise_scales()
    resid, dof = score.chi2 - score.shift_gain, score.n_samples - score.n_edges
    assert s[0] == pytest.approx(np.sqrt(resid[1:].sum() / dof[1:].sum()))
    assert score.elpd() == pytest.approx(np.sum(score.log_density(s)))


def test_held_out_density_is_the_families_marginal_likelihood():
    """The smooth model's held-out density is the families' noise model: fed the true
    lens's transfer function, the LSFs it predicts score what the pillbox likelihood at the
    true parameters scores, offsets integrated out (Likelihood.marginalize_shifts). The two
    LSF paths (cosine sum over the band vs the 1/8-px grid) differ by a fraction of a nat
    per edge; dropping the offsets' Laplace terms (-ln H_e / 2 ~ -4 nats per edge) or
    estimating them otherwise than the families would not."""
    lens = ThinLens(TRUE_CAM)
    lik = _likelihood(lens, NOMINAL, inverse_spaced(0.80, 0.95, 3), 0.002)
    theta = _theta(TRUE_CAM)[None]
    lik.marginalize_shifts()
    family = lik.log_like(theta, np.zeros(1))[0]
    ed, total = lik.edges, 0.0
    angle = np.radians(VERTICAL_DEG)        # the 5-degree class of every edge
    for s, (d, a) in enumerate(zip(lik.s_distance, lik.s_f_index)):
        held = _HeldOut(lik, np.flatnonzero(lik.setting_of_edge == s), np.zeros(ed.n_edges))
        H = lens.psf(d, TRUE_CAM.f_numbers[a]).transfer(MEASURED_RHO * np.cos(angle),
                                                        MEASURED_RHO * np.sin(angle))
        one = HeldOutScore(np.array([d]), *(np.array([v]) for v in held.offset_terms(H)),
                           np.array([held.n_samples]), np.array([held.n_edges]),
                           np.array([held.log_norm]))
        total += one.log_density(1.0)[0]
    assert abs(total - family) < 0.5 * ed.n_edges, (total, family)


def _record(lik, table, cam):
    return PSFRecord(family="smooth", param_names=("focal_length_m", "focus_distance_m",
                                                   "f_number_1", "f_number_2"),
                     map_theta=_theta(cam), noise_scale=1.0, nominal_camera=NOMINAL,
                     family_config={"camera_family": "pillbox"}, smooth=table,
                     residuals=[{"capture": "c", "edge": 0, "distance_m": d, "f_number": 2.0,
                                 "chi2": 1.0, "n_samples": 1, "shift_px": 0.0,
                                 "normalized": np.zeros(1)} for d in (0.80, 0.95)])


def test_psf_file_round_trip_posterior_and_no_extrapolation(tmp_path):
    lens = RimLens(TRUE_CAM, rim_weight=0.4)
    D = inverse_spaced(0.80, 0.95, 5)
    lik = _likelihood(lens, NOMINAL, D, 0.002)
    table = smooth_table(lik, _theta(TRUE_CAM))
    write_psf_file(tmp_path / "psf.h5", _record(lik, table, TRUE_CAM), command_line="test")
    with h5py.File(tmp_path / "psf.h5") as f:
        assert f.attrs["format_version"] == "1.2" and "smooth" in f
    psf = read_psf_file(tmp_path / "psf.h5")
    np.testing.assert_array_equal(psf.smooth.lam, table.lam)
    d, rho = 0.87, np.linspace(0, 0.5, 26)
    for f_nom, f_true in zip(NOMINAL.f_numbers, TRUE_CAM.f_numbers):
        # the MTF between calibration distances: the 3-edge means carry ~0.005 of noise
        np.testing.assert_allclose(psf.lens.psf(d, f_nom).mtf(rho),
                                   lens.psf(d, f_true).mtf(rho, np.radians(5)), atol=0.02)
    a, b = psf.posterior_lenses(2, seed=1)
    again = psf.posterior_lenses(2, seed=1)[0]
    x = np.array([0.05, 0.1])
    assert np.array_equal(a.psf(d, 2.0).otf(x), again.psf(d, 2.0).otf(x))
    assert not np.array_equal(a.psf(d, 2.0).otf(x), b.psf(d, 2.0).otf(x))
    with pytest.raises(ValueError, match="does not extrapolate"):
        psf.lens.psf(0.97, 2.0)
    with pytest.raises(InputError, match="does not extrapolate"):
        build_table_file(TableRequest(str(tmp_path / "psf.h5"), str(tmp_path / "t.h5"),
                                      0.78, 0.95, entries=4))
    assert not (tmp_path / "t.h5").exists()


def test_psf_file_carries_the_family_above_nyquist(tmp_path):
    """A smooth psf.h5 whose /map is its camera family's whole MAP reads back with that
    family's OTF above Nyquist; one with the camera alone (a family of more parameters, as
    written before the blend) keeps the surface over the whole band."""
    lens = RimLens(TRUE_CAM, rim_weight=0.4)
    lik = _likelihood(lens, NOMINAL, inverse_spaced(0.80, 0.95, 4), 0.002)
    table = smooth_table(lik, _theta(TRUE_CAM))
    rec = _record(lik, table, TRUE_CAM)
    write_psf_file(tmp_path / "whole.h5", rec, command_line="test")
    rec.family_config = {"camera_family": "pillbox-gauss"}
    write_psf_file(tmp_path / "camera.h5", rec, command_line="test")
    whole, camera = (read_psf_file(tmp_path / n).lens for n in ("whole.h5", "camera.h5"))
    assert camera.high_band is None
    pillbox = family_lens(get_family("pillbox"), _theta(TRUE_CAM), NOMINAL.pixel_pitch_m,
                          NOMINAL.f_numbers)
    d, above = 0.87, np.linspace(HIGH_BAND_CY_PX[1] + 0.01, 1.9, 20)
    for f in NOMINAL.f_numbers:
        np.testing.assert_allclose(whole.psf(d, f).otf(above),
                                   pillbox.psf(d, f).transfer(above, 0.0), atol=1e-6)


def test_median_supports_reject_a_noisy_tail_at_either_end():
    """support / w of a blur changes slowly with defocus; one setting whose noisy tail
    doubled its support, an end one included, takes a neighbour's ratio."""
    u = np.tile(np.linspace(1 / 0.95, 1 / 0.80, 6), 2)
    f_index = np.repeat([0, 1], 6)
    width = rms_width_px(TRUE_CAM.blur_radius_px(1 / u, np.asarray(TRUE_CAM.f_numbers)[f_index]))
    ratio = 2.5
    support = ratio * width
    noisy = support.copy()
    noisy[[0, 8, 11]] *= 2.0                       # the far end, an interior, the near end
    np.testing.assert_allclose(median_supports(noisy, width, u, f_index), support)
