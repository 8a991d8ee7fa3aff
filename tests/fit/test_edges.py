"""The data of a fit (dfdcal.fit.edges): input that cannot constrain a fit says what to capture."""

import pytest
from _fit_sets import DISTANCES, PITCH, TRUE_CAM, small_set

from dfdcal.cli import main
from dfdcal.errors import InputError
from dfdcal.fit.run import fit_measurements
from dfdcal.io.measurements import write_measurements
from dfdcal.optics.camera import Camera
from dfdcal.optics.lens import ThinLens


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
        fit_measurements(make(), model="pillbox", n_steps=0)


def test_bad_input_through_the_cli_is_one_line_and_exit_2(tmp_path, capsys):
    ms = _with(small_set(ThinLens(TRUE_CAM)), lambda c: c.distance_m == DISTANCES[0])
    write_measurements(tmp_path / "m.h5", ms)
    with pytest.raises(SystemExit) as e:
        main(["fit", str(tmp_path / "m.h5"), "-o", str(tmp_path / "psf.h5")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "m.h5" in err and "one distance" in err
    assert not (tmp_path / "psf.h5").exists()
