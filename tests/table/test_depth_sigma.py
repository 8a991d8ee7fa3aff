"""The table's depth uncertainty (/depth_sigma_m): PSF posterior samples and model misfit."""

import json

import numpy as np

from dfdcal.fit.run import fit_measurements
from dfdcal.io.psffile import read_psf_file, write_psf_file
from dfdcal.optics.camera import REFERENCE_CAMERA, Camera, inverse_spaced
from dfdcal.optics.lens import ThinLens
from dfdcal.simulate.lenses import simulated_lens
from dfdcal.simulate.measurements import simulate_measurements
from dfdcal.table.build import build_table
from dfdcal.table.depth_sigma import misfit_sigma
from dfdcal.table.request import TableRequest, build_table_file

LENS = ThinLens(REFERENCE_CAMERA, 0.5)


def test_depth_sigma_follows_a_focus_distance_posterior():
    """Posterior lenses focused at D_f +- delta: eq. (7) R ~ (1/D - 1/D_f), so a point at D
    looks like one at 1/D' = 1/D -+ delta / D_f^2, i.e. |D' - D| = D^2 delta / D_f^2."""
    cams = [Camera(0.05, 1.0 + s, 12e-6, (2.0, 1.3)) for s in (-0.01, 0.01)]
    post = [ThinLens(c, 0.5) for c in cams]
    t = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=post)
    inner = slice(2, -2)                                   # ends of the table clip the estimate
    expected = t.depth_m**2 * 0.01 / 1.0**2
    assert np.allclose(t.depth_sigma_m[inner], expected[inner], rtol=0.25)
    same = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=[LENS])
    assert np.all(same.depth_sigma_m == 0)


class _Calibrated:
    """A lens standing for the measured LSFs of some calibration distances (the interface
    dfdcal.table.depth_sigma.misfit_errors uses: camera, psf, distances_m)."""

    def __init__(self, lens, distances_m):
        self.camera, self.psf, self.distances_m = lens.camera, lens.psf, np.asarray(distances_m)


def _focused(delta):
    return ThinLens(Camera(0.05, 1.0 + delta, 12e-6, (2.0, 1.3)), 0.5)


CAL = np.array([0.86, 0.88, 0.90, 0.92])


def test_misfit_of_a_model_focused_wrong_is_its_depth_bias():
    """The measured LSFs come from a lens focused at D_f + delta, the table from the model
    at D_f: a point at D is found at 1/D' = 1/D - delta / D_f^2 (eq. 7, as in the posterior
    test), a bias the posterior of the model (here: none) cannot see."""
    delta = 0.01
    measured = _Calibrated(_focused(delta), CAL)
    t = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=[LENS],
                    measured_lens=measured)
    inner = slice(2, -2)
    expected = t.depth_m**2 * delta / 1.0**2
    assert np.allclose(t.depth_sigma_m[inner], expected[inner], rtol=0.25)
    assert json.loads(t.provenance["parameters"])["depth_sigma_misfit"] is True
    # the model's own LSFs as the measurement: no misfit
    same = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=[LENS],
                       measured_lens=_Calibrated(LENS, CAL))
    assert np.all(same.depth_sigma_m[inner] < 0.05 * expected[inner])


def test_the_noise_of_the_measured_mean_is_removed_from_the_misfit():
    """Resamples of the measurement focused at D_f + delta -+ eps scatter the error by
    +-D^2 eps / D_f^2, a variance (ddof 1) of 2 (D^2 eps)^2: the bias left is
    sqrt(delta^2 - 2 eps^2) D^2 / D_f^2."""
    delta, eps = 0.01, 0.005
    t = build_table(LENS, 0.86, 0.92, entries=13, kernel_size=15, posterior_lenses=[LENS])
    prof, h3, m = t.h3_profile.astype(float), t.h3.astype(float), t.h1.shape[-1]
    resamples = [_Calibrated(_focused(delta + s), CAL) for s in (-eps, eps)]
    sigma = misfit_sigma(LENS, _Calibrated(_focused(delta), CAL), t.depth_m, prof, h3, m,
                         resamples)
    inner = slice(2, -2)
    expected = t.depth_m**2 * np.sqrt(delta**2 - 2 * eps**2)
    assert np.allclose(sigma[inner], expected[inner], rtol=0.25)
    assert misfit_sigma(LENS, _Calibrated(LENS, [1.2]), t.depth_m, prof, h3, m) is None


def test_sigma_grows_when_the_family_cannot_represent_the_lens(tmp_path):
    """A pillbox fitted to a lens with 1.5 waves of spherical aberration: its posterior is
    narrow (it shrinks with the data, ~0.1 mm here) while the table misreads the measured
    LSFs by millimetres; the misfit term dominates /depth_sigma_m."""
    lens = simulated_lens(REFERENCE_CAMERA, "sa+1.5")
    ms = simulate_measurements(lens, inverse_spaced(0.80, 0.95, 5), edges_per_capture=3)
    write_psf_file(tmp_path / "psf.h5", fit_measurements(ms, "pillbox", n_steps=100).record)
    full = build_table_file(TableRequest(str(tmp_path / "psf.h5"), str(tmp_path / "t.h5"), 0.80,
                                         0.95, entries=16, posterior_samples=8))
    psf = read_psf_file(tmp_path / "psf.h5")
    posterior = build_table(psf.lens, 0.80, 0.95, entries=16,
                            posterior_lenses=psf.posterior_lenses(8, 0)).depth_sigma_m
    misfit = np.sqrt(np.maximum(full.depth_sigma_m**2 - posterior**2, 0.0))
    assert np.median(misfit) > 3 * np.median(posterior), (misfit, posterior)
    assert np.all(full.depth_sigma_m >= posterior)
