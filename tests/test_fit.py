"""`dfdcal fit`: recovery of the generating lens, model comparison, posterior honesty, bad input.

Test inputs are MeasurementSets whose LSFs are lens.psf(d, f).lsf(x, angle) of a known lens
plus Gaussian noise of known lsf_sigma (dfdcal.fit.run.simulate_measurements).
"""

import hashlib

import numpy as np
import pytest

from dfdcal.cli import main
from dfdcal.errors import InputError
from dfdcal.fit.run import Prior, fit_measurements, simulate_measurements
from dfdcal.optics.lens import GaussianLens, RimLens, ThinLens
from dfdcal.io.measurements import write_measurements
from dfdcal.optics.families import blur_radius_px, get_family, make_lens
from dfdcal.optics.camera import REFERENCE_CAMERA as NOMINAL
from dfdcal.optics.camera import Camera, inverse_spaced
from dfdcal.io.psffile import read_psf_file

PITCH = NOMINAL.pixel_pitch_m
# truth off the nominal camera: F +1 %, focus +2 %, f-numbers -2.5 % / +2.3 %
TRUE_CAM = Camera(0.0505, 1.02, PITCH, (1.95, 1.33))
DISTANCES = inverse_spaced(0.80, 0.95, 5)


def small_set(lens, nominal=NOMINAL, distances=DISTANCES, edges=3, seed=0):
    return simulate_measurements(lens, distances, nominal=nominal, edges_per_capture=edges,
                                 noise=0.002, seed=seed)


def radii(theta, distances, pitch=PITCH):
    return np.array([blur_radius_px(theta[0], theta[1], theta[2 + i], distances, pitch)
                     for i in (0, 1)])


# small pixels at f/8 and f/5.6: Airy radius 1.22 lambda f / p = 1.8 px, comparable to the blur
DIFF_NOMINAL = Camera(0.025, 1.0, 3e-6, (8.0, 5.6))
DIFF_TRUE = make_lens(get_family("diffraction"), [0.0252, 1.01, 7.8, 5.7], 3e-6)

CASES = {
    "pillbox": (ThinLens(TRUE_CAM), NOMINAL),
    "gauss": (GaussianLens(TRUE_CAM), NOMINAL),
    "pillbox-gauss": (ThinLens(TRUE_CAM, sigma_px=0.6, sigma_per_px=0.04), NOMINAL),
    "diffraction": (DIFF_TRUE, DIFF_NOMINAL),
}


@pytest.fixture(scope="module", params=list(CASES))
def auto_fit(request):
    lens, nominal = CASES[request.param]
    out = fit_measurements(small_set(lens, nominal), model="auto", n_steps=0, progress=False)
    return request.param, lens, nominal, out


def test_model_comparison_picks_the_generating_family(auto_fit):
    family, _, _, out = auto_fit
    assert out.record.family == family, out.report
    assert out.record.chosen_by.startswith("auto")
    bics = {r["family"]: r["delta_bic"] for r in out.record.comparison}
    assert bics[family] == 0 and all(v > 10 for k, v in bics.items() if k != family)


def test_map_recovers_the_generating_lens(auto_fit):
    family, lens, nominal, out = auto_fit
    theta = out.record.map_theta
    true = np.array([lens.camera.focal_length_m, lens.camera.focus_distance_m,
                     *lens.camera.f_numbers])
    # identified: the blur radius at every calibration distance (noise-limited precision of a
    # few 0.01 % here) within 0.3 % + 0.02 px, and the focus distance (the common zero of
    # both blur lines, eq. 7) within 0.5 %
    np.testing.assert_allclose(radii(theta, DISTANCES, nominal.pixel_pitch_m),
                               radii(true, DISTANCES, nominal.pixel_pitch_m), rtol=3e-3, atol=0.02)
    assert theta[1] == pytest.approx(true[1], rel=5e-3)
    # degenerate along F^2 / f = const: only the priors (F 2 %, f 5 %) place the MAP on it,
    # so F and the f-numbers are recovered to about one prior sd of the truth's offset
    assert theta[0] == pytest.approx(true[0], rel=0.025)
    np.testing.assert_allclose(theta[2:4], true[2:4], rtol=0.05)
    assert 0.8 < out.record.noise_scale < 1.25      # the measured lsf_sigma is right
    if family == "pillbox-gauss":
        assert theta[4] == pytest.approx(0.6, abs=0.1)
        assert theta[5] == pytest.approx(0.04, abs=0.01)


def test_fitted_lens_reproduces_the_lsfs(auto_fit):
    family, lens, nominal, out = auto_fit
    fitted = make_lens(get_family(family), out.record.map_theta, nominal.pixel_pitch_m,
                       nominal.f_numbers)
    x = np.arange(-25, 25.01, 0.25)
    for f_nom, f_true in zip(nominal.f_numbers, lens.camera.f_numbers):
        a, b = fitted.psf(0.87, f_nom).lsf(x), lens.psf(0.87, f_true).lsf(x)
        assert np.max(np.abs(a - b)) < 0.02 * np.max(b)


def test_posterior_is_reproducible_and_reports_diagnostics():
    ms = small_set(ThinLens(TRUE_CAM), edges=2)
    runs = [fit_measurements(ms, model="pillbox", n_walkers=12, n_steps=200, seed=3, progress=False)
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0].record.samples, runs[1].record.samples)
    d = runs[0].record.diagnostics
    assert 0.1 < d["acceptance_fraction"] < 0.9
    assert np.all(np.isfinite(d["tau"])) and np.all(d["ess"] > 0)
    # 160 kept steps cannot be 50 autocorrelation times: refused, with the fix
    assert d["converged"] is False
    assert "NOT converged" in d["message"] and "--steps" in d["message"]
    assert any("NOT converged" in w for w in runs[0].record.warnings)
    other = fit_measurements(ms, model="pillbox", n_walkers=12, n_steps=200, seed=4, progress=False)
    assert not np.array_equal(other.record.samples, runs[0].record.samples)


def test_small_coverage_of_the_blur_credible_interval():
    """5 sets with the truth drawn from the prior: the 95 % interval of the blur radius at a
    held-out distance must contain it in at least 4 (binomial P(<= 3 | 0.95) = 2 %), and
    (mean - truth) / sd must look like a unit normal (rms between 0.4 and 2). The full
    benchmark is benchmarks/fit_coverage.py."""
    fam = get_family("pillbox")
    prior = Prior.for_family(fam, NOMINAL)
    cal = inverse_spaced(0.80, 0.95, 4)
    held = 2.0 / (1.0 / cal[1] + 1.0 / cal[2])
    hits, z = 0, []
    for k in range(5):
        rng = np.random.default_rng(50 + k)
        theta = prior.center[:4] + prior.sd[:4] * np.clip(rng.normal(size=4), -2, 2)
        truth = ThinLens(Camera(theta[0], theta[1], PITCH, (theta[2], theta[3])))
        out = fit_measurements(small_set(truth, distances=cal, edges=2, seed=k), model="pillbox",
                               n_walkers=12, n_steps=700, seed=k, progress=False)
        s = out.record.samples
        r = np.abs(blur_radius_px(s[:, 0], s[:, 1], s[:, 3], held, PITCH))
        r_true = abs(truth.camera.blur_radius_px(held, theta[3]))
        lo, hi = np.percentile(r, [2.5, 97.5])
        hits += lo <= r_true <= hi
        z.append((r.mean() - r_true) / r.std())
    assert hits >= 4
    assert 0.4 < np.sqrt(np.mean(np.square(z))) < 2.0


def test_measured_model_from_a_lens_outside_the_families(tmp_path):
    truth = RimLens(TRUE_CAM, rim_weight=0.4)
    ms = small_set(truth)
    write_measurements(tmp_path / "m.h5", ms)
    out = fit_measurements(ms, model="measured", n_steps=0, progress=False)
    assert out.record.family == "measured"
    from dfdcal.io.psffile import write_psf_file
    write_psf_file(tmp_path / "psf.h5", out.record, tmp_path / "m.h5", "test")
    psf = read_psf_file(tmp_path / "psf.h5")
    # the MTF along the edge normal, at a calibration distance and half-way (in 1/D) between
    # two: within 0.02 up to 0.5 cy/px (the noise of the 3-edge mean MTF is ~0.005)
    rho = np.linspace(0, 0.5, 26)
    for d in (DISTANCES[1], 2 / (1 / DISTANCES[1] + 1 / DISTANCES[2])):
        for f_nom, f_true in zip(NOMINAL.f_numbers, TRUE_CAM.f_numbers):
            np.testing.assert_allclose(psf.lens.psf(d, f_nom).mtf(rho),
                                       truth.psf(d, f_true).mtf(rho, np.radians(5)), atol=0.02)
    a, b = psf.posterior_lenses(2, seed=1)
    assert a.psf(DISTANCES[0], 2.0).otf(np.array([0.05])) != b.psf(DISTANCES[0], 2.0).otf(np.array([0.05]))


def test_cli_writes_a_psf_file_with_the_reader_api(tmp_path, capsys):
    ms = small_set(ThinLens(TRUE_CAM, sigma_px=0.6, sigma_per_px=0.04), edges=2)
    write_measurements(tmp_path / "m.h5", ms)
    main(["fit", str(tmp_path / "m.h5"), "-o", str(tmp_path / "psf.h5"), "--model",
          "pillbox-gauss", "--walkers", "16", "--steps", "200", "--plots", str(tmp_path / "plots")])
    text = capsys.readouterr()
    assert "chosen family: pillbox-gauss" in text.out and "warning: NOT converged" in text.err
    psf = read_psf_file(tmp_path / "psf.h5")
    assert psf.family == "pillbox-gauss"
    assert psf.source_sha256 == hashlib.sha256((tmp_path / "psf.h5").read_bytes()).hexdigest()
    assert psf.measurements_sha256 == hashlib.sha256((tmp_path / "m.h5").read_bytes()).hexdigest()
    assert "fit" in psf.command_line and psf.param_names[-2:] == ("sigma0_px", "sigma_per_px")
    assert "focal_length_m: normal" in psf.diagnostics["priors"]
    assert psf.camera.f_numbers[0] == pytest.approx(TRUE_CAM.f_numbers[0], rel=0.05)
    assert psf.lens.psf(0.85, 2.0).lsf(np.zeros(1))[0] > 0
    one = [lens.camera.focal_length_m for lens in psf.posterior_lenses(4, seed=7)]
    assert one == [lens.camera.focal_length_m for lens in psf.posterior_lenses(4, seed=7)]
    assert len(set(one)) > 1
    assert len(psf.residuals["chi2"]) == sum(len(c.edges) for c in ms.captures)
    for name in ("lsf_fits.png", "blur_vs_distance.png", "corner.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 1000


def _recamera(ms, camera):
    ms.camera = camera
    return ms


def _with(ms, keep):
    ms.captures = [c for c in ms.captures if keep(c)]
    return ms


@pytest.mark.parametrize("make,message", [
    (lambda: _with(small_set(ThinLens(TRUE_CAM)), lambda c: c.distance_m == DISTANCES[0]),
     "all used edges are at one distance"),
    (lambda: _with(small_set(ThinLens(TRUE_CAM)),
                   lambda c: c.f_number == 2.0 or c.distance_m == DISTANCES[0]),
     "f/1.3 has used edges at 1 distance"),
    (lambda: _recamera(small_set(ThinLens(TRUE_CAM)), Camera(0.05, 1.0, PITCH, (2.8, 1.3))),
     "f_number 2 matches neither camera f-number"),
    (lambda: small_set(ThinLens(TRUE_CAM), distances=DISTANCES[:3], edges=1),
     "6 used edges cannot constrain the 5-parameter model"),
])
def test_bad_input_says_what_to_capture(make, message):
    with pytest.raises(InputError, match=message):
        fit_measurements(make(), model="pillbox", n_steps=0, progress=False)


def test_bad_input_through_the_cli_is_one_line_and_exit_2(tmp_path, capsys):
    ms = _with(small_set(ThinLens(TRUE_CAM)), lambda c: c.distance_m == DISTANCES[0])
    write_measurements(tmp_path / "m.h5", ms)
    with pytest.raises(SystemExit) as e:
        main(["fit", str(tmp_path / "m.h5"), "-o", str(tmp_path / "psf.h5")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "m.h5" in err and "one distance" in err
    assert not (tmp_path / "psf.h5").exists()


def test_prior_bound_is_reported_by_name():
    # the lens's f-numbers are 50 % above the nominal ones: no F inside its +-8 % box can
    # reconcile the measured blur slopes F^2 / f with f inside +-20 %, so the MAP sits on a bound
    truth = ThinLens(Camera(0.05, 1.0, PITCH, (3.0, 1.95)))
    ms = small_set(truth, nominal=Camera(0.05, 1.0, PITCH, (2.0, 1.3)))   # manifest: f/2, f/1.3
    out = fit_measurements(ms, model="pillbox", n_steps=0, progress=False)
    assert any("prior bound of focal_length_m" in w or "prior bound of f_number" in w
               for w in out.record.warnings), out.record.warnings


def test_a_lens_outside_the_family_is_flagged_by_the_noise_scale():
    # a bright rim (spherical aberration) is no pillbox-gauss: the residuals exceed the
    # measured lsf_sigma and the fit says so instead of reporting a clean result
    out = fit_measurements(small_set(RimLens(TRUE_CAM, rim_weight=0.4)), model="pillbox-gauss",
                           n_steps=0, progress=False)
    assert out.record.noise_scale > 2
    assert any("noise scale" in w and "misfit" in w for w in out.record.warnings)


def test_sampling_from_a_map_next_to_a_bound():
    # a pure pillbox fitted as pillbox-gauss: the residual blur goes to its lower bound 0
    out = fit_measurements(small_set(ThinLens(TRUE_CAM), edges=2), model="pillbox-gauss",
                           n_walkers=16, n_steps=100, progress=False)
    assert out.record.map_theta[4] < 0.05
    assert np.all(out.record.samples[:, 4:] >= 0) and len(out.record.samples) > 0


def test_offset_marginalization_keeps_the_posterior_proper():
    """The marginal ln L with the edge offsets integrated out must fall, like the profile
    ln L, far from the data's optimum: by Cauchy-Schwarz each edge's correction is at most
    its own misfit. (A correction linearized at the MAP grew quadratically instead, and on a
    lens outside the family the walkers ran to the prior corners.)"""
    import dfdcal.fit.run as fit
    from dfdcal.optics.lens import AberratedLens

    cal = inverse_spaced(0.79, 0.96, 7)
    ms = simulate_measurements(AberratedLens(TRUE_CAM), cal, nominal=NOMINAL, edges_per_capture=4,
                               seed=2)
    theta = np.asarray(fit_measurements(ms, model="pillbox-gauss", n_steps=0,
                                        progress=False).record.map_theta)
    fam = get_family("pillbox-gauss")
    lik = fit.Likelihood(fit.collect_edges(ms), fam, Prior.for_family(fam, NOMINAL),
                         near_theta=theta)
    fit._refine_shifts(lik, theta)
    corner = np.array([0.046, 0.75, 2.38, 1.556, 0.05, 0.24])   # where the walkers went
    path = theta + np.linspace(0, 1, 6)[:, None] * (corner - theta)
    profile = lik.log_like(path, np.zeros(6))
    lik.marginalize_shifts()
    marginal = lik.log_like(path, np.zeros(6))
    assert np.all(profile[1:] < profile[0] - 1e3)
    assert np.all(marginal[1:] < marginal[0] - 1e3)
