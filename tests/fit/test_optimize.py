"""The MAP (dfdcal.fit.optimize): recovery of the generating lens, parameters on a prior bound."""

import numpy as np
import pytest
from _fit_sets import DISTANCES, PITCH, radii, small_set

from dfdcal.fit.run import fit_measurements
from dfdcal.optics.camera import Camera
from dfdcal.optics.families import family_lens, get_family
from dfdcal.optics.lens import ThinLens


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
    fitted = family_lens(get_family(family), out.record.map_theta, nominal.pixel_pitch_m,
                         nominal.f_numbers)
    x = np.arange(-25, 25.01, 0.25)
    for f_nom, f_true in zip(nominal.f_numbers, lens.camera.f_numbers):
        a, b = fitted.psf(0.87, f_nom).lsf(x), lens.psf(0.87, f_true).lsf(x)
        assert np.max(np.abs(a - b)) < 0.02 * np.max(b)


def test_prior_bound_is_reported_by_name():
    # the lens's f-numbers are 50 % above the nominal ones: no F inside its +-8 % box can
    # reconcile the measured blur slopes F^2 / f with f inside +-20 %, so the MAP sits on a bound
    truth = ThinLens(Camera(0.05, 1.0, PITCH, (3.0, 1.95)))
    ms = small_set(truth, nominal=Camera(0.05, 1.0, PITCH, (2.0, 1.3)))   # manifest: f/2, f/1.3
    out = fit_measurements(ms, model="pillbox", n_steps=0)
    assert any("prior bound of focal_length_m" in w or "prior bound of f_number" in w
               for w in out.record.warnings), out.record.warnings
