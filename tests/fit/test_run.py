"""The fit stage end to end (dfdcal.fit.run): `dfdcal fit` writes psf.h5 and its plots, misfit
is flagged, and the stage never imports plotting."""

import hashlib

import numpy as np
import pytest
from _fit_sets import TRUE_CAM, small_set

from dfdcal.cli import main
from dfdcal.fit.run import fit_measurements
from dfdcal.io.measurements import write_measurements
from dfdcal.io.psffile import read_psf_file
from dfdcal.optics.lens import RimLens, ThinLens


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
    assert "plots: " in text.out and "corner.png" in text.out


def test_a_lens_outside_the_family_is_flagged_by_the_noise_scale():
    # a bright rim (spherical aberration) is no pillbox-gauss: the residuals exceed the
    # measured lsf_sigma and the fit says so instead of reporting a clean result
    out = fit_measurements(small_set(RimLens(TRUE_CAM, rim_weight=0.4)), model="pillbox-gauss",
                           n_steps=0)
    assert out.record.noise_scale > 2
    assert any("noise scale" in w and "misfit" in w for w in out.record.warnings)
