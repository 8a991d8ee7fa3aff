"""The non-parametric `measured` model (dfdcal.fit.measured) from a lens outside the families."""

import numpy as np
from _fit_sets import DISTANCES, NOMINAL, TRUE_CAM, small_set

from dfdcal.fit.measured import energy_halfwidth
from dfdcal.fit.run import fit_measurements
from dfdcal.io.measurements import write_measurements
from dfdcal.io.psffile import read_psf_file, write_psf_file
from dfdcal.optics.lens import RimLens
from dfdcal.optics.psf import Pillbox


def test_measured_model_from_a_lens_outside_the_families(tmp_path):
    truth = RimLens(TRUE_CAM, rim_weight=0.4)
    ms = small_set(truth)
    write_measurements(tmp_path / "m.h5", ms)
    out = fit_measurements(ms, model="measured", n_steps=0)
    assert out.record.family == "measured"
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


def test_energy_halfwidth_of_a_pillbox_lsf_is_its_radius():
    x = np.arange(-60, 60, 0.25)
    R = 20.0
    # 99.5 % of a semicircle's area lies within |x| < 0.975 R; the pixel box adds < 0.5 px
    hw = energy_halfwidth(x, Pillbox(R).lsf(x)) - 1.0
    assert 0.965 * R < hw < 0.975 * R + 0.5
