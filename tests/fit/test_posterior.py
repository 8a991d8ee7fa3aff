"""The emcee posterior (dfdcal.fit.posterior): reproducible, honest about convergence, covering."""

import numpy as np
from _fit_sets import NOMINAL, PITCH, TRUE_CAM, small_set

from dfdcal.fit.prior import Prior
from dfdcal.fit.run import fit_measurements
from dfdcal.optics.camera import Camera, inverse_spaced
from dfdcal.optics.families import blur_radius_px, get_family
from dfdcal.optics.lens import ThinLens


def test_posterior_is_reproducible_and_reports_diagnostics():
    ms = small_set(ThinLens(TRUE_CAM), edges=2)
    calls = []
    runs = [fit_measurements(ms, model="pillbox", n_walkers=12, n_steps=200, seed=3,
                             progress=p) for p in (None, lambda *a: calls.append(a))]
    np.testing.assert_array_equal(runs[0].record.samples, runs[1].record.samples)
    # the callback sees every step and changes nothing
    assert calls[0] == (1, 200, "emcee pillbox") and calls[-1] == (200, 200, "emcee pillbox")
    assert len(calls) == 200
    d = runs[0].record.diagnostics
    assert 0.1 < d["acceptance_fraction"] < 0.9
    assert np.all(np.isfinite(d["tau"])) and np.all(d["ess"] > 0)
    # 160 kept steps cannot be 50 autocorrelation times: refused, with the fix
    assert d["converged"] is False
    assert "NOT converged" in d["message"] and "--steps" in d["message"]
    assert any("NOT converged" in w for w in runs[0].record.warnings)
    other = fit_measurements(ms, model="pillbox", n_walkers=12, n_steps=200, seed=4)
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
                               n_walkers=12, n_steps=700, seed=k)
        s = out.record.samples
        r = np.abs(blur_radius_px(s[:, 0], s[:, 1], s[:, 3], held, PITCH))
        r_true = abs(truth.camera.blur_radius_px(held, theta[3]))
        lo, hi = np.percentile(r, [2.5, 97.5])
        hits += lo <= r_true <= hi
        z.append((r.mean() - r_true) / r.std())
    assert hits >= 4
    assert 0.4 < np.sqrt(np.mean(np.square(z))) < 2.0


def test_sampling_from_a_map_next_to_a_bound():
    # a pure pillbox fitted as pillbox-gauss: the residual blur goes to its lower bound 0
    out = fit_measurements(small_set(ThinLens(TRUE_CAM), edges=2), model="pillbox-gauss",
                           n_walkers=16, n_steps=100)
    assert out.record.map_theta[4] < 0.05
    assert np.all(out.record.samples[:, 4:] >= 0) and len(out.record.samples) > 0
