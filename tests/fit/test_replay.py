"""A written fit replayed from measurements.h5 + psf.h5 (dfdcal.fit.replay): the same
likelihood, offsets and posterior as the fit that wrote it, without fitting again."""

import numpy as np
import pytest
from _fit_sets import TRUE_CAM, small_set

from dfdcal.errors import InputError
from dfdcal.fit.replay import replay_fit
from dfdcal.fit.run import fit_file
from dfdcal.io.measurements import read_measurements, write_measurements
from dfdcal.io.psffile import PSFRecord, SmoothTable, read_psf_file, write_psf_file
from dfdcal.optics.lens import GaussianLens


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    write_measurements(d / "m.h5", small_set(GaussianLens(TRUE_CAM)))
    out = fit_file(d / "m.h5", d / "psf.h5", "gauss", n_walkers=12, n_steps=100, seed=1)
    return d, out


def test_replayed_fit_has_the_written_residuals_and_posterior(written):
    """Per edge, chi2 of the replayed likelihood at the stored MAP and offsets equals the
    chi2 the fit stored (same data, model and offsets: equal to rounding)."""
    d, fitted = written
    psf = read_psf_file(d / "psf.h5")
    out = replay_fit(read_measurements(d / "m.h5"), psf)
    s = psf.noise_scale
    chi2 = []
    for e, (m, _) in enumerate(out.likelihood.per_edge(out.map.theta)):
        r = (out.likelihood.edges.y[e] - m) / (s * out.likelihood.edges.sigma[e])
        chi2.append(float(np.sum(r * r)))
    np.testing.assert_allclose(chi2, psf.residuals["chi2"], rtol=1e-9)
    np.testing.assert_array_equal(out.record.samples, fitted.record.samples)
    assert out.posterior is not None and out.posterior.samples.shape[1] == len(psf.param_names) + 1


def test_replay_refuses_other_measurements(written, tmp_path):
    d, _ = written
    write_measurements(tmp_path / "other.h5", small_set(GaussianLens(TRUE_CAM), seed=5))
    with pytest.raises(InputError, match="fitted to other measurements"):
        replay_fit(read_measurements(tmp_path / "other.h5"), read_psf_file(d / "psf.h5"))


def test_replay_refuses_the_smooth_model(written, tmp_path):
    """`smooth` stores its camera family's MAP, but its model is the surface of measured
    OTFs: replaying the family would plot another model under its name."""
    d, _ = written
    # three settings per aperture: a surface the reader can fit (the penalty's null space
    # is linear in 1/D)
    n, J, K = 6, 4, 3
    f_index = np.repeat([0, 1], 3)
    table = SmoothTable(np.tile([0.8, 0.85, 0.9], 2), f_index, np.where(f_index, 1.3, 2.0),
                        np.linspace(0, 1, J), np.linspace(0, 2, K), np.ones(2), np.full(n, 5.0),
                        np.ones((n, J)), np.ones((n, J)), np.arange(n), np.ones(3),
                        np.ones((2, 3)))
    rec = PSFRecord(family="smooth", param_names=("focal_length_m", "focus_distance_m",
                                                  "f_number_1", "f_number_2"),
                    map_theta=np.array([0.05, 1.0, 2.0, 1.3]), noise_scale=1.0,
                    nominal_camera=TRUE_CAM, family_config={"camera_family": "pillbox"},
                    smooth=table,
                    residuals=[{"capture": "c", "edge": 0, "distance_m": 0.8, "f_number": 2.0,
                                "chi2": 1.0, "n_samples": 1, "shift_px": 0.0,
                                "normalized": np.zeros(1)}])
    write_psf_file(tmp_path / "smooth.h5", rec, command_line="test")
    with pytest.raises(InputError, match="`smooth` model is not a parametric fit"):
        replay_fit(read_measurements(d / "m.h5"), read_psf_file(tmp_path / "smooth.h5"))
